"""Command attitude and altitude: tilt 0.2 rad nose down with SET_ATTITUDE_TARGET
(thrust ignored, so altitude is held) and watch the vehicle move north."""

import math
import time

from _common import guided_takeoff, local_position, parse_args, set_mode

args = parse_args(__doc__)
m = guided_takeoff(args.connect, 8.0, args.timeout)
start = local_position(m)
pitch = -0.2  # FRD pitch: negative is nose down
q = [math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0]
IGNORE_RATES_AND_THRUST = 0b01000111
end_time = time.time() + args.timeout
t0 = None
while time.time() < end_time:
    m.mav.set_attitude_target_send(0, m.target_system, m.target_component,
                                   IGNORE_RATES_AND_THRUST, q, 0, 0, 0, 0.5)
    p = local_position(m)
    if p is None:
        continue
    t0 = p.time_boot_ms if t0 is None else t0
    if p.time_boot_ms - t0 > 3000:
        break
print(f"moved north {p.x - start.x:.1f} m, height change {-(p.z - start.z):.2f} m")
assert p.x - start.x > 2.0 and abs(p.z - start.z) < 1.0
set_mode(m, "BRAKE")
