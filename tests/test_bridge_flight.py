"""Flying through the bridge: take-off, position and attitude setpoints, yaw, landing.
Each frame conversion of SPEC §2 is pinned by a physical motion seen in telemetry."""

from __future__ import annotations

import math
import time

import pytest

from mavquad.mavlink_bridge import frames
from mavquad.pytest_plugin import (
    M,
    VehicleProcess,
    arm_and_takeoff,
    command,
    drain,
    set_mode,
    wait_for,
)

SPEEDUP = "4"


@pytest.fixture(scope="module")
def flying():
    """A vehicle hovering at 5 m in GUIDED, and a client."""
    with VehicleProcess(speedup=SPEEDUP) as v:
        c = v.connect()
        imu = wait_for(c, "SCALED_IMU", 5.0)
        pos = arm_and_takeoff(c, 5.0)
        assert pos is not None, "did not reach 5 m:\n" + v.log_text()
        yield v, c, imu


def _stream(c, send, seconds: float, hz: float = 20.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        send()
        time.sleep(1.0 / hz)


def _latest(c, mtype: str, timeout: float = 2.0):
    drain(c)
    return wait_for(c, mtype, timeout)


def test_at_rest_imu_reads_minus_g_in_frd(flying):
    _, _, imu = flying
    assert imu is not None
    assert imu.zacc == pytest.approx(-1000, abs=60)  # mG, FRD: at rest (0, 0, −g)
    assert abs(imu.xacc) < 60 and abs(imu.yacc) < 60


def test_takeoff_reaches_5m(flying):
    _, c, _ = flying
    lp = _latest(c, "LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-5.0, abs=0.5)
    gp = _latest(c, "GLOBAL_POSITION_INT")
    assert gp.relative_alt == pytest.approx(5000, abs=500)
    assert gp.alt == pytest.approx(493000, abs=600)
    ext = _latest(c, "EXTENDED_SYS_STATE", 3.0)
    assert ext.landed_state == M.MAV_LANDED_STATE_IN_AIR
    hb = _latest(c, "HEARTBEAT", 3.0)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 4
    assert hb.system_status == M.MAV_STATE_ACTIVE


def test_position_target_north_then_east(flying):
    _, c, _ = flying
    start = _latest(c, "LOCAL_POSITION_NED")
    gp0 = _latest(c, "GLOBAL_POSITION_INT")
    target = (start.x + 5.0, start.y, -5.0)

    def send_north():
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8,
                                                 *target, 0, 0, 0, 0, 0, 0, 0.0, 0)
    _stream(c, send_north, 3.0)
    lp = _latest(c, "LOCAL_POSITION_NED")
    assert lp.x > start.x + 4.0, (start, lp)
    assert abs(lp.y - start.y) < 1.0
    gp = _latest(c, "GLOBAL_POSITION_INT")
    assert gp.lat > gp0.lat + 30  # north: latitude grows (1e-7 deg ≈ 1.1 cm)
    target = (lp.x, lp.y + 3.0, -5.0)

    def send_east():
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8,
                                                 *target, 0, 0, 0, 0, 0, 0, 0.0, 0)
    _stream(c, send_east, 3.0)
    lp2 = _latest(c, "LOCAL_POSITION_NED")
    assert lp2.y > lp.y + 2.3, (lp, lp2)
    gp2 = _latest(c, "GLOBAL_POSITION_INT")
    assert gp2.lon > gp.lon + 20  # east: longitude grows


def test_pitch_nose_down_moves_north(flying):
    _, c, _ = flying
    start = _latest(c, "LOCAL_POSITION_NED")
    att0 = _latest(c, "ATTITUDE")
    q = frames.quat_from_euler(0.0, -0.15, att0.yaw)  # MAVLink pitch < 0: nose down
    mask = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
    pitches = []

    def send():
        c.mav.set_attitude_target_send(0, 1, 1, mask, q, 0, 0, 0, 0.5)
        m = c.recv_match(type="ATTITUDE", blocking=False)
        if m is not None:
            pitches.append(m.pitch)
    _stream(c, send, 1.0)
    lp = _latest(c, "LOCAL_POSITION_NED")
    assert lp.vx > 0.4 and lp.x > start.x + 0.3, (start, lp)
    assert min(pitches) < -0.08
    assert abs(lp.z - start.z) < 1.0  # thrust ignored: altitude held
    # back to holding position
    hold = (lp.x, lp.y, -5.0)
    _stream(c, lambda: c.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8, *hold, 0, 0, 0, 0, 0, 0, att0.yaw, 0), 3.0)


def test_roll_right_moves_east(flying):
    _, c, _ = flying
    start = _latest(c, "LOCAL_POSITION_NED")
    att0 = _latest(c, "ATTITUDE")
    q = frames.quat_from_euler(0.15, 0.0, att0.yaw)  # right side down
    mask = 0b01000111
    _stream(c, lambda: c.mav.set_attitude_target_send(0, 1, 1, mask, q, 0, 0, 0, 0.5), 1.0)
    lp = _latest(c, "LOCAL_POSITION_NED")
    assert lp.vy > 0.4 and lp.y > start.y + 0.3, (start, lp)
    hold = (lp.x, lp.y, -5.0)
    _stream(c, lambda: c.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8, *hold, 0, 0, 0, 0, 0, 0, att0.yaw, 0), 3.0)


def test_yaw_clockwise_increases_heading(flying):
    _, c, _ = flying
    h0 = _latest(c, "VFR_HUD").heading
    target = (h0 + 60) % 360
    ack = command(c, M.MAV_CMD_CONDITION_YAW, target, 60, 1, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    headings = []
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        m = wait_for(c, "VFR_HUD", 1.0)
        if m is not None:
            headings.append(m.heading)
    assert headings
    turned = (headings[-1] - h0) % 360
    assert turned == pytest.approx(60, abs=8), headings
    att = _latest(c, "ATTITUDE")
    assert math.degrees(att.yaw) % 360 == pytest.approx(headings[-1], abs=5)
    gp = _latest(c, "GLOBAL_POSITION_INT")
    assert gp.hdg / 100 == pytest.approx(headings[-1], abs=5)


def test_yaw_rate_in_attitude_target_turns_clockwise(flying):
    _, c, _ = flying
    h0 = _latest(c, "VFR_HUD").heading
    q = frames.quat_from_euler(0.0, 0.0, 0.0)
    mask = 0b01000011  # roll/pitch rates and throttle ignored: yaw rate 0.5 rad/s cw
    _stream(c, lambda: c.mav.set_attitude_target_send(0, 1, 1, mask, q, 0, 0, 0.5, 0.5), 1.0)
    h1 = _latest(c, "VFR_HUD").heading
    turned = (h1 - h0) % 360
    assert 20 < turned < 180, (h0, h1)


def test_bad_setpoints_are_refused_and_vehicle_keeps_flying(flying):
    _, c, _ = flying
    drain(c)
    c.mav.set_position_target_local_ned_send(0, 1, 1, 99, 0x9F8, 1, 2, 3, 0, 0, 0, 0, 0, 0,
                                             0, 0)
    st = wait_for(c, "STATUSTEXT", 2.0, lambda m: "frame" in m.text)
    assert st is not None
    c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8, math.nan,
                                             0, -5, 0, 0, 0, 0, 0, 0, 0, 0)
    c.mav.set_attitude_target_send(0, 1, 1, 0x47, (2.0, 0, 0, 0), 0, 0, 0, 0.5)
    c.mav.manual_control_send(1, 5000, 0, 500, 0, 0)
    ack = command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.inf)
    assert ack.result == M.MAV_RESULT_DENIED
    lp = _latest(c, "LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-5.0, abs=1.0)
    hb = _latest(c, "HEARTBEAT", 3.0)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_land_and_disarm(flying):
    v, c, _ = flying
    ack = command(c, M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, 0, 0, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ext = wait_for(c, "EXTENDED_SYS_STATE", 20.0,
                   lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
    assert ext is not None, v.log_text()
    hb = wait_for(c, "HEARTBEAT", 10.0,
                  lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    assert set_mode(c, "GUIDED").result == M.MAV_RESULT_ACCEPTED
