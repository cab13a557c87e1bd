"""Camera pairs of the real cell: anything with ``grab()`` returning two RGB images.

- :class:`OpenCVCameraPair`: two ``cv2.VideoCapture`` devices (USB cameras, or GigE cameras with
  an OpenCV backend), grabbed back to back and then decoded.
- :class:`BaslerCameraPair`: two Basler cameras through the pylon SDK (``pip install
  'dloshape[basler]'``, which installs ``pypylon``), as in the paper's setup. Both cameras run on
  software trigger and are triggered back to back for every pair, so the two exposures are a
  fraction of a millisecond apart (a hardware trigger line gives true simultaneity; see
  docs/real_world.md).

:func:`open_camera_pair` makes either from the ``cameras`` entry of ``real_cell.json``: a list of two
OpenCV indices or URLs, or ``{"type": "basler", "serials": [first, second], "exposure_us": 5000}``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from dloshape.errors import ConfigError, DataError
from dloshape.perception.stereo import require_cv2

__all__ = ["BaslerCameraPair", "CameraPair", "OpenCVCameraPair", "camera_spec", "open_camera_pair"]


class CameraPair(Protocol):
    def grab(self) -> tuple[np.ndarray, np.ndarray]:
        """One (near-)simultaneous RGB image from each camera, first camera first."""
        ...

    def close(self) -> None:
        """Release both devices."""
        ...


class OpenCVCameraPair:
    """Two ``cv2.VideoCapture`` devices."""

    def __init__(self, first: int | str, second: int | str):
        cv2 = require_cv2()
        self.require_cv2 = cv2
        self._caps = [cv2.VideoCapture(first), cv2.VideoCapture(second)]
        for cap, name in zip(self._caps, (first, second), strict=True):
            if not cap.isOpened():
                raise DataError(f"camera {name!r} cannot be opened")

    def grab(self) -> tuple[np.ndarray, np.ndarray]:
        for cap in self._caps:  # grab both first, then decode: keeps the two exposures close in time
            cap.grab()
        images = []
        for cap in self._caps:
            ok, frame = cap.retrieve()
            if not ok:
                raise DataError("a camera returned no image")
            images.append(self.require_cv2.cvtColor(frame, self.require_cv2.COLOR_BGR2RGB))
        return images[0], images[1]

    def close(self) -> None:
        for cap in self._caps:
            cap.release()


def _pylon() -> Any:
    try:
        from pypylon import pylon  # type: ignore[import-not-found,unused-ignore]
    except ImportError:
        raise ConfigError("Basler cameras need pylon's Python binding: pip install 'dloshape[basler]'") from None
    return pylon


class BaslerCameraPair:
    """Two Basler cameras (pylon), software-triggered together.

    Args:
        serials: The serial numbers of the first and second camera (the calibration's order). None
            takes the only two cameras attached, ordered by serial number.
        exposure_us: Exposure time in microseconds (None keeps the cameras' setting).
        timeout_ms: How long one grab may take before it counts as failed.
        pylon: The ``pypylon.pylon`` module (tests pass a stand-in).
    """

    def __init__(self, serials: Sequence[str] | None = None, exposure_us: float | None = None,
                 timeout_ms: int = 1000, pylon: Any = None):
        pylon = pylon or _pylon()
        self._pylon = pylon
        self.timeout_ms = int(timeout_ms)
        factory = pylon.TlFactory.GetInstance()
        devices = {str(d.GetSerialNumber()): d for d in factory.EnumerateDevices()}
        if serials is None:
            if len(devices) != 2:
                raise DataError(f"expected two Basler cameras, found {len(devices)}: give their serial numbers")
            serials = sorted(devices)
        if len(serials) != 2:
            raise ConfigError(f"a camera pair needs two serial numbers, got {len(serials)}")
        self.serials = tuple(str(s) for s in serials)
        missing = [s for s in self.serials if s not in devices]
        if missing:
            attached = ", ".join(sorted(devices)) or "none"
            raise DataError(f"Basler camera {', '.join(missing)} not found (attached: {attached})")
        self._cams: list[Any] = []
        try:
            for serial in self.serials:
                cam = pylon.InstantCamera(factory.CreateDevice(devices[serial]))
                cam.RegisterConfiguration(pylon.SoftwareTriggerConfiguration(), pylon.RegistrationMode_ReplaceAll,
                                          pylon.Cleanup_Delete)
                cam.Open()
                self._cams.append(cam)
                if exposure_us is not None:
                    cam.ExposureTime.SetValue(float(exposure_us))
                cam.StartGrabbing(pylon.GrabStrategy_OneByOne)
        except Exception as exc:
            self.close()
            raise DataError(f"Basler camera {serial} cannot be opened: {exc}") from None
        self._converter = pylon.ImageFormatConverter()
        self._converter.OutputPixelFormat = pylon.PixelType_RGB8packed
        self._converter.OutputBitAlignment = pylon.OutputBitAlignment_MsbAligned

    def grab(self) -> tuple[np.ndarray, np.ndarray]:
        pylon = self._pylon
        throw = pylon.TimeoutHandling_ThrowException
        try:
            for cam in self._cams:
                cam.WaitForFrameTriggerReady(self.timeout_ms, throw)
            for cam in self._cams:  # back to back: the exposures start microseconds apart
                cam.ExecuteSoftwareTrigger()
            images = []
            for cam, serial in zip(self._cams, self.serials, strict=True):
                result = cam.RetrieveResult(self.timeout_ms, throw)
                try:
                    if not result.GrabSucceeded():
                        raise DataError(f"Basler camera {serial}: grab failed ({result.GetErrorDescription()})")
                    images.append(np.array(self._converter.Convert(result).GetArray(), dtype=np.uint8))
                finally:
                    result.Release()  # the buffer goes back to the camera's pool
        except DataError:
            raise
        except Exception as exc:  # pylon's timeout and GenICam errors
            raise DataError(f"Basler camera grab failed: {exc}") from None
        return images[0], images[1]

    def close(self) -> None:
        for cam in self._cams:
            try:
                if cam.IsGrabbing():
                    cam.StopGrabbing()
                cam.Close()
            except Exception:  # closing must not hide the error that led here
                pass
        self._cams = []


def camera_spec(spec: Any) -> dict[str, Any] | tuple[Any, Any]:
    """``real_cell.json``'s ``cameras`` entry, checked: a ``{"type": "basler" | "opencv", ...}`` dict,
    or a pair of OpenCV devices (returned as a tuple)."""
    if isinstance(spec, dict):
        kind = spec.get("type")
        if kind not in ("basler", "opencv"):
            raise ConfigError(f"cameras: type must be 'basler' or 'opencv', got {kind!r}")
        unknown = set(spec) - {"type", "serials", "exposure_us", "timeout_ms"}
        if kind == "basler" and unknown:
            raise ConfigError(f"cameras: unknown Basler setting(s) {', '.join(sorted(unknown))}")
        return dict(spec)
    if isinstance(spec, (list, tuple)) and len(spec) == 2:
        return (spec[0], spec[1])
    raise ConfigError(f"cameras must be two OpenCV devices or a {{'type': 'basler', ...}} entry, got {spec!r}")


def open_camera_pair(spec: Any) -> CameraPair:
    """The camera pair that ``real_cell.json``'s ``cameras`` entry describes."""
    spec = camera_spec(spec)
    if isinstance(spec, tuple):
        return OpenCVCameraPair(*spec)
    if spec["type"] == "basler":
        return BaslerCameraPair(spec.get("serials"), spec.get("exposure_us"), spec.get("timeout_ms", 1000))
    return OpenCVCameraPair(*spec.get("devices", (0, 1)))
