"""The data passed between the stages of the flight loop, declared once.

Frames (SPEC §2): the earth frame is NWU (x north, y west, z up) and the body frame is
FLU (x forward, y left, z up), as in the thesis. Euler angles are roll φ, pitch ϑ, yaw ψ
with C = Rz(ψ)·Ry(ϑ)·Rx(φ) (thesis eq. 2.4): positive ϑ tilts the thrust forward (nose
down) and accelerates +x; positive φ rolls right side down and accelerates −y. MAVLink's
NED/FRD appear only in ``mavquad.mavlink_bridge.frames``.

Every field carries its frame and unit in its name: ``_m`` metres, ``_ms`` m/s, ``_mss``
m/s², ``_rad`` radians, ``_rads`` rad/s, ``_n`` newtons, ``_nm`` newton-metres, ``_s``
seconds, ``_pa`` pascals, ``_gauss`` gauss. Vectors are plain tuples (fast to build in
the 400 Hz loop).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]

ZERO3: Vec3 = (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- sensors


@dataclass(slots=True)
class ImuSample:
    """One gyro + accelerometer sample, body FLU."""

    t_s: float
    gyro_flu_rads: Vec3
    """Body angular rate (p, q, r) about forward, left, up [rad/s]."""
    accel_flu_mss: Vec3
    """Specific force (what an accelerometer reads; at rest (0, 0, +g)) [m/s²]."""


@dataclass(slots=True)
class BaroSample:
    t_s: float
    pressure_pa: float
    temperature_c: float
    alt_m: float
    """Pressure altitude above the home point [m] (ISA, computed by the sensor model)."""


@dataclass(slots=True)
class MagSample:
    t_s: float
    field_flu_gauss: Vec3
    """Earth magnetic field seen in body FLU [gauss]."""


@dataclass(slots=True)
class GpsSample:
    t_s: float
    """Time the fix was measured [s]; it reaches the flight controller ``gps_latency_s``
    later (the estimator corrects its state at this time)."""
    pos_nwu_m: Vec3
    """Position relative to home, NWU [m]."""
    vel_nwu_ms: Vec3
    fix_type: int
    """MAVLink GPS_FIX_TYPE (3 = 3D fix)."""
    num_sats: int
    eph_m: float
    epv_m: float


@dataclass(slots=True)
class BatterySample:
    """One reading of the power module (what an autopilot's voltage/current sensor gives)."""

    t_s: float
    voltage_v: float
    """Pack voltage at the terminals, under load [V]."""
    current_a: float
    """Current drawn from the pack [A]."""


@dataclass(slots=True)
class TruthSample:
    """The plant's true state, given to the flight controller only by the "perfect
    sensing" sensor model (for reproducing the thesis)."""

    t_s: float
    pos_nwu_m: Vec3
    vel_nwu_ms: Vec3
    euler_rad: Vec3
    euler_rate_rads: Vec3


@dataclass(slots=True)
class SensorFrame:
    """Everything the sensors produced during one flight-loop tick. A field is None when
    that sensor produced no new sample this tick (each sensor runs at its own rate)."""

    t_s: float
    imu: ImuSample | None = None
    baro: BaroSample | None = None
    mag: MagSample | None = None
    gps: GpsSample | None = None
    truth: TruthSample | None = None
    battery: BatterySample | None = None


# --------------------------------------------------------------------------- estimate


@dataclass(slots=True)
class StateEstimate:
    """What the flight controller believes: the thesis state X of eq. 2.53, NWU/FLU."""

    t_s: float = 0.0
    pos_nwu_m: Vec3 = ZERO3
    vel_nwu_ms: Vec3 = ZERO3
    euler_rad: Vec3 = ZERO3
    """(φ, ϑ, ψ) [rad], ψ wrapped to (−π, π]."""
    euler_rate_rads: Vec3 = ZERO3
    """(φ̇, ϑ̇, ψ̇) [rad/s] — the thesis's rotational state."""
    body_rate_flu_rads: Vec3 = ZERO3
    accel_nwu_mss: Vec3 = ZERO3
    """Kinematic acceleration in the earth frame (gravity removed) [m/s²]."""
    attitude_ok: bool = False
    altitude_ok: bool = False
    position_ok: bool = False


# --------------------------------------------------------------------------- references


class XyMode(IntEnum):
    """How the horizontal axes are commanded."""

    ATTITUDE = 0
    """φd, ϑd given directly (STABILIZE, ALT_HOLD, attitude targets)."""
    POSITION = 1
    """x, y position (+ velocity/acceleration feed-forward) → ux, uy → φd, ϑd."""
    RATE = 2
    """Body rates given directly (``Reference.body_rate_flu_rads``: GUIDED rate targets,
    ACRO), flown by the body-rate loop (flightcore/controllers/rate.py); roll_rad,
    pitch_rad and yaw_rad then carry the present attitude."""


class ZMode(IntEnum):
    THRUST = 0
    """U1 given directly [N]."""
    POSITION = 1
    """z position (+ velocity/acceleration feed-forward) → U1."""


@dataclass(slots=True)
class Reference:
    """What the flight mode asks of the controller this tick (desired trajectory and its
    derivatives, the x_d, ẋ_d, ẍ_d of the thesis's laws)."""

    xy_mode: XyMode = XyMode.ATTITUDE
    z_mode: ZMode = ZMode.THRUST
    pos_nwu_m: Vec3 = ZERO3
    vel_nwu_ms: Vec3 = ZERO3
    acc_nwu_mss: Vec3 = ZERO3
    roll_rad: float = 0.0
    """φd when xy_mode is ATTITUDE (else computed from ux, uy)."""
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rads: float = 0.0
    thrust_n: float = 0.0
    """U1 when z_mode is THRUST."""
    body_rate_flu_rads: Vec3 = ZERO3
    """Desired body rates (p, q, r) FLU when xy_mode is RATE [rad/s]."""
    # feed-forward of a shaped attitude setpoint (flightcore/step_shaping.py; 0 otherwise):
    # the desired Euler-angle rates and accelerations the attitude laws track
    roll_rate_rads: float = 0.0
    """φ̇d [rad/s] (the attitude laws add it to their rate reference)."""
    pitch_rate_rads: float = 0.0
    """ϑ̇d [rad/s]."""
    roll_acc_rads2: float = 0.0
    """φ̈d [rad/s²] (the attitude laws' acceleration feed-forward)."""
    pitch_acc_rads2: float = 0.0
    """ϑ̈d [rad/s²]."""
    yaw_acc_rads2: float = 0.0
    """ψ̈d [rad/s²]."""


@dataclass(slots=True)
class ControlEffort:
    """The four virtual inputs of eq. 2.52: total thrust and the three body torques'
    force equivalents (U2, U3 are forces at arm length l; U4 is a torque)."""

    u1_n: float
    u2_n: float
    u3_n: float
    u4_nm: float
    roll_sp_rad: float = 0.0
    """The attitude setpoint the controller tracked this tick (for telemetry)."""
    pitch_sp_rad: float = 0.0
    yaw_sp_rad: float = 0.0


@dataclass(slots=True)
class MixerOutput:
    """Rotor speed commands M1..M4 ('+' frame: front, right, rear, left) and what the
    mixer had to give up to stay inside [Ω_min, Ω_max]."""

    omega_cmd_rads: Vec4
    saturated: bool = False
    limit_yaw: bool = False
    limit_thrust_upper: bool = False
    limit_thrust_lower: bool = False
    limit_rp: bool = False


@dataclass(frozen=True, slots=True)
class CommandResult:
    """What a command to the flight controller came to: done (``ok``), or refused with the
    ``reason``; ``in_progress`` for one that has started and finishes later (a take-off)."""

    ok: bool
    reason: str = ""
    in_progress: bool = False


OK = CommandResult(True)
"""The result of a command that was done."""


@dataclass(slots=True)
class StatusEvent:
    """A message for the pilot (becomes STATUSTEXT on the wire)."""

    severity: int
    """MAV_SEVERITY: 0 emergency … 3 error, 4 warning, 5 notice, 6 info, 7 debug."""
    text: str


@dataclass(slots=True)
class Telemetry:
    """The flight controller's snapshot for the outside world, built on request."""

    t_s: float
    armed: bool
    mode: str
    mode_number: int
    landed: bool
    estimate: StateEstimate
    reference: Reference
    effort: ControlEffort
    mixer: MixerOutput
    controller: str
    home_nwu_m: Vec3
    imu: ImuSample | None
    baro: BaroSample | None
    gps: GpsSample | None
    mag: MagSample | None
    saturation_fraction: float
    """Share of ticks since arming in which the mixer saturated."""
    loop_overruns: int
    failsafe_reason: str
    mission_seq: int
    taking_off: bool = False
    prearm_failure: str = ""
    """Why arming would be refused now ("" when it would not, or when armed)."""
    sensors_healthy: dict[str, bool] = field(default_factory=dict)
    battery: BatteryStatus | None = None
    """The flight controller's battery monitor (None before its first reading)."""


@dataclass(slots=True)
class BatteryStatus:
    """What the flight controller's battery monitor knows (mavquad.flightcore.battery)."""

    voltage_v: float
    current_a: float
    consumed_mah: float
    """Counted from the measured current since boot [mAh]."""
    remaining_pct: int
    """100·(1 − consumed/BATT_CAPACITY), clamped to [0, 100]; −1 when BATT_CAPACITY is 0."""
    time_remaining_s: int
    """Remaining capacity over the (filtered) present current [s]; 0 when unknown."""
    failsafe: int
    """0 none, 1 low, 2 critical (latched until reboot, as ArduPilot's)."""
