"""The flight controller's battery monitor and ArduCopter's battery failsafe levels.

The flight core never sees the plant's pack: it gets the power module's readings
(:class:`~mavquad.flightcore.types.BatterySample`, voltage and current, ~10 Hz) and counts
the charge itself (coulomb counting, ``∫ I dt`` against ``BATT_CAPACITY``), as ArduPilot's analog
monitor does. Failsafe levels as ArduPilot's ``AP_BattMonitor_Backend::update_failsafes``
(libraries/AP_BattMonitor/AP_BattMonitor_Backend.cpp): the voltage (raw, under load:
ArduPilot's ``BATT_FS_VOLTSRC`` = 0) below ``BATT_CRT_VOLT`` / ``BATT_LOW_VOLT`` continuously
for ``BATT_LOW_TIMER`` seconds, or the remaining capacity below ``BATT_CRT_MAH`` /
``BATT_LOW_MAH``; critical before low; the level only ever rises (latched until reboot, as
``AP_BattMonitor::check_failsafes``). Checked while armed only.
"""

from __future__ import annotations

from mavquad.flightcore.params import ParamDef
from mavquad.flightcore.types import BatterySample, BatteryStatus

LOW = 1
CRITICAL = 2

FS_ACTIONS = {0: "None", 1: "Land", 2: "RTL", 3: "SmartRTL or RTL", 4: "SmartRTL or Land",
              5: "Terminate", 6: "Auto DO_LAND_START or RTL", 7: "Brake or Land"}
"""ArduCopter's BATT_FS_LOW_ACT / BATT_FS_CRT_ACT values (AP_BattMonitor_Params.cpp)."""


def battery_param_defs() -> list[ParamDef]:
    """ArduCopter 4.7's BATT_* names and units (AP_BattMonitor_Params.cpp), plus ArduPilot
    SITL's SIM_BATT_VOLTAGE (read by the plant, see mavquad.sim_plant.battery)."""
    acts = ", ".join(f"{k} {v}" for k, v in FS_ACTIONS.items())
    return [
        ParamDef("BATT_CAPACITY", 2200, 0, 1e6, "mAh",
                 "Battery capacity (0: no remaining-capacity estimate)", is_int=True),
        ParamDef("BATT_LOW_VOLT", 10.5, 0.0, 100.0, "V",
                 "Low battery voltage, held BATT_LOW_TIMER (0 = off)"),
        ParamDef("BATT_LOW_MAH", 0, 0, 1e6, "mAh",
                 "Low battery remaining capacity (0 = off)", is_int=True),
        ParamDef("BATT_CRT_VOLT", 10.0, 0.0, 100.0, "V",
                 "Critical battery voltage, held BATT_LOW_TIMER (0 = off)"),
        ParamDef("BATT_CRT_MAH", 0, 0, 1e6, "mAh",
                 "Critical battery remaining capacity (0 = off)", is_int=True),
        ParamDef("BATT_FS_LOW_ACT", 2, 0, 7, "", f"Low battery failsafe action: {acts}",
                 is_int=True),
        ParamDef("BATT_FS_CRT_ACT", 1, 0, 7, "", f"Critical battery failsafe action: {acts}",
                 is_int=True),
        ParamDef("BATT_LOW_TIMER", 10, 0, 120, "s",
                 "Voltage must stay low this long to trigger (0 = no voltage failsafe)",
                 is_int=True),
    ]


class BatteryMonitor:
    """Coulomb counting and failsafe levels from the power module's readings."""

    __slots__ = ("voltage_v", "current_a", "consumed_mah", "failsafe", "healthy", "_last_t_s",
                 "_current_filt_a", "_low_since_s", "_crit_since_s")

    def __init__(self) -> None:
        self.voltage_v = 0.0
        self.current_a = 0.0
        self.consumed_mah = 0.0
        self.failsafe = 0
        """0 none, LOW, CRITICAL (only rises)."""
        self.healthy = False
        """A reading has arrived."""
        self._last_t_s: float | None = None
        self._current_filt_a = 0.0
        self._low_since_s: float | None = None
        self._crit_since_s: float | None = None

    def update(self, s: BatterySample) -> None:
        """Take one reading: voltage, current, charge used since the previous one."""
        if self._last_t_s is not None:
            dt = s.t_s - self._last_t_s
            if 0.0 < dt < 2.0:  # (ArduPilot skips gaps this long)
                self.consumed_mah += s.current_a * dt / 3.6
                a = min(1.0, dt / 10.0)  # 10 s filter for the time-remaining estimate
                self._current_filt_a += a * (s.current_a - self._current_filt_a)
        else:
            self._current_filt_a = s.current_a
        self._last_t_s = s.t_s
        self.voltage_v = s.voltage_v
        self.current_a = s.current_a
        self.healthy = True

    def remaining_mah(self, capacity_mah: float) -> float:
        return capacity_mah - self.consumed_mah

    def level_now(self, p: dict[str, float], t_s: float) -> int:
        """The failsafe level the present reading calls for (timers advance), as ArduPilot's
        ``update_failsafes``: critical voltage or capacity first, then low."""
        v = self.voltage_v
        timeout = p["BATT_LOW_TIMER"]
        remaining = p["BATT_CAPACITY"] - self.consumed_mah
        crt_v, low_v = p["BATT_CRT_VOLT"], p["BATT_LOW_VOLT"]
        if crt_v > 0.0 and v < crt_v:
            if self._crit_since_s is None:
                self._crit_since_s = t_s
            elif timeout > 0 and t_s - self._crit_since_s > timeout:
                return CRITICAL
        else:
            self._crit_since_s = None
        if p["BATT_CRT_MAH"] > 0 and remaining < p["BATT_CRT_MAH"]:
            return CRITICAL
        if low_v > 0.0 and v < low_v:
            if self._low_since_s is None:
                self._low_since_s = t_s
            elif timeout > 0 and t_s - self._low_since_s > timeout:
                return LOW
        else:
            self._low_since_s = None
        if p["BATT_LOW_MAH"] > 0 and remaining < p["BATT_LOW_MAH"]:
            return LOW
        return 0

    def prearm_failure(self, p: dict[str, float]) -> str:
        """ArduPilot's ``AP_BattMonitor_Backend::arming_checks`` (instantaneous values, no
        timer), as "Battery 1 …"; "" when arming may go ahead."""
        if not self.healthy:
            return ""
        v = self.voltage_v
        remaining = p["BATT_CAPACITY"] - self.consumed_mah
        checks = (
            (p["BATT_LOW_VOLT"] > 0 and v < p["BATT_LOW_VOLT"], "low voltage failsafe"),
            (p["BATT_LOW_MAH"] > 0 and remaining < p["BATT_LOW_MAH"], "low capacity failsafe"),
            (p["BATT_CRT_VOLT"] > 0 and v < p["BATT_CRT_VOLT"], "critical voltage failsafe"),
            (p["BATT_CRT_MAH"] > 0 and remaining < p["BATT_CRT_MAH"],
             "critical capacity failsafe"),
            (p["BATT_CRT_MAH"] > 0 and p["BATT_LOW_MAH"] > 0
             and p["BATT_LOW_MAH"] < p["BATT_CRT_MAH"], "capacity failsafe critical > low"),
            (p["BATT_CRT_VOLT"] > 0 and p["BATT_LOW_VOLT"] > 0
             and p["BATT_LOW_VOLT"] < p["BATT_CRT_VOLT"], "voltage failsafe critical > low"),
        )
        for failed, text in checks:
            if failed:
                return f"Battery 1 {text}"
        return ""

    def status(self, capacity_mah: float) -> BatteryStatus:
        """A snapshot for telemetry."""
        if capacity_mah > 0:
            left = capacity_mah - self.consumed_mah
            pct = int(max(0.0, min(100.0, 100.0 * left / capacity_mah)))
            i = self._current_filt_a
            t_left = int(max(0.0, left) / i * 3.6) if i > 0.1 else 0
        else:
            pct, t_left = -1, 0
        return BatteryStatus(self.voltage_v, self.current_a, self.consumed_mah, pct, t_left,
                             self.failsafe)
