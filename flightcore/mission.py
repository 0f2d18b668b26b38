"""Mission items as the flight core flies them (AUTO mode).

The item kinds carry MAVLink's MAV_CMD numbers so that the bridge translates one to one;
positions are already local (NWU metres from home, z = height above home): the bridge
converts global coordinates and frames at its boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from mavquad.flightcore.types import Vec3


class MissionCmd(IntEnum):
    NAV_WAYPOINT = 16
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_JUMP = 177
    DO_CHANGE_SPEED = 178


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item. Meaning of ``param1..4`` follows MAV_CMD:

    - NAV_WAYPOINT: param1 hold time [s], param2 acceptance radius [m] (0 = default),
      param4 yaw [rad] (NaN keeps the present yaw)
    - NAV_LOITER_TIME: param1 time [s]
    - NAV_TAKEOFF: pos z = altitude [m] (x, y NaN = take off where it stands)
    - NAV_LAND: land at pos (x, y NaN = where it is)
    - NAV_RETURN_TO_LAUNCH: no parameters
    - DO_CHANGE_SPEED: param2 speed [m/s] (−1 or NaN = no change)
    - DO_JUMP: param1 target sequence number, param2 repeat count (−1 = forever)
    """

    seq: int
    cmd: MissionCmd
    pos_nwu_m: Vec3 = (math.nan, math.nan, math.nan)
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = math.nan

    @property
    def is_nav(self) -> bool:
        return self.cmd < 100


def envelope_field(it: MissionItem, home_nwu_m: Vec3 = (0.0, 0.0, 0.0)) -> str:
    """"" if the item's position lies inside the flight envelope around home
    (flightcore/failsafe.py), else which field is out: "xy" (horizontal) or "z"."""
    from mavquad.flightcore.failsafe import envelope_violation

    if not envelope_violation(it.pos_nwu_m, home_nwu_m):
        return ""
    x, y, _ = it.pos_nwu_m
    xy_only = (math.nan, math.nan, math.nan) if not (math.isfinite(x) and math.isfinite(y)) \
        else (x, y, math.nan)
    return "xy" if envelope_violation(xy_only, home_nwu_m) else "z"


def validate_mission(items: list[MissionItem], home_nwu_m: Vec3 = (0.0, 0.0, 0.0)) -> str:
    """Return "" if the flight core can fly ``items``, else why not (every position
    inside the flight envelope around ``home_nwu_m``)."""
    from mavquad.flightcore.failsafe import envelope_violation

    n = len(items)
    for i, it in enumerate(items):
        if it.is_nav:
            out = envelope_violation(it.pos_nwu_m, home_nwu_m)
            if out:
                return f"item {i}: {out}"
        if it.seq != i:
            return f"item {i}: sequence number {it.seq} out of order"
        if it.cmd in (MissionCmd.NAV_WAYPOINT, MissionCmd.NAV_LOITER_TIME):
            if not all(math.isfinite(v) for v in it.pos_nwu_m):
                return f"item {i}: waypoint without a finite position"
        if it.cmd == MissionCmd.NAV_TAKEOFF and not (
            math.isfinite(it.pos_nwu_m[2]) and it.pos_nwu_m[2] > 0.0
        ):
            return f"item {i}: take-off needs a positive altitude"
        if it.cmd == MissionCmd.DO_JUMP and not (0 <= it.param1 < n and it.param1 != i):
            return f"item {i}: jump target {it.param1:g} not in the mission"
        for p in (it.param1, it.param2, it.param3):
            if not math.isfinite(p) and it.cmd != MissionCmd.DO_CHANGE_SPEED:
                return f"item {i}: non-finite parameter"
        if it.cmd == MissionCmd.NAV_WAYPOINT and (it.param1 < 0 or it.param2 < 0):
            return f"item {i}: negative hold time or acceptance radius"
        if it.cmd == MissionCmd.NAV_LOITER_TIME and it.param1 < 0:
            return f"item {i}: negative loiter time"
    return ""
