"""The land detector (ArduCopter's land_detector.cpp, simplified): thrust well below hover
and no vertical motion for 0.5 s means landed; then landing modes disarm at once and the
others after ``DISARM_DELAY`` seconds on the ground.

It owns its timers; the flight controller's ``landed`` flag is what it decides (arming,
a crash and a take-off set that flag too, through :meth:`LandDetector.on_arm`,
:meth:`on_crash` and :meth:`on_flying`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mavquad.flightcore.types import ControlEffort, StateEstimate

if TYPE_CHECKING:
    from mavquad.flightcore.flight_controller import FlightController

LAND_CONFIRM_S = 0.5
"""Quiet time that confirms a landing [s]."""
LAND_VZ_MAX_MS = 0.25
"""Vertical speed below which the vehicle counts as not moving [m/s]."""
LAND_THRUST_FRAC = 0.75
"""Collective below this share of the hover thrust counts as low [-]."""


class LandDetector:
    """When did the vehicle land (``landed_since_s``), since when is it quiet in the air
    (``quiet_since_s``); None where that does not apply."""

    __slots__ = ("landed_since_s", "quiet_since_s")

    def __init__(self) -> None:
        self.landed_since_s: float | None = 0.0
        self.quiet_since_s: float | None = None

    def on_arm(self, t_s: float) -> None:
        """Armed on the ground at ``t_s`` [s]: the auto-disarm delay counts from now."""
        self.landed_since_s = t_s

    def on_flying(self) -> None:
        """The vehicle left the ground."""
        self.landed_since_s = None
        self.quiet_since_s = None

    def on_crash(self) -> None:
        """Down after a crash: never auto-disarmed as a landing (it already is)."""
        self.landed_since_s = None

    def update(self, fc: FlightController, est: StateEstimate, effort: ControlEffort
               ) -> None:
        """One tick: confirm a landing (the "Landed" event, the mode's reaction) or
        auto-disarm after DISARM_DELAY on the ground."""
        if not fc.armed:
            return
        t = fc.t_s
        if not fc.landed:
            quiet = (abs(est.vel_nwu_ms[2]) < LAND_VZ_MAX_MS
                     and effort.u1_n < LAND_THRUST_FRAC * fc.model.hover_thrust_n)
            if quiet:
                if self.quiet_since_s is None:
                    self.quiet_since_s = t
                elif t - self.quiet_since_s > LAND_CONFIRM_S:
                    fc.landed = True
                    self.landed_since_s = t
                    fc.event(6, "Landed")
                    if fc.mode.on_landed(fc):
                        fc.disarm(reason="landed")
            else:
                self.quiet_since_s = None
        elif self.landed_since_s is not None:
            delay = fc.p("DISARM_DELAY")
            if delay > 0 and t - self.landed_since_s > delay and not fc.guided.taking_off:
                fc.disarm(reason="landed, auto-disarm")
