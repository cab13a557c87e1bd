"""Data collection, the dataset file format, and training windows."""

from __future__ import annotations

from dloshape.data.collect import CollectConfig, CollectResult, collect
from dloshape.data.motion import MotionConfig, WaypointMotion
from dloshape.data.store import DatasetInfo, open_dataset, read_info

__all__ = ["CollectConfig", "CollectResult", "DatasetInfo", "MotionConfig", "WaypointMotion", "collect",
           "open_dataset", "read_info"]
