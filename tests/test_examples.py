"""The example scripts (examples/*.py), each run as a user would run it, against its own
emulator process (and once started *before* the emulator); and what pymavlink scripts
see on the wire: several ground stations at once, and the NED/FRD conventions pinned by
motion with the vehicle facing east (SPEC §2; tests/test_bridge_flight.py does it facing
north).

Each example gets ``--connect udpout:127.0.0.1:P`` where the emulator listens
(``--listen udp:127.0.0.1:P``); the emulator's ``--out`` goes to a port where only a
listener waiting for the vehicle to be ready sits. Speed-up 3: the scripts' own waits
are wall-clock but generous."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time
from typing import Any

import pytest

from mavquad.pytest_plugin import (
    EXAMPLES,
    EmulatorProcess,
    M,
    child_env,
    command,
    drain,
    free_udp_ports,
    guided_takeoff,
    set_mode,
    stop_process,
    wait_armable,
    wait_for,
)

pytestmark = pytest.mark.slow

EXAMPLE_SPEEDUP = 3


def _run_example(name: str, timeout_s: float = 150.0) -> tuple[subprocess.CompletedProcess,
                                                               str, float]:
    """Run examples/``name`` against a fresh emulator; (result, emulator log, wall s).
    The script is started once the vehicle is ready for GUIDED (pre-arm and GPS health
    bits, seen by a listener on the --out port): started earlier, every example trips
    over the wait_ready() race of test_example_started_before_the_emulator."""
    with EmulatorProcess(speedup=EXAMPLE_SPEEDUP) as emu:
        assert wait_armable(emu.listener(0)), "never ready:\n" + emu.log_tail()
        t0 = time.monotonic()
        try:
            r = subprocess.run(
                [sys.executable, str(EXAMPLES / name),
                 "--connect", f"udpout:127.0.0.1:{emu.listen_port}",
                 "--timeout", str(int(timeout_s * 0.6))],
                cwd=EXAMPLES, env=child_env(), stdin=subprocess.DEVNULL,
                capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            out = exc.stdout or ""
            out = out.decode() if isinstance(out, bytes) else out
            pytest.fail(f"{name} did not finish in {timeout_s:.0f} s; stdout so far:\n{out}"
                        f"\nemulator log:\n{emu.log_tail()}")
        wall = time.monotonic() - t0
        alive = emu.alive()
        log = emu.log_tail()
    assert alive, f"the emulator died while {name} ran:\n{log}"
    return r, log, wall


def _check(r: subprocess.CompletedProcess, log: str, *patterns: str) -> list[re.Match]:
    """Exit code 0 and each pattern on a line of stdout, in order; the matches."""
    why = f"\n--- stdout:\n{r.stdout}\n--- stderr:\n{r.stderr[-3000:]}\n--- emulator:\n{log}"
    assert r.returncode == 0, f"exit code {r.returncode}" + why
    lines = r.stdout.splitlines()
    found: list[re.Match] = []
    i = 0
    for pat in patterns:
        rx = re.compile(pat)
        while i < len(lines) and rx.search(lines[i]) is None:
            i += 1
        assert i < len(lines), f"no line matching {pat!r} (in order)" + why
        found.append(rx.search(lines[i]))  # type: ignore[arg-type]
        i += 1
    return found


# --------------------------------------------------------------------------- examples


def test_example_takeoff() -> None:
    r, log, _ = _run_example("takeoff.py")
    *_, m = _check(r, log, r"^connected to system 1, mode STABILIZE$", r"^armed$",
                   r"^reached (-?[\d.]+) m$")
    assert abs(float(m.group(1)) - 10.0) <= 0.305  # the script waits for ±0.3 m (printed to cm)


def test_example_hover() -> None:
    r, log, _ = _run_example("hover.py")
    _, _, m, _ = _check(
        r, log, r"^connected to system 1", r"^armed$",
        r"^hover 20 s: altitude ([\d.]+)\.\.([\d.]+) m, max tilt ([\d.]+) rad$",
        r"^landed and disarmed$")
    lo, hi, tilt = (float(v) for v in m.groups())
    assert 4.7 < lo <= hi < 5.3 and tilt < 0.05


def test_example_square() -> None:
    r, log, _ = _run_example("square.py")
    corner = r"^corner N{} E{}: at \((-?[\d.]+), (-?[\d.]+), (-?[\d.]+)\)$"
    found = _check(r, log, r"^connected to system 1", r"^armed$",
                   corner.format(10, 0), corner.format(10, 10), corner.format(0, 10),
                   corner.format(0, 0), r"^returning to launch$")
    for m, (n, e) in zip(found[2:6], ((10, 0), (10, 10), (0, 10), (0, 0)), strict=True):
        x, y, z = (float(v) for v in m.groups())
        # the example prints a corner once within 0.5 m, with each coordinate rounded to
        # 1 cm: the printed point may be up to √3 × 0.005 m farther
        assert math.dist((x, y, z), (n, e, -5.0)) < 0.5 + 0.009


def test_example_attitude() -> None:
    r, log, _ = _run_example("attitude.py")
    *_, m = _check(r, log, r"^connected to system 1", r"^armed$",
                   r"^moved north (-?[\d.]+) m, height change (-?[\d.]+) m$")
    north, dz = float(m.group(1)), float(m.group(2))
    assert north > 2.0 and abs(dz) < 1.0


def test_example_mission() -> None:
    r, log, _ = _run_example("mission.py", timeout_s=200.0)
    *_, m = _check(r, log, r"^connected to system 1", r"^uploaded 5 items$", r"^armed$",
                   r"^reached item 2$", r"^reached item 3$", r"^reached item 4$",
                   r"^mission done, disarmed; items reached \[([\d, ]+)\]$")
    reached = {int(v) for v in m.group(1).split(",")}
    assert {1, 2, 3, 4} <= reached


def test_example_started_before_the_emulator() -> None:
    """A user starting the script first and the emulator second (or both at once), in
    real time as ``mavquad run`` does by default: the script connects at the very first
    heartbeat and must still fly."""
    out_port, listen_port = free_udp_ports(2)
    proc = subprocess.Popen(
        [sys.executable, str(EXAMPLES / "takeoff.py"),
         "--connect", f"udpout:127.0.0.1:{listen_port}", "--timeout", "60"],
        cwd=EXAMPLES, env=child_env(), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(1.0)  # the script is already calling for a vehicle
        with EmulatorProcess(speedup=1, out_ports=[out_port],
                      listen_ports=[listen_port]) as emu:
            out, _ = proc.communicate(timeout=90)
            log = emu.log_tail()
    finally:
        stop_process(proc)
    assert proc.returncode == 0, f"exit code {proc.returncode}:\n{out}\n{log}"
    assert re.search(r"^reached (-?[\d.]+) m$", out, re.M), out


# --------------------------------------------------------------------------- two GCSs


def test_two_ground_stations_on_two_out_ports() -> None:
    """Ground stations listening on their own --out ports (as QGC and MAVProxy would):
    every one gets heartbeats and telemetry; an answer goes only to the one that asked,
    even to one of two that use the same MAVLink ids (replies follow link and address)."""
    with EmulatorProcess(speedup=1, n_out=3) as emu:
        a = emu.listener(0, source_system=255, source_component=190)
        b = emu.listener(1, source_system=255, source_component=191)
        twin = emu.listener(2, source_system=255, source_component=190)  # a's ids
        gcs = {"a": a, "b": b, "twin": twin}
        for name, c in gcs.items():
            for t in ("HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS"):
                assert wait_for(c, t, 10.0) is not None, f"{name}: {t} missing\n" \
                    + emu.log_tail()

        def others_hear_nothing(asker: str, types: list[str]) -> None:
            time.sleep(1.0)  # long enough for a stray answer to arrive (it comes at once)
            for name, c in gcs.items():
                if name == asker:
                    continue
                while (m := c.recv_match(blocking=False)) is not None:
                    assert m.get_type() not in types, f"{name} got {asker}'s answer: {m}"

        # a asks: only a gets the ACK and the requested message
        for c in gcs.values():
            drain(c)
        ack = command(a, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        assert (ack.target_system, ack.target_component) == (255, 190)
        assert wait_for(a, "AUTOPILOT_VERSION", 5.0) is not None
        others_hear_nothing("a", ["COMMAND_ACK", "AUTOPILOT_VERSION"])
        # b asks (other ids), then the twin (same ids as a): each answer to the asker
        for name, comp in (("b", 191), ("twin", 190)):
            for c in gcs.values():
                drain(c)
            ack = command(gcs[name], 31999)  # no such command
            assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED, ack
            assert ack.target_component == comp
            others_hear_nothing(name, ["COMMAND_ACK"])
        # a state change asked by a is seen by all (telemetry), ACKed to a alone
        for c in gcs.values():
            drain(c)
        ack = set_mode(a, "ALT_HOLD")
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        others_hear_nothing("a", ["COMMAND_ACK"])
        for c in gcs.values():
            assert wait_for(c, "HEARTBEAT", 5.0, lambda m: m.custom_mode == 2) is not None
        assert emu.alive()


# --------------------------------------------------------------------------- frames


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> list[float]:
    """MAVLink (NED→FRD, ZYX) quaternion w, x, y, z from Euler angles [rad]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def _tilt(c: Any, roll: float, pitch: float, yaw: float, sim_s: float,
          wall_timeout: float = 30.0) -> tuple[Any, Any, list[Any]]:
    """Stream SET_ATTITUDE_TARGET (attitude only: rates and thrust ignored, so altitude is
    held) for ``sim_s`` of vehicle time; (first, last LOCAL_POSITION_NED, ATTITUDEs)."""
    mask = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
    q = _quat_from_euler(roll, pitch, yaw)
    drain(c)
    first = last = None
    atts: list[Any] = []
    end = time.monotonic() + wall_timeout
    next_send = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_send:
            c.mav.set_attitude_target_send(0, c.target_system, c.target_component, mask, q,
                                           0, 0, 0, 0.5)
            next_send = time.monotonic() + 0.05
        m = c.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"], blocking=True, timeout=0.05)
        if m is None:
            continue
        if m.get_type() == "ATTITUDE":
            atts.append(m)
            continue
        first = first or m
        last = m
        if m.time_boot_ms - first.time_boot_ms >= sim_s * 1000.0:
            break
    assert first is not None and last is not None and last is not first, "no positions"
    return first, last, atts


def _brake_then_guided(c: Any) -> Any:
    """BRAKE until (nearly) still, then GUIDED (holds there); the position then."""
    assert set_mode(c, "BRAKE").result == M.MAV_RESULT_ACCEPTED
    p = wait_for(c, "LOCAL_POSITION_NED", 40.0, lambda m: math.hypot(m.vx, m.vy) < 0.2)
    assert p is not None, "BRAKE did not stop the vehicle"
    assert set_mode(c, "GUIDED").result == M.MAV_RESULT_ACCEPTED
    return p


def test_frames_pinned_by_motion_facing_east() -> None:
    """tests/test_bridge_flight.py pins each row facing north (nose down → north, roll
    right → east, clockwise yaw → heading grows). This pins the body-to-earth rotation
    too: turned clockwise to 090 (heading growing through 45, r > 0), nose down must move
    the vehicle east and right side down must move it south."""
    with EmulatorProcess(speedup=2) as emu:
        c = emu.script_client()
        assert guided_takeoff(c, 8.0) is not None, emu.log_tail()
        hud = wait_for(c, "VFR_HUD", 5.0)
        h0 = float(hud.heading)
        assert min(h0, 360 - h0) < 10, f"expected to start facing north, heading {h0}"

        # yaw clockwise to 090: VFR_HUD heading grows from ~0 to ~90, body rate r > 0
        ack = command(c, M.MAV_CMD_CONDITION_YAW, 90.0, 30.0, 1.0, 0.0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        headings: list[float] = []
        rates: list[float] = []
        end = time.monotonic() + 40.0
        while time.monotonic() < end:
            m = c.recv_match(type=["VFR_HUD", "ATTITUDE"], blocking=True, timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "ATTITUDE":
                rates.append(m.yawspeed)
                continue
            h = float(m.heading)
            headings.append(h - 360.0 if h > 270.0 else h)
            if abs(headings[-1] - 90.0) < 3.0:
                break
        assert headings and abs(headings[-1] - 90.0) < 3.0, headings
        assert any(20.0 < h < 70.0 for h in headings), f"no heading on the way: {headings}"
        # growing (allowing the odd equal or noisy sample)
        assert sum(b >= a - 1.0 for a, b in zip(headings, headings[1:], strict=False)) \
            >= 0.9 * (len(headings) - 1), headings
        assert max(rates) > 0.2, "body yaw rate r should be positive turning clockwise"
        time.sleep(1.0)
        att = wait_for(c, "ATTITUDE", 5.0)
        assert att is not None and abs(att.yaw - math.pi / 2) < 0.1, att
        gp = wait_for(c, "GLOBAL_POSITION_INT", 5.0)
        assert gp is not None and abs(gp.hdg - 9000) < 500, gp

        # facing east: nose down → east (y) grows, north stays
        p0, p1, atts = _tilt(c, 0.0, -0.15, math.pi / 2, 3.0)
        assert p1.y - p0.y > 1.0 and abs(p1.x - p0.x) < 0.5 * (p1.y - p0.y), (p0, p1)
        assert abs(p1.z - p0.z) < 1.0  # thrust ignored: altitude held
        assert min(a.pitch for a in atts) < -0.1
        _brake_then_guided(c)

        # facing east: right side down → south (x falls), east stays
        p0, p1, atts = _tilt(c, 0.15, 0.0, math.pi / 2, 3.0)
        assert p0.x - p1.x > 1.0 and abs(p1.y - p0.y) < 0.5 * (p0.x - p1.x), (p0, p1)
        assert max(a.roll for a in atts) > 0.1
        _brake_then_guided(c)
        assert emu.alive()
