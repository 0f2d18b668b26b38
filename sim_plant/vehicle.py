"""The vehicle description: Table 2.1 of the thesis plus the parameters it does not give.

Loaded from TOML (``default_vehicle.toml`` beside this file holds the documented
defaults); a user file overrides any subset of keys.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

DEFAULT_VEHICLE_FILE = Path(__file__).with_name("default_vehicle.toml")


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
    """The flight battery and its voltage/current sensor (``[battery]``, see sim_plant.battery)."""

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


def _build(cls: type, table: dict[str, Any], section: str) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = set(table) - names
    if unknown:
        raise ValueError(f"[{section}]: unknown keys {sorted(unknown)}")
    missing = names - set(table)
    if missing:
        raise ValueError(f"[{section}]: missing keys {sorted(missing)}")
    values = dict(table)
    if "mag_field_ned_gauss" in values:
        values["mag_field_ned_gauss"] = tuple(float(v) for v in values["mag_field_ned_gauss"])
    return cls(**values)


def load_vehicle(path: Path | None = None) -> Vehicle:
    """Load the default vehicle, then override it with ``path`` if given."""
    data = tomllib.loads(DEFAULT_VEHICLE_FILE.read_text())
    if path is not None:
        user = tomllib.loads(Path(path).read_text())
        for section, table in user.items():
            if section not in data or not isinstance(table, dict):
                raise ValueError(f"{path}: unknown section [{section}]")
            data[section].update(table)
    return Vehicle(
        airframe=_build(Airframe, data["airframe"], "airframe"),
        motors=_build(MotorSpec, data["motors"], "motors"),
        ground=_build(GroundSpec, data["ground"], "ground"),
        sensors=_build(SensorSpec, data["sensors"], "sensors"),
        battery=_build(BatterySpec, data["battery"], "battery"),
        source=str(path) if path else "default",
    )
