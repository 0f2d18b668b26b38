"""MISSION_ITEM / MISSION_ITEM_INT with ``current`` = 2 or 3: ArduCopter's "guided mode"
waypoint and altitude-change requests, which are not part of any mission.

As ArduPilot's GCS_MAVLINK::handle_mission_item (libraries/GCS_MAVLink/GCS_Common.cpp):
for mission_type MISSION, an item with current = 2 or 3 is decoded as a mission command
(a decoding error is answered with its MAV_MISSION_RESULT) and answered with one
MISSION_ACK of type MISSION, whatever upload may be under way:

- current = 2, "fly to this point" (DroneKit's ``simple_goto``, MAVProxy's ``guided``
  command, Mission Planner's "Fly to here"): ArduCopter's handle_guided_request →
  ModeAuto::do_guided (ArduCopter/mode_auto.cpp) takes it only in GUIDED and only for
  NAV_WAYPOINT, as a position target (ModeGuided::set_destination); otherwise, or if the
  target is refused, MAV_MISSION_ERROR. Here: the target goes to the flight core's GUIDED
  position target (as SET_POSITION_TARGET_GLOBAL_INT would); the vehicle flies there at
  WP_SPD (or the speed a DO_CHANGE_SPEED set) and holds. A refusal is told in a
  STATUSTEXT (ArduPilot says nothing) and the log.
- current = 3, "change altitude": ArduCopter accepts it (MAV_MISSION_ACCEPTED) and does
  nothing (GCS_MAVLINK_Copter has no handle_change_alt_request; only Plane acts on it);
  so does the emulator.

Frames as for mission items (mavlink_bridge/missions.py): GLOBAL(_INT) altitude above mean
sea level; GLOBAL_RELATIVE_ALT(_INT) and GLOBAL_TERRAIN_ALT(_INT) (no terrain model)
above home.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.flightcore.mission import MissionCmd
from mavquad.mavlink_bridge import frames
from mavquad.mavlink_bridge.missions import AMSL_FRAMES, ItemError, RawItem, flight_item

M = mavlink

GUIDED_WAYPOINT = 2
CHANGE_ALTITUDE = 3


def is_guided_item(m: Any) -> bool:
    """A MISSION_ITEM(_INT) that is a guided request, not an upload's item."""
    return (int(getattr(m, "mission_type", 0)) == M.MAV_MISSION_TYPE_MISSION
            and int(m.current) in (GUIDED_WAYPOINT, CHANGE_ALTITUDE))


def guided_request(fc: Any, origin: frames.GeoOrigin, m: Any) -> tuple[int, str]:
    """Handle a guided request (``is_guided_item(m)``): (MAV_MISSION_RESULT, why refused
    or "")."""
    raw = RawItem.from_message(m)
    try:
        item = flight_item(0, raw, origin, fc.home_nwu_m[2])  # decode as a mission command
    except ItemError as exc:
        return exc.result, exc.reason.replace("item 1: ", "")
    if int(m.current) == CHANGE_ALTITUDE:
        return M.MAV_MISSION_ACCEPTED, ""
    if fc.mode.name != "GUIDED":
        return M.MAV_MISSION_ERROR, f"needs GUIDED (mode is {fc.mode.name})"
    if item.cmd != MissionCmd.NAV_WAYPOINT:
        return M.MAV_MISSION_ERROR, f"command {raw.command} is not a waypoint"
    x, y, _ = item.pos_nwu_m
    if raw.frame in AMSL_FRAMES:
        z = raw.z - origin.alt_m
    else:  # above home
        z = raw.z + fc.home_nwu_m[2]
    if not all(math.isfinite(v) for v in (x, y, z)):
        return M.MAV_MISSION_INVALID_PARAM7, "bad position"
    r = fc.set_guided_target(pos_nwu_m=(x, y, z))
    if not r.ok:
        return M.MAV_MISSION_ERROR, r.reason or "refused"
    return M.MAV_MISSION_ACCEPTED, ""
