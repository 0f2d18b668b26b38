"""The flight battery: a LiPo pack that the rotors drain (the vehicle file's ``[battery]``).

Model (one state: the state of charge ``soc`` in [0, 1]):

- open-circuit voltage per cell ``OCV(soc)``: piecewise linear through :data:`LIPO_OCV_TABLE`,
  the resting voltage of a LiPo cell against its remaining charge in 5 % steps, 4.20 V full to
  3.27 V empty. It is the table RC vendors publish for LiPo packs (e.g. Roger's Hobby Center,
  "LiPo Voltage Chart", reproduced by most hobby battery guides); not a datasheet curve, but it
  has the shape that matters for a failsafe: a long plateau near 3.8 V and a knee below 10 %;
- current: the rotors' mechanical power ``P = Σ d·|Ω_i|³`` (rotor drag torque ``d·Ω²`` at speed
  ``Ω``, the thesis's ``d``) over the motor and ESC efficiency ``η``, drawn at the terminal
  voltage, plus a constant avionics current ``I_av``. With ``V = OCV − R·I`` (pack resistance
  ``R = cells · internal_resistance_ohm``) the motor current solves
  ``R·I_m² − (OCV − R·I_av)·I_m + P/η = 0`` (the smaller root; beyond the pack's maximum power
  ``OCV'²/4R`` it is capped there);
- consumed charge ``∫ I dt`` [mAh]; ``soc`` falls by it over ``capacity_mah``;
- ``model = "ideal"``: a pack that cannot run out (``soc`` stays 1, the voltage is the full
  pack's OCV minus the sag; current and mAh are still counted). The step scenarios and the
  benchmarks' long memory run fly on it so that their figures do not depend on the pack.

The rotor speed limit does not fall with the voltage (the motors' ``omega_max_rads`` holds
to the last mAh): a simplification, stated in the README.

``SIM_BATT_VOLTAGE`` (ArduPilot's simulator parameter, :meth:`Battery.follow_params`): set in
flight to a value > 0, it re-initialises the state of charge so that the pack's open-circuit
voltage is that value (what ArduPilot's SITL does with a capacity ``SIM_BATT_CAP_AH`` > 0), and
the pack drains on from there; with ``model = "ideal"`` the pack then holds that voltage
(ArduPilot's ``SIM_BATT_CAP_AH`` = 0). 0 (the default here; ArduPilot's default is 12.6) leaves
the pack alone. The flight controller's coulomb count is not touched: it sees only the
measured voltage, as on hardware.
"""

from __future__ import annotations

import math
from typing import Any

from mavquad.sim_plant.vehicle import BatterySpec

LIPO_OCV_TABLE: tuple[float, ...] = (
    3.27, 3.61, 3.69, 3.71, 3.73, 3.75, 3.77, 3.79, 3.80, 3.82, 3.84,
    3.85, 3.87, 3.91, 3.95, 3.98, 4.02, 4.08, 4.11, 4.15, 4.20,
)
"""Resting cell voltage [V] at state of charge 0 %, 5 %, …, 100 % (see the module docstring)."""

_STEPS = len(LIPO_OCV_TABLE) - 1


def cell_ocv_v(soc: float) -> float:
    """Open-circuit voltage of one cell at state of charge ``soc`` (clamped to [0, 1]) [V]."""
    if soc <= 0.0:
        return LIPO_OCV_TABLE[0]
    if soc >= 1.0:
        return LIPO_OCV_TABLE[-1]
    x = soc * _STEPS
    i = int(x)
    lo = LIPO_OCV_TABLE[i]
    return lo + (LIPO_OCV_TABLE[i + 1] - lo) * (x - i)


def soc_of_cell_ocv(v: float) -> float:
    """Inverse of :func:`cell_ocv_v` (the table rises strictly): the state of charge at which a
    cell rests at ``v`` [V], clamped to [0, 1]."""
    t = LIPO_OCV_TABLE
    if v <= t[0]:
        return 0.0
    if v >= t[-1]:
        return 1.0
    for i in range(_STEPS):
        if v <= t[i + 1]:
            return (i + (v - t[i]) / (t[i + 1] - t[i])) / _STEPS
    return 1.0


class Battery:
    """The pack's state, stepped by the plant once per flight-loop tick."""

    __slots__ = ("spec", "ideal", "r_ohm", "soc", "consumed_mah", "current_a", "voltage_v",
                 "_ocv_scale", "_d", "_held_ocv_v")

    def __init__(self, spec: BatterySpec, drag_coeff_d: float) -> None:
        if spec.model not in ("lipo", "ideal"):
            raise ValueError(f"[battery] model must be \"lipo\" or \"ideal\", got {spec.model!r}")
        self.spec = spec
        self.ideal = spec.model == "ideal"
        self.r_ohm = spec.cells * spec.internal_resistance_ohm
        """Pack resistance [Ω]."""
        self._ocv_scale = float(spec.cells)
        self._d = float(drag_coeff_d)
        self._held_ocv_v = math.nan
        self.soc = 1.0
        self.consumed_mah = 0.0
        """Charge drawn since the start [mAh] (the truth; the flight controller counts its own)."""
        self.current_a = spec.avionics_current_a
        self.voltage_v = self.ocv_v - self.r_ohm * self.current_a
        """Terminal voltage under the present load [V]."""

    @property
    def ocv_v(self) -> float:
        """The pack's open-circuit voltage now [V]."""
        if self._held_ocv_v == self._held_ocv_v:  # (not NaN: SIM_BATT_VOLTAGE on an ideal pack)
            return self._held_ocv_v
        return self._ocv_scale * cell_ocv_v(self.soc)

    @property
    def remaining_fraction(self) -> float:
        return self.soc

    def step(self, dt_s: float, omega_rads: Any) -> None:
        """Draw the current of the rotors at ``omega_rads`` (4 speeds [rad/s]) for ``dt_s``."""
        w1, w2, w3, w4 = omega_rads
        spec = self.spec
        # (rotor speeds are >= 0: the plant clamps them to [omega_min, omega_max])
        p_w = self._d * (w1 * w1 * w1 + w2 * w2 * w2 + w3 * w3 * w3 + w4 * w4 * w4)
        p_w /= spec.efficiency
        r = self.r_ohm
        i_av = spec.avionics_current_a
        ocv = self.ocv_v
        v0 = ocv - r * i_av
        if r > 0.0:
            disc = v0 * v0 - 4.0 * r * p_w
            i_m = (v0 - math.sqrt(disc)) / (2.0 * r) if disc > 0.0 else v0 / (2.0 * r)
        else:
            i_m = p_w / v0 if v0 > 0.0 else 0.0
        i = i_m + i_av
        self.current_a = i
        self.voltage_v = ocv - r * i
        dq = i * dt_s / 3.6  # A·s → mAh
        self.consumed_mah += dq
        if not self.ideal:
            soc = self.soc - dq / spec.capacity_mah
            self.soc = soc if soc > 0.0 else 0.0

    def set_voltage(self, volts: float) -> None:
        """``SIM_BATT_VOLTAGE``: make the open-circuit voltage ``volts`` [V] (> 0), see the
        module docstring; 0 or less changes nothing."""
        if not volts > 0.0:
            return
        if self.ideal:
            self._held_ocv_v = float(volts)
        else:
            self.soc = soc_of_cell_ocv(volts / self._ocv_scale)
        self.voltage_v = self.ocv_v - self.r_ohm * self.current_a

    def follow_params(self, params: Any) -> None:
        """Apply ``SIM_BATT_VOLTAGE`` from a :class:`~mavquad.flightcore.params.ParamStore` now (if
        > 0) and whenever it is set."""
        if "SIM_BATT_VOLTAGE" not in params:
            return
        self.set_voltage(params["SIM_BATT_VOLTAGE"])

        def on_param(name: str, value: float) -> None:
            if name == "SIM_BATT_VOLTAGE":
                self.set_voltage(value)

        params.subscribe(on_param)


def hover_estimate(spec: BatterySpec, mass_kg: float, gravity_mss: float, thrust_coeff_b: float,
                   drag_coeff_d: float, until_cell_v: float) -> dict[str, float]:
    """Hover power, current and time until the loaded cell voltage falls to ``until_cell_v``
    [V], integrated with this model at 1 s steps (the figure the README states)."""
    omega = math.sqrt(mass_kg * gravity_mss / (4.0 * thrust_coeff_b))
    bat = Battery(spec, drag_coeff_d)
    bat.ideal = False
    t = 0
    w = (omega, omega, omega, omega)
    bat.step(1.0, w)
    first_a, first_v = bat.current_a, bat.voltage_v
    while bat.voltage_v > until_cell_v * spec.cells and t < 36000:
        bat.step(1.0, w)
        t += 1
    return {
        "hover_omega_rads": omega,
        "mech_power_w": 4.0 * drag_coeff_d * omega ** 3,
        "electrical_power_w": first_a * first_v,
        "current_a": first_a,
        "hover_time_s": float(t),
        "consumed_mah": bat.consumed_mah,
    }
