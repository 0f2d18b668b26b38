"""Take off to 10 m in GUIDED, as a ground station would, and report the altitude."""

from _common import arm, connect, parse_args, set_mode, takeoff, wait_altitude, wait_ready

args = parse_args(__doc__)
m = connect(args.connect)
wait_ready(m)
set_mode(m, "GUIDED")
arm(m)
takeoff(m, 10.0)
alt = wait_altitude(m, 10.0, 0.3, args.timeout)
print(f"reached {alt:.2f} m")
