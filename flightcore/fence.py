"""The geofence, as ArduCopter's AC_Fence (libraries/AC_Fence/AC_Fence.cpp, 4.7) and
ArduCopter/fence.cpp: pure geometry on local NWU metres, and a :class:`Fence` that the
flight controller checks at :data:`CHECK_INTERVAL_S`.

Fence types (FENCE_TYPE bitmask, AC_Fence.h): 1 maximum altitude above home
(FENCE_ALT_MAX), 2 circle of FENCE_RADIUS around home, 4 the uploaded inclusion/exclusion
polygons and circles (MAV_CMD_NAV_FENCE_*). The minimum-altitude fence (8) is not
modelled. Breaches are on the boundary itself; FENCE_MARGIN marks a "margin breach"
(:attr:`Fence.margin_breaches`) and takes part in the pre-arm checks, as in AC_Fence.

After a breach of the altitude or home-circle fence a backup fence 20 m further out is
set: crossing it is a new breach (the action is taken again), as AC_Fence does. Clearing
happens when the vehicle is back inside ("Fence breach cleared").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

TYPE_ALT_MAX = 1
TYPE_CIRCLE = 2
TYPE_POLYGON = 4
ALL_TYPES = TYPE_ALT_MAX | TYPE_CIRCLE | TYPE_POLYGON
FENCE_NAMES = ((TYPE_ALT_MAX, "Max Alt"), (TYPE_CIRCLE, "Circle"), (TYPE_POLYGON, "Polygon"))
"""Names as AC_Fence::get_fence_names prints them."""

CHECK_INTERVAL_S = 0.1
"""Fence check period [s] (ArduCopter checks at 25 Hz in a thread, acts in the main loop)."""
BACKUP_DISTANCE_M = 20.0
"""AC_FENCE_ALT_MAX_BACKUP_DISTANCE / AC_FENCE_CIRCLE_RADIUS_BACKUP_DISTANCE (Copter) [m]."""
GIVE_UP_DISTANCE_M = 100.0
"""AC_FENCE_GIVE_UP_DISTANCE: beyond this outside the fence the action is LAND [m]."""
MANUAL_RECOVERY_S = 10.0
"""AC_FENCE_MANUAL_RECOVERY_TIME_MIN: after a mode change during a breach, new breaches
are ignored this long [s]."""

# FENCE_ACTION (Copter values, AC_Fence.cpp @Values{Copter}) → modes tried in order.
# This emulator has no SmartRTL: it falls back as ArduCopter does when SmartRTL fails.
ACTION_REPORT_ONLY = 0
ACTION_MODES: dict[int, tuple[str, ...]] = {
    0: (),                    # Report Only
    1: ("RTL", "LAND"),       # RTL or Land
    2: ("LAND",),             # Always Land
    3: ("RTL", "LAND"),       # SmartRTL or RTL or Land (no SmartRTL here)
    4: ("BRAKE", "LAND"),     # Brake or Land
    5: ("LAND",),             # SmartRTL or Land (no SmartRTL here)
}

XY = tuple[float, float]


def fence_names(mask: int) -> str:
    """'Circle fence', 'Max Alt and Circle fences' … (AC_Fence::get_fence_names)."""
    names = [n for bit, n in FENCE_NAMES if mask & bit]
    if not names:
        return ""
    text = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")


# --------------------------------------------------------------------------- geometry


def point_in_polygon(p: XY, vertices: tuple[XY, ...]) -> bool:
    """Whether point ``p`` lies inside the polygon (even-odd rule; x, y in any one
    planar frame, e.g. NWU metres). Points exactly on an edge count as inside."""
    x, y = p
    n = len(vertices)
    if n < 3:
        return False
    inside = False
    x0, y0 = vertices[-1]
    for x1, y1 in vertices:
        if _on_segment(x, y, x0, y0, x1, y1):
            return True
        if (y1 > y) != (y0 > y):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            if x < xc:
                inside = not inside
        x0, y0 = x1, y1
    return inside


def _on_segment(x: float, y: float, x0: float, y0: float, x1: float, y1: float) -> bool:
    return _segment_distance(x, y, x0, y0, x1, y1) < 1e-9


def _segment_distance(x: float, y: float, x0: float, y0: float, x1: float, y1: float
                      ) -> float:
    dx, dy = x1 - x0, y1 - y0
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0.0 else max(0.0, min(1.0, ((x - x0) * dx + (y - y0) * dy) / L2))
    return math.hypot(x - (x0 + t * dx), y - (y0 + t * dy))


def distance_to_polygon_edge(p: XY, vertices: tuple[XY, ...]) -> float:
    """Distance from ``p`` to the polygon's nearest edge [m] (unsigned)."""
    x, y = p
    best = math.inf
    x0, y0 = vertices[-1]
    for x1, y1 in vertices:
        best = min(best, _segment_distance(x, y, x0, y0, x1, y1))
        x0, y0 = x1, y1
    return best


def polygon_signed_distance(p: XY, vertices: tuple[XY, ...]) -> float:
    """Signed distance to the polygon boundary [m]: negative inside, positive outside."""
    d = distance_to_polygon_edge(p, vertices)
    return -d if point_in_polygon(p, vertices) else d


def circle_signed_distance(p: XY, center: XY, radius_m: float) -> float:
    """Signed distance to a circle's boundary [m]: negative inside, positive outside."""
    return math.hypot(p[0] - center[0], p[1] - center[1]) - radius_m


def polygon_is_simple_enough(vertices: tuple[XY, ...]) -> bool:
    """At least three finite vertices and a non-zero area (a degenerate polygon is refused
    at upload, as AC_PolyFence_loader refuses one it cannot use)."""
    if len(vertices) < 3 or not all(math.isfinite(a) and math.isfinite(b) for a, b in vertices):
        return False
    area = 0.0
    x0, y0 = vertices[-1]
    for x1, y1 in vertices:
        area += x0 * y1 - x1 * y0
        x0, y0 = x1, y1
    return abs(area) > 1e-6


# --------------------------------------------------------------------------- zones


@dataclass(frozen=True, slots=True)
class PolygonZone:
    """A polygon in local NWU x, y [m]; inclusion (stay inside) or exclusion (stay out)."""

    vertices_xy_m: tuple[XY, ...]
    inclusion: bool


@dataclass(frozen=True, slots=True)
class CircleZone:
    """A circle in local NWU [m]; inclusion or exclusion."""

    center_xy_m: XY
    radius_m: float
    inclusion: bool


@dataclass(frozen=True, slots=True)
class FenceGeometry:
    """The uploaded zones (FENCE_TYPE bit 4). Empty = no polygon fence present."""

    polygons: tuple[PolygonZone, ...] = ()
    circles: tuple[CircleZone, ...] = ()

    @property
    def empty(self) -> bool:
        return not self.polygons and not self.circles

    def breach_distance(self, p: XY) -> float:
        """How far ``p`` is past the nearest violated boundary [m] (≤ 0: no zone violated;
        then −distance to the nearest boundary), as AC_PolyFence_loader::breached."""
        worst = -math.inf
        inside_margin = math.inf
        for z in self.polygons:
            d = polygon_signed_distance(p, z.vertices_xy_m)
            d = d if z.inclusion else -d
            worst = max(worst, d)
            inside_margin = min(inside_margin, -d)
        for c in self.circles:
            d = circle_signed_distance(p, c.center_xy_m, c.radius_m)
            d = d if c.inclusion else -d
            worst = max(worst, d)
            inside_margin = min(inside_margin, -d)
        if worst > 0.0:
            return worst
        return -inside_margin if math.isfinite(inside_margin) else -math.inf

    def breached(self, p: XY) -> bool:
        """Outside any inclusion zone or inside any exclusion zone."""
        return self.breach_distance(p) > 0.0


# --------------------------------------------------------------------------- the fence


@dataclass(frozen=True, slots=True)
class FenceConfig:
    """The FENCE_* parameters in force."""

    enabled: bool
    types: int
    radius_m: float
    alt_max_m: float
    margin_m: float
    action: int


@dataclass(slots=True)
class Fence:
    """Breach state, as AC_Fence keeps it (see the module docstring)."""

    geometry: FenceGeometry = field(default_factory=FenceGeometry)
    breaches: int = 0
    """Bitmask of fence types breached now."""
    margin_breaches: int = 0
    """Bitmask of fence types within FENCE_MARGIN of their boundary (not breached)."""
    breach_count: int = 0
    breach_time_s: float = 0.0
    """Simulated time of the last breach [s since boot] (FENCE_STATUS.breach_time)."""
    last_breach_type: int = 0
    """Fence types of the latest breach (kept after clearing, for FENCE_STATUS)."""
    distances_m: dict[int, float] = field(default_factory=dict)
    """Type → how far beyond its boundary at the last check [m] (< 0: inside)."""
    _alt_backup_m: float = 0.0
    _circle_backup_m: float = 0.0
    _recovery_until_s: float = -math.inf

    def present(self, cfg: FenceConfig) -> int:
        """Configured fence types that exist (AC_Fence::present)."""
        mask = TYPE_ALT_MAX | TYPE_CIRCLE
        if not self.geometry.empty:
            mask |= TYPE_POLYGON
        return cfg.types & mask

    def enabled_fences(self, cfg: FenceConfig) -> int:
        return self.present(cfg) if cfg.enabled else 0

    def manual_recovery_start(self, t_s: float) -> None:
        """A mode change during a breach: the pilot is recovering; ignore new breaches for
        MANUAL_RECOVERY_S (AC_Fence::manual_recovery_start)."""
        if self.breaches:
            self._recovery_until_s = t_s + MANUAL_RECOVERY_S

    def check(self, cfg: FenceConfig, pos_nwu_m: tuple[float, float, float],
              home_nwu_m: tuple[float, float, float], t_s: float) -> int:
        """Update the breach state; return the bitmask of fresh breaches (AC_Fence::check).
        Altitude is above home [m], the circle is centred on home."""
        enabled = self.enabled_fences(cfg)
        # breaches of fences no longer enabled are cleared
        self.breaches &= enabled
        self.margin_breaches &= enabled
        if not enabled:
            self._alt_backup_m = self._circle_backup_m = 0.0
            return 0
        new = 0
        x, y, z = pos_nwu_m
        if enabled & TYPE_ALT_MAX:
            alt = z - home_nwu_m[2]
            self.distances_m[TYPE_ALT_MAX] = alt - cfg.alt_max_m
            if alt >= cfg.alt_max_m:
                if not self.breaches & TYPE_ALT_MAX or (
                        self._alt_backup_m and alt >= self._alt_backup_m):
                    new |= TYPE_ALT_MAX
                    self._alt_backup_m = alt + BACKUP_DISTANCE_M
            else:
                self._set_margin(TYPE_ALT_MAX, alt >= cfg.alt_max_m - cfg.margin_m)
                self.breaches &= ~TYPE_ALT_MAX
                self._alt_backup_m = 0.0
        if enabled & TYPE_CIRCLE:
            d = math.hypot(x - home_nwu_m[0], y - home_nwu_m[1])
            self.distances_m[TYPE_CIRCLE] = d - cfg.radius_m
            if d >= cfg.radius_m:
                if not self.breaches & TYPE_CIRCLE or (
                        self._circle_backup_m and d >= self._circle_backup_m):
                    new |= TYPE_CIRCLE
                    self._circle_backup_m = d + BACKUP_DISTANCE_M
            else:
                self._set_margin(TYPE_CIRCLE, d >= cfg.radius_m - cfg.margin_m)
                self.breaches &= ~TYPE_CIRCLE
                self._circle_backup_m = 0.0
        if enabled & TYPE_POLYGON:
            d = self.geometry.breach_distance((x, y))
            self.distances_m[TYPE_POLYGON] = d
            if d > 0.0:
                if not self.breaches & TYPE_POLYGON:
                    new |= TYPE_POLYGON
            else:
                self._set_margin(TYPE_POLYGON, -d < cfg.margin_m)
                self.breaches &= ~TYPE_POLYGON
        if new:
            self.breaches |= new
            self.margin_breaches &= ~new
            self.breach_count += 1
            self.breach_time_s = t_s
            self.last_breach_type = new
            if t_s < self._recovery_until_s:
                return 0  # the pilot is recovering: no action (AC_Fence::check)
        return new

    def _set_margin(self, bit: int, on: bool) -> None:
        if on:
            self.margin_breaches |= bit
        else:
            self.margin_breaches &= ~bit

    def breach_distance(self, mask: int) -> float:
        """The largest distance beyond the boundary of the fences in ``mask`` [m]."""
        return max((self.distances_m.get(b, 0.0) for b, _ in FENCE_NAMES if mask & b),
                   default=0.0)

    def breaches_at(self, cfg: FenceConfig, point_nwu_m: tuple[float, float, float],
                    home_nwu_m: tuple[float, float, float]) -> int:
        """The enabled fences ``point_nwu_m`` is outside of (bitmask; 0: inside them all),
        computed afresh: FENCE_ALT_MAX above home, the circle around home, the polygon
        zones."""
        enabled = self.enabled_fences(cfg)
        x, y, z = point_nwu_m
        out = 0
        if enabled & TYPE_ALT_MAX and z - home_nwu_m[2] >= cfg.alt_max_m:
            out |= TYPE_ALT_MAX
        if enabled & TYPE_CIRCLE and math.hypot(x - home_nwu_m[0], y - home_nwu_m[1]) \
                >= cfg.radius_m:
            out |= TYPE_CIRCLE
        if enabled & TYPE_POLYGON and self.geometry.breached((x, y)):
            out |= TYPE_POLYGON
        return out

    def destination_within(self, cfg: FenceConfig, point_nwu_m: tuple[float, float, float],
                           home_nwu_m: tuple[float, float, float]) -> bool:
        """``point_nwu_m`` lies inside every enabled fence (AC_Fence::
        check_destination_within_fence); True with no fence enabled."""
        return self.breaches_at(cfg, point_nwu_m, home_nwu_m) == 0

    def prearm_failure(self, cfg: FenceConfig, pos_nwu_m: tuple[float, float, float] | None,
                       home_nwu_m: tuple[float, float, float]) -> str:
        """AC_Fence::pre_arm_check's reason ("" when fine); ``pos_nwu_m`` None = no
        position estimate."""
        if not cfg.enabled:
            return ""
        if not self.present(cfg):
            return "Fences enabled, but none selected"
        if cfg.types & (TYPE_CIRCLE | TYPE_POLYGON) and pos_nwu_m is None:
            return "Fence requires position"
        if cfg.types & TYPE_POLYGON:
            for c in self.geometry.circles:
                if c.inclusion and c.radius_m < cfg.margin_m:
                    return "Polygon fence margin is greater than inclusion circle radius"
        if cfg.types & TYPE_CIRCLE and cfg.radius_m < cfg.margin_m:
            return "Circle FENCE_MARGIN is greater than FENCE_RADIUS"
        # (computed afresh for the home that arming sets, not from the last check)
        breached = self.breaches_at(cfg, pos_nwu_m, home_nwu_m) if pos_nwu_m is not None else 0
        if breached:
            return f"Vehicle breaching {fence_names(breached)}"
        # (FENCE_ALT_MIN, not modelled, at its default of -10 m)
        if cfg.types & TYPE_ALT_MAX and cfg.alt_max_m + 10.0 <= 2.0 * cfg.margin_m:
            return "FENCE_MARGIN too big"
        return ""
