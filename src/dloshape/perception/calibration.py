"""Stereo calibration from checkerboard image pairs (OpenCV) into a :class:`StereoRig` file.

Each camera's intrinsics come from ``cv2.calibrateCamera``; the second camera's pose relative to
the first from ``cv2.stereoCalibrate`` with those intrinsics fixed. The world frame is the board's
frame in the first image pair, or — when ``world_from_board`` gives that board pose in the robot's
frame (a board placed at a known spot on the table) — the robot's frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dloshape.errors import ConfigError, DataError
from dloshape.perception.camera import CameraModel, StereoRig
from dloshape.perception.stereo import require_cv2

__all__ = ["board_points", "check_board", "check_world_from_board", "find_corners", "read_image_pairs",
           "stereo_calibrate"]


def board_points(board: tuple[int, int], square: float) -> np.ndarray:
    """(cols * rows, 3) inner-corner coordinates in the board frame (z = 0), OpenCV's order."""
    cols, rows = board
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return np.hstack([grid, np.zeros((len(grid), 1))]).astype(np.float32)


def find_corners(image: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) of the board in an RGB or grey image, or ``None``."""
    cv2 = require_cv2()
    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    found, corners = cv2.findChessboardCorners(grey, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                               | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), criteria)
    return corners.reshape(-1, 2)


def check_board(board: tuple[int, int], square: float) -> None:
    """Refuse a square side outside (0, 1] m or a board of fewer than 2x2 inner corners."""
    import math

    if not (isinstance(square, (int, float)) and math.isfinite(square) and 0 < square <= 1.0):
        raise ConfigError(f"the board's square side must be a length in (0, 1] m, got {square!r}")
    if len(board) != 2 or min(board) < 2:
        raise ConfigError(f"the board needs at least 2x2 inner corners, got {'x'.join(map(str, board))}")


def check_world_from_board(pose: object) -> np.ndarray:
    """``pose`` as a float (4, 4) array if it is a rigid transform (a rotation, a translation, last row
    0 0 0 1; rotation within 1e-3 of orthonormal); a ConfigError saying what is wrong otherwise."""
    a = np.asarray(pose)
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ConfigError(f"world_from_board must be a 4x4 matrix of real numbers, got {a.dtype} values")
    if a.shape != (4, 4):
        raise ConfigError(f"world_from_board must be a 4x4 matrix, got shape {a.shape}")
    a = a.astype(float)
    if not np.isfinite(a).all():
        raise ConfigError("world_from_board contains NaN or inf")
    r = a[:3, :3]
    if not (np.allclose(a[3], [0, 0, 0, 1]) and np.allclose(r.T @ r, np.eye(3), atol=1e-3)
            and np.linalg.det(r) > 0):
        raise ConfigError("world_from_board must be a rigid transform: a rotation (orthonormal, det +1) and a "
                          "translation, last row 0 0 0 1")
    return a


def read_image_pairs(first: str, second: str) -> tuple[list[np.ndarray], list[np.ndarray], int]:
    """The grey images matched by the globs ``first`` and ``second`` (each sorted by name), and the
    number of pairs.

    Raises:
        DataError: The globs match different numbers of files, or none, or a file is not an image.
    """
    import glob

    cv2 = require_cv2()
    files = [sorted(glob.glob(pattern)) for pattern in (first, second)]
    if not files[0] or len(files[0]) != len(files[1]):
        raise DataError(f"need the same, non-zero number of images for both cameras, got {len(files[0])} and "
                        f"{len(files[1])}")
    images = [[cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in group] for group in files]
    for group, names in zip(images, files, strict=True):
        for image, name in zip(group, names, strict=True):
            if image is None:
                raise DataError(f"{name}: not a readable image")
    return images[0], images[1], len(files[0])


def stereo_calibrate(first: Sequence[np.ndarray], second: Sequence[np.ndarray], board: tuple[int, int],
                     square: float, world_from_board: np.ndarray | None = None,
                     min_pairs: int = 5) -> tuple[StereoRig, float]:
    """Calibrate two cameras from image pairs of a checkerboard.

    Args:
        first, second: Images of the same board poses from each camera, in the same order.
        board: Inner corners per row and per column, e.g. (9, 6).
        square: Side of one square, metres.
        world_from_board: Optional 4x4 pose of the board of the first pair in the world frame, in
            OpenCV's board convention (origin at the first detected inner corner, x along a row).
        min_pairs: Fewest usable pairs (the board found in both images).

    Returns:
        The rig and the stereo RMS reprojection error in pixels.
    """
    check_board(board, square)
    if world_from_board is not None:
        world_from_board = check_world_from_board(world_from_board)
    cv2 = require_cv2()
    if len(first) != len(second):
        raise ConfigError(f"got {len(first)} images from the first camera and {len(second)} from the second")
    obj = board_points(board, square)
    pts1, pts2 = [], []
    for k, (a, b) in enumerate(zip(first, second, strict=True)):
        c1, c2 = find_corners(a, board), find_corners(b, board)
        if c1 is not None and c2 is not None:
            pts1.append(c1.astype(np.float32))
            pts2.append(c2.astype(np.float32))
        elif k == 0:
            raise DataError("the board must be seen by both cameras in the first image pair: it defines the world "
                            "frame")
    if len(pts1) < min_pairs:
        raise DataError(f"the {board[0]}x{board[1]} board was found in both views of only {len(pts1)} of "
                        f"{len(first)} pairs; need {min_pairs}")
    h1, w1 = first[0].shape[:2]
    h2, w2 = second[0].shape[:2]
    objs = [obj] * len(pts1)
    _, k1, d1, rvecs, tvecs = cv2.calibrateCamera(objs, pts1, (w1, h1), None, None)
    _, k2, d2, _, _ = cv2.calibrateCamera(objs, pts2, (w2, h2), None, None)
    rms, k1, d1, k2, d2, r, t, _, _ = cv2.stereoCalibrate(objs, pts1, pts2, k1, d1, k2, d2, (w1, h1),
                                                          flags=cv2.CALIB_FIX_INTRINSIC)
    # Board of the first pair -> first camera, then the world frame.
    r_b1, _ = cv2.Rodrigues(rvecs[0])
    cam1_from_board = np.eye(4)
    cam1_from_board[:3, :3], cam1_from_board[:3, 3] = r_b1, tvecs[0].ravel()
    board_from_world = np.linalg.inv(world_from_board) if world_from_board is not None else np.eye(4)
    cam1_from_world = cam1_from_board @ board_from_world
    cam2_from_cam1 = np.eye(4)
    cam2_from_cam1[:3, :3], cam2_from_cam1[:3, 3] = r, t.ravel()
    cam2_from_world = cam2_from_cam1 @ cam1_from_world
    rig = StereoRig(CameraModel(k1, cam1_from_world[:3, :3], cam1_from_world[:3, 3], w1, h1, d1.ravel()),
                    CameraModel(k2, cam2_from_world[:3, :3], cam2_from_world[:3, 3], w2, h2, d2.ravel()))
    return rig, float(rms)
