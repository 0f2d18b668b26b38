"""Shared bits of the example scripts: connect, wait, arm, change mode (pymavlink only)."""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def parse_args(doc: str) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--connect", default="udpout:127.0.0.1:14560",
                    help="pymavlink connection string (default: mavquad's script port)")
    ap.add_argument("--timeout", type=float, default=120.0, help="give up after [s] (wall)")
    return ap.parse_args()


def connect(url: str, timeout: float = 30.0) -> mavutil.mavfile:
    m = mavutil.mavlink_connection(url, source_system=255, source_component=0)
    deadline = time.time() + timeout
    while time.time() < deadline:
        # udpout: the vehicle learns our address from whatever we send first
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                             mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if hb is not None and hb.get_srcComponent() == 1:
            m.target_system = hb.get_srcSystem()
            m.target_component = 1
            print(f"connected to system {m.target_system}, mode {m.flightmode}")
            return m
    sys.exit("no heartbeat from the vehicle")


def command(m: mavutil.mavfile, cmd: int, *params: float, timeout: float = 5.0) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(m.target_system, m.target_component, cmd, 0, *p)
    deadline = time.time() + timeout
    while time.time() < deadline:
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == cmd:
            return ack.result
    return -1


def wait_ready(m: mavutil.mavfile, timeout: float = 60.0) -> None:
    """Wait until the pre-arm checks pass and GPS is healthy (SYS_STATUS bits
    PREARM_CHECK and GPS): GUIDED, AUTO and LOITER need the position estimate."""
    bits = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK | mavutil.mavlink.MAV_SYS_STATUS_SENSOR_GPS
    deadline = time.time() + timeout
    while time.time() < deadline:
        s = m.recv_match(type="SYS_STATUS", blocking=True, timeout=1.0)
        if s is not None and s.onboard_control_sensors_health & bits == bits:
            return
    sys.exit("vehicle never became ready to arm")


def set_mode(m: mavutil.mavfile, name: str) -> None:
    number = m.mode_mapping()[name]
    result = command(m, mavutil.mavlink.MAV_CMD_DO_SET_MODE,
                     mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
    if result != mavutil.mavlink.MAV_RESULT_ACCEPTED:
        sys.exit(f"mode {name} refused ({result})")


def arm(m: mavutil.mavfile) -> None:
    result = command(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    if result != mavutil.mavlink.MAV_RESULT_ACCEPTED:
        sys.exit(f"arming refused ({result})")
    print("armed")


def takeoff(m: mavutil.mavfile, alt_m: float) -> None:
    result = command(m, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
    if result != mavutil.mavlink.MAV_RESULT_ACCEPTED:
        sys.exit(f"take-off refused ({result})")


def wait_altitude(m: mavutil.mavfile, alt_m: float, tol_m: float, timeout: float) -> float:
    deadline = time.time() + timeout
    while time.time() < deadline:
        p = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=1.0)
        if p is not None and abs(p.relative_alt / 1000.0 - alt_m) < tol_m:
            return p.relative_alt / 1000.0
    sys.exit(f"did not reach {alt_m} m")


def local_position(m: mavutil.mavfile):
    return m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=2.0)


def guided_takeoff(url: str, alt_m: float, timeout: float) -> mavutil.mavfile:
    """Connect, wait until armable, GUIDED, arm, take off to ``alt_m`` and wait there."""
    m = connect(url)
    wait_ready(m)
    set_mode(m, "GUIDED")
    arm(m)
    takeoff(m, alt_m)
    wait_altitude(m, alt_m, 0.3, timeout)
    return m
