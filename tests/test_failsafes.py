"""Failsafes as ArduCopter's, end to end over UDP against the emulator process (and a few
through the Python API): ground-station loss on both clocks, the radio failsafe of a
manual mode without a pilot, crashes and the reboot, settings that contradict each
other, and the flight envelope."""

from __future__ import annotations

import dataclasses
import math
import time

import pytest

from mavquad.pytest_plugin import M, VehicleProcess, arm_and_takeoff, command, set_mode, wait_for
from mavquad.simulation import SimConfig, Simulation

LAND, RTL, GUIDED = 9, 6, 4


def _pump(c, seconds: float, hb_hz: float | None, until=None) -> tuple[list, object]:
    """Read everything for ``seconds`` of wall time, sending a GCS HEARTBEAT at ``hb_hz``
    (None: silent); returns (STATUSTEXTs seen, the message ``until`` accepted or None)."""
    texts: list = []
    end = time.monotonic() + seconds
    next_hb = time.monotonic()
    while time.monotonic() < end:
        if hb_hz and time.monotonic() >= next_hb:
            c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb += 1.0 / hb_hz
        m = c.recv_match(blocking=True, timeout=0.1)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        if until is not None and until(m):
            return texts, m
    return texts, None


def _set_param(c, name: str, value: float, timeout: float = 3.0):
    c.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    return wait_for(c, "PARAM_VALUE", timeout, lambda m: m.param_id == name)


def _is_mode(number: int):
    return lambda m: (m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
                      and m.custom_mode == number)


# --------------------------------------------------------------------------- GCS loss


def test_gcs_failsafe_trips_within_timeout_and_lands():
    with VehicleProcess(speedup="4") as v:
        c = v.connect(timeout=40.0)
        assert arm_and_takeoff(c, 4.0) is not None, v.log_text()
        c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert _set_param(c, "FS_GCS_TIMEOUT", 2.0).param_value == 2.0
        assert _set_param(c, "FS_GCS_ENABLE", 5).param_value == 5  # LAND
        texts, _ = _pump(c, 3.0, 1.0)
        assert not any("GCS Failsafe" in t for t in texts), texts
        t_last = time.monotonic()
        c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        texts, hb = _pump(c, 15.0, None, _is_mode(LAND))
        dt = time.monotonic() - t_last
        assert hb is not None, v.log_text()
        assert 2.0 <= dt <= 6.0, dt
        assert hb.system_status == M.MAV_STATE_CRITICAL
        texts += _pump(c, 1.0, None)[0]
        assert "GCS Failsafe" in texts, texts
        texts, _ = _pump(c, 3.0, 2.0, lambda m: m.get_type() == "STATUSTEXT"
                         and m.text == "GCS Failsafe Cleared")
        assert "GCS Failsafe Cleared" in texts, texts


@pytest.mark.parametrize("speedup", ["10", "max"])
def test_gcs_with_1hz_wall_heartbeats_never_trips(speedup):
    with VehicleProcess(speedup=speedup) as v:
        c = v.connect(timeout=40.0)
        assert arm_and_takeoff(c, 4.0, timeout=60.0) is not None, v.log_text()
        c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert _set_param(c, "FS_GCS_TIMEOUT", 2.0).param_value == 2.0
        assert _set_param(c, "FS_GCS_ENABLE", 1).param_value == 1
        # (lockstep may fly more than 1,000 simulated seconds in these 8 wall seconds: the
        # pack's own failsafes, which would change the mode, are not this test's subject)
        assert _set_param(c, "BATT_FS_LOW_ACT", 0).param_value == 0
        assert _set_param(c, "BATT_FS_CRT_ACT", 0).param_value == 0
        texts, left = _pump(c, 8.0, 1.0, lambda m: m.get_type() == "HEARTBEAT"
                            and m.get_srcSystem() == 1 and m.custom_mode != GUIDED)
        assert left is None, (left, texts)
        assert not any("GCS Failsafe" in t for t in texts), texts


# --------------------------------------------------------------------------- radio


def test_stabilize_without_rc_takes_radio_failsafe_action():
    with VehicleProcess(speedup="4") as v:
        c = v.connect(timeout=40.0)
        assert arm_and_takeoff(c, 5.0) is not None, v.log_text()
        ack = set_mode(c, "STABILIZE")
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        texts, hb = _pump(c, 5.0, None, _is_mode(RTL))
        assert hb is not None, v.log_text()
        texts += _pump(c, 0.5, None)[0]
        assert "Radio Failsafe" in texts, texts
        # it did not fall: still well above the ground a few seconds later
        pos = wait_for(c, "LOCAL_POSITION_NED", 3.0)
        assert pos is not None and pos.z < -3.5, pos


# --------------------------------------------------------------------------- crash


def test_impact_is_a_crash_then_reboot_restores_a_flyable_vehicle():
    with VehicleProcess(speedup="4") as v:
        c = v.connect(timeout=40.0)
        assert arm_and_takeoff(c, 12.0, timeout=60.0) is not None, v.log_text()
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)  # motors off in flight
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        texts, crash = _pump(c, 10.0, None, lambda m: m.get_type() == "STATUSTEXT"
                             and m.text.startswith("Crash"))
        assert crash is not None, v.log_text()
        assert "Impact=" in crash.text and crash.severity == M.MAV_SEVERITY_EMERGENCY
        texts += _pump(c, 1.5, None)[0]
        assert "Landed" not in texts, texts
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED, ack
        ack = command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 5.0)
        assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED, ack
        ack = command(c, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        assert arm_and_takeoff(c, 3.0, timeout=60.0) is not None, v.log_text()


def test_armed_impact_through_python_api_disarms_and_reset_flies_again():
    sim = Simulation(SimConfig(sensors="perfect"))
    texts: list[str] = []
    sim.event_sinks.append(lambda t, e: texts.append(e.text))
    fc = sim.fc
    sim.run_for(0.5)
    assert fc.set_mode("GUIDED").ok and fc.arm().ok and fc.takeoff(10.0).ok
    assert sim.run_until(lambda s: s.truth().pos_nwu_m[2] > 9.5, 30.0)
    sim.plant.state[5] = -14.0  # thrown at the ground at 14 m/s
    assert sim.run_until(lambda s: not s.fc.armed, 5.0)
    sim.run_for(1.0)
    assert any(t.startswith("Crash: Disarming: Impact=") for t in texts), texts
    assert "Landed" not in texts
    assert not fc.arm().ok and not fc.takeoff(5.0).ok
    sim.reset()
    assert sim.fc is fc and not fc.armed and fc.mode.name == "STABILIZE"
    sim.run_for(0.5)
    assert fc.set_mode("GUIDED").ok and fc.arm().ok and fc.takeoff(3.0).ok
    assert sim.run_until(lambda s: s.truth().pos_nwu_m[2] > 2.8, 30.0)


def test_crash_check_disarms_a_vehicle_that_cannot_follow_its_attitude():
    """Stuck 46° from the setpoint with no acceleration (caught in a tree, say) for 2 s:
    ArduCopter's crash check disarms."""
    sim = Simulation(SimConfig(sensors="perfect"))
    texts: list[str] = []
    sim.event_sinks.append(lambda t, e: texts.append(e.text))
    fc = sim.fc
    sim.run_for(0.5)
    assert fc.set_mode("GUIDED").ok and fc.arm().ok and fc.takeoff(8.0).ok
    assert sim.run_until(lambda s: s.truth().pos_nwu_m[2] > 7.5, 30.0)
    state = sim.plant.state
    inner = fc.estimator

    class Stuck:
        def update(self, frame, dt_s):
            state[6], state[7], state[4], state[5] = 0.8, 0.0, 7.5, 0.0
            state[1] = state[3] = 0.0
            return dataclasses.replace(inner.update(frame, dt_s), accel_nwu_mss=(0.0, 0.0, 0.0))

    fc.estimator = Stuck()
    t0 = sim.t_s
    assert sim.run_until(lambda s: not s.fc.armed, 4.0)
    assert 1.9 <= sim.t_s - t0 <= 2.3, sim.t_s - t0
    assert any(t.startswith("Crash: Disarming: AngErr=46>30, Accel=0.0<3.0") for t in texts), \
        texts


# --------------------------------------------------------------------------- settings


def test_contradicting_settings_are_refused_with_the_old_value_echoed():
    with VehicleProcess(speedup="4") as v:
        c = v.connect(timeout=40.0)
        for name, bad, old in (("SUP_TILT_MAX", 0.7, 1.4), ("ATC_ANGLE_MAX", 70.0, 35.0),
                               ("SUP_RATE_MAX", 1.0, 20.0)):
            echo = _set_param(c, name, bad)
            assert echo is not None and abs(echo.param_value - old) < 1e-6, (name, echo)
        assert arm_and_takeoff(c, 4.0) is not None, v.log_text()
        echo = _set_param(c, "CTRL_PRESET", 1)
        assert echo is not None and echo.param_value == 0, echo
        texts, _ = _pump(c, 1.0, None)
        assert any("CTRL_PRESET" in t for t in texts), texts


def test_supervisor_at_its_floor_lets_a_full_stick_flight_through():
    sim = Simulation(SimConfig(sensors="perfect"))
    fc = sim.fc
    assert fc.params.set("SUP_RATE_MAX", 6.0).ok
    assert not fc.params.set("SUP_RATE_MAX", 5.9).ok
    sim.run_for(0.5)
    assert fc.set_mode("GUIDED").ok and fc.arm().ok and fc.takeoff(15.0).ok
    assert sim.run_until(lambda s: s.truth().pos_nwu_m[2] > 14.5, 30.0)
    sticks = {"roll": 1.0, "yaw": 1.0}
    sim.hooks.append(lambda s: s.fc.set_manual(sticks["roll"], 0.0, sticks["yaw"], 0.5))
    sim.run_for(0.1)  # the pilot is there before the switch
    assert fc.set_mode("ALT_HOLD").ok
    sim.run_for(2.0)
    sticks["roll"] = -1.0
    sim.run_for(2.0)
    assert fc.armed and fc.mode.name == "ALT_HOLD", fc.failsafe_reason


# --------------------------------------------------------------------------- envelope


def test_envelope_refusals():
    with VehicleProcess(speedup="4") as v:
        c = v.connect(timeout=40.0)
        assert arm_and_takeoff(c, 4.0) is not None, v.log_text()
        ack = command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 5000.0)
        assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED, ack
        ack = command(c, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, 55.5, 8.5, 10.0)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED, ack
        # a mission item at 99,999 m: MAV_MISSION_INVALID_PARAM7 at that item
        c.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
        for seq, alt in ((0, 0.0), (1, 99999.0)):
            req = wait_for(c, ["MISSION_REQUEST_INT", "MISSION_REQUEST"], 3.0,
                           lambda m, s=seq: m.seq == s)
            assert req is not None, seq
            c.mav.mission_item_int_send(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                        M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                        473977420, 85455940, alt, M.MAV_MISSION_TYPE_MISSION)
        ack = wait_for(c, "MISSION_ACK", 3.0)
        assert ack is not None and ack.type == M.MAV_MISSION_INVALID_PARAM7, ack
        # a GUIDED target 900 km away is refused and it keeps hovering where it is
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                 900e3, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0)
        texts, _ = _pump(c, 1.5, None)
        assert any("envelope" in t for t in texts), texts
        pos = wait_for(c, "LOCAL_POSITION_NED", 3.0)
        assert pos is not None and abs(pos.x) < 2.0, pos
