"""Pilot input over MAVLink (MANUAL_CONTROL): a message the vehicle refuses changes none of
the sticks, as ArduCopter drops a bad message whole. Real UDP to the emulator's bridge,
the flight controller read through the API's ``Emulator.call``."""

from __future__ import annotations

from pymavlink import mavutil

from mavquad import Emulator, SimConfig
from mavquad.pytest_plugin import free_udp_port


def test_a_refused_manual_control_keeps_every_stick() -> None:
    port = free_udp_port()
    emu = Emulator(SimConfig(sensors="perfect"), speedup=1.0,
                   links=[f"udpin:127.0.0.1:{port}"])
    with emu:
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=20) is not None
        # pitch half forward, with a throttle below 0: refused (a STATUSTEXT says why)
        gcs.mav.manual_control_send(1, 500, 0, -5, 0, 0)
        st = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=10,
                            condition="'MANUAL_CONTROL' in STATUSTEXT.text")
        assert st is not None and "throttle" in st.text
        assert not emu.call(lambda s: s.fc.sticks.present)
        # then one that leaves x (pitch) unset: the refused message's 500 must not appear
        gcs.mav.manual_control_send(1, 32767, 250, 600, 0, 0)
        assert emu.wait_until(lambda s: s.fc.sticks.present, timeout_s=10)
        sticks = emu.call(lambda s: s.fc.sticks)
        assert sticks.pitch == 0.0 and sticks.roll == 0.25 and sticks.throttle == 0.6
