"""The vehicle description: Table 2.1 of the thesis plus the parameters it does not give.

Loaded from TOML (``default_vehicle.toml`` beside this file holds the documented
defaults); a user file overrides any subset of keys. Every key is checked against the
range that makes physical sense (:data:`LIMITS`): a bad file is refused with a
:class:`VehicleFileError` naming the file, the section and the key.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

DEFAULT_VEHICLE_FILE = Path(__file__).with_name("default_vehicle.toml")

MOTOR_MODELS = ("lag", "ideal")
BATTERY_MODELS = ("lipo", "ideal")
"""``[motors] model``: "lag" = first-order lag of rotor speed, "ideal" = no lag."""


class VehicleFileError(ValueError):
    """A vehicle file that cannot be used; the message names file, section and key."""


@dataclass(frozen=True, slots=True)
class Airframe:
    mass_kg: float
    arm_length_m: float
    ixx_kgm2: float
    iyy_kgm2: float
    izz_kgm2: float
    thrust_coeff_b: float
    drag_coeff_d: float
    rotor_inertia_kgm2: float
    gravity_mss: float
    kx: float
    ky: float
    kz: float
    kphi: float
    ktheta: float
    kpsi: float

    @property
    def hover_omega_rads(self) -> float:
        """Rotor speed at which four rotors carry the weight: m·g = 4·b·Ω² (SPEC §3)."""
        return math.sqrt(self.mass_kg * self.gravity_mss / (4.0 * self.thrust_coeff_b))


@dataclass(frozen=True, slots=True)
class MotorSpec:
    model: str
    time_constant_s: float
    omega_min_rads: float
    omega_max_rads: float


@dataclass(frozen=True, slots=True)
class GroundSpec:
    crash_speed_ms: float
    crash_tilt_rad: float


SENSOR_MODELS = ("perfect", "noisy", "feedback-noise")
"""How a vehicle's sensing is flown (``SimConfig.sensors``, ``--sensors``, a sweep's
``sensors``): the true state; the sensor models and the estimator; the true state plus the
``fb_*`` noise of :class:`SensorSpec` (sim_plant/feedback_noise.py)."""


@dataclass(frozen=True, slots=True)
class SensorSpec:
    imu_rate_hz: float
    gyro_noise_rads: float
    gyro_bias_rads: float
    gyro_bias_walk_rads: float
    accel_noise_mss: float
    accel_bias_mss: float
    accel_bias_walk_mss: float
    baro_rate_hz: float
    baro_noise_m: float
    baro_bias_m: float
    mag_rate_hz: float
    mag_noise_gauss: float
    mag_field_ned_gauss: tuple[float, float, float]
    gps_rate_hz: float
    gps_latency_s: float
    gps_noise_m: float
    gps_noise_vert_m: float
    gps_vel_noise_ms: float
    gps_num_sats: int
    fb_pos_noise_m: float
    """``sensors="feedback-noise"`` (sim_plant/feedback_noise.py, where the defaults were
    measured): the estimate's horizontal position error [m], 1 σ."""
    fb_alt_noise_m: float
    """Its vertical position error [m], 1 σ."""
    fb_pos_tc_s: float
    """The position error's correlation time [s] (0: white)."""
    fb_vel_noise_ms: float
    """Horizontal velocity error [m/s], 1 σ."""
    fb_vz_noise_ms: float
    """Vertical velocity error [m/s], 1 σ."""
    fb_vel_tc_s: float
    """The velocity error's correlation time [s]."""
    fb_att_noise_rad: float
    """Roll, pitch and yaw error about their offsets [rad], 1 σ."""
    fb_att_tc_s: float
    """Its correlation time [s]."""
    fb_att_bias_rad: float
    """Roll and pitch offset, drawn once a flight [rad], 1 σ."""
    fb_yaw_bias_rad: float
    """Yaw offset, drawn once a flight [rad], 1 σ."""
    fb_rate_noise_rads: float
    """Euler-rate error, white [rad/s], 1 σ."""

    def noiseless(self) -> SensorSpec:
        """The same sensors with every noise and bias set to zero."""
        zero = {
            f.name: 0.0
            for f in fields(self)
            if ("noise" in f.name or "bias" in f.name)
        }
        return replace(self, **zero)


@dataclass(frozen=True, slots=True)
class BatterySpec:
    """The flight battery and its voltage/current sensor (``[battery]``, see
    mavquad.sim_plant.battery)."""

    model: str
    """"lipo": the pack drains; "ideal": a pack that cannot run out."""
    cells: int
    capacity_mah: float
    internal_resistance_ohm: float
    """Per cell [Ω]."""
    efficiency: float
    """Motor × ESC efficiency: electrical power = mechanical power / efficiency."""
    avionics_current_a: float
    sensor_rate_hz: float
    voltage_noise_v: float
    current_noise_a: float


@dataclass(frozen=True, slots=True)
class Vehicle:
    airframe: Airframe
    motors: MotorSpec
    ground: GroundSpec
    sensors: SensorSpec
    battery: BatterySpec
    source: str = field(default="default")
    faults: dict[str, float] = field(default_factory=dict)
    """The optional ``[faults]`` table: simulator parameters (SIM_*, SYS_FAILURE_EN, see
    sim_plant/faults.py) set at start, as if by ``--param``."""


@dataclass(frozen=True, slots=True)
class Limit:
    """The physically meaningful range of one numeric key: ``lo``/``hi`` bounds (None =
    unbounded), each exclusive unless ``*_incl``."""

    lo: float | None = None
    hi: float | None = None
    lo_incl: bool = False
    hi_incl: bool = True

    def check(self, v: float) -> str:
        """"" if ``v`` is inside, else what the range is."""
        lo_ok = self.lo is None or (v >= self.lo if self.lo_incl else v > self.lo)
        hi_ok = self.hi is None or (v <= self.hi if self.hi_incl else v < self.hi)
        if lo_ok and hi_ok:
            return ""
        if self.lo == 0.0 and self.hi is None:
            return "must be positive" if not self.lo_incl else "must not be negative"
        parts = []
        if self.lo is not None:
            parts.append(f"{'>=' if self.lo_incl else '>'} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"{'<=' if self.hi_incl else '<'} {self.hi:g}")
        return "must be " + " and ".join(parts)


_POS = Limit(0.0)
_NONNEG = Limit(0.0, lo_incl=True)

LIMITS: dict[str, Limit] = {
    # [airframe]: masses, lengths, inertias and coefficients are positive; drag may be 0
    "mass_kg": _POS, "arm_length_m": _POS,
    "ixx_kgm2": _POS, "iyy_kgm2": _POS, "izz_kgm2": _POS,
    "thrust_coeff_b": _POS, "drag_coeff_d": _POS, "rotor_inertia_kgm2": _NONNEG,
    "gravity_mss": _POS,
    "kx": _NONNEG, "ky": _NONNEG, "kz": _NONNEG,
    "kphi": _NONNEG, "ktheta": _NONNEG, "kpsi": _NONNEG,
    # [motors]
    "time_constant_s": _NONNEG, "omega_min_rads": _NONNEG, "omega_max_rads": _POS,
    # [ground]
    "crash_speed_ms": _POS, "crash_tilt_rad": Limit(0.0, math.pi),
    # [sensors]: rates positive, noise and biases not negative
    "imu_rate_hz": _POS, "baro_rate_hz": _POS, "mag_rate_hz": _POS, "gps_rate_hz": _POS,
    "gps_latency_s": Limit(0.0, 2.0, lo_incl=True),
    "gps_num_sats": Limit(0.0, 255.0, lo_incl=True),
    "fb_pos_tc_s": Limit(0.0, 100.0, lo_incl=True), "fb_vel_tc_s": Limit(0.0, 100.0, lo_incl=True),
    "fb_att_tc_s": Limit(0.0, 100.0, lo_incl=True),
    # [battery]
    "cells": Limit(0.0, 14.0), "capacity_mah": _POS, "internal_resistance_ohm": _NONNEG,
    "efficiency": Limit(0.0, 1.0), "avionics_current_a": _NONNEG, "sensor_rate_hz": _POS,
}
"""Range of every numeric key; keys not listed (noise, bias) must not be negative."""


def _check_value(section: str, key: str, value: Any, where: str) -> Any:
    """The value of one key, checked (and converted to float where a number belongs)."""
    at = f"{where}[{section}] {key}"
    if key == "model":
        models = BATTERY_MODELS if section == "battery" else MOTOR_MODELS
        if not isinstance(value, str) or value not in models:
            raise VehicleFileError(f"{at}: must be one of {', '.join(map(repr, models))}"
                                   f", got {value!r}")
        return value
    if key == "mag_field_ned_gauss":
        if (not isinstance(value, list) or len(value) != 3
                or not all(_is_number(v) for v in value)):
            raise VehicleFileError(f"{at}: must be 3 numbers [north, east, down] in gauss, "
                                   f"got {value!r}")
        vec = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in vec) or not any(vec):
            raise VehicleFileError(f"{at}: must be a finite, non-zero field, got {value!r}")
        return vec
    if key in ("gps_num_sats", "cells"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise VehicleFileError(f"{at}: must be a whole number, got {value!r}")
    elif not _is_number(value):
        raise VehicleFileError(f"{at}: must be a number, got {value!r}")
    if not math.isfinite(value):
        raise VehicleFileError(f"{at}: must be finite, got {value!r}")
    why = LIMITS.get(key, _NONNEG).check(float(value))
    if why:
        raise VehicleFileError(f"{at}: {why}, got {value!r}")
    return value if key in ("gps_num_sats", "cells") else float(value)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _suggest(word: str, choices: list[str]) -> str:
    close = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


def _build(cls: type, table: dict[str, Any], section: str, where: str) -> Any:
    names = [f.name for f in fields(cls)]
    for key in table:
        if key not in names:
            raise VehicleFileError(f"{where}[{section}] {key}: unknown key"
                                   f"{_suggest(key, names)}")
    missing = [n for n in names if n not in table]
    if missing:  # only the default file can miss keys: a user file overrides a subset
        raise VehicleFileError(f"{where}[{section}]: missing keys {missing}")
    values = {k: _check_value(section, k, v, where) for k, v in table.items()}
    return cls(**values)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise VehicleFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise VehicleFileError(f"{path}: is a directory, not a vehicle file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise VehicleFileError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})"
                               ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise VehicleFileError(f"{path}: not valid TOML: {exc}") from None


def load_vehicle(path: Path | None = None) -> Vehicle:
    """Load the default vehicle, then override it with ``path`` if given.

    Raises :class:`VehicleFileError` (a ValueError) for a file that cannot be read or
    parsed, an unknown section or key, or a value of the wrong type or out of range."""
    data = tomllib.loads(DEFAULT_VEHICLE_FILE.read_text())
    where = ""
    if path is not None:
        where = f"{path}: "
        user = _read_toml(Path(path))
        for section, table in user.items():
            if section not in data:
                raise VehicleFileError(f"{path}: [{section}]: unknown section"
                                       f"{_suggest(section, list(data))}; sections are "
                                       f"{', '.join(f'[{s}]' for s in data)}")
            if not isinstance(table, dict):
                raise VehicleFileError(f"{path}: {section}: must be a [{section}] table, "
                                       f"got {table!r}")
            data[section].update(table)
    vehicle = Vehicle(
        airframe=_build(Airframe, data["airframe"], "airframe", where),
        motors=_build(MotorSpec, data["motors"], "motors", where),
        ground=_build(GroundSpec, data["ground"], "ground", where),
        sensors=_build(SensorSpec, data["sensors"], "sensors", where),
        battery=_build(BatterySpec, data["battery"], "battery", where),
        source=str(path) if path else "default",
        faults=_faults(data.get("faults", {}), where),
    )
    m = vehicle.motors
    if not m.omega_min_rads < m.omega_max_rads:
        raise VehicleFileError(f"{where}[motors] omega_min_rads: must be below omega_max_rads "
                               f"({m.omega_max_rads:g}), got {m.omega_min_rads:g}")
    if m.model == "lag" and m.time_constant_s <= 0.0:
        raise VehicleFileError(f"{where}[motors] time_constant_s: must be positive for the "
                               f"'lag' model (use model = \"ideal\" for no lag), "
                               f"got {m.time_constant_s:g}")
    return vehicle


def _faults(table: dict[str, Any], where: str = "") -> dict[str, float]:
    """The ``[faults]`` table: known simulator parameter names with numeric values (their
    ranges are checked when the parameter store takes them)."""
    from mavquad.sim_plant.faults import SIM_PARAM_NAMES

    out: dict[str, float] = {}
    for name, value in table.items():
        if name not in SIM_PARAM_NAMES:
            raise VehicleFileError(f"{where}[faults] {name}: unknown key"
                                   f"{_suggest(name, sorted(SIM_PARAM_NAMES))}; known: "
                                   f"{', '.join(sorted(SIM_PARAM_NAMES))}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise VehicleFileError(f"{where}[faults] {name}: must be a number, got {value!r}")
        out[name] = float(value)
    return out
