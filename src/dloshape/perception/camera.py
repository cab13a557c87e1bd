"""Pinhole camera models and a stereo rig, in the world frame, saved to and loaded from JSON.

``CameraModel`` follows OpenCV's conventions: x right, y down, z forward; ``R``, ``t`` map world
points into the camera (x_cam = R x_world + t); ``K`` the intrinsics; ``dist`` OpenCV's distortion
coefficients.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.errors import ConfigError, DataError, first_line

__all__ = ["CameraModel", "StereoRig", "mujoco_camera"]


@dataclass(frozen=True)
class CameraModel:
    K: np.ndarray  # (3, 3)
    R: np.ndarray  # (3, 3) world -> camera
    t: np.ndarray  # (3,)
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix K [R | t]."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the world frame."""
        return -self.R.T @ self.t

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 2) pixels (no distortion)."""
        cam = points @ self.R.T + self.t
        uv = cam @ self.K.T
        return uv[:, :2] / uv[:, 2:3]

    @property
    def distorted(self) -> bool:
        """Whether the lens model has any non-zero distortion coefficient."""
        return bool(np.any(np.asarray(self.dist, float) != 0))

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixels as the lens recorded them -> where an ideal pinhole with ``K`` would put them.

        The inverse of :meth:`project_distorted` (OpenCV's iterative ``undistortPoints``, re-projected
        with ``K``); the identity when ``dist`` is zero.
        """
        pixels = np.asarray(pixels, float).reshape(-1, 2)
        if not self.distorted or len(pixels) == 0:
            return pixels
        import cv2

        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
        ideal = cv2.undistortPoints(pixels.reshape(-1, 1, 2), self.K, np.asarray(self.dist, float), R=None, P=self.K,
                                    criteria=criteria)
        return np.asarray(ideal, float).reshape(-1, 2)

    def project_distorted(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 2) pixels through the lens (OpenCV's distortion model, ``dist``)."""
        if not self.distorted:
            return self.project(points)
        import cv2

        rvec, _ = cv2.Rodrigues(np.asarray(self.R, float))
        uv, _ = cv2.projectPoints(np.asarray(points, float).reshape(-1, 1, 3), rvec, np.asarray(self.t, float),
                                  self.K, np.asarray(self.dist, float))
        return np.asarray(uv, float).reshape(-1, 2)

    def to_dict(self) -> dict[str, object]:
        return {"K": self.K.tolist(), "R": self.R.tolist(), "t": self.t.tolist(), "width": self.width,
                "height": self.height, "dist": np.asarray(self.dist).ravel().tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CameraModel:
        return cls(np.asarray(d["K"], float), np.asarray(d["R"], float), np.asarray(d["t"], float),
                   int(d["width"]), int(d["height"]), np.asarray(d.get("dist", [0.0] * 5), float))


@dataclass(frozen=True)
class StereoRig:
    """Two calibrated cameras in one world frame."""

    first: CameraModel
    second: CameraModel

    def __post_init__(self) -> None:
        centres = [-cam.R.T @ cam.t for cam in (self.first, self.second)]
        if np.linalg.norm(centres[0] - centres[1]) < 1e-6:
            raise ConfigError("the two cameras of the stereo rig are at the same place: no baseline to triangulate")

    def fundamental(self) -> np.ndarray:
        """F with x2^T F x1 = 0 for pixels x1 (first camera) and x2 (second) of one world point."""
        r = self.second.R @ self.first.R.T
        t = self.second.t - r @ self.first.t
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        e = tx @ r
        return np.linalg.inv(self.second.K).T @ e @ np.linalg.inv(self.first.K)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps({"kind": "dloshape-stereo-calibration", "first": self.first.to_dict(),
                                    "second": self.second.to_dict()}, indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path) -> StereoRig:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: not a readable calibration file ({exc})") from None
        if not isinstance(d, dict) or d.get("kind") != "dloshape-stereo-calibration":
            raise DataError(f"{path}: not a dloshape stereo calibration")
        cameras = []
        for name in ("first", "second"):
            camera = d.get(name)
            if not isinstance(camera, dict):
                raise DataError(f"{path}: no '{name}' camera")
            missing = [key for key in ("K", "R", "t", "width", "height") if key not in camera]
            if missing:
                raise DataError(f"{path}: the '{name}' camera lacks {', '.join(repr(k) for k in missing)}")
            try:
                model = CameraModel.from_dict(camera)
            except (TypeError, ValueError) as exc:
                raise DataError(f"{path}: the '{name}' camera is not valid ({first_line(exc)})") from None
            shapes = {"K": (3, 3), "R": (3, 3), "t": (3,)}
            for key, shape in shapes.items():
                value = getattr(model, key)
                if value.shape != shape or not np.isfinite(value).all():
                    raise DataError(f"{path}: the '{name}' camera's {key!r} must be {shape} finite numbers, got "
                                    f"shape {value.shape}")
            cameras.append(model)
        try:
            return cls(cameras[0], cameras[1])
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None


def mujoco_camera(model: object, data: object, name: str, width: int, height: int) -> CameraModel:
    """The exact pinhole model of a named MuJoCo camera (what a perfect calibration would give)."""
    import mujoco

    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cam < 0:
        raise DataError(f"no camera named {name!r} in the model")
    if not np.any(data.cam_xmat[cam]):  # type: ignore[attr-defined]
        # The pose was never computed (no mj_forward since the data was made): compute it on a copy.
        scratch = mujoco.MjData(model)
        scratch.qpos[:] = data.qpos  # type: ignore[attr-defined]
        mujoco.mj_kinematics(model, scratch)
        mujoco.mj_camlight(model, scratch)  # camera poses are computed here, not in mj_kinematics
        data = scratch
    fovy = math.radians(float(model.cam_fovy[cam]))  # type: ignore[attr-defined]
    f = 0.5 * height / math.tan(0.5 * fovy)
    # OpenCV puts pixel centres on integers, so the image centre is at ((W - 1) / 2, (H - 1) / 2).
    k = np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])
    axes = np.asarray(data.cam_xmat[cam]).reshape(3, 3)  # type: ignore[attr-defined]  # columns: x right, y up, z back
    r_cw = axes @ np.diag([1.0, -1.0, -1.0])  # OpenCV axes in the world
    pos = np.asarray(data.cam_xpos[cam])  # type: ignore[attr-defined]
    r = r_cw.T
    return CameraModel(k, r, -r @ pos, width, height)
