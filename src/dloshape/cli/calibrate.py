"""``dloshape calibrate``: stereo calibration from checkerboard image pairs (OpenCV)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from dloshape.cli.options import check_output, positive
from dloshape.errors import ConfigError, first_line

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Add ``calibrate`` to the subcommands ``sub``."""
    p = sub.add_parser("calibrate", help="stereo calibration from checkerboard image pairs (OpenCV)")
    p.add_argument("--first", required=True, help="glob of the first camera's images, e.g. 'calib/upper/*.png'")
    p.add_argument("--second", required=True, help="glob of the second camera's images, same order")
    p.add_argument("--board", default="9x6", help="inner corners per row x per column, each >= 2 (default: "
                   "%(default)s)")
    p.add_argument("--square", type=positive(1.0), required=True, help="square side, m, in (0, 1]")
    p.add_argument("--world-from-board", help=".npy 4x4 pose (a rigid transform) of the first pair's board in the "
                   "robot frame")
    p.add_argument("--out", required=True, help="calibration file (.json)")
    p.set_defaults(func=_cmd_calibrate)


def _load_world_from_board(path: str) -> Any:
    """The --world-from-board pose, read and checked before any image is."""
    import numpy as np

    from dloshape.errors import DataError
    from dloshape.perception.calibration import check_world_from_board

    if not Path(path).is_file():
        raise DataError(f"--world-from-board {path}: no such file")
    with open(path, "rb") as f:
        if f.read(6) != b"\x93NUMPY":
            raise DataError(f"--world-from-board {path}: not a .npy file (save the 4x4 matrix with numpy.save)")
    try:
        pose = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"--world-from-board {path}: not a readable .npy file ({first_line(exc)})") from None
    try:
        return check_world_from_board(pose)
    except ConfigError as exc:
        raise ConfigError(f"--world-from-board {path}: {exc}") from None


def _cmd_calibrate(args: argparse.Namespace) -> None:
    import numpy as np

    from dloshape.perception.calibration import check_board, read_image_pairs, stereo_calibrate
    from dloshape.perception.stereo import require_cv2

    require_cv2()  # a missing extra is named before any argument is read
    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--board must look like 9x6 (inner corners), got {args.board!r}") from None
    check_board((cols, rows), args.square)  # before any image is read
    world = _load_world_from_board(args.world_from_board) if args.world_from_board else None
    out = check_output(args.out, "--out")
    first, second, pairs = read_image_pairs(args.first, args.second)
    rig, rms = stereo_calibrate(first, second, (cols, rows), args.square, world_from_board=world)
    rig.save(out)
    print(f"{out}: stereo calibration from {pairs} pairs, RMS reprojection error {rms:.3f} px, "
          f"baseline {100 * float(np.linalg.norm(rig.first.centre - rig.second.centre)):.1f} cm")
