"""ArduCopter's EKF failsafe: the position estimate is lost or untrusted → position modes
fall back (ArduCopter/ekf_check.cpp, Copter::ekf_check and failsafe_ekf_event).

At 10 Hz while armed (and FS_EKF_THRESH > 0), the estimate is *over threshold* when it
has no position (``position_ok`` false: no usable GPS fix for the estimator's
``gps_timeout_s``, 1 s by default) or its position test ratio (innovation over the
gate, ``pos_test_ratio``) is at least FS_EKF_THRESH. Ten checks over threshold in a row
(1 s) trip the failsafe, as ArduCopter's EKF_CHECK_ITERATIONS_MAX; every good check
counts one back, and the failsafe clears when the count is back to zero (1 s of good
estimate). So a GPS that stops or freezes trips it about 2 s after its last good fix.

On tripping: "EKF variance" (CRITICAL). In a mode that needs a position (GUIDED, AUTO,
LOITER, RTL, BRAKE), or in any mode with FS_EKF_ACTION 3, the vehicle switches to LAND
(FS_EKF_ACTION 1, 3) or ALT_HOLD (2; LAND when no pilot input is present, as ArduCopter
does under a radio failsafe) and says "EKF Failsafe: changed to LAND Mode". LAND itself
goes on without horizontal position control (level, the pilot's sticks if any). While
the failsafe is in force, modes that need a position are refused ("need position
estimate"); it does not switch back by itself once cleared ("EKF Failsafe Cleared").

Each time the estimate starts using GPS (its position becomes absolute) it says "EKF3
IMU0 is using GPS" (INFO), as ArduPilot's EKF3 does: clients wait for it before GUIDED.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mavquad.flightcore.params import ParamDef
from mavquad.flightcore.types import StateEstimate

if TYPE_CHECKING:
    from mavquad.flightcore.flight_controller import FlightController

CHECK_PERIOD_S = 0.1
"""ArduCopter runs ekf_check at 10 Hz."""
ITERATIONS_MAX = 10
"""Checks over threshold in a row that trip the failsafe (1 s)."""

ACTION_LAND, ACTION_ALTHOLD, ACTION_LAND_EVEN_STABILIZE = 1, 2, 3


def ekf_param_defs() -> list[ParamDef]:
    """FS_EKF_ACTION and FS_EKF_THRESH (ArduCopter's names, ranges and defaults)."""
    return [
        ParamDef("FS_EKF_ACTION", 1, 1, 3, "",
                 "EKF failsafe action: 1 LAND, 2 ALT_HOLD, 3 LAND even in STABILIZE",
                 is_int=True),
        ParamDef("FS_EKF_THRESH", 0.8, 0.0, 1.0, "",
                 "EKF failsafe position test ratio threshold (0 = failsafe off)"),
    ]


class EkfCheck:
    """The failsafe's state; :meth:`update` is called by the flight core every tick."""

    __slots__ = ("fail_count", "bad_variance", "failsafe", "_next_t", "_acted", "aiding")

    def __init__(self) -> None:
        self.fail_count = 0
        self.bad_variance = False
        self.failsafe = False
        """True from tripping until cleared: position modes are refused meanwhile."""
        self._next_t = 0.0
        self._acted = False
        self.aiding = False
        """The estimate is using GPS (its position is absolute), as last announced."""

    @property
    def next_check_s(self) -> float:
        """When the next 10 Hz check runs [s] (ticks before it do nothing here)."""
        return self._next_t

    def update(self, fc: FlightController, est: StateEstimate) -> None:
        """One tick: cheap unless a 10 Hz check is due."""
        t = fc.t_s
        if t < self._next_t:
            return
        self._next_t = t + CHECK_PERIOD_S
        if est.position_ok != self.aiding:
            self.aiding = est.position_ok
            if self.aiding:
                # what ArduPilot's EKF3 says when it starts aiding with GPS
                # (AP_NavEKF3_Control.cpp, setAidingMode): ground stations and scripts
                # wait for it before they ask for GUIDED or AUTO
                fc.event(6, "EKF3 IMU0 is using GPS")
        thresh = fc.p("FS_EKF_THRESH")
        if not fc.armed or thresh <= 0.0:
            self.fail_count = 0
            self.bad_variance = False
            self._off(fc)
            return
        ratio = getattr(fc.estimator, "pos_test_ratio", 0.0)
        if not est.position_ok or ratio >= thresh:
            if not self.bad_variance:
                self.fail_count += 1
                if self.fail_count >= ITERATIONS_MAX:
                    self.fail_count = ITERATIONS_MAX
                    self.bad_variance = True
                    fc.event(2, "EKF variance")
                    self._on(fc)
        elif self.fail_count > 0:
            self.fail_count -= 1
            if self.bad_variance and self.fail_count == 0:
                self.bad_variance = False
                self._off(fc)

    def _on(self, fc: FlightController) -> None:
        if self.failsafe:
            return
        self.failsafe = True
        action = int(fc.p("FS_EKF_ACTION"))
        if fc.mode.name == "LAND":
            return  # LAND goes on without horizontal position control
        if not fc.mode.needs_position and action != ACTION_LAND_EVEN_STABILIZE:
            return
        target = "LAND"
        if action == ACTION_ALTHOLD and fc.sticks.present:
            target = "ALT_HOLD"
        if not fc.set_mode(target).ok and target != "LAND":
            fc.set_mode("LAND")
        self._acted = True
        fc.event(2, f"EKF Failsafe: changed to {fc.mode.name} Mode")

    def _off(self, fc: FlightController) -> None:
        if not self.failsafe:
            return
        self.failsafe = False
        if self._acted:
            self._acted = False
            fc.event(2, "EKF Failsafe Cleared")
