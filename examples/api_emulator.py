"""The emulator with its MAVLink links, started from Python, flown by a pymavlink client."""

from pymavlink import mavutil

from mavquad.emulator import Emulator
from mavquad.simulation import SimConfig

links = ["udpin:127.0.0.1:14660"]                     # where scripts connect (udpout:)
with Emulator(SimConfig(controller="smc"), speedup=4.0, links=links) as emu:
    gcs = mavutil.mavlink_connection("udpout:127.0.0.1:14660", source_system=255)
    gcs.mav.heartbeat_send(6, 8, 0, 0, 0)             # the vehicle learns our address
    hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
    print("vehicle", hb.get_srcSystem(), "mode", mavutil.mode_string_v10(hb))
    emu.wait_until(lambda sim: sim.estimate().position_ok)   # checked between two ticks
    gcs.set_mode("GUIDED")
    gcs.arducopter_arm()
    ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10,
                         condition="COMMAND_ACK.command == 400")
    print("arm:", mavutil.mavlink.enums["MAV_RESULT"][ack.result].name)
    print("armed (read from the simulation):", emu.call(lambda sim: sim.telemetry().armed))
