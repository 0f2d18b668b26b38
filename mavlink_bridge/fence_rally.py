"""Fence and rally items of the mission protocol (MAV_MISSION_TYPE_FENCE / _RALLY): their
validation, their conversion to the flight core's local NWU geometry, and their files.

Fence items (ArduPilot's AC_PolyFence_loader, no home item at seq 0):
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION (param1 = the polygon's vertex
count, repeated on each of its consecutive vertices; x/y latitude/longitude),
MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION (param1 = radius [m]; x/y the centre) and
MAV_CMD_NAV_FENCE_RETURN_POINT (kept, not used by a copter). Rally items:
MAV_CMD_NAV_RALLY_POINT (x/y latitude/longitude, z altitude in the item's frame).
Refusals: an unknown command MAV_MISSION_UNSUPPORTED; a frame without a position
MAV_MISSION_UNSUPPORTED_FRAME; bad latitude/longitude MAV_MISSION_INVALID_PARAM5_X /
_PARAM6_Y; a circle radius ≤ 0 or not finite, a polygon of fewer than 3 vertices or a
vertex count param1 that does not match the vertices sent MAV_MISSION_INVALID_PARAM1.

Files: beside the mission file, ``<name>.fence.json`` and ``<name>.rally.json`` (for
``mission.json``: ``fence.json`` and ``rally.json``), written atomically with
:func:`mavquad.flightcore.params.write_atomic` and loaded at start.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.flightcore.fence import CircleZone, FenceGeometry, PolygonZone
from mavquad.flightcore.params import write_atomic
from mavquad.flightcore.types import Vec3
from mavquad.mavlink_bridge import frames
from mavquad.mavlink_bridge import missions as _missions  # (missions imports this module too)

if TYPE_CHECKING:
    from mavquad.mavlink_bridge.missions import RawItem

M = mavlink

POLY_INCL = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
POLY_EXCL = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_INCL = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_EXCL = M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RETURN_POINT = M.MAV_CMD_NAV_FENCE_RETURN_POINT
FENCE_CMDS = frozenset({POLY_INCL, POLY_EXCL, CIRCLE_INCL, CIRCLE_EXCL, RETURN_POINT})
RALLY_CMDS = frozenset({M.MAV_CMD_NAV_RALLY_POINT})
MAX_FENCE_ITEMS = 1000
MAX_RALLY_ITEMS = 100
FILE_VERSION = 1


def store_path(mission_file: Path, kind: str) -> Path:
    """The fence or rally file beside ``mission_file`` (``kind`` "fence" or "rally")."""
    name = mission_file.name
    stem = name[:-5] if name.endswith(".json") else name
    if stem == "mission":
        return mission_file.with_name(f"{kind}.json")
    if stem.endswith(".mission"):
        stem = stem[: -len(".mission")]
    return mission_file.with_name(f"{stem}.{kind}.json")


def _latlon(raw: RawItem, seq: int, origin: frames.GeoOrigin) -> tuple[float, float]:
    if raw.frame not in _missions.GLOBAL_FRAMES:
        raise _missions.ItemError(M.MAV_MISSION_UNSUPPORTED_FRAME, f"item {seq}: frame {raw.frame} "
                        "unsupported")
    x, y, _ = _missions._position(raw, origin, seq, True, False)
    return x, y


def check_fence_item(seq: int, raw: RawItem, origin: frames.GeoOrigin) -> None:
    """Refuse one fence item on its own (ItemError)."""
    cmd = raw.command
    if cmd not in FENCE_CMDS:
        raise _missions.ItemError(M.MAV_MISSION_UNSUPPORTED,
                                  f"item {seq}: command {cmd} is no fence item")
    _latlon(raw, seq, origin)
    if cmd in (CIRCLE_INCL, CIRCLE_EXCL):
        if not (math.isfinite(raw.param1) and 0.0 < raw.param1 <= 1e6):
            raise _missions.ItemError(M.MAV_MISSION_INVALID_PARAM1,
                            f"item {seq}: circle radius {raw.param1:g} must be > 0")
    elif cmd in (POLY_INCL, POLY_EXCL):
        n = raw.param1
        if not (math.isfinite(n) and n == round(n) and n >= 3):
            raise _missions.ItemError(M.MAV_MISSION_INVALID_PARAM1,
                            f"item {seq}: polygon needs 3 or more vertices (param1 {n:g})")


def fence_geometry(raws: list[RawItem], origin: frames.GeoOrigin) -> FenceGeometry:
    """The whole fence list as zones (ItemError where it is inconsistent)."""
    polys: list[PolygonZone] = []
    circles: list[CircleZone] = []
    i = 0
    while i < len(raws):
        raw = raws[i]
        check_fence_item(i, raw, origin)
        if raw.command in (CIRCLE_INCL, CIRCLE_EXCL):
            circles.append(CircleZone(_latlon(raw, i, origin), float(raw.param1),
                                      raw.command == CIRCLE_INCL))
            i += 1
        elif raw.command == RETURN_POINT:
            i += 1
        else:
            n = int(raw.param1)
            run = raws[i:i + n]
            if len(run) < n or any(r.command != raw.command or r.param1 != raw.param1
                                   for r in run):
                raise _missions.ItemError(M.MAV_MISSION_INVALID_PARAM1,
                                f"item {i}: polygon of {n} vertices is not {n} items long")
            verts = tuple(_latlon(r, i + k, origin) for k, r in enumerate(run))
            polys.append(PolygonZone(verts, raw.command == POLY_INCL))
            i += n
    return FenceGeometry(tuple(polys), tuple(circles))


def check_rally_item(seq: int, raw: RawItem, origin: frames.GeoOrigin) -> Vec3:
    """One rally point in local NWU [m] (ItemError if refused)."""
    if raw.command not in RALLY_CMDS:
        raise _missions.ItemError(M.MAV_MISSION_UNSUPPORTED,
                        f"item {seq}: command {raw.command} is no rally point")
    if raw.frame not in _missions.GLOBAL_FRAMES:
        raise _missions.ItemError(M.MAV_MISSION_UNSUPPORTED_FRAME, f"item {seq}: frame {raw.frame} "
                        "unsupported")
    return _missions._position(raw, origin, seq, True, True)


def rally_points(raws: list[RawItem], origin: frames.GeoOrigin) -> list[Vec3]:
    return [check_rally_item(i, r, origin) for i, r in enumerate(raws)]


def load_items(path: Path) -> list[RawItem]:
    """The items of a fence or rally file (ValueError/OSError if unreadable)."""
    data = json.loads(path.read_text())
    return [_missions.RawItem.from_json(d) for d in data["items"]]


def save_items(path: Path, kind: str, raws: list[RawItem]) -> None:
    """Write a fence or rally file atomically (OSError if it cannot be stored)."""
    text = json.dumps({"version": FILE_VERSION, "kind": kind,
                       "items": [r.to_json() for r in raws]}, indent=1) + "\n"
    write_atomic(path, text)
