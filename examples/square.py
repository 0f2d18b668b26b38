"""Fly a 10 m square at 5 m with SET_POSITION_TARGET_LOCAL_NED, then return to launch."""

import math
import time

from _common import guided_takeoff, local_position, mavutil, parse_args, set_mode

args = parse_args(__doc__)
m = guided_takeoff(args.connect, 5.0, args.timeout)
POSITION_ONLY = 0b110111111000  # ignore velocity, acceleration, yaw, yaw rate
for north, east in ((10, 0), (10, 10), (0, 10), (0, 0)):
    deadline = time.time() + args.timeout
    while time.time() < deadline:
        m.mav.set_position_target_local_ned_send(
            0, m.target_system, m.target_component, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
            POSITION_ONLY, north, east, -5.0, 0, 0, 0, 0, 0, 0, 0, 0)
        p = local_position(m)
        if p and math.dist((p.x, p.y, p.z), (north, east, -5.0)) < 0.5:
            print(f"corner N{north} E{east}: at ({p.x:.2f}, {p.y:.2f}, {p.z:.2f})")
            break
    else:
        raise SystemExit(f"did not reach N{north} E{east}")
set_mode(m, "RTL")
print("returning to launch")
