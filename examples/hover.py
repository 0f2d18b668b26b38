"""Take off to 5 m, hover for 20 s (vehicle time), report the spread, land."""

import time

from _common import command, guided_takeoff, mavutil, parse_args

args = parse_args(__doc__)
m = guided_takeoff(args.connect, 5.0, args.timeout)
alts, tilts = [], []
t_start = None
while True:
    a = m.recv_match(type=["GLOBAL_POSITION_INT", "ATTITUDE"], blocking=True, timeout=2.0)
    if a is None:
        raise SystemExit("telemetry stopped")
    t = a.time_boot_ms / 1000.0
    t_start = t if t_start is None else t_start
    if a.get_type() == "ATTITUDE":
        tilts.append(max(abs(a.roll), abs(a.pitch)))
    else:
        alts.append(a.relative_alt / 1000.0)
    if t - t_start > 20.0:
        break
print(f"hover 20 s: altitude {min(alts):.2f}..{max(alts):.2f} m, max tilt {max(tilts):.3f} rad")
assert max(abs(h - 5.0) for h in alts) < 0.3 and max(tilts) < 0.05
command(m, mavutil.mavlink.MAV_CMD_NAV_LAND)
deadline = time.time() + args.timeout
while time.time() < deadline:
    hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0)
    if hb and hb.get_srcComponent() == 1 and not hb.base_mode & 128:
        print("landed and disarmed")
        break
else:
    raise SystemExit("did not land")
