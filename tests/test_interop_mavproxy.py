"""MAVProxy 1.8.x drives the emulator as its users do: ``mavproxy.py
--master=udpin:127.0.0.1:P`` on the emulator's ``--out`` port, commands typed on its
stdin (``mode guided``, ``arm throttle``, ``takeoff 5``, ``param set``/``param show``,
``mode land``), its console output read back.

How it is scripted: MAVProxy started *without* ``--non-interactive``/``--daemon`` reads
commands with ``input()``, which works on a pipe just as on a tty, so a plain
``subprocess.Popen(stdin=PIPE, stdout=PIPE)`` drives it (no pexpect, no ``script``);
``--daemon``/``--non-interactive`` ignore stdin (only ``--cmd`` reaches them, all at once
at start-up, before the vehicle is even connected). Closing stdin makes it exit.

A passive pymavlink :class:`Monitor` on a second ``--out`` port checks the vehicle side
(mode numbers, altitude, armed flag); a pymavlink script on the ``--listen`` port reads
parameters back. The tests are the steps of one session, in file order."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import pytest

from mavquad.pytest_plugin import (
    EmulatorProcess,
    LineProcess,
    M,
    Monitor,
    child_env,
    param_count,
    param_value,
    which,
)

pytestmark = pytest.mark.slow

SPEEDUP = 3
MAVPROXY = which("mavproxy.py")
FIGURES: dict[str, float] = {}


class Session:
    def __init__(self) -> None:
        self.emu = EmulatorProcess(speedup=SPEEDUP, n_out=2)
        self.monitor: Monitor | None = None
        self.mp: LineProcess | None = None
        self.script = None
        self.tmp = tempfile.TemporaryDirectory(prefix="mavproxy-")
        self.detected_at: float | None = None

    def explain(self) -> str:
        mp = self.mp.tail(30) if self.mp else ""
        modes = self.monitor.custom_modes() if self.monitor else []
        return (f"\n--- MAVProxy output (tail):\n{mp}\n--- custom_mode sequence: {modes}"
                f"\n--- emulator log:\n{self.emu.log_tail(20)}")

    def param_set(self, name: str, value: float) -> None:
        """``param set`` and wait for the vehicle's PARAM_VALUE echo (MAVProxy prints
        nothing for a successful set, and ``param show`` shows its cache)."""
        assert self.mp is not None and self.monitor is not None
        self.mp.send(f"param set {name} {value:g}")
        echo = self.monitor.wait("PARAM_VALUE", lambda m: m.param_id == name
                                 and abs(m.param_value - value) < 1e-6, 15.0)
        assert echo is not None, f"no PARAM_VALUE echo of {name} = {value}" + self.explain()
        time.sleep(0.3)  # MAVProxy got the same echo; let it handle it

    def command(self, line: str, expect: str, timeout: float = 20.0):
        """Type ``line`` and wait for an output line matching ``expect`` after it."""
        assert self.mp is not None
        mark = self.mp.send(line)
        hit = self.mp.wait_line(expect, timeout, start=mark)
        assert hit is not None, f"{line!r}: no output matching {expect!r}" + self.explain()
        return hit


@pytest.fixture(scope="module")
def session():
    if MAVPROXY is None:
        pytest.skip("mavproxy.py not installed")
    s = Session()
    s.emu.start()
    s.monitor = Monitor(s.emu.out_ports[1])
    home = Path(s.tmp.name)
    env = child_env()
    env["HOME"] = str(home)  # no ~/.mavinit.scr or ~/.mavproxy of the user's
    try:
        s.mp = LineProcess([MAVPROXY, f"--master=udpin:127.0.0.1:{s.emu.out_port}",
                            "--no-state"], cwd=home, env=env)
        yield s
    finally:
        if s.mp is not None:
            s.mp.close()
        s.monitor.close()
        s.emu.cleanup()
        s.tmp.cleanup()
        if FIGURES:
            print(f"\nMAVProxy figures (wall s, speed-up {SPEEDUP}): "
                  + ", ".join(f"{k} {v:.2f}" for k, v in FIGURES.items()))


def test_mavproxy_connects(session: Session) -> None:
    hit = session.mp.wait_line(r"Detected vehicle 1:1", 45.0)
    assert hit is not None, "MAVProxy saw no vehicle" + session.explain()
    session.detected_at = hit[1]
    FIGURES["mavproxy_start_to_detected_s"] = hit[1] - session.mp.started_wall_s
    assert session.mp.wait_line(r"online system 1", 10.0) is not None
    assert session.mp.wait_line(r"Mode STABILIZE", 10.0) is not None, session.explain()


def test_mavproxy_downloads_every_parameter_at_once(session: Session) -> None:
    """MAVProxy fetches every parameter by MAVFTP (@PARAM/param.pck?withdefaults=1, one
    burst: mavlink_bridge/ftp.py), not by PARAM_REQUEST_LIST."""
    hit = session.mp.wait_line(r"Received (\d+) parameters( \(ftp\))?", 60.0)
    assert hit is not None, "parameter download never completed" + session.explain()
    n = int(hit[0].group(1))
    t0 = session.detected_at or session.mp.started_wall_s
    FIGURES["param_download_count"] = n
    FIGURES["detected_to_all_params_s"] = hit[1] - t0
    session.script = session.emu.script_client()
    count = param_count(session.script)
    assert n == count, f"MAVProxy got {n} of {count}"
    assert hit[0].group(2) is not None, "by PARAM_VALUE: the FTP download failed"
    assert hit[1] - t0 < 8.0, f"parameters took {hit[1] - t0:.1f} s"


WAYPOINTS = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.000000\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t10.000000\t1
2\t0\t3\t16\t0\t0\t0\t0\t47.397922\t8.545594\t10.000000\t1
3\t0\t3\t16\t0\t0\t0\t0\t47.397922\t8.545860\t12.000000\t1
4\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""


def test_mavproxy_wp_load_and_list(session: Session) -> None:
    """``wp load`` (MISSION_COUNT, the vehicle's MISSION_REQUESTs, MISSION_ACK) and
    ``wp list`` (the download) round-trip a QGC WPL file, home as item 0."""
    path = Path(session.tmp.name) / "mission.txt"
    path.write_text(WAYPOINTS)
    session.command(f"wp load {path}", r"Sent all 5 waypoints")
    assert session.mp.wait_line(r"MISSION_ACK: TYPE_MISSION: ACCEPTED", 10.0) is not None, \
        session.explain()
    mark = session.mp.send("wp list")
    assert session.mp.wait_line(r"Requesting 5 waypoints", 15.0, start=mark) is not None, \
        session.explain()
    rows = []
    for _ in range(5):
        hit = session.mp.wait_line(r"^(?:\S+> )?(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=",
                                   10.0, start=mark)
        assert hit is not None, session.explain()
        rows.append(tuple(float(v) for v in hit[0].groups()))
        mark = hit[2] + 1
    assert [int(r[0]) for r in rows] == [16, 22, 16, 16, 21]
    assert [int(r[1]) for r in rows[1:]] == [3, 3, 3, 3]
    assert rows[2][2:] == pytest.approx((47.397922, 8.545594, 10.0), abs=1e-6)
    assert rows[3][2:] == pytest.approx((47.397922, 8.545860, 12.0), abs=1e-6)
    assert rows[0][2:4] == pytest.approx((47.397742, 8.545594), abs=1e-5)  # home
    session.command("wp clear", r"MISSION_ACK: TYPE_MISSION: ACCEPTED")


def test_mavproxy_guided_arm_takeoff_5m(session: Session) -> None:
    # as a MAVProxy user does (and ArduPilot's autotest, wait_ready_to_arm): GUIDED needs
    # the position estimate, announced as with ArduCopter's EKF3
    assert session.mp.wait_line(r"EKF3 IMU0 is using GPS", 60.0) is not None, \
        "no 'is using GPS'" + session.explain()
    session.command("mode guided", r"DO_SET_MODE: ACCEPTED")
    assert session.monitor.wait("HEARTBEAT", lambda m: m.custom_mode == 4, 10.0), \
        session.explain()
    assert session.mp.wait_line(r"GUIDED>|Mode GUIDED", 10.0) is not None
    session.command("arm throttle", r"COMPONENT_ARM_DISARM: ACCEPTED")
    assert session.monitor.wait(
        "HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10.0), \
        session.explain()
    assert session.mp.wait_line(r"^ARMED", 10.0) is not None, session.explain()
    t0 = time.monotonic()
    session.command("takeoff 5", r"NAV_TAKEOFF: ACCEPTED")
    at = session.monitor.wait("GLOBAL_POSITION_INT",
                              lambda m: abs(m.relative_alt - 5000) < 300, 60.0)
    assert at is not None, "never reached 5 m" + session.explain()
    FIGURES["mavproxy_takeoff_to_5m_s"] = time.monotonic() - t0
    time.sleep(2.0)  # it stays there
    now = session.monitor.latest["GLOBAL_POSITION_INT"]
    assert abs(now.relative_alt - 5000) < 400, now
    # MAVProxy's own view of the vehicle (its requested streams arrive)
    hit = session.command("status GLOBAL_POSITION_INT", r"relative_alt\s*:\s*(-?\d+)")
    assert abs(int(hit[0].group(1)) - 5000) < 400, hit[0].string


def test_mavproxy_param_set_and_show(session: Session) -> None:
    session.param_set("PID_RLL_P", 3.0)
    hit = session.command("param show PID_RLL_P", r"PID_RLL_P\s+([-\d.]+)")
    assert float(hit[0].group(1)) == pytest.approx(3.0), hit[0].string
    pv = param_value(session.script, "PID_RLL_P")
    assert pv is not None and pv.param_value == pytest.approx(3.0)
    # an integer parameter keeps its type; the controller switches in flight
    session.param_set("CTRL_TYPE", 2)
    hit = session.command("param show CTRL_TYPE", r"CTRL_TYPE\s+([-\d.]+)")
    assert float(hit[0].group(1)) == 2.0, hit[0].string
    pv = param_value(session.script, "CTRL_TYPE")
    assert pv is not None and pv.param_value == 2.0
    assert pv.param_type == M.MAV_PARAM_TYPE_INT32
    time.sleep(1.0)
    now = session.monitor.latest["GLOBAL_POSITION_INT"]
    assert abs(now.relative_alt - 5000) < 500, now
    session.param_set("CTRL_TYPE", 0)
    assert session.command("param show CTRL_TYPE", r"CTRL_TYPE\s+0\b")


def test_mavproxy_land_and_disarm(session: Session) -> None:
    session.command("mode land", r"DO_SET_MODE: ACCEPTED")
    assert session.monitor.wait("HEARTBEAT", lambda m: m.custom_mode == 9, 10.0)
    hb = session.monitor.wait(
        "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 90.0)
    assert hb is not None, "did not land and disarm" + session.explain()
    assert session.mp.wait_line(r"DISARMED", 10.0) is not None, session.explain()
    assert abs(session.monitor.latest["GLOBAL_POSITION_INT"].relative_alt) < 300


def test_mavproxy_sees_no_fence_breach(session: Session) -> None:
    """A vehicle without a fence must not make MAVProxy announce "fence breach":
    ArduPilot sets MAV_SYS_STATUS_GEOFENCE in SYS_STATUS health whenever the fence has
    not failed (present or not); MAVProxy's fence module says "fence breach" when that
    bit is clear."""
    text = session.mp.text()
    assert "fence breach" not in text, session.explain()


def test_mavproxy_does_not_warn_arming_checks_disabled(session: Session) -> None:
    """MAVProxy says "Arming checks disabled" at every arming unless the vehicle has an
    ARMING_CHECK (1 = all) or ARMING_SKIPCHK (0 = none skipped) parameter saying they are
    on; the emulator always runs its ArduCopter-like checks."""
    text = session.mp.text()
    assert "Arming checks disabled" not in text, session.explain()
