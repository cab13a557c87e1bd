from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dloshape import CABLES, ConfigError, DataError
from dloshape.cells.perceived import PerceivedCell
from dloshape.perception import StereoPerception, StereoRig, detect_markers
from dloshape.perception.camera import CameraModel, mujoco_camera
from dloshape.sim import DualArmCableEnv, EnvConfig, SceneConfig
from dloshape.sim.scene import STEREO_CAMERAS
from dloshape.sim.scripted import GripperPathFollower, wave_path

pytest.importorskip("cv2", reason="the perception extra is not installed")


def _cell(name: str) -> PerceivedCell:
    env = DualArmCableEnv(name, config=EnvConfig(scene=SceneConfig(markers=CABLES[name].n_nodes)))
    env.reset(seed=1, perturb=1.0)
    return PerceivedCell(env)


@pytest.mark.parametrize("name", ["real_original", "real_lighter", "real_longer", "real_less_nodes"])
def test_perceived_nodes_match_the_simulator_within_5_mm(name: str) -> None:
    cell = _cell(name)
    env = cell.env
    follower = GripperPathFollower(env, wave_path(0.08, 0.4))
    worst = 0.0
    for _ in range(8):
        truth = env.step(follower.command())
        seen = cell.perceive(truth)
        assert not seen.status.perception_lost, cell.last_result
        worst = max(worst, float(np.linalg.norm(seen.positions - truth.positions, axis=1).max()))
    assert worst < 0.005, worst  # every node, every frame
    cell.close()


def test_projection_round_trip_of_the_virtual_cameras() -> None:
    env = DualArmCableEnv("real_original")
    obs = env.reset()
    rig = StereoRig(*(mujoco_camera(env.model, env.data, n, 640, 480) for n in STEREO_CAMERAS))
    points = obs.positions
    per = StereoPerception(rig, len(points))
    res = per.from_points(rig.first.project(points), rig.second.project(points), env.grip_positions()[0])
    assert res.ok and np.abs(res.nodes - points).max() < 1e-6  # exact pixels triangulate exactly
    shuffled = rig.second.project(points)[::-1]  # the matching, not the input order, pairs the views
    assert np.abs(per.from_points(rig.first.project(points), shuffled, env.grip_positions()[0]).nodes
                  - points).max() < 1e-6


def test_missing_and_extra_markers_give_a_status_not_a_shape() -> None:
    cell = _cell("real_original")
    env = cell.env
    marker_geoms = np.nonzero(env.model.geom_group == 1)[0]
    env.model.geom_rgba[marker_geoms[3]] = (0.1, 0.1, 0.1, 1)  # one marker no longer green: occluded
    before = cell.last_observation
    obs = cell.step(np.zeros(12))
    assert obs.status.perception_lost and obs.status.failure == "perception_lost"
    assert cell.last_result is not None and cell.last_result.status == "missing_markers"
    assert before is None or np.array_equal(obs.positions, before.positions)  # the last good shape is kept
    per = cell.perception
    pts = np.random.default_rng(0).uniform(0, 400, (8, 2))
    assert per.from_points(pts, pts, np.zeros(3)).status == "extra_markers"


def test_bad_matches_are_rejected() -> None:
    env = DualArmCableEnv("real_original")
    obs = env.reset()
    rig = StereoRig(*(mujoco_camera(env.model, env.data, n, 640, 480) for n in STEREO_CAMERAS))
    p1, p2 = rig.first.project(obs.positions), rig.second.project(obs.positions)
    p2[2] += (40.0, 25.0)  # one marker misplaced in one view
    assert StereoPerception(rig, 7).from_points(p1, p2, np.zeros(3)).status == "bad_match"


def test_markers_sharing_epipolar_lines_are_matched_by_the_cable_or_rejected() -> None:
    # Five markers 8 cm apart on a line in one epipolar plane (through both camera centres): every
    # pairing of the two views is epipolar-consistent and reprojects exactly, so only the cable's
    # inextensibility can tell the right one.
    env = DualArmCableEnv("real_original")
    env.reset()
    rig = StereoRig(*(mujoco_camera(env.model, env.data, n, 640, 480) for n in STEREO_CAMERAS))
    centres = [np.linalg.svd(cam.P)[2][-1] for cam in (rig.first, rig.second)]
    c1, c2 = (c[:3] / c[3] for c in centres)
    along = (c2 - c1) / np.linalg.norm(c2 - c1)
    start = np.array([0.0, -0.15, 0.25])
    points = start + 0.08 * np.arange(5)[:, None] * along
    p1, p2 = rig.first.project(points), rig.second.project(points)[::-1]  # the second view's order scrambled
    left = start - 0.04 * along
    seen = StereoPerception(rig, 5, spacing=0.08).from_points(p1, p2, left)
    assert seen.ok
    np.testing.assert_allclose(seen.nodes, points, atol=1e-6)
    # A chain longer than the cable allows is rejected, not returned.
    assert StereoPerception(rig, 5, spacing=0.05).from_points(p1, p2, left).status == "bad_match"
    with pytest.raises(ConfigError, match="spacing"):
        StereoPerception(rig, 5, spacing=float("nan"))


def test_detection_finds_green_blobs() -> None:
    image = np.zeros((60, 80, 3), np.uint8)
    image[10:16, 20:26] = (30, 220, 30)
    image[40:48, 50:58] = (30, 220, 30)
    image[30:34, 5:9] = (220, 30, 30)  # red: not a marker
    found = detect_markers(image)
    assert len(found) == 2
    np.testing.assert_allclose(sorted(found.tolist()), [[22.5, 12.5], [53.5, 43.5]], atol=0.6)


def test_dense_markers_are_refused() -> None:
    env = DualArmCableEnv("original", config=EnvConfig(scene=SceneConfig(markers=24)))
    with pytest.raises(ConfigError, match="touch each other"):
        PerceivedCell(env)
    with pytest.raises(ConfigError, match="one marker per node"):
        PerceivedCell(DualArmCableEnv("real_original"))


def test_calibration_file_round_trip(tmp_path: Path) -> None:
    env = DualArmCableEnv("real_original")
    env.reset()
    rig = StereoRig(*(mujoco_camera(env.model, env.data, n, 640, 480) for n in STEREO_CAMERAS))
    back = StereoRig.load(rig.save(tmp_path / "calib.json"))
    np.testing.assert_allclose(back.first.P, rig.first.P)
    assert isinstance(back.second, CameraModel)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(DataError, match="not a dloshape stereo calibration"):
        StereoRig.load(tmp_path / "bad.json")


def test_perception_in_the_loop_cell_steps() -> None:
    cell = _cell("real_less_nodes")
    assert cell.reset(seed=2, perturb=0.5).status.ok
    before = cell.last_observation
    obs = cell.step(np.full(12, 0.1))
    assert obs.positions.shape == (5, 3) and obs.status.ok and before is not None
    truth = cell.env.last_observation
    assert truth is not None and np.abs(obs.positions - truth.positions).max() < 0.005  # perceived, within 5 mm
    assert not np.array_equal(obs.positions, truth.positions)  # seen through the cameras, not copied
    # Perceived velocities are finite differences of perceived positions over the control period.
    np.testing.assert_allclose(obs.velocities, (obs.positions - before.positions) / cell.control_period, atol=1e-9)


def test_cell_built_before_the_first_reset_has_a_real_rig() -> None:
    # A fresh simulator has never computed its camera poses; the rig must not come out degenerate.
    env = DualArmCableEnv("real_original", config=EnvConfig(scene=SceneConfig(markers=7)))
    cell = PerceivedCell(env)
    truth = env.reset(seed=1, perturb=1.0)
    seen = cell.perceive(truth)
    assert not seen.status.perception_lost, cell.last_result
    assert float(np.linalg.norm(seen.positions - truth.positions, axis=1).max()) < 0.005
    cell.close()


def test_a_rig_without_baseline_is_refused() -> None:
    k = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    cam = CameraModel(k, np.eye(3), np.zeros(3), 640, 480)
    with pytest.raises(ConfigError, match="same place"):
        StereoRig(cam, cam)


def test_two_overlapping_balls_are_split_when_a_marker_is_missing() -> None:
    import cv2

    image = np.zeros((120, 200, 3), np.uint8)
    centres = [(30.0, 60.0), (90.0, 60.0), (140.0, 60.0), (155.0, 66.0)]  # the last two overlap
    for x, y in centres:
        cv2.circle(image, (int(x), int(y)), 10, (40, 200, 40), -1)
    assert len(detect_markers(image)) == 3
    found = detect_markers(image, expected=4)
    assert len(found) == 4
    for x, y in centres:  # every ball has a detection nearby (the split halves are rougher)
        assert np.min(np.linalg.norm(found - (x, y), axis=1)) < 5
    # A shortfall with no oversized blob stays a shortfall (the caller reports missing markers).
    assert len(detect_markers(image[:, :120], expected=4)) == 2


def test_lens_distortion_is_undone_before_matching_and_triangulation() -> None:
    # An ordinary 8 mm machine-vision lens (k1 = -0.2, k2 = 0.05) on both virtual cameras: the
    # markers' pixels are where that lens puts them; the triangulated nodes must not move.
    env = DualArmCableEnv("real_original")
    obs = env.reset()
    pinholes = [mujoco_camera(env.model, env.data, n, 640, 480) for n in STEREO_CAMERAS]
    lenses = [dataclasses.replace(c, dist=np.array([-0.2, 0.05, 0.0, 0.0, 0.0])) for c in pinholes]
    p1, p2 = (cam.project_distorted(obs.positions) for cam in lenses)
    assert np.abs(p1 - pinholes[0].project(obs.positions)).max() > 1.0  # the lens moves them by pixels
    np.testing.assert_allclose(lenses[0].undistort(p1), pinholes[0].project(obs.positions), atol=1e-6)
    left = env.grip_positions()[0]
    seen = StereoPerception(StereoRig(*lenses), 7).from_points(p1, p2, left)
    assert seen.ok and np.linalg.norm(seen.nodes - obs.positions, axis=1).max() < 0.002
    # The same pixels read as if through pinholes (the old behaviour): every check passes, and the
    # nodes are 6 mm off.
    raw = StereoPerception(StereoRig(*pinholes), 7).from_points(p1, p2, left)
    assert raw.ok and np.linalg.norm(raw.nodes - obs.positions, axis=1).max() > 0.004
