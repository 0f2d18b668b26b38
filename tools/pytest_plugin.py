"""A pytest plugin for loopback tests of your own MAVLink code against the emulator.

Installed with the package (entry point ``mavquad`` in the ``pytest11`` group), so any
project where ``mavquad`` is installed gets, with no configuration:

``mavquad_vehicle`` (fixture)
    A vehicle started for the test in its own process (``python -m mavquad.cli run``) on free
    127.0.0.1 UDP ports, with a ready pymavlink connection (``.mav``: a HEARTBEAT has come
    back), its connection URLs for other clients, and its log and tlog in the test's
    ``tmp_path``. Stopped cleanly (SIGTERM, then its JSON summary is read) after the test.
``mavquad_factory`` (fixture)
    ``mavquad_factory(**options)`` starts one more such vehicle (several per test are fine;
    all are stopped after the test).
``@pytest.mark.mavquad(**options)`` (marker)
    Options for the test's vehicles (the factory's own keyword arguments win).
``--mavquad-speedup X`` / ``--mavquad-keep`` (command-line options)
    The default speed-up; keep the tlogs of passing tests too.

Options (:data:`OPTIONS`): ``speedup`` (1 = real time, X, or "max" for lockstep),
``controller``, ``sensors``, ``seed``, ``params`` ({NAME: value}, each a ``--param``),
``params_file``, ``mission`` (a mission store file, copied), ``count`` (vehicles, needs
``mavquad run --count``), ``sysid``, ``home``, ``rate``, ``outs`` (``--out`` ports), ``args``
(more ``mavquad run`` arguments), ``tlog``, ``connect``, ``armable``, ``timeout``.

When a test fails, the report gets each vehicle's last log lines (its stderr) and the path
of its tlog, which is kept (the tlogs of passing tests are deleted unless
``--mavquad-keep``).

It needs pytest 7 or later. Loading the plugin has no side effects: it imports neither
pymavlink nor the emulator, and it never sets ``MAVLINK20`` or pymavlink's global dialect.
The emulator speaks MAVLink 2; the connections made here use pymavlink's MAVLink 2
``ardupilotmega`` dialect explicitly (:func:`mavlink_connection`), whatever ``MAVLINK20``
says, and with pymavlink's automatic protocol switch turned off (it would set ``MAVLINK20``
for the whole process on the first MAVLink 2 packet). A connection you make yourself with
``mavutil.mavlink_connection`` follows your ``MAVLINK20`` as always (pymavlink switches it
to MAVLink 2 on the vehicle's first packet). The child processes get ``MAVLINK20=1`` in
their environment only.

The helpers (:class:`VehicleProcess`, :class:`EmulatorProcess`, :class:`Monitor`,
:class:`LineProcess`, :func:`wait_for`, :func:`command`, :func:`set_mode`, ...) are the
project's own test harness and can be imported from here by any test. Every wait is
wall-clock and generous: the tests must pass on a busy machine.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
"""In a source checkout, the repository (the ``mavquad`` package is its ``tools/`` folder);
the project's own tests run their vehicles and examples from here. Children import
``mavquad`` as installed, as this process does."""
EXAMPLES = REPO / "examples"

COPTER_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4,
                "LOITER": 5, "RTL": 6, "CIRCLE": 7, "LAND": 9, "POSHOLD": 16, "BRAKE": 17}
"""ArduCopter's custom_mode numbers (ArduCopter/mode.h ``enum class Number``)."""


def __getattr__(name: str) -> Any:
    """``M``: pymavlink's MAVLink 2 ``ardupilotmega`` module, imported on first use (so
    that loading the plugin imports no pymavlink)."""
    if name == "M":
        from pymavlink.dialects.v20 import ardupilotmega

        globals()["M"] = ardupilotmega
        return ardupilotmega
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------- ports, processes


def free_port_base(count: int, step: int = 10) -> int:
    """A ``mavquad run --count`` port base whose whole plan is free on 127.0.0.1 now
    (:func:`mavquad.swarm.free_port_base`)."""
    from mavquad.swarm import free_port_base as free

    return free(count, step)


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
    """One UDP port nobody uses now on 127.0.0.1."""
    return free_udp_ports(1)[0]


def child_env() -> dict[str, str]:
    """The environment for child processes: this one, MAVLink 2 for pymavlink-based
    children (MAVProxy, scripts) and unbuffered output."""
    env = dict(os.environ)
    env["MAVLINK20"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def stop_process(proc: subprocess.Popen | None, grace_s: float = 10.0) -> None:
    """terminate(), wait up to ``grace_s`` [s], then kill() this one process (never
    anything else)."""
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


def which(name: str) -> str | None:
    """An executable on PATH or beside this interpreter."""
    here = Path(sys.executable).parent / name
    if here.exists():
        return str(here)
    return shutil.which(name)


def mavlink_connection(url: str, source_system: int = 255, source_component: int = 190,
                       **kwargs: Any) -> Any:
    """``mavutil.mavlink_connection(url)`` speaking MAVLink 2 with the ``ardupilotmega``
    dialect, without touching ``MAVLINK20`` or pymavlink's global dialect (see the module's
    docstring)."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as v2

    c = mavutil.mavlink_connection(url, source_system=source_system,
                                   source_component=source_component, **kwargs)
    if not isinstance(c.mav, v2.MAVLink):
        c.mav = v2.MAVLink(c, srcSystem=source_system, srcComponent=source_component)
        c.mav.robust_parsing = c.robust_parsing
        c.WIRE_PROTOCOL_VERSION = v2.WIRE_PROTOCOL_VERSION
    c.first_byte = False  # no auto-switch: it would set MAVLINK20 for the whole process
    return c


# --------------------------------------------------------------------------- the vehicle


class VehicleProcess:
    """``python -m mavquad.cli run`` in a subprocess on loopback UDP. It listens on every port
    of ``listen_ports`` (``--listen udpin:127.0.0.1:P``, where scripts send: :meth:`connect`)
    and sends to every port of ``out_ports`` (``--out udpout:127.0.0.1:P``, where a ground
    station listens: :meth:`listen`); ports not given are picked free (``n_listen``,
    ``n_out`` of them). ``extra`` are more ``mavquad run`` arguments. Its stderr goes to
    ``log_path`` (:meth:`log_text`); its stdout (the JSON summary at the end) is a pipe read
    by :meth:`stop` into :attr:`summary` (or, with ``merge_stdout``, goes to the log too).
    Use as a context manager (``with VehicleProcess(...) as v:``)."""

    def __init__(self, *extra: str, speedup: str | float | None = 1,
                 workdir: Path | None = None, listen_port: int | None = None,
                 out_port: int | None = None, listen_ports: Sequence[int] = (),
                 out_ports: Sequence[int] = (), n_listen: int = 1, n_out: int = 1,
                 tlog: bool = False, merge_stdout: bool = False, cwd: Path | None = None,
                 log_name: str | None = None) -> None:
        listen = list(listen_ports) or ([listen_port] if listen_port else [])
        out = list(out_ports) or ([out_port] if out_port else [])
        need_listen = 0 if listen else n_listen
        need_out = 0 if out else n_out
        if not (listen or need_listen) or not (out or need_out):
            # without --out/--listen the CLI uses its defaults 14550/14540/14560
            raise ValueError("give the vehicle at least one --out and one --listen port")
        fresh = free_udp_ports(need_listen + need_out)
        self.listen_ports = listen or fresh[:need_listen]
        self.out_ports = out or fresh[need_listen:]
        self._picked = not listen and not out
        """Every port was picked here (then :meth:`_respawn_if_port_taken` may pick anew)."""
        self._respawns = 0
        self._tmp: tempfile.TemporaryDirectory | None = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="mavquad-vehicle-")
            workdir = Path(self._tmp.name)
        self.workdir = Path(workdir)
        self.log_path = self.workdir / (log_name or f"vehicle-{self.listen_port}.log")
        self.tlog_path: Path | None = (self.workdir / f"vehicle-{self.listen_port}.tlog"
                                       if tlog else None)
        self.speedup = math.inf if speedup in (None, "max", "lockstep") else float(speedup)
        self.args = [sys.executable, "-m", "mavquad.cli", "run",
                     "--speedup", "max" if speedup is None else str(speedup)]
        for p in self.listen_ports:
            self.args += ["--listen", f"udpin:127.0.0.1:{p}"]
        for p in self.out_ports:
            self.args += ["--out", f"udpout:127.0.0.1:{p}"]
        if self.tlog_path is not None:
            self.args += ["--tlog", str(self.tlog_path)]
        self.args += list(extra)
        self.sysids = _sysids(extra)
        self.cwd = Path(cwd) if cwd is not None else REPO
        self.merge_stdout = merge_stdout
        self.proc: subprocess.Popen | None = None
        self.clients: list[Any] = []
        self.summary: dict[str, Any] | None = None
        self.returncode: int | None = None
        self.start_wall_s = 0.0
        self.mav: Any = None
        self._log: Any = None

    # ------------------------------------------------------------------ ports and URLs
    @property
    def listen_port(self) -> int:
        """The first ``--listen`` port (where scripts send)."""
        return self.listen_ports[0]

    @property
    def out_port(self) -> int:
        """The first ``--out`` port (where a ground station listens)."""
        return self.out_ports[0]

    @property
    def started_wall_s(self) -> float:
        return self.start_wall_s

    @property
    def stderr_path(self) -> Path:
        return self.log_path

    @property
    def url(self) -> str:
        """pymavlink / DroneKit / MAVProxy ``--master`` URL of a client that speaks first
        (``udpout:127.0.0.1:LISTEN``); several such clients may share it."""
        return f"udpout:127.0.0.1:{self.listen_port}"

    def listen_url(self, index: int = 0) -> str:
        """pymavlink / MAVProxy ``--master`` URL of a client that listens on ``--out`` port
        ``index`` (``udpin:127.0.0.1:OUT``), as QGroundControl does: one client per port."""
        return f"udpin:127.0.0.1:{self.out_ports[index]}"

    def mavsdk_url(self, index: int = 0, form: str = "udpin") -> str:
        """MAVSDK's ``system_address`` / ``add_any_connection`` URL listening on ``--out``
        port ``index``: ``udpin://127.0.0.1:OUT`` (MAVSDK 2 and later), or with
        ``form="udp"`` the older ``udp://127.0.0.1:OUT``; ``form="udpout"`` gives
        ``udpout://127.0.0.1:LISTEN`` (MAVSDK speaks first, to the ``--listen`` port)."""
        if form == "udpout":
            return f"udpout://127.0.0.1:{self.listen_port}"
        if form not in ("udpin", "udp"):
            raise ValueError(f"form must be 'udpin', 'udp' or 'udpout', got {form!r}")
        return f"{form}://127.0.0.1:{self.out_ports[index]}"

    @property
    def urls(self) -> dict[str, str]:
        """Every URL by client: ``pymavlink`` (speaks first), ``pymavlink_listen``,
        ``mavproxy`` (its ``--master``), ``mavsdk`` (``udpin://``), ``mavsdk_udp``
        (``udp://``), ``mavsdk_udpout``; the listening forms use ``--out`` port 0."""
        return {"pymavlink": self.url, "pymavlink_listen": self.listen_url(0),
                "mavproxy": self.url, "mavsdk": self.mavsdk_url(0),
                "mavsdk_udp": self.mavsdk_url(0, "udp"),
                "mavsdk_udpout": self.mavsdk_url(0, "udpout")}

    # ------------------------------------------------------------------ process
    def __enter__(self) -> VehicleProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Start the process (returns at once; :meth:`connect` waits for it)."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "w")  # noqa: SIM115
        self.start_wall_s = time.monotonic()
        stdout = self._log if self.merge_stdout else subprocess.PIPE
        self.proc = subprocess.Popen(self.args, cwd=self.cwd, env=child_env(),
                                     stdin=subprocess.DEVNULL, stdout=stdout,
                                     stderr=self._log if not self.merge_stdout
                                     else subprocess.STDOUT)

    def alive(self) -> bool:
        """Whether the process runs."""
        return self.proc is not None and self.proc.poll() is None

    def stop(self, grace_s: float = 10.0) -> dict[str, Any] | None:
        """Close the clients; SIGTERM (the emulator stops cleanly and prints its summary),
        wait up to ``grace_s`` [s], else kill. Returns the JSON summary (also
        :attr:`summary`; None if there was none). The log stays readable."""
        for c in self.clients:
            try:
                c.close()
            except OSError:
                pass
        self.clients.clear()
        proc = self.proc
        if proc is not None:
            if proc.poll() is None:
                proc.terminate()
            out = ""
            if proc.stdout is not None and not proc.stdout.closed:
                try:
                    out = proc.communicate(timeout=grace_s)[0].decode(errors="replace")
                except subprocess.TimeoutExpired:
                    proc.kill()
                    out = proc.communicate(timeout=5)[0].decode(errors="replace")
                except ValueError:  # read already by the caller
                    pass
            stop_process(proc, grace_s)
            self.returncode = proc.returncode
            if out.strip():
                try:
                    self.summary = json.loads(out.strip().splitlines()[-1])
                except ValueError:
                    pass
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.summary

    def close(self) -> None:
        """:meth:`stop`, then remove the temporary work directory (if one was made)."""
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def cleanup(self) -> None:
        self.close()

    def log_text(self) -> str:
        """Everything the vehicle wrote to stderr so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, n: int = 40) -> str:
        """The last ``n`` lines of :meth:`log_text`."""
        return "\n".join(self.log_text().splitlines()[-n:])

    def wait_log(self, text: str, timeout: float = 10.0) -> bool:
        """Wait until ``text`` is in :meth:`log_text` (the vehicle writes its stderr lines
        a moment after it sends the same words over MAVLink); True if it came."""
        end = time.monotonic() + timeout
        while text not in self.log_text():
            if time.monotonic() > end:
                return False
            time.sleep(0.05)
        return True

    def _respawn_if_port_taken(self) -> bool:
        """The process exited because a port picked free here was taken by another
        process before the vehicle bound it (the race every "free port" has): pick fresh
        ports and start again, up to 3 times. True if it did."""
        if (self.proc is None or self.proc.poll() is None or not self._picked
                or self._respawns >= 3 or "is already in use" not in self.log_text()):
            return False
        self._respawns += 1
        old = [*self.listen_ports, *self.out_ports]
        fresh = free_udp_ports(len(old))
        pairs = list(zip(old, fresh, strict=True))
        swap = {f"udpin:127.0.0.1:{p}": f"udpin:127.0.0.1:{q}" for p, q in pairs}
        swap.update({f"udpout:127.0.0.1:{p}": f"udpout:127.0.0.1:{q}" for p, q in pairs})
        self.args = [swap.get(a, a) for a in self.args]
        n = len(self.listen_ports)
        self.listen_ports, self.out_ports = fresh[:n], fresh[n:]
        if self._log is not None:
            self._log.close()
        self.start()
        return True

    # ------------------------------------------------------------------ pymavlink clients
    def connect(self, source_system: int = 255, source_component: int = 190,
                timeout: float = 40.0, *, index: int = 0, signing_key: bytes | None = None,
                require: bool = True) -> Any:
        """A pymavlink client in ``udpout`` mode to ``--listen`` port ``index`` (how a
        script connects), once the vehicle's HEARTBEAT came back: it speaks first (a
        HEARTBEAT every 0.3 s) so the vehicle learns its address. Its target is the
        vehicle that answered (else system 1). With ``signing_key`` it signs what it sends
        (MAVLink 2 signing); with ``require=False`` it is returned on time-out too."""
        c = mavlink_connection(f"udpout:127.0.0.1:{self.listen_ports[index]}",
                               source_system=source_system, source_component=source_component)
        self.clients.append(c)
        if signing_key is not None:
            c.setup_signing(signing_key, sign_outgoing=True)
        c.target_system, c.target_component = 1, 1
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            c.mav.heartbeat_send(_m().MAV_TYPE_GCS, _m().MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            if hb is not None and self._is_vehicle(hb):
                c.target_system, c.target_component = hb.get_srcSystem(), 1
                return c
            if self.proc is not None and self.proc.poll() is not None:
                if self._respawn_if_port_taken():
                    c.close()
                    self.clients.remove(c)
                    return self.connect(source_system, source_component, timeout,
                                        index=index, signing_key=signing_key,
                                        require=require)
                raise RuntimeError("vehicle exited:\n" + self.log_tail())
        if not require:
            return c
        raise TimeoutError("no heartbeat from the vehicle:\n" + self.log_tail())

    def script_client(self, index: int = 0, source_system: int = 255,
                      source_component: int = 0, timeout: float = 30.0) -> Any:
        """:meth:`connect` with component id 0 by default."""
        return self.connect(source_system, source_component, timeout, index=index)

    def listen(self, timeout: float = 40.0, *, index: int = 0, source_system: int = 255,
               source_component: int = 191) -> Any:
        """A pymavlink client in ``udpin`` mode on ``--out`` port ``index`` (the way
        QGroundControl or MAVSDK listen), once the vehicle's first HEARTBEAT has arrived."""
        c = mavlink_connection(self.listen_url(index), source_system=source_system,
                               source_component=source_component)
        self.clients.append(c)
        hb = wait_for(c, "HEARTBEAT", timeout, self._is_vehicle, alive=self.alive)
        if hb is None:
            raise TimeoutError(f"no heartbeat on --out port {self.out_ports[index]}:\n"
                               + self.log_tail())
        c.target_system, c.target_component = hb.get_srcSystem(), 1
        return c

    def listener(self, index: int = 0, source_system: int = 255, source_component: int = 190,
                 timeout: float = 30.0) -> Any:
        """:meth:`listen` with component id 190 by default."""
        return self.listen(timeout, index=index, source_system=source_system,
                           source_component=source_component)

    def _is_vehicle(self, hb: Any) -> bool:
        return hb.get_srcComponent() == 1 and (self.sysids is None
                                               or hb.get_srcSystem() in self.sysids)


def _sysids(extra: Sequence[str]) -> range | None:
    """The system ids ``mavquad run extra`` flies (``--sysid``, ``--count``); None when an
    argument is not a plain number (then any vehicle's heartbeat is accepted)."""
    values: dict[str, str] = {}
    for i, a in enumerate(extra):
        for opt in ("--sysid", "--count"):
            if a == opt and i + 1 < len(extra):
                values[opt] = extra[i + 1]
            elif a.startswith(opt + "="):
                values[opt] = a.split("=", 1)[1]
    try:
        first, n = int(values.get("--sysid", 1)), int(values.get("--count", 1))
    except ValueError:
        return None
    return range(first, first + n)


class EmulatorProcess(VehicleProcess):
    """:class:`VehicleProcess` as the interop tests use it: stdout and stderr both go to the
    log, in a temporary directory removed on exit (read :meth:`log_text` inside the
    ``with``)."""

    def __init__(self, *extra: str, speedup: str | float | None = 1,
                 out_ports: Sequence[int] = (), listen_ports: Sequence[int] = (),
                 n_out: int = 1, n_listen: int = 1) -> None:
        super().__init__(*extra, speedup=speedup, out_ports=out_ports,
                         listen_ports=listen_ports, n_out=n_out, n_listen=n_listen,
                         merge_stdout=True, log_name="emulator.log")


def _m() -> Any:
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


# --------------------------------------------------------------------------- pymavlink helpers


def drain(c: Any) -> None:
    """Throw away what has arrived so far. Done before every request: a client that has
    not read for a while has a full socket buffer, where the answer would be dropped."""
    while c.recv_match(blocking=False) is not None:
        pass


def wait_for(c: Any, types: str | Iterable[str] | None, timeout: float,
             cond: Callable[[Any], bool] | None = None,
             alive: Callable[[], bool] | None = None) -> Any:
    """The first message of ``types`` (satisfying ``cond``) within ``timeout`` wall
    seconds, else None (at once if ``alive`` says the vehicle died)."""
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


def command(c: Any, cmd: int, *params: float, confirmation: int = 0,
            timeout: float = 5.0) -> Any:
    """COMMAND_LONG to the vehicle and its COMMAND_ACK (None on time-out [s])."""
    drain(c)
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(c.target_system, c.target_component, cmd, confirmation, *p)
    return wait_for(c, "COMMAND_ACK", timeout, lambda m: m.command == cmd)


def set_mode(c: Any, name: str, timeout: float = 5.0) -> Any:
    """MAV_CMD_DO_SET_MODE to ArduCopter mode ``name`` and its COMMAND_ACK."""
    number = COPTER_MODES.get(name)
    if number is None:
        number = c.mode_mapping()[name]
    M = _m()
    return command(c, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number,
                   timeout=timeout)


def wait_armable(c: Any, timeout: float = 40.0) -> bool:
    """Wait until SYS_STATUS says the pre-arm checks pass *and* GPS (the position
    estimate) is healthy. The pre-arm bit alone is set from the first second (arming in
    STABILIZE needs no position, as in ArduCopter), while GUIDED is refused until the
    position estimate is ready ("need position estimate")."""
    M = _m()
    bits = M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_SENSOR_GPS
    return wait_for(c, "SYS_STATUS", timeout,
                    lambda m: m.onboard_control_sensors_health & bits == bits) is not None


def arm_and_takeoff(c: Any, alt_m: float, timeout: float = 60.0) -> Any:
    """Pre-arm checks, GUIDED, arm, NAV_TAKEOFF to ``alt_m`` [m]; the LOCAL_POSITION_NED
    near that height (None if not reached within ``timeout`` wall seconds)."""
    M = _m()
    assert wait_armable(c), "never armable"
    ack = set_mode(c, "GUIDED")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    ack = command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    return wait_for(c, "LOCAL_POSITION_NED", timeout, lambda m: m.z < -(alt_m - 0.3))


guided_takeoff = arm_and_takeoff


def param_count(c: Any, timeout: float = 10.0) -> int | None:
    """The vehicle's parameter count (param_count of PARAM_VALUE for index 0)."""
    drain(c)
    c.mav.param_request_read_send(c.target_system, c.target_component, b"", 0)
    m = wait_for(c, "PARAM_VALUE", timeout, lambda m: m.param_index == 0)
    return None if m is None else int(m.param_count)


def param_value(c: Any, name: str, timeout: float = 10.0) -> Any:
    """PARAM_VALUE of ``name`` read from the vehicle (None on time-out [s])."""
    drain(c)
    c.mav.param_request_read_send(c.target_system, c.target_component, name.encode(), -1)
    return wait_for(c, "PARAM_VALUE", timeout, lambda m: m.param_id == name)


# --------------------------------------------------------------------------- monitor


class Monitor:
    """A passive pymavlink listener in a background thread (a second ground station on
    its own ``--out`` port), so that what another client (MAVSDK, MAVProxy) made the
    vehicle do can be checked from the raw messages: custom_mode numbers, altitudes,
    STATUSTEXTs. It never sends anything."""

    def __init__(self, port: int, keep: Iterable[str] = ()) -> None:
        self.port = port
        self.conn = mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                       source_component=192)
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
        arrives within ``timeout`` [s] (for the kept types every one is looked at, for the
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
        as (match, wall time, index); None on time-out [s] or when the process ended."""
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


# --------------------------------------------------------------------------- the plugin

OPTIONS: dict[str, str] = {
    "speedup": "1 = real time, X = X times, 'max' = lockstep (default: --mavquad-speedup, "
               "else 1)",
    "controller": "pid, backstepping, smc or a plug-in's name (--controller)",
    "sensors": "'noisy' or 'perfect' (--sensors; default noisy)",
    "seed": "seed of the sensor noise and disturbances (--seed; default 0)",
    "params": "{NAME: value}: per-run parameter overrides (each a --param NAME=VALUE)",
    "params_file": "a parameter file (JSON), copied into the test's directory (--params)",
    "mission": "a mission store file (JSON, as --mission-file writes), copied likewise",
    "count": "number of vehicles, system ids sysid..sysid+count-1 (needs mavquad run "
             "--count)",
    "sysid": "system id of the (first) vehicle (--sysid; default 1)",
    "home": "(lat [deg], lon [deg], alt [m AMSL]) of home (--home)",
    "rate": "flight-loop rate [Hz] (--rate; default 400)",
    "outs": "number of --out ports, one per listening client (default 1)",
    "args": "more mavquad run arguments, a list of strings",
    "tlog": "record a tlog (default True; kept when the test fails)",
    "connect": "make the ready pymavlink connection .mav (default True)",
    "armable": "also wait until SYS_STATUS says the pre-arm checks pass and the position "
               "estimate is ready, so GUIDED and arming are accepted (default False)",
    "timeout": "wall seconds to wait for the first heartbeat (default 60)",
}
"""The options of a plugin vehicle (marker and factory keyword arguments)."""

_VEHICLES = pytest.StashKey[list]()
_REPORTS = pytest.StashKey[dict]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("mavquad", "mavquad vehicles (the mavquad_vehicle fixture)")
    group.addoption("--mavquad-speedup", default=None, metavar="X|max",
                    help="default speed-up of mavquad vehicles (1 = real time, 'max' = "
                         "lockstep; a test's own speedup option wins; default: 1)")
    group.addoption("--mavquad-keep", action="store_true", default=False,
                    help="keep the tlogs of mavquad vehicles of passing tests too")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "mavquad(**options): options of the test's mavquad vehicles: "
                   + ", ".join(OPTIONS) + " (see mavquad.pytest_plugin.OPTIONS)")


def vehicle_args(options: Mapping[str, Any], workdir: Path) -> tuple[list[str], dict[str, Any]]:
    """``mavquad run`` arguments for ``options`` (:data:`OPTIONS`; files copied into
    ``workdir``), and the keyword arguments of :class:`VehicleProcess` they give."""
    unknown = set(options) - set(OPTIONS)
    if unknown:
        raise TypeError(f"mavquad: unknown option(s) {', '.join(sorted(unknown))}; "
                        f"known: {', '.join(OPTIONS)}")
    o = dict(options)
    args: list[str] = []
    for key in ("controller", "sensors", "seed", "sysid", "count", "rate"):
        if o.get(key) is not None:
            args += [f"--{key}", str(o[key])]
    if int(o.get("count") or 1) > 1:  # the vehicles' own ports, on free ones
        args += ["--port-base", str(free_port_base(int(o["count"])))]
    for name, value in dict(o.get("params") or {}).items():
        args += ["--param", f"{name}={value}"]
    for key, option in (("params_file", "--params"), ("mission", "--mission-file")):
        if o.get(key) is not None:
            src = Path(o[key]).absolute()
            dst = workdir / src.name
            workdir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
            args += [option, str(dst)]
    if o.get("home") is not None:
        args += ["--home", ",".join(str(float(v)) for v in o["home"])]
    args += [str(a) for a in o.get("args") or ()]
    kw = {"speedup": o.get("speedup", 1), "n_out": int(o.get("outs", 1)),
          "tlog": bool(o.get("tlog", True))}
    return args, kw


class _Factory:
    """``mavquad_factory``: starts vehicles for one test and stops them after it."""

    def __init__(self, request: pytest.FixtureRequest, tmp_path: Path) -> None:
        self.request = request
        self.tmp_path = tmp_path
        self.vehicles: list[VehicleProcess] = []
        marker = request.node.get_closest_marker("mavquad")
        self.defaults: dict[str, Any] = dict(marker.kwargs) if marker is not None else {}
        cli = request.config.getoption("mavquad_speedup", None)
        if cli is not None and "speedup" not in self.defaults:
            self.defaults["speedup"] = cli
        request.node.stash.setdefault(_VEHICLES, [])

    def __call__(self, **options: Any) -> VehicleProcess:
        """Start a vehicle with ``options`` (over the marker's); return it once
        connected (``.mav``), unless ``connect=False``."""
        o = {**self.defaults, **options}
        workdir = self.tmp_path / f"mavquad-{len(self.vehicles) + 1}"
        args, kw = vehicle_args(o, workdir)
        speedup = kw.pop("speedup")
        v = VehicleProcess(*args, speedup=None if speedup == "max" else speedup,
                           workdir=workdir, cwd=Path.cwd(), **kw)
        self.vehicles.append(v)
        self.request.node.stash[_VEHICLES].append(v)
        v.start()
        if o.get("connect", True):
            v.mav = v.connect(timeout=float(o.get("timeout", 60.0)))
            if v.sysids is not None and len(v.sysids) > 1:
                _wait_all(v, v.mav, float(o.get("timeout", 60.0)))
            if o.get("armable") and not wait_armable(v.mav, float(o.get("timeout", 60.0))):
                raise TimeoutError("the vehicle never became armable:\n" + v.log_tail())
        return v

    def finish(self) -> None:
        reports = self.request.node.stash.get(_REPORTS, {})
        failed = any(r.failed for r in reports.values())
        keep = failed or self.request.config.getoption("mavquad_keep", False)
        for v in self.vehicles:
            v.stop()
            if not keep and v.tlog_path is not None:
                v.tlog_path.unlink(missing_ok=True)


def _wait_all(v: VehicleProcess, c: Any, timeout: float) -> None:
    """Wait until a HEARTBEAT from every system id of ``v`` has come in on ``c``."""
    assert v.sysids is not None
    seen: set[int] = set()
    end = time.monotonic() + timeout
    while set(v.sysids) - seen and time.monotonic() < end:
        c.mav.heartbeat_send(_m().MAV_TYPE_GCS, _m().MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = wait_for(c, "HEARTBEAT", 0.5, v._is_vehicle, alive=v.alive)
        if hb is not None:
            seen.add(hb.get_srcSystem())
    missing = sorted(set(v.sysids) - seen)
    if missing:
        raise TimeoutError(f"no heartbeat from system ids {missing}:\n" + v.log_tail())


@pytest.fixture
def mavquad_factory(request: pytest.FixtureRequest, tmp_path: Path
                    ) -> Iterator[Callable[..., VehicleProcess]]:
    """``mavquad_factory(**options) -> VehicleProcess``: start vehicles for this test
    (options: :data:`OPTIONS`, over the test's ``mavquad`` marker); all are stopped after
    it."""
    f = _Factory(request, tmp_path)
    try:
        yield f
    finally:
        f.finish()


@pytest.fixture
def mavquad_vehicle(mavquad_factory: Callable[..., VehicleProcess]) -> VehicleProcess:
    """A vehicle for this test with the options of its ``mavquad`` marker, connected:
    ``.mav`` is a pymavlink connection that has heard its HEARTBEAT."""
    return mavquad_factory()


@pytest.hookimpl(hookwrapper=True)  # (not wrapper=True: that needs pytest 8)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    """On a failure, add each vehicle's last log lines and its tlog's path to the report."""
    outcome = yield
    rep = outcome.get_result()
    vehicles = item.stash.get(_VEHICLES, None)
    if vehicles is None:  # a test without mavquad vehicles: nothing to do
        return
    item.stash.setdefault(_REPORTS, {})[rep.when] = rep
    if rep.failed and vehicles:
        for i, v in enumerate(vehicles, 1):
            state = "running" if v.alive() else f"exited {v.proc.returncode if v.proc else '-'}"
            head = (f"mavquad vehicle {i} ({state}; {v.url}; log {v.log_path}"
                    + (f"; tlog {v.tlog_path}" if v.tlog_path is not None else "") + ")")
            rep.sections.append((head, v.log_tail(60) or "(no log lines)"))
