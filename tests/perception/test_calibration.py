from __future__ import annotations

import numpy as np
import pytest

from dloshape import DataError, DualArmCableEnv
from dloshape.perception import StereoRig
from dloshape.perception.calibration import board_points, stereo_calibrate
from dloshape.perception.camera import CameraModel, mujoco_camera
from dloshape.sim.scene import STEREO_CAMERAS

cv2 = pytest.importorskip("cv2", reason="the perception extra is not installed")
BOARD, SQUARE = (8, 5), 0.04


def _render_board(cam: CameraModel, world_from_board: np.ndarray) -> np.ndarray:
    """A white image with the checkerboard drawn through the camera, antialiased by supersampling."""
    s = 4
    img = np.full((cam.height * s, cam.width * s), 255, np.uint8)
    cols, rows = BOARD
    for i in range(-1, cols):
        for j in range(-1, rows):
            if (i + j) % 2:
                continue
            quad = np.array([[i, j, 0], [i + 1, j, 0], [i + 1, j + 1, 0], [i, j + 1, 0]], float) * SQUARE
            world = quad @ world_from_board[:3, :3].T + world_from_board[:3, 3]
            px = cam.project(world) * s + (s - 1) / 2
            cv2.fillConvexPoly(img, np.round(px * 16).astype(np.int32), 0, lineType=cv2.LINE_AA, shift=4)
    return cv2.resize(img, (cam.width, cam.height), interpolation=cv2.INTER_AREA)


def _pose(rng: np.random.Generator) -> np.ndarray:
    rvec = rng.uniform(-0.35, 0.35, 3) + np.array([np.pi / 2, 0, 0])  # board roughly facing the cameras
    r, _ = cv2.Rodrigues(rvec)
    pose = np.eye(4)
    pose[:3, :3] = r
    pose[:3, 3] = [rng.uniform(-0.3, -0.1), rng.uniform(-0.4, -0.2), rng.uniform(0.12, 0.3)]
    return pose


@pytest.fixture(scope="module")
def true_rig() -> StereoRig:
    env = DualArmCableEnv("real_original")
    env.reset()
    return StereoRig(*(mujoco_camera(env.model, env.data, n, 640, 480) for n in STEREO_CAMERAS))


def test_calibration_recovers_the_cameras(true_rig: StereoRig) -> None:
    from dloshape.perception.calibration import find_corners

    rng = np.random.default_rng(0)
    poses = [_pose(rng) for _ in range(12)]
    first = [_render_board(true_rig.first, p) for p in poses]
    second = [_render_board(true_rig.second, p) for p in poses]
    rig, rms = stereo_calibrate(first, second, BOARD, SQUARE)
    assert rms < 0.5
    assert rig.first.K[0, 0] == pytest.approx(true_rig.first.K[0, 0], rel=0.01)
    baseline = np.linalg.norm(rig.first.centre - rig.second.centre)
    assert baseline == pytest.approx(np.linalg.norm(true_rig.first.centre - true_rig.second.centre), rel=0.01)
    # Without world_from_board the world is the board frame of the first pair: its corners
    # triangulate onto the board's own grid.
    c1, c2 = find_corners(first[0], BOARD), find_corners(second[0], BOARD)
    hom = cv2.triangulatePoints(rig.first.P, rig.second.P, c1.T.astype(float), c2.T.astype(float))
    assert np.abs((hom[:3] / hom[3]).T - board_points(BOARD, SQUARE)).max() < 0.002
    # And the rig measures true distances in the workspace.
    points = rng.uniform([-0.3, -0.3, 0.2], [0.3, 0.0, 0.5], (7, 3))
    x1 = true_rig.first.project(points)
    x2 = true_rig.second.project(points)
    hom = cv2.triangulatePoints(rig.first.P, rig.second.P, x1.T, x2.T)
    got = (hom[:3] / hom[3]).T
    dist = lambda p: np.linalg.norm(p[:, None] - p[None], axis=-1)  # noqa: E731
    assert np.abs(dist(got) - dist(points)).max() < 0.002


def test_world_from_board_moves_the_world_frame(true_rig: StereoRig) -> None:
    rng = np.random.default_rng(1)
    poses = [_pose(rng) for _ in range(8)]
    first = [_render_board(true_rig.first, p) for p in poses]
    second = [_render_board(true_rig.second, p) for p in poses]
    shift = np.eye(4)
    shift[:3, 3] = (0.5, -0.2, 0.1)
    rig0, _ = stereo_calibrate(first, second, BOARD, SQUARE)
    rig1, _ = stereo_calibrate(first, second, BOARD, SQUARE, world_from_board=shift)
    np.testing.assert_allclose(rig1.first.centre, rig0.first.centre + shift[:3, 3], atol=1e-9)


def test_too_few_boards_is_a_clear_error(true_rig: StereoRig) -> None:
    blank = [np.full((480, 640), 255, np.uint8)] * 3
    with pytest.raises(DataError, match="first image pair"):
        stereo_calibrate(blank, blank, BOARD, SQUARE)


def test_board_points_layout() -> None:
    pts = board_points((3, 2), 0.1)
    assert pts.shape == (6, 3) and np.allclose(pts[1], [0.1, 0, 0]) and np.allclose(pts[3], [0, 0.1, 0])


@pytest.mark.parametrize(("board", "square", "message"), [((9, 6), -1.0, "square side"), ((9, 6), 0.0, "square side"),
                                                          ((9, 6), float("nan"), "square side"),
                                                          ((0, 0), 0.025, "2x2 inner corners")])
def test_calibration_refuses_a_bad_board_before_any_work(board: tuple[int, int], square: float, message: str) -> None:
    # Issue 15: --square -1 succeeded and wrote a calibration scaled 25x (an 11.6 m baseline).
    from dloshape import ConfigError
    from dloshape.perception.calibration import stereo_calibrate

    with pytest.raises(ConfigError, match=message):
        stereo_calibrate([], [], board, square)
