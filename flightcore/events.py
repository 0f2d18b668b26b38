"""What the vehicle does when a battery or fence failsafe fires (ArduCopter's events.cpp
and fence.cpp): the actions, apart from the monitors that detect the condition
(``flightcore/battery.py``, ``flightcore/fence.py``) and from the failsafes the flight
controller checks at CHECK_RATE_HZ (``flightcore/failsafe.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mavquad.flightcore import fence as _fence
from mavquad.flightcore.battery import LOW

if TYPE_CHECKING:
    from mavquad.flightcore.flight_controller import FlightController


def battery_failsafe(fc: FlightController, level: int) -> None:
    """AP_BattMonitor::check_failsafes' text, then ArduCopter's handle_battery_failsafe
    and do_failsafe_action (ArduCopter/events.cpp): on the ground disarm, in the air
    the BATT_FS_*_ACT action (no SmartRTL here: 3 and 6 fly RTL, 4 lands)."""
    m = fc.battery
    kind = "low" if level == LOW else "critical"
    fc.event(4, f"Battery 1 is {kind} {m.voltage_v:.2f}V used {m.consumed_mah:.0f} mAh")
    action = int(fc.p("BATT_FS_LOW_ACT" if level == LOW else "BATT_FS_CRT_ACT"))
    if fc.landed:
        fc.event(4, "Battery Failsafe - Disarming")
        fc.disarm(force=True, reason="battery failsafe")
        return
    fc.event(4, "Battery Failsafe")
    if action in (2, 3, 6):
        if not fc.set_mode("RTL").ok:
            fc.set_mode("LAND")
    elif action in (1, 4):
        fc.set_mode("LAND")
    elif action == 7:
        if not fc.set_mode("BRAKE").ok:
            fc.set_mode("LAND")
    elif action == 5:
        fc.disarm(force=True, reason="battery failsafe terminate")


def fence_check(fc: FlightController) -> None:
    """ArduCopter's fence_check (ArduCopter/fence.cpp), at ``fence.CHECK_INTERVAL_S``:
    detect fresh breaches, report them and take FENCE_ACTION while armed; report
    clearing. ``fc.fence_acting`` is true while the action's mode change runs (so that
    it does not count as the pilot's recovery)."""
    fc.fence_next_s = fc.t_s + _fence.CHECK_INTERVAL_S
    f = fc.fence
    if fc.p("FENCE_ENABLE") == 0 and not f.breaches:
        return  # (cheap when off)
    before = f.breaches
    new = f.check(fc.fence_config(), fc.est.pos_nwu_m, fc.home_nwu_m, fc.t_s)
    if not fc.armed:
        return
    if new:
        if not fc.landed:
            fc.event(5, f"{_fence.fence_names(new)} breached")
        action = int(fc.p("FENCE_ACTION"))
        if action == _fence.ACTION_REPORT_ONLY:
            return
        manual_zero = (fc.mode.manual_throttle and fc.sticks.present
                       and fc.sticks.throttle < 0.05
                       and not f.breaches & _fence.TYPE_ALT_MAX)
        if fc.landed or manual_zero:
            fc.disarm(force=True, reason="fence breach")
            return
        modes = _fence.ACTION_MODES.get(action, ("RTL", "LAND"))
        if f.breach_distance(new) > _fence.GIVE_UP_DISTANCE_M:
            modes = ("LAND",)
        fc.fence_acting = True
        try:
            for m in modes:
                if fc.set_mode(m).ok:
                    break
        finally:
            fc.fence_acting = False
    elif before and not f.breaches and not fc.landed:
        fc.event(5, "Fence breach cleared")
