"""Shared helpers for the interoperability tests (not collected): start the emulator in its
own process (``python -m tools.cli run``) on free loopback ports, talk to it with real
clients (pymavlink, MAVSDK, MAVProxy, the example scripts) and stop it again.

Every wait here is wall-clock and generous (the tests must pass on a busy 2-core machine);
what is asserted is what happened, never how fast, except where a figure is the point
(and then with a wide margin)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported anywhere

import math  # noqa: E402
import shutil  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from pymavlink import mavutil  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"
M = mavutil.mavlink

COPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
                "LAND": 9, "BRAKE": 17}


# --------------------------------------------------------------------------- ports


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct UDP ports nobody uses now on 127.0.0.1 (all held open while picking,
    so they differ; a tiny race with other processes remains, as always)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def free_udp_port() -> int:
    return free_udp_ports(1)[0]


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["MAVLINK20"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def stop_process(proc: subprocess.Popen | None, grace_s: float = 10.0) -> None:
    """terminate(), wait, then kill() this one process (never anything else)."""
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


# --------------------------------------------------------------------------- emulator


class Emulator:
    """``python -m tools.cli run`` in a subprocess: it sends to every port of ``out_ports``
    (``--out udp:127.0.0.1:P``, where a ground station listens) and listens on every
    port of ``listen_ports`` (``--listen udp:127.0.0.1:P``, where scripts send).
    Its stderr goes to a log file (``log_text()``), shown when a test fails."""

    def __init__(self, *extra: str, speedup: str | float = 1, out_ports: Sequence[int] = (),
                 listen_ports: Sequence[int] = (), n_out: int = 1, n_listen: int = 1) -> None:
        if not (out_ports or n_out >= 1) or not (listen_ports or n_listen >= 1):
            # without --out/--listen the CLI uses its defaults 14550/14540/14560
            raise ValueError("give the emulator at least one --out and one --listen port")
        need = (0 if out_ports else n_out) + (0 if listen_ports else n_listen)
        fresh = free_udp_ports(need) if need else []
        self.out_ports = list(out_ports) or fresh[:n_out]
        self.listen_ports = list(listen_ports) or fresh[len(fresh) - n_listen:]
        self._tmp = tempfile.TemporaryDirectory(prefix="mavquad-interop-")
        self.workdir = Path(self._tmp.name)
        self.log_path = self.workdir / "emulator.log"
        self.args = [sys.executable, "-m", "tools.cli", "run", "--speedup", str(speedup)]
        for p in self.out_ports:
            self.args += ["--out", f"udp:127.0.0.1:{p}"]
        for p in self.listen_ports:
            self.args += ["--listen", f"udp:127.0.0.1:{p}"]
        self.args += list(extra)
        self.speedup = float(speedup)
        self.proc: subprocess.Popen | None = None
        self.clients: list[Any] = []
        self.started_wall_s = 0.0

    @property
    def out_port(self) -> int:
        return self.out_ports[0]

    @property
    def listen_port(self) -> int:
        return self.listen_ports[0]

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cleanup()  # (read log_text() inside the with block)

    def start(self) -> None:
        self._log = open(self.log_path, "w")  # noqa: SIM115
        self.started_wall_s = time.monotonic()
        self.proc = subprocess.Popen(self.args, cwd=REPO, env=child_env(),
                                     stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        for c in self.clients:
            try:
                c.close()
            except OSError:
                pass
        self.clients.clear()
        stop_process(self.proc)
        if getattr(self, "_log", None) is not None:
            self._log.close()
            self._log = None

    def cleanup(self) -> None:
        self.stop()
        self._tmp.cleanup()

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, n: int = 40) -> str:
        return "\n".join(self.log_text().splitlines()[-n:])

    # ------------------------------------------------------------------ pymavlink clients
    def listener(self, index: int = 0, source_system: int = 255, source_component: int = 190,
                 timeout: float = 30.0) -> Any:
        """A pymavlink client in ``udpin`` mode on ``--out`` port ``index`` (the way
        QGroundControl or MAVSDK listen), once the first heartbeat has arrived."""
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.out_ports[index]}",
                                       source_system=source_system,
                                       source_component=source_component,
                                       dialect="ardupilotmega")
        self.clients.append(c)
        hb = wait_for(c, "HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1,
                      alive=self.alive)
        if hb is None:
            raise TimeoutError(f"no heartbeat on --out port {self.out_ports[index]}:\n"
                               + self.log_tail())
        c.target_system, c.target_component = hb.get_srcSystem(), 1
        return c

    def script_client(self, index: int = 0, source_system: int = 255,
                      source_component: int = 0, timeout: float = 30.0) -> Any:
        """A pymavlink client in ``udpout`` mode to ``--listen`` port ``index`` (how a
        script connects); it speaks first (a HEARTBEAT) so the vehicle learns its address."""
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.listen_ports[index]}",
                                       source_system=source_system,
                                       source_component=source_component,
                                       dialect="ardupilotmega")
        self.clients.append(c)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcComponent() == 1:
                c.target_system, c.target_component = hb.get_srcSystem(), 1
                return c
            if not self.alive():
                break
        raise TimeoutError("no heartbeat from the vehicle:\n" + self.log_tail())


# --------------------------------------------------------------------------- pymavlink


def drain(c: Any) -> None:
    """Throw away what has arrived so far. Done before every request: a client that has
    not read for a while has a full socket buffer, where the answer would be dropped."""
    while c.recv_match(blocking=False) is not None:
        pass


def wait_for(c: Any, types: str | Iterable[str] | None, timeout: float,
             cond: Callable[[Any], bool] | None = None,
             alive: Callable[[], bool] | None = None) -> Any:
    """The first message of ``types`` (satisfying ``cond``) within ``timeout`` wall
    seconds, else None (at once if ``alive`` says the emulator died)."""
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return None
        m = c.recv_match(type=types, blocking=True, timeout=min(left, 0.5))
        if m is not None and m.get_type() != "BAD_DATA" and (cond is None or cond(m)):
            return m
        if m is None and alive is not None and not alive():
            return None


def command(c: Any, cmd: int, *params: float, timeout: float = 5.0) -> Any:
    """COMMAND_LONG to the vehicle and its COMMAND_ACK (None on time-out)."""
    drain(c)
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(c.target_system, c.target_component, cmd, 0, *p)
    return wait_for(c, "COMMAND_ACK", timeout, lambda m: m.command == cmd)


def set_mode(c: Any, name: str, timeout: float = 5.0) -> Any:
    return command(c, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                   COPTER_MODES[name], timeout=timeout)


def wait_armable(c: Any, timeout: float = 40.0) -> bool:
    """Wait until SYS_STATUS says the pre-arm checks pass *and* GPS (the position
    estimate) is healthy. The pre-arm bit alone is set from the first second (arming in
    STABILIZE needs no position, as in ArduCopter), while GUIDED is refused until the
    position estimate is ready ("need position estimate")."""
    bits = M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_SENSOR_GPS
    return wait_for(c, "SYS_STATUS", timeout,
                    lambda m: m.onboard_control_sensors_health & bits == bits) is not None


def guided_takeoff(c: Any, alt_m: float, timeout: float = 60.0) -> Any:
    """Pre-arm checks, GUIDED, arm, NAV_TAKEOFF; the LOCAL_POSITION_NED near ``alt_m``."""
    assert wait_armable(c), "never armable"
    ack = set_mode(c, "GUIDED")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    ack = command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    return wait_for(c, "LOCAL_POSITION_NED", timeout, lambda m: m.z < -(alt_m - 0.3))


# --------------------------------------------------------------------------- monitor


class Monitor:
    """A passive pymavlink listener in a background thread (a second ground station on
    its own ``--out`` port), so that what another client (MAVSDK, MAVProxy) made the
    vehicle do can be checked from the raw messages: custom_mode numbers, altitudes,
    STATUSTEXTs. It never sends anything."""

    def __init__(self, port: int, keep: Iterable[str] = ()) -> None:
        self.port = port
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}",
                                               source_system=255, source_component=192,
                                               dialect="ardupilotmega")
        self.latest: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.history: list[tuple[float, Any]] = []
        self._keep = set(keep) | {"HEARTBEAT", "STATUSTEXT", "PARAM_VALUE",
                                  "MISSION_ITEM_REACHED"}
        self._cv = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name=f"monitor-{port}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                if self._stop:
                    return
                continue
            if m is None or m.get_type() == "BAD_DATA" or m.get_srcComponent() != 1:
                continue
            t = m.get_type()
            with self._cv:
                self.latest[t] = m
                self.counts[t] = self.counts.get(t, 0) + 1
                if t in self._keep:
                    self.history.append((time.monotonic(), m))
                self._cv.notify_all()

    def wait(self, mtype: str, cond: Callable[[Any], bool] | None = None,
             timeout: float = 30.0) -> Any:
        """Wait for a ``mtype`` message satisfying ``cond``: the newest one now, or any that
        arrives within ``timeout`` (for the kept types every one is looked at, for the
        others the newest at each wake-up); it, or None."""
        end = time.monotonic() + timeout
        with self._cv:
            m = self.latest.get(mtype)
            if m is not None and (cond is None or cond(m)):
                return m
            i = len(self.history)
            while True:
                if mtype in self._keep:
                    while i < len(self.history):
                        _, m = self.history[i]
                        i += 1
                        if m.get_type() == mtype and (cond is None or cond(m)):
                            return m
                else:
                    m = self.latest.get(mtype)
                    if m is not None and (cond is None or cond(m)):
                        return m
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(min(left, 0.5))

    def texts(self) -> list[str]:
        with self._cv:
            return [m.text for _, m in self.history if m.get_type() == "STATUSTEXT"]

    def custom_modes(self) -> list[int]:
        """custom_mode of every heartbeat so far, consecutive repeats folded."""
        out: list[int] = []
        with self._cv:
            for _, m in self.history:
                if m.get_type() == "HEARTBEAT" and (not out or out[-1] != m.custom_mode):
                    out.append(m.custom_mode)
        return out

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        try:
            self.conn.close()
        except OSError:
            pass


# --------------------------------------------------------------------------- processes


def which(name: str) -> str | None:
    """An executable on PATH or beside this interpreter."""
    here = Path(sys.executable).parent / name
    if here.exists():
        return str(here)
    return shutil.which(name)


class LineProcess:
    """A child process whose stdout+stderr lines are collected (with wall times) by a
    reader thread, and whose stdin takes commands: how MAVProxy is driven here. MAVProxy
    run without ``--non-interactive`` reads its commands with ``input()``, which works on a
    pipe as well as on a tty (no pexpect or ``script`` needed); ``--non-interactive`` and
    ``--daemon`` ignore stdin altogether, so only ``--cmd`` would reach them."""

    def __init__(self, args: Sequence[str], cwd: Path, env: dict[str, str] | None = None
                 ) -> None:
        self.args = list(args)
        self.started_wall_s = time.monotonic()
        self.proc = subprocess.Popen(self.args, cwd=cwd, env=env or child_env(),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     errors="replace")
        self.lines: list[tuple[float, str]] = []
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True, name="lines")
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cv:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self._cv.notify_all()
        with self._cv:
            self._cv.notify_all()

    def send(self, line: str) -> int:
        """Write one command line; returns the output index at that moment (to look for
        the answer after it)."""
        with self._cv:
            mark = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return mark

    def wait_line(self, pattern: str, timeout: float, start: int = 0) -> Any:
        """The first ``re.search(pattern)`` match in an output line from index ``start``,
        as (match, wall time, index); None on time-out or when the process ended."""
        import re

        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        i = start
        with self._cv:
            while True:
                while i < len(self.lines):
                    t, text = self.lines[i]
                    m = rx.search(text)
                    if m is not None:
                        return m, t, i
                    i += 1
                left = end - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    return None
                self._cv.wait(min(left, 0.5))

    def text(self, start: int = 0) -> str:
        with self._cv:
            return "\n".join(t for _, t in self.lines[start:])

    def tail(self, n: int = 40) -> str:
        with self._cv:
            return "\n".join(t for _, t in self.lines[-n:])

    def close(self, grace_s: float = 8.0) -> None:
        """End of input (MAVProxy then exits by itself), else terminate, else kill."""
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            stop_process(self.proc, grace_s=5.0)
        self._reader.join(timeout=2.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def param_count(c: Any, timeout: float = 10.0) -> int | None:
    """The vehicle's parameter count (param_count of PARAM_VALUE for index 0)."""
    drain(c)
    c.mav.param_request_read_send(c.target_system, c.target_component, b"", 0)
    m = wait_for(c, "PARAM_VALUE", timeout, lambda m: m.param_index == 0)
    return None if m is None else int(m.param_count)


def param_value(c: Any, name: str, timeout: float = 10.0) -> Any:
    """PARAM_VALUE of ``name`` read from the vehicle (None on time-out)."""
    drain(c)
    c.mav.param_request_read_send(c.target_system, c.target_component, name.encode(), -1)
    return wait_for(c, "PARAM_VALUE", timeout, lambda m: m.param_id == name)
