"""Parameter names of earlier mavquad releases, and how their values carry over.

mavquad's parameters that bear an ArduCopter name take ArduCopter 4.7's name, unit and
range (4.7 renamed the centimetre parameters and gave them SI units; QGroundControl's
ArduCopterFirmwarePlugin.cc maps the 4.7 names to the older ones by the reported
version). Earlier mavquad releases stored the same quantities under the pre-4.7 names,
in SI units throughout (ANGLE_MAX in rad, PILOT_Y_RATE in rad/s). A parameter file
written by them is still read: :meth:`mavquad.flightcore.params.ParamStore.load` looks each
entry this build does not declare up in :data:`RENAMED`, converts its value once and
takes it under the new name, with one line per renamed entry in ``load_warnings``, and
rewrites the file once with the new names (as ArduPilot saves its parameter conversions;
a file it cannot write is converted again at the next start).

PILOT_Y_RATE kept its name but not its unit (rad/s then, ArduCopter's deg/s now). A
file is taken as one of the earlier releases' when it holds any name of
:data:`RENAMED` (every file those releases saved holds all of them); its PILOT_Y_RATE is
then converted as well (:data:`UNIT_CHANGED`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["RENAMED", "UNIT_CHANGED", "Rename", "skipchk_from_arming_check"]

SKIPCHK_ALL = -1
"""ARMING_SKIPCHK value that skips every check (ArduPilot's conversion of ARMING_CHECK 0)."""


def skipchk_from_arming_check(check: float) -> float:
    """Pre-4.7 ARMING_CHECK → ARMING_SKIPCHK, as AP_Arming::init's "PARAM_CONVERSION -
    4.7 CHECK -> SKIPCHK" does: 0 (no checks) skips all (-1); bit 0 set (all checks)
    skips none; otherwise the bits that were not set are skipped. (Earlier mavquad
    releases ran every check for any value but 0.)"""
    c = int(check)
    if c == 0:
        return float(SKIPCHK_ALL)
    if c & 1:
        return 0.0
    return float(~c & 0xFFFFE)  # bits 1..19, the named checks


@dataclass(frozen=True, slots=True)
class Rename:
    """An earlier name, the name and unit it has now, and the conversion."""

    old: str
    new: str
    old_unit: str
    new_unit: str
    convert: Callable[[float], float]


def _same(v: float) -> float:
    return v


def _rad_to_deg(v: float) -> float:
    return math.degrees(v)


RENAMED: dict[str, Rename] = {r.old: r for r in (
    Rename("ANGLE_MAX", "ATC_ANGLE_MAX", "rad", "deg", _rad_to_deg),
    Rename("WPNAV_SPEED", "WP_SPD", "m/s", "m/s", _same),
    Rename("WPNAV_SPEED_UP", "WP_SPD_UP", "m/s", "m/s", _same),
    Rename("WPNAV_SPEED_DN", "WP_SPD_DN", "m/s", "m/s", _same),
    Rename("WPNAV_ACCEL", "WP_ACC", "m/s^2", "m/s^2", _same),
    Rename("WPNAV_RADIUS", "WP_RADIUS_M", "m", "m", _same),
    Rename("LAND_SPEED", "LAND_SPD_MS", "m/s", "m/s", _same),
    Rename("LAND_SPEED_HIGH", "LAND_SPD_HIGH_MS", "m/s", "m/s", _same),
    Rename("LAND_ALT_LOW", "LAND_ALT_LOW_M", "m", "m", _same),
    Rename("PILOT_SPEED_UP", "PILOT_SPD_UP", "m/s", "m/s", _same),
    Rename("PILOT_SPEED_DN", "PILOT_SPD_DN", "m/s", "m/s", _same),
    Rename("LOIT_SPEED", "LOIT_SPEED_MS", "m/s", "m/s", _same),
    Rename("ARMING_CHECK", "ARMING_SKIPCHK", "bitmask of checks run",
           "bitmask of checks skipped", skipchk_from_arming_check),
)}
"""Earlier mavquad name → its ArduCopter 4.7 name (values were SI under both)."""

UNIT_CHANGED: dict[str, Rename] = {r.old: r for r in (
    Rename("PILOT_Y_RATE", "PILOT_Y_RATE", "rad/s", "deg/s", _rad_to_deg),
)}
"""Same name, new unit: converted only in a file of an earlier release (see above)."""
