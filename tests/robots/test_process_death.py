"""Issue 14: a safety layer that holds when our process does not.

A process drives both arms through the real stack (``build_real_cell`` from a ``real_cell.json``,
``URDriver``/``RB5Driver``, ``SafeArm``) against stand-in robot controllers that keep their own
timers (tests/robots/standin_robots.py), and is killed with SIGKILL while the arms move. Nothing
of ours survives a SIGKILL, so the robots must stop by themselves: the UR5e within its watchdog
period (1 / (2 x control period) Hz, set by build_real_cell), the RB5 within its speed command's
hold time t2 (at most 0.19 s).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.robots.standin_robots import StandInRobot, write_vendor_modules

PERIOD = 0.05  # the cell's control period: the UR's watchdog then trips after 2 periods, 0.1 s
SLACK = 0.1  # scheduling and polling on a loaded machine (the stand-ins' timers tick every millisecond)

_DRIVER = """
import json, sys, time
import numpy as np
from dloshape import CABLES
from dloshape.cells.real import build_real_cell, load_real_config

class NoCameras:
    def grab(self):
        raise RuntimeError("not used")

config = load_real_config(sys.argv[1])
cell = build_real_cell(config, CABLES["real_original"], cameras=NoCameras())
print("ready", flush=True)
while True:
    cell.left.command(np.full(6, 0.05))
    cell.right.command(np.full(6, 0.05))
    time.sleep(config.control_period)
"""


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")
def test_both_robots_stop_by_themselves_when_the_driving_process_is_killed(tmp_path: Path) -> None:
    from dloshape import DualArmCableEnv, EnvConfig, SceneConfig
    from dloshape.perception.camera import StereoRig, mujoco_camera
    from dloshape.sim.scene import STEREO_CAMERAS

    env = DualArmCableEnv("real_original", config=EnvConfig(scene=SceneConfig(markers=7)))
    env.reset()
    StereoRig(*(mujoco_camera(env.model, env.data, n, 640, 480) for n in STEREO_CAMERAS)).save(tmp_path / "s.json")
    ur, rb5 = StandInRobot("ur"), StandInRobot("rb5")
    try:
        (tmp_path / "cell.json").write_text(json.dumps({
            "ur_host": f"127.0.0.1:{ur.port}", "rb5_host": f"127.0.0.1:{rb5.port}", "calibration": "s.json",
            "control_period": PERIOD, "safety": {"command_duration": PERIOD, "watchdog_timeout": 10.0}}))
        vendor = tmp_path / "vendor"
        write_vendor_modules(vendor)
        (tmp_path / "driver.py").write_text(_DRIVER)
        env_vars = {**os.environ, "PYTHONPATH": os.pathsep.join([str(vendor), *sys.path])}
        child = subprocess.Popen([sys.executable, str(tmp_path / "driver.py"), str(tmp_path / "cell.json")],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env_vars)
        try:
            assert child.stdout is not None and child.stdout.readline().strip() == "ready", child.stderr.read()
            deadline = time.monotonic() + 30
            while not (ur.commands >= 5 and rb5.commands >= 5 and ur.moving and rb5.moving):
                assert time.monotonic() < deadline and child.poll() is None, "the arms never moved"
                time.sleep(0.01)
            assert ur.watchdog_period == pytest.approx(2 * PERIOD)  # build_real_cell armed it
            killed = time.monotonic()
            os.kill(child.pid, signal.SIGKILL)
            child.wait(timeout=5)
            while (ur.moving or rb5.moving) and time.monotonic() - killed < 2.0:
                time.sleep(0.001)
            assert not ur.moving and not rb5.moving, "a robot kept moving after its driver process died"
            # Measured from the kill; the last command came at most one period before it.
            assert ur.stopped_at is not None and ur.stopped_at - killed < 2 * PERIOD + SLACK
            # RB5Driver holds each speed for t2 = the command duration (here one period, at most 0.19 s).
            assert rb5.stopped_at is not None and rb5.stopped_at - killed < PERIOD + SLACK
        finally:
            if child.poll() is None:
                child.kill()
            child.wait(timeout=5)
    finally:
        ur.close()
        rb5.close()
