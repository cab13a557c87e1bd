"""Marker detection, epipolar matching, triangulation and ordering.

Glossary: n markers (the cable's nodes), two views ("first", "second").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from dloshape.errors import ConfigError
from dloshape.perception.camera import StereoRig

__all__ = ["PerceptionResult", "StereoPerception", "detect_markers", "require_cv2"]


def require_cv2() -> Any:
    """The ``cv2`` module, or a ConfigError naming the extra that installs it."""
    try:
        import cv2
    except ImportError:
        raise ConfigError("stereo perception needs OpenCV: pip install 'dloshape[perception]'") from None
    return cv2


def detect_markers(image: np.ndarray, hue: tuple[int, int] = (45, 80), min_saturation: int = 80,
                   min_value: int = 15, min_area: int = 6, expected: int | None = None) -> np.ndarray:
    """Centroids (K, 2) in pixels of the coloured blobs in an RGB image (OpenCV hue scale 0-180).

    The value threshold is low on purpose: a ball's shaded side must count too, or the centroid
    moves towards the light. With ``expected`` markers and fewer blobs, blobs far from round are taken
    for two balls seen overlapping and split in two (k-means on their pixels); the stereo match's
    epipolar and reprojection checks reject a split that does not fit."""
    cv2 = require_cv2()
    hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV)
    lo = np.array([hue[0], min_saturation, min_value], np.uint8)
    hi = np.array([hue[1], 255, 255], np.uint8)
    mask = cv2.inRange(hsv, lo, hi)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    blobs = []
    for i in range(1, count):
        if stats[i, cv2.CC_STAT_AREA] < min_area:
            continue
        ys, xs = np.nonzero(labels == i)
        blobs.append(np.stack([xs, ys], axis=1).astype(np.float32))
    if expected is not None and 0 < len(blobs) < expected:
        blobs = _split_merged(blobs, expected, cv2)
    # The smallest circle around each blob: a ball's outline is a circle around its centre, and the
    # cable crossing the ball hides part of the blob but rarely its outermost points (the plain
    # centroid would move away from the cable).
    centres = [cv2.minEnclosingCircle(b)[0] for b in blobs]
    return np.asarray(centres, dtype=float).reshape(-1, 2)


def _split_merged(blobs: list[np.ndarray], expected: int, cv2: Any, max_fill: float = 0.7) -> list[np.ndarray]:
    """Split blobs in two, least round first, until ``expected`` are found. A ball, even partly hidden
    by the cable, fills most of its smallest enclosing circle; two overlapping balls fill much less
    of theirs (about a third when they just touch), so only blobs filling < ``max_fill`` are split."""
    blobs = list(blobs)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.1)
    while len(blobs) < expected:
        fill = np.array([len(b) / (np.pi * max(cv2.minEnclosingCircle(b)[1], 0.5) ** 2) for b in blobs])
        worst = int(np.argmin(fill))
        if fill[worst] >= max_fill or len(blobs[worst]) < 4:
            break  # nothing looks like two balls: leave the shortfall to the caller's status
        cv2.setRNGSeed(0)  # k-means++ draws from OpenCV's global generator: the same image, the same split
        _, labels, _ = cv2.kmeans(blobs[worst], 2, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
        halves = [blobs[worst][labels.ravel() == k] for k in (0, 1)]
        if min(len(h) for h in halves) == 0:
            break
        blobs[worst:worst + 1] = halves
    return blobs


@dataclass
class PerceptionResult:
    """What the cameras saw: ``nodes`` (n, 3) ordered left to right, or ``None`` with a status."""

    nodes: np.ndarray | None
    status: str  # "ok", "missing_markers", "extra_markers", "bad_match"
    detected: tuple[int, int]
    epipolar_px: float = float("nan")
    reprojection_px: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class StereoPerception:
    """From two images to the cable's n nodes.

    Args:
        rig: The calibrated cameras.
        markers: n, the number of markers on the cable.
        max_epipolar_px: Largest distance of a match from its epipolar line.
        max_reprojection_px: Largest reprojection error of a triangulated marker.
        spacing: The markers' spacing along the cable, metres (L / n), or ``None``. Two markers near
            one epipolar line can be matched either way, and a swapped pair triangulates to points
            that reproject just as well, so the epipolar and reprojection checks alone cannot catch
            it. With ``spacing``, every match the epipolar tolerance allows is tried, the one whose
            chain of nodes is not stretched (an inextensible cable's consecutive nodes are at most
            ``spacing`` apart) is kept, and a result whose chain is stretched anyway is
            ``bad_match``, never a wrong shape.
        stretch_tolerance: How much farther than ``spacing`` consecutive nodes may be, metres
            (marker centres are found to a few millimetres).
    """

    def __init__(self, rig: StereoRig, markers: int, max_epipolar_px: float = 3.0, max_reprojection_px: float = 3.0,
                 spacing: float | None = None, stretch_tolerance: float = 0.01):
        if markers < 2:
            raise ConfigError(f"need at least 2 markers, got {markers}")
        if spacing is not None and not (math.isfinite(spacing) and spacing > 0):
            raise ConfigError(f"marker spacing must be a positive length in metres, got {spacing!r}")
        self.rig = rig
        self.markers = markers
        self.max_epipolar_px = max_epipolar_px
        self.max_reprojection_px = max_reprojection_px
        self.spacing = spacing
        self.stretch_tolerance = stretch_tolerance
        self._F = rig.fundamental()

    def __call__(self, first: np.ndarray, second: np.ndarray, left_end: np.ndarray) -> PerceptionResult:
        """Perceive the nodes in a pair of RGB images; ``left_end`` (3,) is the left gripper's position
        (from the robot's kinematics), which fixes the node order."""
        p1, p2 = detect_markers(first, expected=self.markers), detect_markers(second, expected=self.markers)
        return self.from_points(p1, p2, left_end)

    def from_points(self, p1: np.ndarray, p2: np.ndarray, left_end: np.ndarray) -> PerceptionResult:
        """Match, triangulate and order marker centres ``p1``, ``p2`` (pixels as each lens recorded them).

        The centres are first undistorted with each camera's calibrated ``dist``; the epipolar and
        reprojection checks then work in those ideal pinhole pixels.
        """
        n = self.markers
        detected = (len(p1), len(p2))
        p1 = self.rig.first.undistort(p1) if len(p1) else np.asarray(p1, float)
        p2 = self.rig.second.undistort(p2) if len(p2) else np.asarray(p2, float)
        if min(detected) < n:
            return PerceptionResult(None, "missing_markers", detected)
        if max(detected) > n:
            return PerceptionResult(None, "extra_markers", detected)
        from scipy.optimize import linear_sum_assignment

        h1 = np.hstack([p1, np.ones((n, 1))])
        h2 = np.hstack([p2, np.ones((n, 1))])
        lines = h1 @ self._F.T  # epipolar lines in the second image, one per first-image point
        dist = np.abs(lines @ h2.T) / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)  # (n, n)
        rows, cols = linear_sum_assignment(dist)
        worst = float(dist[rows, cols].max())
        if worst > self.max_epipolar_px:
            return PerceptionResult(None, "bad_match", detected, worst)
        left_end = np.asarray(left_end, float)
        candidates = [cols] if self.spacing is None else _matchings(dist <= self.max_epipolar_px, cols)
        best: tuple[float, PerceptionResult] | None = None
        for match in candidates:
            epipolar = float(dist[rows, match].max())
            points = self._triangulate(p1[rows], p2[match])
            reproj = max(float(np.linalg.norm(cam.project(points) - p, axis=1).max())
                         for cam, p in ((self.rig.first, p1[rows]), (self.rig.second, p2[match])))
            if reproj > self.max_reprojection_px:
                continue
            chain = _order_chain(points, left_end)
            stretch = 0.0 if self.spacing is None else float(
                np.max(np.linalg.norm(np.diff(chain, axis=0), axis=1)) - self.spacing)
            result = PerceptionResult(chain, "ok", detected, epipolar, reproj)
            if best is None or stretch < best[0] - 1e-9:
                best = (stretch, result)
        if best is None:
            return PerceptionResult(None, "bad_match", detected, worst, float("inf"))
        if best[0] > self.stretch_tolerance:
            return PerceptionResult(None, "bad_match", detected, best[1].epipolar_px, best[1].reprojection_px)
        return best[1]

    def _triangulate(self, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
        cv2 = require_cv2()
        hom = cv2.triangulatePoints(self.rig.first.P, self.rig.second.P, x1.T.astype(float), x2.T.astype(float))
        return (hom[:3] / hom[3]).T


def _matchings(allowed: np.ndarray, first: np.ndarray, limit: int = 5040) -> list[np.ndarray]:
    """Perfect matchings row -> column of the boolean (n, n) ``allowed``, ``first`` first; at most ``limit``."""
    n = len(allowed)
    options = [np.flatnonzero(allowed[i]) for i in range(n)]
    found = [np.asarray(first)]
    chosen = np.empty(n, dtype=int)
    used = np.zeros(n, dtype=bool)

    def extend(i: int) -> None:
        if len(found) >= limit:
            return
        if i == n:
            if not np.array_equal(chosen, first):
                found.append(chosen.copy())
            return
        for j in options[i]:
            if not used[j]:
                used[j], chosen[i] = True, j
                extend(i + 1)
                used[j] = False

    extend(0)
    return found


def _order_chain(points: np.ndarray, left_end: np.ndarray) -> np.ndarray:
    """Order points along the cable: start at the one nearest the left gripper, then nearest neighbours."""
    remaining = list(range(len(points)))
    current = int(np.argmin(np.linalg.norm(points - left_end, axis=1)))
    order = [current]
    remaining.remove(current)
    while remaining:
        d = np.linalg.norm(points[remaining] - points[current], axis=1)
        current = remaining[int(np.argmin(d))]
        order.append(current)
        remaining.remove(current)
    return points[order]
