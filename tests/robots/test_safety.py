from __future__ import annotations

import time

import numpy as np
import pytest

from dloshape import ConfigError, DualArmCableEnv
from dloshape.cells.real import RealCell
from dloshape.control.loop import TrialConfig, run_trial
from dloshape.core import Cell
from dloshape.experiments.targets import make_target
from dloshape.models import load_model
from dloshape.pretrained import default_checkpoint
from dloshape.robots import SafeArm, SafetyConfig, SafetyStop
from dloshape.robots.drivers import ArmDriver, RB5Driver, URDriver
from dloshape.sim import CABLES
from tests.robots.sim_arms import SimArms


@pytest.fixture
def arms() -> SimArms:
    env = DualArmCableEnv("original")
    env.reset()
    return SimArms(env)


def _safe(arms: SimArms, side: str = "left", **cfg: float) -> SafeArm:
    k = 0 if side == "left" else 1
    return SafeArm(arms.driver(side), arms.env.index.joint_range[6 * k: 6 * k + 6], SafetyConfig(**cfg), side)


def test_sim_drivers_are_arm_drivers(arms: SimArms) -> None:
    assert isinstance(arms.driver("left"), ArmDriver)
    assert isinstance(arms.env, Cell)


def test_speed_is_bounded(arms: SimArms) -> None:
    with _safe(arms, max_speed=0.3) as arm:
        sent = arm.command(np.array([1.0, -2.0, 0.1, 0, 0, 0]))
        np.testing.assert_allclose(sent, [0.3, -0.3, 0.1, 0, 0, 0])
        assert arm.last_clipped
        np.testing.assert_allclose(arms.pending[:6], sent)
        before = arms.env.joint_positions()[:6]
        arms.tick()
        moved = arms.env.joint_positions()[:6] - before
        assert np.abs(moved).max() <= 0.3 * 0.05 + 1e-3


def test_joints_near_a_limit_only_move_away(arms: SimArms) -> None:
    q = arms.env.joint_positions()[:6]
    narrow = np.stack([q - 0.05, q + 0.05], axis=1)  # every joint within the 0.1 rad margin of both limits
    arm = SafeArm(arms.driver("left"), narrow, SafetyConfig(limit_margin=0.1))
    assert np.all(arm.command(np.full(6, 0.2)) == 0) and np.all(arm.command(np.full(6, -0.2)) == 0)
    wide = np.stack([q - 0.05, q + 1.0], axis=1)  # near the lower limits only
    arm2 = SafeArm(arms.driver("left"), wide, SafetyConfig(limit_margin=0.1))
    np.testing.assert_allclose(arm2.command(np.array([0.2, -0.2, 0.2, -0.2, 0.2, -0.2])), [0.2, 0, 0.2, 0, 0.2, 0])
    arm.close()
    arm2.close()


def test_watchdog_stops_a_silent_controller(arms: SimArms) -> None:
    now = [100.0]  # the watchdog's clock, driven by the test: no timing assumptions
    arm = SafeArm(arms.driver("left"), arms.env.index.joint_range[:6], SafetyConfig(watchdog_timeout=0.4), "left",
                  clock=lambda: now[0])
    with arm:
        arm.command(np.full(6, 0.1))
        for _ in range(6):  # commands keep coming, 0.3 s apart (within the timeout): no trip
            now[0] += 0.3
            assert not arm.check_watchdog()
            arm.command(np.full(6, 0.1))
        assert arm.watchdog_trips == 0 and np.all(arms.pending[:6] == 0.1)
        now[0] += 0.39
        assert not arm.check_watchdog() and arm.watchdog_trips == 0
        now[0] += 0.02  # 0.41 s without a command: the controller went quiet
        deadline = time.monotonic() + 5.0
        while arm.watchdog_trips == 0 and time.monotonic() < deadline:  # the watchdog's own thread stops it
            time.sleep(0.01)
        assert arm.watchdog_trips == 1 and np.all(arms.pending[:6] == 0)
        assert not arm.check_watchdog() and arm.watchdog_trips == 1  # stopped: nothing more to stop
        arm.command(np.zeros(6))  # a standing arm is never tripped, however long it waits
        now[0] += 10.0
        assert not arm.check_watchdog()


def test_driver_errors_and_bad_commands_stop_the_arm(arms: SimArms) -> None:
    driver = arms.driver("right")
    arm = SafeArm(driver, arms.env.index.joint_range[6:], SafetyConfig())
    arm.command(np.full(6, 0.1))
    driver.fail_next = True
    with pytest.raises(SafetyStop, match="driver error"):
        arm.command(np.full(6, 0.1))
    assert arms.stops[1] >= 1 and np.all(arms.pending[6:] == 0)
    with pytest.raises(SafetyStop, match="refused"):
        arm.command(np.array([0.1, np.nan, 0, 0, 0, 0]))
    with pytest.raises(SafetyStop, match="refused"):
        arm.command(np.zeros(5))
    arm.close()


def test_safety_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="max_speed"):
        SafetyConfig(max_speed=5.0)


def test_controller_runs_unchanged_against_a_real_cell_on_simulated_arms(arms: SimArms) -> None:
    left, right = _safe(arms, "left"), _safe(arms, "right")
    env = arms.env
    cell = RealCell(left, right, nodes=lambda: env.last_observation.positions if env.last_observation else None,
                    cable=CABLES["original"], control_period=env.control_period, wait=lambda _dt: arms.tick())
    start = cell.observe()
    assert isinstance(cell, Cell) and start.status.ok
    target = make_target(CABLES["original"], 0).positions
    result = run_trial(cell, load_model(default_checkpoint()), target, TrialConfig(time_limit=0.3), start=start)
    assert result.steps == 6 and len(result.errors) == 7
    assert result.errors[-1] < result.errors[0]  # it moves the cable towards the target
    assert arms.stops[0] >= 1 and arms.stops[1] >= 1 and np.all(arms.pending == 0)  # stopped at the end
    left.close()
    right.close()


@pytest.mark.parametrize(("driver", "module", "extra"),
                         [(URDriver, "rtde_control", "ur"), (RB5Driver, "rbpodo", "rb5")])
def test_hardware_drivers_need_their_extras(driver: type, module: str, extra: str) -> None:
    import importlib.util

    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed: constructing the driver would try to reach a robot")
    with pytest.raises(ConfigError, match=f"dloshape\\[{extra}\\]"):
        driver("192.0.2.1")


def test_real_cell_assembly_with_simulated_robots_and_cameras(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import json

    from dloshape.cells.real import build_real_cell, load_real_config
    from dloshape.perception.camera import StereoRig, mujoco_camera
    from dloshape.sim import EnvConfig, SceneConfig
    from dloshape.sim.render import CellRenderer
    from dloshape.sim.scene import STEREO_CAMERAS

    pytest.importorskip("cv2")
    cable = CABLES["real_less_nodes"]
    env = DualArmCableEnv(cable, config=EnvConfig(scene=SceneConfig(markers=cable.n_nodes)))
    env.reset(seed=2, perturb=0.5)
    StereoRig(*(mujoco_camera(env.model, env.data, n, 640, 480) for n in STEREO_CAMERAS)).save(tmp_path / "s.json")
    (tmp_path / "cell.json").write_text(json.dumps({"ur_host": "sim", "rb5_host": "sim", "calibration": "s.json",
                                                    "control_period": env.control_period}))
    config = load_real_config(tmp_path / "cell.json")
    arms = SimArms(env)
    renderer = CellRenderer(env.model, 640, 480)

    class SimCameras:
        def grab(self):  # type: ignore[no-untyped-def]
            return tuple(renderer.render(env.data, n) for n in STEREO_CAMERAS)

    cell = build_real_cell(config, cable, cameras=SimCameras(), drivers=(arms.driver("left"), arms.driver("right")),
                           wait=lambda _dt: arms.tick())
    start = cell.observe()
    assert start.status.ok and np.linalg.norm(start.positions - env.last_observation.positions, axis=1).max() < 0.005
    obs = cell.step(np.full(12, 0.1))
    assert obs.status.ok and np.abs(obs.velocities).max() > 0
    cell.stop()
    assert np.all(arms.pending == 0)

    # A camera pair the cell opens itself, it closes (with both arms stopped); one passed in is the
    # caller's to close.
    class OwnedCameras(SimCameras):
        closed = 0

        def close(self) -> None:
            OwnedCameras.closed += 1

    monkeypatch.setattr("dloshape.cells.real.open_camera_pair", lambda _config: OwnedCameras())
    owned = build_real_cell(config, cable, drivers=(arms.driver("left"), arms.driver("right")),
                            wait=lambda _dt: arms.tick())
    owned.step(np.full(12, 0.1))
    owned.close()
    assert OwnedCameras.closed == 1 and np.all(arms.pending == 0)
    cell.close()
    assert OwnedCameras.closed == 1
    renderer.close()
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ConfigError, match="missing calibration, rb5_host, ur_host"):
        load_real_config(tmp_path / "bad.json")


def test_an_unreachable_robot_is_one_line_naming_it(monkeypatch: pytest.MonkeyPatch) -> None:
    # The vendor libraries stand in as modules whose connection fails the way theirs do (RuntimeError
    # with a multi-line message), so this runs whether or not the extras are installed.
    import sys
    import types

    from dloshape import DataError

    def refuse(host: str) -> None:
        raise RuntimeError(f"Timeout connecting to {host}:30004\nboost::asio details")

    fakes = {"rtde_control": types.SimpleNamespace(RTDEControlInterface=refuse),
             "rtde_receive": types.SimpleNamespace(RTDEReceiveInterface=refuse),
             "rbpodo": types.SimpleNamespace(Cobot=refuse, CobotData=refuse)}
    for name, module in fakes.items():
        monkeypatch.setitem(sys.modules, name, module)
    for driver, label in ((URDriver, "UR5e"), (RB5Driver, "RB5")):
        with pytest.raises(DataError) as err:
            driver("192.0.2.1")
        message = str(err.value)
        assert message == f"{label} at 192.0.2.1: cannot connect (Timeout connecting to 192.0.2.1:30004)"


def test_a_stop_never_waits_behind_a_hung_driver_call(arms: SimArms) -> None:
    import threading

    driver = arms.driver("left")
    arm = SafeArm(driver, arms.env.index.joint_range[:6], SafetyConfig(watchdog_timeout=0.2), "left")
    with arm:
        arm.command(np.full(6, 0.1))
        driver.hang_next = 1.0  # the next command's driver call hangs for 1 s, holding the command lock
        outcome: list[BaseException] = []

        def send() -> None:
            try:
                arm.command(np.full(6, 0.2))
            except SafetyStop as exc:
                outcome.append(exc)

        sender = threading.Thread(target=send)
        start = time.monotonic()
        sender.start()
        while arms.stops[0] == 0 and time.monotonic() - start < 0.9:  # the watchdog acts during the hang
            time.sleep(0.01)
        assert arms.stops[0] >= 1 and time.monotonic() - start < 0.9 and arm.watchdog_trips == 1
        stopped_at = time.monotonic()
        arm.stop()  # and so does an explicit stop, at once
        assert time.monotonic() - stopped_at < 0.1
        sender.join(timeout=5)
        # The hung command landed after the stop: the arm refuses it and stops again, never left moving.
        assert outcome and "in flight" in str(outcome[0]) and np.all(arms.pending[:6] == 0)


def test_non_finite_joint_readings_and_any_shape_of_command_stop_both_arms(arms: SimArms) -> None:
    left, right = _safe(arms, "left"), _safe(arms, "right")
    cell = RealCell(left, right, lambda: arms.env.last_observation.positions, CABLES["original"], control_period=0.05,
                    wait=lambda _: None)
    try:
        for bad in (np.float64(0.1), np.zeros((2, 6)), np.zeros(11), [[0.1] * 12], "fast"):
            left.command(np.full(6, 0.1))
            right.command(np.full(6, 0.1))
            with pytest.raises(SafetyStop):
                cell.step(bad)  # type: ignore[arg-type]
            assert np.all(arms.pending == 0)
        left.command(np.full(6, 0.1))
        left.driver.nan_joints = True  # type: ignore[attr-defined]
        with pytest.raises(SafetyStop, match="not 6 finite angles"):
            left.command(np.full(6, 0.1))
        assert np.all(arms.pending[:6] == 0)
    finally:
        left.close()
        right.close()


def test_the_ur_driver_arms_the_robot_side_watchdog_and_kicks_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys
    import types

    calls: list[tuple[str, object]] = []

    class Control:
        def __init__(self, host: str) -> None:
            calls.append(("connect", host))

        def setWatchdog(self, hz: float) -> None:
            calls.append(("setWatchdog", hz))

        def kickWatchdog(self) -> None:
            calls.append(("kickWatchdog", None))

        def speedJ(self, qd: list[float], acc: float, t: float) -> None:
            calls.append(("speedJ", tuple(qd)))

    monkeypatch.setitem(sys.modules, "rtde_control", types.SimpleNamespace(RTDEControlInterface=Control))
    monkeypatch.setitem(sys.modules, "rtde_receive", types.SimpleNamespace(RTDEReceiveInterface=lambda host: None))
    driver = URDriver("192.0.2.1", watchdog_hz=2.5)
    driver.speed_joints(np.full(6, 0.1), 1.0, 0.2)
    driver.speed_joints(np.zeros(6), 1.0, 0.2)
    names = [c[0] for c in calls]
    assert names == ["connect", "setWatchdog", "kickWatchdog", "speedJ", "kickWatchdog", "speedJ"]
    assert calls[1] == ("setWatchdog", 2.5)
