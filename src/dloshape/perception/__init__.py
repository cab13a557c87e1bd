"""Stereo marker perception (the paper's Fig. 3): coloured markers seen by two calibrated cameras,
matched with the epipolar constraint, triangulated, and ordered from the left gripper to the right.
Needs the optional extra ``dloshape[perception]`` (OpenCV)."""

from __future__ import annotations

from dloshape.perception.camera import CameraModel, StereoRig
from dloshape.perception.stereo import PerceptionResult, StereoPerception, detect_markers

__all__ = ["CameraModel", "PerceptionResult", "StereoPerception", "StereoRig", "detect_markers"]
