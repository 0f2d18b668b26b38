"""The flight controller: one fixed-rate tick, read top to bottom (see :meth:`tick`).

    sensors → estimator → flight mode → controller → mixer → supervisor → motors

It never reads the plant: it receives a :class:`SensorFrame` per tick and commands (from
the bridge, a CLI or a test) between ticks, and returns rotor speed commands and, on
request, a :class:`Telemetry` snapshot. Commands and parameter changes made between two
ticks take effect at the top of the next one. All time comes from the frames' stamps.

The class holds one vehicle's flight state and runs the tick; its parts live apart, as
ArduPilot keeps AP_Arming, the land detector, events and AC_Fence apart:

- ``arming.py``: the pre-arm checks, arming and disarming;
- ``land_detector.py``: landed or flying, and the auto-disarm;
- ``supervisor.py``: the last word before the motors;
- ``events.py``: what a battery or fence failsafe does;
- ``failsafe.py``: the radio, ground-station and crash failsafes' checks, the envelope;
- ``guided.py``: GUIDED's targets and the commands that set them;
- ``fence.py``, ``battery.py``, ``ekf_check.py``: the fence, the battery monitor and the
  EKF check;
- ``modes.py``: the flight modes, which read and set this class's state.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from mavquad.flightcore import arming, events, guided
from mavquad.flightcore import controllers as _controllers  # noqa: F401  (registers controllers)
from mavquad.flightcore import fence as _fence
from mavquad.flightcore.arming import SKIPCHK_MASK
from mavquad.flightcore.battery import BatteryMonitor, battery_param_defs
from mavquad.flightcore.controllers.base import (
    REGISTRY,
    Controller,
    ControllerInputs,
    PlantModel,
    PluginError,
    reserve_param_names,
)
from mavquad.flightcore.controllers.rate import RateLoop, rate_param_defs
from mavquad.flightcore.ekf_check import EkfCheck, ekf_param_defs
from mavquad.flightcore.estimator import Estimator
from mavquad.flightcore.failsafe import (
    CHECK_RATE_HZ,
    SUP_RATE_FLOOR_RADS,
    SUP_TILT_MARGIN_RAD,
    Failsafes,
    failsafe_param_defs,
)
from mavquad.flightcore.guided import GuidedState
from mavquad.flightcore.land_detector import LandDetector
from mavquad.flightcore.laws.guidance import advance_yaw
from mavquad.flightcore.mission import MissionItem, validate_mission
from mavquad.flightcore.mixer import Mixer
from mavquad.flightcore.modes import MODE_BY_NUMBER, MODES, Mode, ScriptMode, Shaper
from mavquad.flightcore.params import ParamDef, ParamStore
from mavquad.flightcore.setup_params import setup_param_defs
from mavquad.flightcore.step_shaping import StepShaper, shaping_param_defs
from mavquad.flightcore.supervisor import supervise
from mavquad.flightcore.types import (
    OK,
    BaroSample,
    BatterySample,
    CommandResult,
    ControlEffort,
    GpsSample,
    ImuSample,
    MagSample,
    MixerOutput,
    Reference,
    SensorFrame,
    StateEstimate,
    StatusEvent,
    Telemetry,
    Vec3,
    Vec4,
    XyMode,
    ZMode,
)

PRESETS = ("tuned", "thesis")
_RATE = XyMode.RATE  # (a module constant: read every tick)



def ctrl_type_def() -> ParamDef:
    """CTRL_TYPE from the registry: its range spans the registered numbers (a number in
    between with no controller is refused when set), its description lists them."""
    classes = sorted(REGISTRY.values(), key=lambda c: c.number)
    numbers = [c.number for c in classes]
    listing = ", ".join(f"{c.number} {c.title or c.name}" for c in classes)
    return ParamDef("CTRL_TYPE", 0 if 0 in numbers else numbers[0], numbers[0], numbers[-1],
                    "", f"Active controller: {listing}", is_int=True)


def flight_param_defs() -> list[ParamDef]:
    """The flight core's own parameters (ArduCopter names where one exists, SI units)."""
    return [
        ctrl_type_def(),
        ParamDef("CTRL_PRESET", 0, 0, 1, "",
                 "Gain preset written to all gains when set: 0 tuned, 1 thesis", is_int=True),
        # ArduCopter 4.7's names, units and ranges (AC_AttitudeControl.cpp, AC_WPNav.cpp,
        # ArduCopter/Parameters.cpp, mode_land.cpp, AP_Arming.cpp; QGroundControl's
        # ArduCopterFirmwarePlugin.cc maps them to the pre-4.7 names). Files of earlier
        # mavquad releases (ANGLE_MAX in rad, WPNAV_*, ...): flightcore/renames.py.
        ParamDef("ATC_ANGLE_MAX", 35.0, 10.0, 80.0, "deg",
                 "Maximum lean angle in all flight modes"),
        ParamDef("WP_SPD", 5.0, 0.1, 20.0, "m/s",
                 "Waypoint horizontal speed target in AUTO/GUIDED/RTL"),
        ParamDef("WP_SPD_UP", 2.5, 0.1, 10.0, "m/s",
                 "Waypoint climb speed target in AUTO/GUIDED/RTL"),
        ParamDef("WP_SPD_DN", 1.5, 0.1, 5.0, "m/s",
                 "Waypoint descent speed target in AUTO/GUIDED/RTL"),
        ParamDef("WP_ACC", 2.5, 0.5, 5.0, "m/s^2",
                 "Waypoint horizontal acceleration"),
        ParamDef("WP_RADIUS_M", 1.0, 0.05, 10.0, "m",
                 "Waypoint radius: within it the waypoint is reached"),
        ParamDef("LAND_SPD_MS", 0.5, 0.3, 2.0, "m/s",
                 "Descent speed of the final stage of landing"),
        ParamDef("LAND_SPD_HIGH_MS", 1.5, 0.0, 5.0, "m/s",
                 "Descent speed of landing above LAND_ALT_LOW_M (0 = WP_SPD_DN)"),
        ParamDef("LAND_ALT_LOW_M", 5.0, 1.0, 100.0, "m",
                 "Height below which landing slows to LAND_SPD_MS"),
        ParamDef("RTL_ALT_M", 15.0, 1.0, 300.0, "m",
                 "Return altitude above home"),
        ParamDef("PILOT_SPD_UP", 2.5, 0.5, 5.0, "m/s",
                 "Pilot maximum climb rate (full stick)"),
        ParamDef("PILOT_SPD_DN", 1.5, 0.0, 5.0, "m/s",
                 "Pilot maximum descent rate (zero stick; 0 = PILOT_SPD_UP)"),
        ParamDef("PILOT_Y_RATE", 90.0, 1.0, 360.0, "deg/s",
                 "Pilot controlled yaw rate at full stick"),
        ParamDef("LOIT_SPEED_MS", 5.0, 0.2, 35.0, "m/s",
                 "Loiter horizontal maximum speed (full stick)"),
        ParamDef("MOT_SPIN_ARM", 0.1, 0.0, 0.2, "", "Rotor speed when armed on the ground, "
                 "share of Ω_max"),
        ParamDef("DISARM_DELAY", 10.0, 0.0, 127.0, "s",
                 "Disarm after this long landed with throttle low (0 = never)"),
        ParamDef("GUID_TIMEOUT", 3.0, 0.1, 5.0, "s",
                 "Velocity/attitude setpoint stream timeout: then hold position"),
        *guided_acro_param_defs(),
        ParamDef("ARMING_SKIPCHK", 0, -1, SKIPCHK_MASK, "",
                 "Pre-arm checks to skip (bitmask): 0 none, -1 all (the fence's too); "
                 "2 barometer, 8 GPS lock, 16 INS/AHRS, 64 RC, 256 battery", is_int=True),
        ParamDef("SUP_TILT_MAX", 1.4, 0.5, 3.2, "rad",
                 "Supervisor: tilt beyond this in flight stops the motors"),
        ParamDef("SUP_RATE_MAX", 20.0, 1.0, 100.0, "rad/s",
                 "Supervisor: body rate beyond this stops the motors"),
        # geofence and rally points (AC_Fence.cpp, AP_Rally.cpp: names, defaults, units)
        ParamDef("FENCE_ENABLE", 0, 0, 1, "", "Geofence: 0 off, 1 on", is_int=True),
        ParamDef("FENCE_TYPE", 7, 0, 7, "", "Fence types bitmask: 1 max altitude, 2 circle "
                 "around home, 4 uploaded inclusion/exclusion polygons and circles",
                 is_int=True),
        ParamDef("FENCE_ACTION", 1, 0, 5, "", "On breach: 0 report only, 1 RTL or land, "
                 "2 always land, 3 SmartRTL or RTL or land, 4 brake or land, "
                 "5 SmartRTL or land (no SmartRTL here: its fallback)", is_int=True),
        ParamDef("FENCE_ALT_MAX", 100.0, 10.0, 1000.0, "m",
                 "Fence maximum altitude above home"),
        ParamDef("FENCE_RADIUS", 300.0, 30.0, 10000.0, "m",
                 "Circle fence radius around home"),
        ParamDef("FENCE_MARGIN", 2.0, 1.0, 10.0, "m",
                 "Distance to keep from the fence (margin warnings, pre-arm checks)"),
        ParamDef("RALLY_LIMIT_KM", 0.3, 0.0, 1000.0, "km", "Rally points farther than "
                 "this are ignored when home is closer (0 = no limit)"),
        ParamDef("RALLY_INCL_HOME", 1, 0, 1, "", "RTL may choose home as well as the "
                 "rally points (the nearest wins)", is_int=True),
        *ekf_param_defs(),
        *failsafe_param_defs(),
        *battery_param_defs(),
        *rate_param_defs(),
        *shaping_param_defs(),
        *setup_param_defs(),
    ]



def guided_acro_param_defs() -> list[ParamDef]:
    """GUID_OPTIONS and the ACRO parameters: ArduCopter 4.7's names, units, ranges and
    defaults (ArduCopter/Parameters.cpp, config.h)."""
    return [
        ParamDef("GUID_OPTIONS", 0, 0, 255, "",
                 "Guided options bitmask; used here: 8 SetAttitudeTarget interprets thrust "
                 "as thrust (else as climb rate: 0.5 holds altitude)", is_int=True),
        ParamDef("ACRO_RP_RATE", 360.0, 1.0, 1080.0, "deg/s",
                 "Acro roll and pitch rate at full stick"),
        ParamDef("ACRO_RP_EXPO", 0.3, -0.5, 0.95, "",
                 "Acro roll/pitch expo (faster rotation at the stick's edges)"),
        ParamDef("ACRO_Y_RATE", 202.5, 1.0, 360.0, "deg/s", "Acro yaw rate at full stick"),
        ParamDef("ACRO_Y_EXPO", 0.0, -1.0, 0.95, "", "Acro yaw expo"),
        ParamDef("ACRO_THR_MID", 0.0, 0.0, 1.0, "",
                 "Acro mid-stick throttle output (0: the hover throttle)"),
    ]


reserve_param_names(d.name for d in flight_param_defs())

_DERIVED_FROM = frozenset({"ATC_ANGLE_MAX", "PILOT_Y_RATE", "PILOT_SPD_DN", "PILOT_SPD_UP",
                           "LAND_SPD_HIGH_MS", "WP_SPD_DN"})
"""Parameters that :meth:`FlightController._derive` converts."""


def all_param_defs() -> list[ParamDef]:
    """The flight core's parameters, then every registered controller's."""
    defs = flight_param_defs()
    seen = {d.name: "the flight core" for d in defs}
    for cls in REGISTRY.values():
        for d in cls.param_defs():
            if d.name in seen:  # (a controller registered before this module loaded)
                raise PluginError(f"controller {cls.name!r}: parameter {d.name} is already "
                                  f"declared by {seen[d.name]}")
            seen[d.name] = repr(cls.name)
            defs.append(d)
    return defs


@dataclass(slots=True)
class Sticks:
    """Pilot input, normalised: roll/pitch/yaw in [−1, 1] (right, forward, clockwise
    positive), throttle in [0, 1]. ``present`` is False until an RC source has spoken."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    throttle: float = 0.5
    present: bool = False
    stamp_s: float = -1e9

    def climb_rate(self, up: float, down: float, deadband: float = 0.1) -> float:
        """ArduCopter's ALT_HOLD throttle: mid stick holds, above climbs, below sinks."""
        if not self.present:
            return 0.0
        t = self.throttle - 0.5
        if abs(t) <= deadband:
            return 0.0
        scale = (abs(t) - deadband) / (0.5 - deadband)
        return scale * up if t > 0 else -scale * down


@dataclass(slots=True)
class _Stats:
    ticks_airborne: int = 0
    ticks_saturated: int = 0
    overruns: int = 0
    events: deque[StatusEvent] = field(default_factory=lambda: deque(maxlen=64))
    reached: deque[int] = field(default_factory=lambda: deque(maxlen=64))


class FlightController:
    """The flight core. Construct, then call :meth:`tick` at the loop rate."""

    def __init__(
        self,
        model: PlantModel,
        params: ParamStore,
        estimator: Estimator,
        loop_rate_hz: float = 400.0,
        omega_min_rads: float = 0.0,
    ) -> None:
        self._boot_args = (model, params, loop_rate_hz, omega_min_rads)
        self.model = model
        self.params = params
        self.estimator = estimator
        self.dt_s = 1.0 / loop_rate_hz
        self.mixer = Mixer(model.b, model.d, omega_min_rads, model.omega_max_rads)
        self.controllers: dict[int, Controller] = {
            cls.number: cls(model, params) for cls in REGISTRY.values()
        }
        self.rate_loop = RateLoop(model.l, params)
        """The body-rate loop (GUIDED rate targets, ACRO): flightcore/controllers/rate.py."""
        self._rate_active = False
        self.step_shaper = StepShaper(params)
        """Setpoint steps → time-optimal trajectories (flightcore/step_shaping.py)."""
        # which controllers read each gain (configured again when it changes)
        self._gain_owners: dict[str, list[Controller | RateLoop | StepShaper]] = {}
        for c in (*self.controllers.values(), self.rate_loop, self.step_shaper):
            for d in c.param_defs():
                self._gain_owners.setdefault(d.name, []).append(c)
        self.stats = _Stats()
        self.controller = self._controller_of(params["CTRL_TYPE"])
        self._param_cache: dict[str, float] = params.values()
        self._derive()
        params.subscribe(self._on_param)

        self.t_s = 0.0
        self.armed = False
        self.landed = True
        self.failsafe_reason = ""
        self.est = StateEstimate()
        self.last_imu: ImuSample | None = None
        self.last_baro: BaroSample | None = None
        self.last_gps: GpsSample | None = None
        self.last_mag: MagSample | None = None
        self.sticks = Sticks()
        self.guided = GuidedState()
        self.shaper = Shaper()
        self.pilot_yaw_rad = 0.0
        self.home_nwu_m: Vec3 = (0.0, 0.0, 0.0)
        """Home, local NWU [m]: RTL's target and the zero of every relative altitude
        (take-off, RTL_ALT_M, LAND_ALT_LOW_M, relative-altitude missions and setpoints)."""
        self.home_locked = False
        """Home was set by a ground station (DO_SET_HOME): arming leaves it where it is,
        as ArduCopter's locked home."""
        self.speed_xy = params["WP_SPD"]
        self.mission_items: list[MissionItem] = []
        self.mission_current = 0
        self.fence = _fence.Fence()
        self.rally_points_nwu_m: list[Vec3] = []
        """Rally points, local NWU [m] (z above the local origin)."""
        self.fence_next_s = 0.0
        """When the fence is checked next [s] (``events.fence_check``)."""
        self.fence_acting = False
        """True while the fence's action changes the mode."""
        self.reference = Reference()
        self.effort = ControlEffort(0.0, 0.0, 0.0, 0.0)
        self.mix = MixerOutput((0.0, 0.0, 0.0, 0.0))
        self._inputs = ControllerInputs(self.dt_s, 0.0, 0.0, False)
        self.omega_cmd: Vec4 = (0.0, 0.0, 0.0, 0.0)
        self.land_detector = LandDetector()
        """ArduCopter's land detector (flightcore/land_detector.py)."""
        self.ekf_check = EkfCheck()
        """ArduCopter's EKF failsafe (flightcore/ekf_check.py)."""
        self.fault_injector: Callable[[float, float, float], tuple[int, str]] | None = None
        """Set by a simulator that can inject faults: MAV_CMD_INJECT_FAILURE's
        (unit, type, instance) → (MAV_RESULT, text); None = the command is unsupported."""
        self.battery = BatteryMonitor()
        """What the flight core knows of the pack: the power module's readings only."""
        self.mode: Mode = MODES["STABILIZE"]()
        self.mode.enter(self)
        # failsafes (flightcore/failsafe.py), checked at CHECK_RATE_HZ
        self.failsafes = Failsafes()
        self.wall_clock: Callable[[], float] = lambda: self.t_s
        """Wall-clock seconds (any epoch), injected by the owner; ground stations and
        pilots live in it. Without one, simulated time stands in for it."""
        self._fs_every = max(1, round(loop_rate_hz / CHECK_RATE_HZ))
        self._fs_countdown = self._fs_every
        params.add_validator(self._cross_check)

    # ================================================================== the loop
    def tick(self, frame: SensorFrame) -> Vec4:
        """One iteration of the flight loop; returns rotor speed commands M1..M4 [rad/s]."""
        self.t_s = frame.t_s
        self._keep_samples(frame)
        if frame.battery is not None:                                      # (~10 Hz)
            self.battery_reading(frame.battery)
        est = self.estimator.update(frame, self.dt_s)                      # 1 estimator
        self.est = est
        ref = self.mode.run(self, est, self.dt_s)                          # 2 flight mode
        if self.step_shaper.enabled:                                       #   step shaping
            ref = self.step_shaper.shape(ref, self.t_s, self.dt_s, self.armed)
        w = self.omega_cmd
        inputs = self._inputs
        inputs.omega_bar_rads = w[0] + w[2] - w[1] - w[3]
        inputs.max_tilt_rad = self.angle_max_rad
        inputs.limited = self.mix.saturated and not self.landed
        effort = self.controller.update(est, ref, inputs)                  # 3 controller
        if ref.xy_mode == _RATE:
            effort = self._rate_effort(est, ref, effort.u1_n)
        elif self._rate_active:
            self._rate_active = False
            self.controller.reset()  # (its attitude loops idled meanwhile)
        if self.landed and ref.z_mode == ZMode.THRUST and ref.thrust_n <= self.idle_thrust_n:
            # on the ground at idle: no attitude authority and no integrator wind-up, as
            # ArduCopter's ground idle (tilting against the ground would only wind up)
            effort = ControlEffort(ref.thrust_n, 0.0, 0.0, 0.0, 0.0, 0.0, ref.yaw_rad)
            self.controller.reset()
            self.rate_loop.reset()
        mix = self.mixer.mix(effort)                                       # 4 mixer
        self.omega_cmd = self._supervise(est, effort, mix)                 # 5 supervisor
        self.reference, self.effort, self.mix = ref, effort, mix
        self.land_detector.update(self, est, effort)                       # 6 housekeeping
        self.checks(est)                                                   # 7 checks
        return self.omega_cmd

    def checks(self, est: StateEstimate) -> None:
        """The tick's last stage, after the motor commands are set: the fence check (at
        its interval), the EKF check (10 Hz), the failsafes (CHECK_RATE_HZ). What they
        decide acts from the next tick on (the vehicle core runs them after its last
        coasted tick, ``flightcore/coast.py``)."""
        if self.t_s >= self.fence_next_s:
            events.fence_check(self)
        self.ekf_check.update(self, est)
        self._fs_countdown -= 1
        if self._fs_countdown <= 0:
            self._fs_countdown = self._fs_every
            self.failsafes.check(self, self._fs_every * self.dt_s)

    def _rate_effort(self, est: StateEstimate, ref: Reference, u1_n: float) -> ControlEffort:
        """Body-rate control (XyMode.RATE): U1 from the active controller (its z loop, or
        the reference's thrust), U2..U4 from the rate loop."""
        if not self._rate_active:
            self._rate_active = True
            self.rate_loop.reset()
        u2, u3, u4 = self.rate_loop.update(est.body_rate_flu_rads, ref.body_rate_flu_rads,
                                           self.dt_s, self._inputs.limited)
        return ControlEffort(u1_n, u2, u3, u4, ref.roll_rad, ref.pitch_rad, ref.yaw_rad)

    def _keep_samples(self, frame: SensorFrame) -> None:
        """Remember the latest sample of each sensor (they run at their own rates)."""
        if frame.imu is not None:
            self.last_imu = frame.imu
        if frame.baro is not None:
            self.last_baro = frame.baro
        if frame.gps is not None:
            self.last_gps = frame.gps
        if frame.mag is not None:
            self.last_mag = frame.mag

    def battery_reading(self, b: BatterySample) -> None:
        """Count the charge; while armed, raise the battery failsafe as ArduCopter does
        (the frame's reading, or one the vehicle core took ahead of its tick)."""
        m = self.battery
        m.update(b)
        if self.armed:
            level = m.level_now(self._param_cache, b.t_s)
            if level > m.failsafe:
                m.failsafe = level
                events.battery_failsafe(self, level)  # (flightcore/events.py)

    def _supervise(self, est: StateEstimate, effort: ControlEffort, mix: MixerOutput) -> Vec4:
        """The last word before the motors (``flightcore/supervisor.py``); a stop is an
        emergency stop with the supervisor's reason."""
        c = self._param_cache
        w, why = supervise(self.armed, self.landed, est, effort, mix,
                           math.cos(c["SUP_TILT_MAX"]), c["SUP_RATE_MAX"])
        if why:
            self._emergency_stop(why)
        elif self.armed and not self.landed:
            self.stats.ticks_airborne += 1
            if mix.saturated:
                self.stats.ticks_saturated += 1
        return w

    def _emergency_stop(self, why: str) -> None:
        self.failsafe_reason = why
        self.event(0, f"Motors stopped: {why}")
        self.armed = False

    def fence_config(self) -> _fence.FenceConfig:
        p = self._param_cache
        return _fence.FenceConfig(p["FENCE_ENABLE"] != 0, int(p["FENCE_TYPE"]),
                                  p["FENCE_RADIUS"], p["FENCE_ALT_MAX"], p["FENCE_MARGIN"],
                                  int(p["FENCE_ACTION"]))

    def set_fence(self, geometry: _fence.FenceGeometry) -> CommandResult:
        """Replace the uploaded inclusion/exclusion zones (FENCE_TYPE bit 4)."""
        self.fence.geometry = geometry
        self.fence_next_s = self.t_s  # check at the next tick
        return OK

    def rally_points_outside_fence(self) -> list[int]:
        """Indices of the rally points outside an enabled fence (RTL ignores them)."""
        cfg, home = self.fence_config(), self.home_nwu_m
        return [i for i, p in enumerate(self.rally_points_nwu_m)
                if not self.fence.destination_within(cfg, p, home)]

    def set_rally_points(self, points_nwu_m: list[Vec3]) -> CommandResult:
        """Replace the rally points (local NWU [m])."""
        if not all(math.isfinite(v) and abs(v) < 1e6 for p in points_nwu_m for v in p):
            return CommandResult(False, "rally point not finite or too far")
        self.rally_points_nwu_m = [tuple(p) for p in points_nwu_m]  # type: ignore[misc]
        return OK

    # ================================================================== helpers for modes
    def p(self, name: str) -> float:
        """A parameter's value (cached; refreshed on every change)."""
        return self._param_cache[name]

    @property
    def param_values(self) -> dict[str, float]:
        """Every parameter's value by name (the cache :meth:`p` reads; do not write)."""
        return self._param_cache

    @property
    def idle_thrust_n(self) -> float:
        w = self.p("MOT_SPIN_ARM") * self.model.omega_max_rads
        return 4.0 * self.model.b * w * w

    def throttle_to_thrust(self, throttle: float) -> float:
        """Throttle in [0, 1] → U1 [N]: 0 → 0, 0.5 → hover, 1 → maximum (piecewise
        linear, ArduCopter's MOT_THST_HOVER at mid stick)."""
        t = max(0.0, min(1.0, throttle))
        hover, top = self.model.hover_thrust_n, self.model.max_thrust_n
        return 2.0 * t * hover if t <= 0.5 else hover + (t - 0.5) * 2.0 * (top - hover)

    def mark_flying(self) -> None:
        if self.landed and self.armed:
            self.landed = False
            self.land_detector.on_flying()

    def hold_here(self) -> None:
        """Make the guided target the present position (and yaw)."""
        e = self.est
        self.guided = GuidedState(kind="position", pos_nwu_m=e.pos_nwu_m,
                                  yaw_rad=e.euler_rad[2], stamp_s=self.t_s)
        self.shaper.reset(e.pos_nwu_m, e.vel_nwu_ms)

    def shaper_hold_alt(self, dt: float, climb: float) -> Reference:
        self.shaper.step((math.nan, math.nan, math.nan), dt, 0.0, self.p("WP_SPD_UP"),
                         self.p("WP_SPD_DN"), self.p("WP_ACC"), (0.0, 0.0, climb))
        return self.shaper.reference(self.est.euler_rad[2])

    def descend(self, xy: tuple[float, float], yaw: float, dt: float) -> Reference:
        """Hold x, y and sink at LAND_SPD_HIGH_MS (0: WP_SPD_DN), then LAND_SPD_MS below
        LAND_ALT_LOW_M."""
        # (the height above home: ArduCopter's without a rangefinder or terrain data)
        z = self.est.pos_nwu_m[2] - self.home_nwu_m[2]
        rate = self.p("LAND_SPD_MS") if z < self.p("LAND_ALT_LOW_M") else self.land_spd_high_ms
        self.shaper.step((xy[0], xy[1], math.nan), dt, self.speed_xy, self.p("WP_SPD_UP"),
                         max(rate, 0.1), self.p("WP_ACC"), (0.0, 0.0, -rate))
        return self.shaper.reference(yaw)

    def advance_yaw(self, yaw: float, rate: float, dt: float) -> float:
        """The yaw target ``yaw`` [rad] a tick on: toward a CONDITION_YAW heading, else at
        ``rate`` [rad/s] (``laws.guidance.advance_yaw``, which the vehicle core runs
        compiled)."""
        g = self.guided
        target = g.yaw_target_rad
        yaw, reached = advance_yaw(yaw, rate, math.nan if target is None else target,
                                   g.yaw_rate_rads, dt)
        if reached:
            g.yaw_target_rad = None
            g.yaw_rate_rads = 0.0
        return yaw

    def event(self, severity: int, text: str) -> None:
        self.stats.events.append(StatusEvent(severity, text[:50]))

    def mission_reached(self, seq: int) -> None:
        self.stats.reached.append(seq)

    # ================================================================== parameters
    def _derive(self) -> None:
        """The values the modes use in SI units or with ArduCopter's zero-means-other
        rules applied, computed once per parameter change (not per tick)."""
        c = self._param_cache
        self.angle_max_rad = math.radians(c["ATC_ANGLE_MAX"])
        """ATC_ANGLE_MAX [rad]."""
        self.pilot_y_rate_rads = math.radians(c["PILOT_Y_RATE"])
        """PILOT_Y_RATE [rad/s]."""
        self.pilot_spd_dn_ms = c["PILOT_SPD_DN"] or c["PILOT_SPD_UP"]
        """PILOT_SPD_DN, or PILOT_SPD_UP where it is 0 [m/s]."""
        self.land_spd_high_ms = c["LAND_SPD_HIGH_MS"] or c["WP_SPD_DN"]
        """LAND_SPD_HIGH_MS, or WP_SPD_DN where it is 0 [m/s]."""

    def _on_param(self, name: str, value: float) -> None:
        self._param_cache[name] = value
        if name in _DERIVED_FROM:
            self._derive()
        if name == "CTRL_PRESET":
            self.apply_preset(PRESETS[int(value)])
            return
        if name == "CTRL_TYPE":
            new = self._controller_of(value)
            if new is not self.controller:
                new.reset()
                self.controller = new
                self.event(6, f"Controller: {new.name}")
            return
        if name == "WP_SPD":
            self.speed_xy = value
        for c in self._gain_owners.get(name, ()):
            c.configure()

    def _controller_of(self, number: float) -> Controller:
        """The controller of CTRL_TYPE ``number``; a number in the range that none has
        (the range spans plug-ins' numbers) keeps the present one and sets CTRL_TYPE back."""
        c = self.controllers.get(int(number))
        if c is not None:
            return c
        keep = getattr(self, "controller", None) or self.controllers.get(0) \
            or next(iter(self.controllers.values()))
        self.event(4, f"CTRL_TYPE {int(number)}: no such controller")
        self.params.set("CTRL_TYPE", keep.number, save=False)
        return keep

    def apply_preset(self, preset: str) -> None:
        """Write a gain preset ("tuned" or "thesis") into every controller's gains; a
        controller without that preset (a plug-in may have no "thesis") keeps its gains."""
        for c in (*self.controllers.values(), self.rate_loop, self.step_shaper):
            for n, v in (c.preset(preset) or {}).items():
                self.params.set(n, v, save=False)
        if self.params.path is not None:
            self.params.save(self.params.path)
        self.event(6, f"Gains: {preset} preset")

    def reload_params(self) -> None:
        """Re-read every parameter (after loading a file)."""
        self._param_cache = self.params.values()
        self._derive()
        for c in self.controllers.values():
            c.configure()
        self.controller = self._controller_of(self.p("CTRL_TYPE"))
        self.rate_loop.configure()
        self.speed_xy = self.p("WP_SPD")

    # ================================================================== commands
    def arm(self, force: bool = False) -> CommandResult:
        """Arm with ArduCopter's checks (refused with the reason where one fails):
        ``flightcore/arming.py``."""
        return arming.arm(self, force)

    def prearm_failure(self) -> str:
        """The first pre-arm check that fails ("" if none): ``arming.prearm_failure``."""
        return arming.prearm_failure(self)

    def disarm(self, force: bool = False, reason: str = "") -> CommandResult:
        """Disarm; refused in flight unless forced (ArduCopter's 21196 magic)."""
        return arming.disarm(self, force, reason)

    def set_mode(self, mode: str | int | Mode) -> CommandResult:
        """Switch flight mode by ArduCopter name or number (or a Mode instance)."""
        if isinstance(mode, Mode):
            new = mode
        else:
            cls = MODE_BY_NUMBER.get(mode) if isinstance(mode, int) else MODES.get(str(mode))
            if cls is None:
                return CommandResult(False, f"unknown mode {mode}")
            if self.mode.name == cls.name and not isinstance(self.mode, ScriptMode):
                return OK
            new = cls()
        if new.needs_position and (not self.est.position_ok or self.ekf_check.failsafe):
            self.event(3, f"Mode change to {new.name} failed: need position estimate")
            return CommandResult(False, "need position estimate")
        reason = new.enter(self)
        if reason:
            self.event(3, f"Mode change to {new.name} failed: {reason}")
            return CommandResult(False, reason)
        self.mode.exit(self)
        self.mode = new
        self.event(6, f"Mode {new.name}")
        if self.fence.breaches and not self.fence_acting:
            self.fence.manual_recovery_start(self.t_s)
        if new.needs_pilot:
            # no pilot: the radio failsafe's action now, not a tick of zero throttle
            self.failsafes.check_radio(self)
        return OK

    def takeoff(self, alt_m: float) -> CommandResult:
        """Take off to ``alt_m`` above home (GUIDED, armed, landed), as NAV_TAKEOFF
        (``guided.takeoff``)."""
        return guided.takeoff(self, alt_m)

    def land(self) -> CommandResult:
        return self.set_mode("LAND")

    def rtl(self) -> CommandResult:
        return self.set_mode("RTL")

    def set_guided_target(
        self,
        pos_nwu_m: Vec3 | None = None,
        vel_nwu_ms: Vec3 | None = None,
        yaw_rad: float | None = None,
        yaw_rate_rads: float | None = None,
    ) -> CommandResult:
        """Position and/or velocity target (GUIDED): ``guided.set_guided_target``."""
        return guided.set_guided_target(self, pos_nwu_m, vel_nwu_ms, yaw_rad, yaw_rate_rads)

    def set_attitude_target(
        self,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float | None,
        yaw_rate_rads: float | None = None,
        thrust_frac: float | None = None,
        climb_rate_ms: float = 0.0,
    ) -> CommandResult:
        """Attitude (+ thrust in [0, 1], or None to hold altitude) in GUIDED, STABILIZE or
        ALT_HOLD: ``guided.set_attitude_target``."""
        return guided.set_attitude_target(self, roll_rad, pitch_rad, yaw_rad, yaw_rate_rads,
                                          thrust_frac, climb_rate_ms)

    def set_rate_target(self, rate_flu_rads: Vec3, thrust: float | None = None
                        ) -> CommandResult:
        """Body rates (p, q, r) FLU [rad/s] in GUIDED: ``guided.set_rate_target``."""
        return guided.set_rate_target(self, rate_flu_rads, thrust)

    def set_manual(self, roll: float, pitch: float, yaw: float, throttle: float) -> CommandResult:
        """Pilot sticks (MANUAL_CONTROL, RC override): roll/pitch/yaw in [−1, 1], throttle
        in [0, 1]."""
        vals = (roll, pitch, yaw, throttle)
        if not all(math.isfinite(v) for v in vals):
            return CommandResult(False, "non-finite stick input")
        s = self.sticks
        s.roll = max(-1.0, min(1.0, roll))
        s.pitch = max(-1.0, min(1.0, pitch))
        s.yaw = max(-1.0, min(1.0, yaw))
        s.throttle = max(0.0, min(1.0, throttle))
        s.present = True
        s.stamp_s = self.t_s
        self.failsafes.pilot.note(self.t_s, self.wall_clock())
        return OK

    def set_speed(self, speed_ms: float) -> CommandResult:
        """DO_CHANGE_SPEED: horizontal speed for AUTO/GUIDED/RTL [m/s]."""
        if not math.isfinite(speed_ms) or not 0.1 <= speed_ms <= 20.0:
            return CommandResult(False, "speed outside [0.1, 20] m/s")
        self.speed_xy = speed_ms
        return OK

    def condition_yaw(self, yaw_rad: float, rate_rads: float, direction: int,
                      relative: bool) -> CommandResult:
        """MAV_CMD_CONDITION_YAW: ``guided.condition_yaw``."""
        return guided.condition_yaw(self, yaw_rad, rate_rads, direction, relative)

    def reposition(self, pos_nwu_m: Vec3) -> CommandResult:
        """MAV_CMD_DO_REPOSITION: go to a point (switching to GUIDED, as ArduCopter)."""
        return guided.reposition(self, pos_nwu_m)

    def set_home(self, pos_nwu_m: Vec3) -> CommandResult:
        """MAV_CMD_DO_SET_HOME: move home (RTL's target, the zero of relative altitude) and
        lock it there: arming no longer moves it (ArduCopter's AP_AHRS::lock_home)."""
        if not all(math.isfinite(v) and abs(v) < 1e6 for v in pos_nwu_m):
            return CommandResult(False, "home position not finite or too far")
        self.home_nwu_m = (float(pos_nwu_m[0]), float(pos_nwu_m[1]), float(pos_nwu_m[2]))
        self.home_locked = True
        self.event(6, "Home position set")
        return OK

    def mission_refusal(self, items: list[MissionItem]) -> str:
        """Why ``items`` cannot replace the mission now ("" when they can): not a valid
        mission, or no items while AUTO flies the mission (ArduPilot's AP_Mission::clear
        refuses while the mission runs)."""
        if not items and self.mode.name == "AUTO" and self.mission_items:
            return "Mission running: not cleared"
        return validate_mission(items, self.home_nwu_m)

    def set_mission(self, items: list[MissionItem]) -> CommandResult:
        reason = self.mission_refusal(items)
        if reason:
            return CommandResult(False, reason)
        self.mission_items = list(items)
        self.mission_current = 0 if not items else min(self.mission_current, len(items) - 1)
        if self.mode.name == "AUTO":
            self.set_mode("LOITER")
        return OK

    def set_mission_current(self, seq: int) -> CommandResult:
        if not 0 <= seq < max(1, len(self.mission_items)):
            return CommandResult(False, f"no mission item {seq}")
        self.mission_current = seq
        if self.mode.name == "AUTO":
            self.mode.start_item(self, seq)  # type: ignore[attr-defined]
        return OK

    def fly_reference(self, reference) -> CommandResult:
        """Fly a scripted reference (function of time → Reference), bypassing the modes
        (step scenarios and controller tests)."""
        return self.set_mode(ScriptMode(reference))

    # ================================================================== failsafes, crash, reboot
    def note_gcs_seen(self, sysid: int, sim_s: float, wall_s: float) -> None:
        """A HEARTBEAT, MANUAL_CONTROL or RC_CHANNELS_OVERRIDE from system ``sysid`` at
        simulated time ``sim_s`` and wall-clock time ``wall_s`` [s] (the bridge reports
        every one; whether it counts is the failsafe's business)."""
        self.failsafes.note_gcs(self, sysid, sim_s, wall_s)

    def report_crash(self, why: str) -> None:
        """The vehicle hit the ground beyond its crash limits (the simulator's impact
        detector, as SITL's): say so, disarm, and refuse to arm until a reboot."""
        fs = self.failsafes
        if fs.crashed:
            return
        fs.crashed = True
        if self.armed:
            self.event(0, f"Crash: Disarming: {why}")
            self.armed = False
            self.guided.taking_off = self.guided.takeoff_to_announce = False
        else:
            self.event(0, f"Crash: {why}")
        self.failsafe_reason = self.failsafe_reason or f"crash: {why}"
        self.landed = True
        self.land_detector.on_crash()

    def reboot(self, estimator: Estimator | None = None) -> None:
        """Start afresh as after a power cycle: disarmed, STABILIZE, every controller,
        estimator and failsafe state new; parameters, the mission and the injected wall
        clock are kept. ``estimator`` replaces the old one (else it is reset)."""
        model, params, rate, omega_min = self._boot_args
        # what lives in storage or outside the autopilot survives the power cycle
        kept = {name: getattr(self, name) for name in (
            "mission_items", "wall_clock", "fault_injector", "rally_points_nwu_m")}
        geometry = self.fence.geometry
        if estimator is None:
            estimator = self.estimator
            estimator.reset()
        self.__init__(model, params, estimator, rate, omega_min)  # type: ignore[misc]
        for name, value in kept.items():
            setattr(self, name, value)
        self.fence.geometry = geometry
        self.event(6, "Rebooted")

    def _cross_check(self, name: str, value: float) -> str:
        """Settings that contradict each other, or that a flight would trip over, are
        refused with the reason (ParamStore validator)."""
        # (ATC_ANGLE_MAX in deg and PILOT_Y_RATE in deg/s, as ArduCopter; SUP_* in rad)
        if name == "SUP_TILT_MAX" and value < self.angle_max_rad + SUP_TILT_MARGIN_RAD:
            return (f"SUP_TILT_MAX must be >= ATC_ANGLE_MAX+{SUP_TILT_MARGIN_RAD:g} rad "
                    f"({self.angle_max_rad + SUP_TILT_MARGIN_RAD:.2f})")
        if name == "ATC_ANGLE_MAX" and \
                math.radians(value) > self.p("SUP_TILT_MAX") - SUP_TILT_MARGIN_RAD:
            top = math.degrees(self.p("SUP_TILT_MAX") - SUP_TILT_MARGIN_RAD)
            return f"ATC_ANGLE_MAX must be <= SUP_TILT_MAX-20 deg ({top:.1f} deg)"
        if name == "SUP_RATE_MAX":
            floor = max(SUP_RATE_FLOOR_RADS, 2.0 * self.pilot_y_rate_rads)
            if value < floor:
                return f"SUP_RATE_MAX must be >= {floor:g} rad/s (normal flight)"
        if name == "PILOT_Y_RATE" and 2.0 * math.radians(value) > self.p("SUP_RATE_MAX"):
            top = math.degrees(self.p("SUP_RATE_MAX") / 2)
            return f"PILOT_Y_RATE must be <= SUP_RATE_MAX/2 ({top:.0f} deg/s)"
        if name == "CTRL_PRESET" and int(value) == PRESETS.index("thesis") \
                and self.armed and not self.landed:
            return "CTRL_PRESET thesis refused in flight: unstable"
        if name == "CTRL_TYPE" and int(value) not in self.controllers:
            # (the range spans the plug-ins' numbers; a number between them is no
            # controller: refused, so that a listener never sees it accepted)
            return f"CTRL_TYPE {int(value)}: no such controller"
        return ""

    # ================================================================== outputs
    @property
    def event_queue(self) -> deque[StatusEvent]:
        """The pending events themselves, oldest first (the same object for the
        controller's life, truthy while any is pending): an owner keeps it and checks it
        once per tick for the price of one truth test, then drains it."""
        return self.stats.events

    def drain_events(self) -> list[StatusEvent]:
        out = list(self.stats.events)
        self.stats.events.clear()
        return out

    def mission_reached_pending(self) -> bool:
        return bool(self.stats.reached)

    def drain_mission_reached(self) -> list[int]:
        out = list(self.stats.reached)
        self.stats.reached.clear()
        return out

    def note_overrun(self) -> None:
        self.stats.overruns += 1

    @property
    def tilt_limit_rad(self) -> float:
        """The tilt limit every mode and controller obeys now [rad] (``ATC_ANGLE_MAX``)."""
        return self.angle_max_rad

    def telemetry(self) -> Telemetry:
        st = self.stats
        e = self.est
        return Telemetry(
            t_s=self.t_s,
            armed=self.armed,
            mode=self.mode.name,
            mode_number=self.mode.number,
            landed=self.landed,
            estimate=e,
            reference=self.reference,
            effort=self.effort,
            mixer=MixerOutput(self.omega_cmd, self.mix.saturated, self.mix.limit_yaw,
                              self.mix.limit_thrust_upper, self.mix.limit_thrust_lower,
                              self.mix.limit_rp),
            controller=self.controller.name,
            home_nwu_m=self.home_nwu_m,
            imu=self.last_imu,
            baro=self.last_baro,
            gps=self.last_gps,
            mag=self.last_mag,
            saturation_fraction=(st.ticks_saturated / st.ticks_airborne
                                 if st.ticks_airborne else 0.0),
            loop_overruns=st.overruns,
            failsafe_reason=self.failsafe_reason,
            mission_seq=self.mission_current,
            taking_off=self.guided.taking_off and self.mode.name == "GUIDED",
            prearm_failure="" if self.armed else self.prearm_failure(),
            sensors_healthy={"gyro": e.attitude_ok, "accel": e.attitude_ok,
                             "mag": e.attitude_ok, "baro": e.altitude_ok, "gps": e.position_ok},
            battery=(self.battery.status(self.p("BATT_CAPACITY")) if self.battery.healthy
                     else None),
        )

