"""The Basler adapter against a stand-in for pypylon's ``pylon`` module (no camera is attached here)."""

from __future__ import annotations

import json
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from dloshape import ConfigError, DataError
from dloshape.cells.real import load_real_config
from dloshape.robots.cameras import BaslerCameraPair, OpenCVCameraPair, open_camera_pair


class _Result:
    def __init__(self, image: np.ndarray | None, log: list[str]):
        self.image, self.log = image, log

    def GrabSucceeded(self) -> bool:
        return self.image is not None

    def GetErrorDescription(self) -> str:
        return "buffer incompletely grabbed"

    def Release(self) -> None:
        self.log.append("release")


class _Camera:
    def __init__(self, serial: str, log: list[str], fail_after: int | None):
        self.serial, self.log, self.fail_after = serial, log, fail_after
        self.frames = 0
        self.open = self.grabbing = False
        self.exposure: list[float] = []
        self.ExposureTime = SimpleNamespace(SetValue=self.exposure.append)

    def RegisterConfiguration(self, config: Any, mode: Any, cleanup: Any) -> None:
        assert config == "software-trigger"
        self.log.append(f"{self.serial}:software-trigger")

    def Open(self) -> None:
        self.open = True

    def StartGrabbing(self, strategy: Any) -> None:
        self.grabbing = True

    def IsGrabbing(self) -> bool:
        return self.grabbing

    def StopGrabbing(self) -> None:
        self.grabbing = False

    def Close(self) -> None:
        self.open = False

    def WaitForFrameTriggerReady(self, timeout: int, handling: Any) -> bool:
        return True

    def ExecuteSoftwareTrigger(self) -> None:
        self.log.append(f"{self.serial}:trigger")

    def RetrieveResult(self, timeout: int, handling: Any) -> _Result:
        self.log.append(f"{self.serial}:retrieve")
        self.frames += 1
        if self.fail_after is not None and self.frames > self.fail_after:
            return _Result(None, self.log)
        return _Result(np.full((4, 6, 3), int(self.serial[-1]), np.uint8), self.log)


class _Converter:
    def Convert(self, result: _Result) -> Any:
        return SimpleNamespace(GetArray=lambda: result.image)


def _pylon(serials: list[str], fail_after: int | None = None) -> tuple[Any, dict[str, _Camera], list[str]]:
    log: list[str] = []
    cams: dict[str, _Camera] = {}
    devices = [SimpleNamespace(GetSerialNumber=lambda s=s: s) for s in serials]

    def create(device: Any) -> str:
        return device.GetSerialNumber()

    def instant(serial: str) -> _Camera:
        cams[serial] = _Camera(serial, log, fail_after)
        return cams[serial]

    factory = SimpleNamespace(EnumerateDevices=lambda: devices, CreateDevice=create)
    pylon = SimpleNamespace(TlFactory=SimpleNamespace(GetInstance=lambda: factory), InstantCamera=instant,
                            SoftwareTriggerConfiguration=lambda: "software-trigger", RegistrationMode_ReplaceAll=1,
                            Cleanup_Delete=2, GrabStrategy_OneByOne=3, TimeoutHandling_ThrowException=4,
                            ImageFormatConverter=_Converter, PixelType_RGB8packed=5, OutputBitAlignment_MsbAligned=6)
    return pylon, cams, log


def test_basler_pair_triggers_both_then_reads_both_in_calibration_order() -> None:
    pylon, cams, log = _pylon(["40000002", "40000001"])
    pair = BaslerCameraPair(["40000002", "40000001"], exposure_us=4000, pylon=pylon)
    first, second = pair.grab()
    assert first.shape == (4, 6, 3) and first.dtype == np.uint8
    assert first[0, 0, 0] == 2 and second[0, 0, 0] == 1  # the order given, not the bus order
    grab_log = log[log.index("40000002:trigger"):]
    assert grab_log == ["40000002:trigger", "40000001:trigger", "40000002:retrieve", "release",
                        "40000001:retrieve", "release"]
    assert cams["40000002"].exposure == [4000.0]
    pair.close()
    assert not any(c.open or c.grabbing for c in cams.values())


def test_basler_pair_without_serials_takes_the_two_cameras_by_serial() -> None:
    pylon, _, _ = _pylon(["40000009", "40000003"])
    assert BaslerCameraPair(pylon=pylon).serials == ("40000003", "40000009")
    pylon, _, _ = _pylon(["40000009"])
    with pytest.raises(DataError, match="expected two Basler cameras, found 1"):
        BaslerCameraPair(pylon=pylon)


def test_basler_pair_names_a_missing_camera_and_a_failed_grab() -> None:
    pylon, _, _ = _pylon(["40000001", "40000002"], fail_after=1)
    with pytest.raises(DataError, match="40000007 not found"):
        BaslerCameraPair(["40000001", "40000007"], pylon=pylon)
    pair = BaslerCameraPair(["40000001", "40000002"], pylon=pylon)
    pair.grab()
    with pytest.raises(DataError, match="40000001: grab failed"):
        pair.grab()


def test_camera_entries_of_the_real_cell_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "cell.json"
    base = {"ur_host": "u", "rb5_host": "r", "calibration": "stereo.json"}
    path.write_text(json.dumps({**base, "cameras": {"type": "basler", "serials": ["1", "2"]}}))
    assert load_real_config(path).cameras == {"type": "basler", "serials": ["1", "2"]}
    path.write_text(json.dumps({**base, "cameras": [0, "rtsp://cam"]}))
    assert load_real_config(path).cameras == (0, "rtsp://cam")
    path.write_text(json.dumps({**base, "cameras": [0]}))
    with pytest.raises(ConfigError, match="two OpenCV devices"):
        load_real_config(path)
    with pytest.raises(ConfigError, match="type must be"):
        open_camera_pair({"type": "flir"})
    with pytest.raises(ConfigError, match="unknown Basler setting"):
        open_camera_pair({"type": "basler", "gain": 3})


def test_opencv_pair_refuses_a_camera_that_does_not_open() -> None:
    with pytest.raises(DataError, match="cannot be opened"):
        OpenCVCameraPair("/nonexistent/video-device-a", "/nonexistent/video-device-b")
