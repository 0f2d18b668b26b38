"""Your own MAVLink code tested against a mavquad vehicle: pytest test_with_pytest_plugin.py"""
import pytest
from pymavlink import mavutil


@pytest.mark.mavquad(controller="smc", speedup=4, armable=True)
def test_takeoff_to_5_m(mavquad_vehicle):
    mav = mavquad_vehicle.mav  # pymavlink; HEARTBEAT received, pre-arm checks passed
    mav.set_mode("GUIDED")
    mav.arducopter_arm()
    mav.mav.command_long_send(mav.target_system, mav.target_component,
                              mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 5)
    pos = mav.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=60,
                         condition="LOCAL_POSITION_NED.z < -4.5")
    assert pos is not None, "did not climb to 5 m"
