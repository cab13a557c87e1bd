"""The pluck measurement: its fit on analytic signals, and the cable chain against Euler-Bernoulli."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from dloshape import CABLES, ConfigError
from dloshape.sim.modal import fit_damped_sine, pluck
from dloshape.sim.scene import _cable_xml
from tests.sim.plucks import settled_pluck


@pytest.mark.parametrize(("freq", "zeta"), [(1.2, 0.03), (4.9, 0.15), (2.0, 0.3)])
def test_fit_recovers_an_analytic_damped_sine(freq: float, zeta: float) -> None:
    t = np.arange(0, 3, 0.002)
    w = 2 * math.pi * freq
    y = 0.01 * np.exp(-zeta * w * t) * np.cos(w * math.sqrt(1 - zeta**2) * t + 0.4) + 0.002
    f1, z1 = fit_damped_sine(t, y)
    assert f1 == pytest.approx(freq, rel=0.01)
    assert z1 == pytest.approx(zeta, rel=0.05, abs=0.003)


def test_fit_refuses_too_few_samples() -> None:
    with pytest.raises(ConfigError, match="at least 16"):
        fit_damped_sine(np.arange(4.0), np.zeros(4))


def test_cable_chain_cantilever_matches_euler_bernoulli() -> None:
    # The chain builder the cell uses, clamped at one end, free at the other, without gravity or
    # damping: its first bending frequency must be Euler-Bernoulli's (1.875^2 / 2 pi) sqrt(EI / mu L^4).
    import dataclasses

    cable = dataclasses.replace(CABLES["original"], bend_damping=0.0)
    xml = f"""<mujoco><option timestep="0.0005" integrator="implicitfast" gravity="0 0 0"/>
      <default><default class="cable"><geom type="capsule" contype="0" conaffinity="0"/></default>
      <default class="marker"><geom type="sphere"/></default></default>
      <worldbody><body name="root">{_cable_xml(cable, 0.0)}</body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "cable/tip")
    data.xfrc_applied[model.nbody - 1, 2] = 1e-3  # deflect statically, then release
    for _ in range(6000):
        mujoco.mj_step(model, data)
        data.qvel *= 0.99
    data.xfrc_applied[:] = 0.0
    z = np.empty(6000)
    for i in range(z.size):
        mujoco.mj_step(model, data)
        z[i] = data.site_xpos[tip][2]
    f1, zeta1 = fit_damped_sine(np.arange(z.size) * model.opt.timestep, z)
    mu = cable.mass / cable.length
    expected = 1.8751**2 / (2 * math.pi) * math.sqrt(cable.bend_stiffness / (mu * cable.length**4))
    assert f1 == pytest.approx(expected, rel=0.06)
    assert zeta1 < 0.01


def test_pluck_moves_both_grippers_out_of_the_plane() -> None:
    result = pluck("real_longer", record=2.0)
    assert result.grip_paths.shape == (result.grip_times.size, 2, 3)
    moved = result.grip_paths[-1] - result.grip_paths[0]
    # Both grippers moved together out of the plane by speed * duration (0.13 m/s for 0.5 s).
    np.testing.assert_allclose(np.linalg.norm(moved, axis=1), 0.065, atol=0.01)
    np.testing.assert_allclose(moved @ result.normal, 0.065, atol=0.01)


@pytest.mark.parametrize("name", list(CABLES))
def test_every_preset_rings_with_its_stated_damping_and_the_armature_does_not_set_f1(name: str) -> None:
    # Issue 10: zeta1 in 0.03-0.3 for every preset (the presets are calibrated to 0.1), a cable that
    # swings past rest, and an armature that moves f1 by under 5 % when halved.
    import dataclasses

    from dloshape import EnvConfig, SceneConfig

    result = settled_pluck(name)
    assert result.rings
    assert 0.03 <= result.zeta1 <= 0.3
    assert result.zeta1 == pytest.approx(0.1, abs=0.02)
    scene = SceneConfig()
    halved = dataclasses.replace(scene, cable_armature=scene.armature_for(CABLES[name]) / 2)
    assert pluck(name, EnvConfig(scene=halved)).f1 == pytest.approx(result.f1, rel=0.05)
