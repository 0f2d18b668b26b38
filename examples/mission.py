"""Upload a mission (take off, two waypoints, land), fly it in AUTO, wait for the end."""

import time

from _common import arm, command, connect, mavutil, parse_args, set_mode, wait_ready

args = parse_args(__doc__)
m = connect(args.connect)
wait_ready(m)
home = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
lat, lon = home.lat / 1e7, home.lon / 1e7
dlat = 20.0 / 111320.0  # about 20 m north
F = mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
C = mavutil.mavlink
items = [
    (F, C.MAV_CMD_NAV_WAYPOINT, 0, 0, lat, lon, 0),  # 0: home (ArduPilot convention)
    (F, C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 10),
    (F, C.MAV_CMD_NAV_WAYPOINT, 0, 1.0, lat + dlat, lon, 10),
    (F, C.MAV_CMD_NAV_WAYPOINT, 0, 1.0, lat + dlat, lon + dlat, 10),
    (F, C.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0),
]
m.mav.mission_count_send(m.target_system, m.target_component, len(items))
sent = 0
while True:
    req = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                       blocking=True, timeout=5)
    if req is None:
        raise SystemExit("mission upload stalled")
    if req.get_type() == "MISSION_ACK":
        if req.type != C.MAV_MISSION_ACCEPTED:
            raise SystemExit(f"mission refused: {req.type}")
        break
    frame, cmd, p1, p2, la, lo, alt = items[req.seq]
    m.mav.mission_item_int_send(m.target_system, m.target_component, req.seq, frame, cmd,
                                0, 1, p2, 0, 0, 0, int(la * 1e7), int(lo * 1e7), alt)
    sent += 1
print(f"uploaded {len(items)} items")
set_mode(m, "GUIDED")
arm(m)
set_mode(m, "AUTO")
command(m, C.MAV_CMD_MISSION_START)
reached = set()
deadline = time.time() + args.timeout
while time.time() < deadline:
    msg = m.recv_match(type=["MISSION_ITEM_REACHED", "HEARTBEAT"], blocking=True, timeout=2)
    if msg is None:
        continue
    if msg.get_type() == "MISSION_ITEM_REACHED":
        reached.add(msg.seq)
        print(f"reached item {msg.seq}")
    elif msg.get_srcComponent() == 1 and not msg.base_mode & 128 and reached:
        break
print(f"mission done, disarmed; items reached {sorted(reached)}")
assert {2, 3, 4} <= reached
