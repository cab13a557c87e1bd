"""Data collection, the dataset file format, and training windows."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dloshape.data.store import DatasetInfo, open_dataset, read_info

if TYPE_CHECKING:
    from dloshape.data.collect import CollectConfig, CollectResult, collect
    from dloshape.data.motion import MotionConfig, WaypointMotion

# Collection drives the simulator (MuJoCo): its names are imported on first use, so that reading a
# dataset or training on one does not load it.
_LAZY = {"CollectConfig": "collect", "CollectResult": "collect", "collect": "collect", "MotionConfig": "motion",
         "WaypointMotion": "motion"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module = importlib.import_module(f"dloshape.data.{_LAZY[name]}")
        for other, home in _LAZY.items():  # bound here, as an eager import would (``collect`` is the
            if home == _LAZY[name]:         # function, not its submodule)
                globals()[other] = getattr(module, other)
        return globals()[name]
    raise AttributeError(f"module 'dloshape.data' has no attribute {name!r}")


__all__ = ["CollectConfig", "CollectResult", "DatasetInfo", "MotionConfig", "WaypointMotion", "collect",
           "open_dataset", "read_info"]
