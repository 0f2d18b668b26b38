"""Helpers for the MAVLink bridge tests (not collected): run the emulator in another
process (``python -m tools.cli run``) and talk to it with real pymavlink clients over
real UDP, as a user's script would."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported anywhere

import math  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from pymavlink import mavutil  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
M = mavutil.mavlink


def free_udp_port() -> int:
    """A UDP port nobody uses now on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Vehicle:
    """The emulator in a subprocess, listening on ``udpin:127.0.0.1:listen_port`` and
    sending to ``udpout:127.0.0.1:out_port``. Use as a context manager."""

    def __init__(self, *extra: str, speedup: str = "1", workdir: Path | None = None,
                 listen_port: int | None = None, out_port: int | None = None) -> None:
        self.listen_port = listen_port or free_udp_port()
        self.out_port = out_port or free_udp_port()
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="mavquad-bridge-")
            workdir = Path(self._tmp.name)
        self.workdir = Path(workdir)
        self.stderr_path = self.workdir / f"vehicle-{self.listen_port}.log"
        self.args = [sys.executable, "-m", "tools.cli", "run", "--speedup", speedup,
                     "--listen", f"udpin:127.0.0.1:{self.listen_port}",
                     "--out", f"udpout:127.0.0.1:{self.out_port}", *extra]
        self.proc: subprocess.Popen | None = None
        self.clients: list[Any] = []
        self.start_wall_s = 0.0

    def __enter__(self) -> Vehicle:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        self._err = open(self.stderr_path, "w")  # noqa: SIM115
        self.start_wall_s = time.monotonic()
        self.proc = subprocess.Popen(self.args, cwd=REPO, env=env, stdout=subprocess.PIPE,
                                     stderr=self._err, stdin=subprocess.DEVNULL)

    def stop(self) -> None:
        for c in self.clients:
            try:
                c.close()
            except OSError:
                pass
        self.clients.clear()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
        if getattr(self, "_err", None) is not None:
            self._err.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def log_text(self) -> str:
        try:
            return self.stderr_path.read_text()
        except OSError:
            return ""

    def connect(self, source_system: int = 255, source_component: int = 190,
                timeout: float = 40.0) -> Any:
        """A pymavlink client that talks to the vehicle's udpin port (it must speak first:
        it sends one HEARTBEAT, then waits for the vehicle's)."""
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.listen_port}",
                                       source_system=source_system,
                                       source_component=source_component, dialect="ardupilotmega")
        self.clients.append(c)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            if hb is not None and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1:
                c.target_system, c.target_component = 1, 1
                return c
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError("vehicle exited:\n" + self.log_text())
        raise TimeoutError("no heartbeat from the vehicle:\n" + self.log_text())

    def listen(self, timeout: float = 40.0) -> Any:
        """A pymavlink client in udpin mode on the vehicle's --out port (like QGC)."""
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.out_port}",
                                       source_system=255, source_component=191,
                                       dialect="ardupilotmega")
        self.clients.append(c)
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout)
        if hb is None:
            raise TimeoutError("no heartbeat on the --out port:\n" + self.log_text())
        c.target_system, c.target_component = 1, 1
        return c


# --------------------------------------------------------------------------- helpers


def drain(c: Any) -> None:
    """Throw away what has arrived so far."""
    while c.recv_match(blocking=False) is not None:
        pass


def wait_for(c: Any, types: str | Iterable[str], timeout: float,
             cond: Callable[[Any], bool] | None = None) -> Any:
    """The first message of ``types`` (satisfying ``cond``) within ``timeout`` [s]."""
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return None
        m = c.recv_match(type=types, blocking=True, timeout=min(left, 0.5))
        if m is not None and (cond is None or cond(m)):
            return m


def command(c: Any, cmd: int, *params: float, confirmation: int = 0,
            timeout: float = 3.0) -> Any:
    """COMMAND_LONG and its COMMAND_ACK (None on time-out)."""
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(c.target_system, c.target_component, cmd, confirmation, *p)
    return wait_for(c, "COMMAND_ACK", timeout, lambda m: m.command == cmd)


def set_mode(c: Any, name: str, timeout: float = 3.0) -> Any:
    number = c.mode_mapping()[name]
    c.set_mode(number)
    return wait_for(c, "COMMAND_ACK", timeout,
                    lambda m: m.command == M.MAV_CMD_DO_SET_MODE)


def wait_armable(c: Any, timeout: float = 20.0) -> bool:
    """Wait until SYS_STATUS says pre-arm checks pass and GPS is healthy (GUIDED needs the
    position estimate, which comes ~0.5 s after the pre-arm checks pass)."""
    bits = M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_SENSOR_GPS
    m = wait_for(c, "SYS_STATUS", timeout,
                 lambda m: m.onboard_control_sensors_health & bits == bits)
    return m is not None


def arm_and_takeoff(c: Any, alt_m: float, timeout: float = 40.0) -> Any:
    """GUIDED, arm, NAV_TAKEOFF; returns the LOCAL_POSITION_NED at altitude."""
    assert wait_armable(c), "never armable"
    ack = set_mode(c, "GUIDED")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    ack = command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    return wait_for(c, "LOCAL_POSITION_NED", timeout, lambda m: m.z < -(alt_m - 0.3))
