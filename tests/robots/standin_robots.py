"""Stand-in robot controllers for the process-death test: a UR5e and an RB5 that keep their own timers.

Each robot is a TCP server in the test process, with the stopping rule its real controller has:

* UR5e (ur_rtde): a ``speedJ`` holds until the next command; ``setWatchdog(hz)`` arms the
  robot-side watchdog, which stops the arm when no ``kickWatchdog`` has come for 1 / hz seconds.
* RB5 (rbpodo): a ``move_speed_j`` speed is held for its ``t2`` seconds, then the arm stops.

The driver process imports the vendor modules written by :func:`write_vendor_modules`: thin
clients with the vendor's class and method names, one JSON line per call. Nothing of dloshape
runs in the robots, so what stops them after our process dies is their own timers only.
"""

from __future__ import annotations

import json
import socketserver
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["StandInRobot", "write_vendor_modules"]


class StandInRobot:
    """One robot controller. ``moving`` and ``stopped_at`` (monotonic seconds) say what the arm does."""

    def __init__(self, kind: str):
        if kind not in ("ur", "rb5"):
            raise ValueError(kind)
        self.kind = kind
        self.lock = threading.Lock()
        self.velocity = [0.0] * 6
        self.hold_until = float("inf")  # RB5: t2 after the last speed command
        self.watchdog_period: float | None = None  # UR: 1 / hz once setWatchdog is called
        self.last_kick = time.monotonic()
        self.stopped_at: float | None = None
        self.commands = 0
        robot = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self) -> None:
                for line in self.rfile:
                    reply = robot._call(json.loads(line))
                    self.wfile.write((json.dumps(reply) + "\n").encode())

        self.server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        self._closed = threading.Event()
        threading.Thread(target=self._timers, daemon=True).start()

    @property
    def moving(self) -> bool:
        with self.lock:
            return any(v != 0.0 for v in self.velocity)

    def _halt(self) -> None:
        if any(v != 0.0 for v in self.velocity):
            self.stopped_at = time.monotonic()
        self.velocity = [0.0] * 6

    def _timers(self) -> None:  # the controller's own clock, every millisecond
        while not self._closed.wait(0.001):
            with self.lock:
                now = time.monotonic()
                if self.kind == "ur" and self.watchdog_period is not None and \
                        now - self.last_kick > self.watchdog_period:
                    self._halt()
                if self.kind == "rb5" and now > self.hold_until:
                    self._halt()

    def _call(self, call: dict[str, Any]) -> Any:
        name, args = call["call"], call.get("args", [])
        with self.lock:
            now = time.monotonic()
            if name == "setWatchdog":
                self.watchdog_period = 1.0 / float(args[0])
                self.last_kick = now
            elif name == "kickWatchdog":
                self.last_kick = now
            elif name == "speedJ":
                self.velocity = [float(v) for v in args[0]]
                self.commands += 1
            elif name == "move_speed_j":
                self.velocity = [float(v) for v in args[0]]
                self.hold_until = now + float(args[2])
                self.commands += 1
            elif name in ("speedStop", "stop"):
                self._halt()
            return [0.0] * 6  # joint angles, for the calls that read them

    def close(self) -> None:
        self._closed.set()
        self.server.shutdown()
        self.server.server_close()


_CLIENT = '''
import json, socket

class _Link:
    def __init__(self, host):
        address, port = host.rsplit(":", 1)
        self._file = socket.create_connection((address, int(port))).makefile("rw")

    def call(self, name, *args):
        self._file.write(json.dumps({"call": name, "args": list(args)}) + "\\n")
        self._file.flush()
        return json.loads(self._file.readline())
'''

_UR_CONTROL = _CLIENT + '''
class RTDEControlInterface(_Link):
    def setWatchdog(self, hz): self.call("setWatchdog", hz)
    def kickWatchdog(self): self.call("kickWatchdog")
    def speedJ(self, qd, acceleration, duration): self.call("speedJ", list(qd), acceleration, duration)
    def speedStop(self, acceleration): self.call("speedStop", acceleration)
'''

_UR_RECEIVE = _CLIENT + '''
class RTDEReceiveInterface(_Link):
    def getActualQ(self): return self.call("getActualQ")
'''

_RBPODO = _CLIENT + '''
import math, types

class Cobot(_Link):
    def move_speed_j(self, rc, deg, t1, t2, gain, alpha):
        self.call("move_speed_j", [math.radians(float(d)) for d in deg], float(t1), float(t2))

class CobotData(_Link):
    def request_data(self):
        angles = [math.degrees(a) for a in self.call("request_data")]
        return types.SimpleNamespace(sdata=types.SimpleNamespace(jnt_ang=angles))

class _Error:
    def throw_if_not_empty(self): pass

class ResponseCollector:
    def error(self): return _Error()
    def clear(self): pass
'''


def write_vendor_modules(folder: Path) -> None:
    """Write ``rtde_control``, ``rtde_receive`` and ``rbpodo`` clients of the stand-ins into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "rtde_control.py").write_text(_UR_CONTROL)
    (folder / "rtde_receive.py").write_text(_UR_RECEIVE)
    (folder / "rbpodo.py").write_text(_RBPODO)
