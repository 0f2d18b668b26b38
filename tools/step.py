"""``mavquad step``: the step scenarios, their metrics, and the thesis's Table 4.3 beside them.

Every run flies one controller with one gain preset through one scenario on the full plant
(20 ms rotor lag, rotor speeds clamped to [Ω_min, Ω_max], the flight controller's mixer and
supervisor), in lockstep at the 400 Hz loop rate.

Common to all scenarios
-----------------------

- **Initial state**: the plant at rest at (x, y, z) = (0, 0, 10) m, level, ψ = 0, every rotor
  at the hover speed (m·g = 4·b·Ω², 225.7 rad/s): ``plant.reset(pos_nwu_m=(0, 0, 10))``.
- **Pre-roll**: flight controller disarmed, the rotors held at hover speed and the plant
  held at its initial state, until the estimator reports attitude, altitude and position
  ready (perfect sensing: the first tick; noisy sensors: about 1.1 s).
- **Settle**: armed, flying (``fc.fly_reference``) the hold reference for 3 s, so that the
  estimator and the integrators settle: the scenario's own modes with the pre-step values —
  roll and pitch scenarios φd = ϑd = 0 with x/y in ATTITUDE mode, the others the position
  (0, 0, 10) m with x/y in POSITION mode; z held at 10 m, ψd = 0, no velocity or
  acceleration feed-forward.
- **Step**: at t = 0 (the end of the settle) the reference jumps to the scenario's, unshaped
  (a true step, like the thesis's references), and is held for 10 s; all times below are
  measured from this instant. The flight controller's own step shaping (``SHP_*``,
  ``flightcore/step_shaping.py``: on in the tuned preset, off in the thesis preset) turns
  the step into a time-optimal trajectory for its controller, as a flight controller
  would; the scenario itself stays a step.
- **Feedback**: ``--sensors perfect`` (default) gives the controllers the true state
  (PerfectSensing + TruthEstimator, as in the thesis); ``--sensors noisy`` the IMU, baro,
  magnetometer and GPS models and the complementary estimator (``--seed``, default 0, the
  same noise for every controller); ``--sensors feedback-noise`` the true state plus the
  errors those leave in the estimate, as measured (``sim_plant/feedback_noise.py``; a
  cheaper stand-in for them, optimistic on attitude steps).
- **Measured**: the true state of the plant (never the estimate).

The scenarios
-------------

| scenario | reference from t = 0 | x/y, z control | disturbance (``_dist`` only) |
|---|---|---|---|
| ``roll`` | φd = 0.5 rad, ϑd = 0, ψd = 0, z = 10 m | ATTITUDE, POSITION | — |
| ``pitch`` | ϑd = 0.5 rad, φd = 0, ψd = 0, z = 10 m | ATTITUDE, POSITION | — |
| ``yaw`` | ψd = 1.0 rad, position (0, 0, 10) m | POSITION, POSITION | — |
| ``z`` | position (0, 0, 20) m (10 → 20 m), ψd = 0 | POSITION, POSITION | — |
| ``x`` | position (10, 0, 10) m, ψd = 0 | POSITION, POSITION | — |
| ``y`` | position (0, 10, 10) m, ψd = 0 | POSITION, POSITION | — |
| ``roll_dist`` | as ``roll`` | as ``roll`` | torque 0.5 N m about φ, t = 5.0–5.1 s |
| ``pitch_dist`` | as ``pitch`` | as ``pitch`` | torque 0.5 N m about ϑ, t = 5.0–5.1 s |
| ``yaw_dist`` | as ``yaw`` | as ``yaw`` | torque 0.1 N m about ψ, t = 5.0–5.1 s |
| ``z_dist`` | as ``z`` | as ``z`` | force 5 N along +z, t = 5.0–5.2 s |
| ``x_dist`` | as ``x`` | as ``x`` | force 5 N along +x, t = 5.0–5.2 s |
| ``y_dist`` | as ``y`` | as ``y`` | force 5 N along +y, t = 5.0–5.2 s |

The attitude steps (roll, pitch) leave x/y free: the tilted thrust accelerates the vehicle
sideways (about 5 m/s²) for the whole 10 s while z is held, as in the thesis. The
disturbances are rectangular pulses (``mavquad.sim_plant.environment.Impulse``) in the direction of
the step: uncountered, the torques would give the body a rate kick of 6.7 rad/s (roll,
pitch) and 0.77 rad/s (yaw), each about two thirds of the axis's control authority at
hover; the forces a velocity kick of 1.5 m/s.

Metrics
-------

The response of the stepped axis is y(t) = (true φ, ϑ, ψ, z, x or y) − its pre-step
reference (0, or 10 m for z); A is the step (0.5 rad, 1.0 rad or 10 m), e(t) = A − y(t).

- **rise time** [s]: from the first crossing of 10 % of A to the first of 90 %
  (``control.step_info``); none if 90 % is never reached;
- **settling time** [s]: the time from which on |y/A − 1| < 2 % until the end
  (``control.step_info``); none if not settled at 10 s;
- **overshoot** [%]: 100·(max y − A)/A, 0 if y never exceeds A (``control.step_info``);
- **steady-state error**: the mean of e over the last 1 s (rad or m, signed);
- **RMS error**: √(mean e²) over the 10 s, the initial step error included (rad or m);
- **saturation** [s]: loop period × the ticks in which the mixer hit a limit
  (``fc.telemetry().mixer.saturated``) or a rotor command sits at Ω_min or Ω_max;
- **max tilt** [rad]: the largest acos(cos φ·cos ϑ) over the 10 s;
- **rotor chatter** [rad/s]: RMS over the 10 s of the tick-to-tick change of the four rotor
  speed commands;
- **disturbance peak, recovery** (``_dist`` only): the largest |e| after t = 5 s, and the time
  from the pulse's start until |y/A − 1| < 2 % for good.

A run **diverges** — and is reported as such, with when (t since the step; negative means
during the settle) and why, its metrics left empty — when the state becomes non-finite,
the supervisor stops the motors (``fc.telemetry().failsafe_reason``), the tilt exceeds
1.2 rad, the vehicle leaves the box |x|, |y| ≤ 1000 m, 1 m ≤ z ≤ 100 m, or the estimator
never becomes ready in the pre-roll.

Output
------

``--plot DIR`` writes ``step_<scenario>_<gains>_<sensors>.png`` per scenario, gain preset
and sensing: the response of every controller against the desired value (each its own
line style and marker; yaw unwrapped; a response beyond the drawn range marked with an
arrow and its extreme value), the rise time, settling time and overshoot of each in the
legend, and the largest rotor command with the Ω_max and hover-speed lines below.

``--json FILE`` writes::

    {"sensors": "perfect" | "noisy" | "feedback-noise", "seed": int, "duration_s": 10.0,
     "settle_s": 3.0, "loop_rate_hz": 400.0,
     "scenarios": {name: {"axis", "step", "unit", "xy_mode", "z_mode", "reference": {...},
                          "disturbance": {...} (``_dist`` only)}},
     "thesis_table_4_3": {axis: {controller: {"settling_s", "rise_s"} | null}},
     "runs": [{"controller", "gains", "scenario", "sensors", "seed", "axis", "step", "unit",
               "metrics": {"rise_s", "settling_s", "overshoot_pct", "ss_error",
                           "rms_error", ("dist_peak_error", "dist_recovery_s")},
               "saturation_s", "saturation_kinds_s": {...}, "max_tilt_rad",
               "chatter_rads", "diverged": null | {"t_s", "reason"}, "overrides": {...},
               "series": {...} (``--series`` only)}],
     "loop_margins": {controller: {gains: {axis: {"stable", "phase_margin_deg",
                      "gain_margin_up_db", "gain_margin_down_db", "crossover_rads"}}}}}

With ``--series`` every run carries its time series, decimated to ≤ 100 Hz (every 4th
sample of the 400 Hz loop), equal-length lists, up to the divergence for a run that
diverged (null where a value was not finite)::

    "series": {"rate_hz": 100.0,
               "t_s": [...],                 time since the step [s]
               "reference": [...],           desired value of the stepped axis
               "response": [...],            true value (yaw unwrapped) [rad or m]
               "omega_max_cmd_rads": [...]}  largest of the four rotor commands over the
                                             loop ticks since the previous sample [rad/s]

Values are absolute, in the axis's unit (``unit``): z in metres above the ground, so a
figure can be redrawn from the file alone.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import control
import numpy as np

from mavquad.bounds import settling_bound_s
from mavquad.flightcore.controllers.base import REGISTRY
from mavquad.flightcore.flight_controller import PRESETS
from mavquad.flightcore.types import Reference, XyMode, ZMode
from mavquad.progress import progress_bar
from mavquad.sim_plant.environment import Environment, Impulse
from mavquad.sim_plant.vehicle import Vehicle
from mavquad.simulation import SimConfig, Simulation

DURATION_S = 10.0
SETTLE_S = 3.0
PREROLL_MAX_S = 10.0
START_ALT_M = 10.0
TILT_LIMIT_RAD = 1.2
BOX_XY_M = 1000.0
BOX_Z_M = (1.0, 100.0)
SETTLING_BAND = 0.02
RISE_LIMITS = (0.1, 0.9)
SS_WINDOW_S = 1.0
DIST_T_S = 5.0

AXES = ("roll", "pitch", "yaw", "z", "x", "y")
# state index (mavquad.sim_plant.dynamics order) and unit of each axis
_AXIS_INDEX = {"roll": 6, "pitch": 8, "yaw": 10, "z": 4, "x": 0, "y": 2}
_AXIS_UNIT = {"roll": "rad", "pitch": "rad", "yaw": "rad", "z": "m", "x": "m", "y": "m"}

THESIS_TABLE_4_3: dict[str, dict[str, tuple[float, float] | None]] = {
    # axis: controller: (settling time, rise time) [s] (SPEC §8); PID has no x/y figures
    "roll": {"pid": (9.0, 8.4), "backstepping": (2.9, 1.05), "smc": (3.2, 1.0)},
    "pitch": {"pid": (6.5, 5.8), "backstepping": (1.7, 0.5), "smc": (2.5, 0.62)},
    "yaw": {"pid": (2.2, 1.7), "backstepping": (1.8, 0.8), "smc": (2.8, 0.82)},
    "z": {"pid": (2.2, 1.7), "backstepping": (1.9, 3.2), "smc": (2.2, 0.04)},
    "x": {"pid": None, "backstepping": (2.1, 1.1), "smc": (2.2, 0.26)},
    "y": {"pid": None, "backstepping": (1.6, 1.1), "smc": (1.9, 0.23)},
}


def controller_names() -> list[str]:
    """The registered controllers in CTRL_TYPE order (PID, backstepping, sliding mode,
    then any plug-ins)."""
    return [c.name for c in sorted(REGISTRY.values(), key=lambda c: c.number)]


def has_thesis_figures(controller: str) -> bool:
    """The thesis's Table 4.3 has figures for it (the built-ins, not plug-ins)."""
    return controller in THESIS_TABLE_4_3["roll"]


def has_linear_model(controller: str) -> bool:
    """``open_loops``/``loop_margins`` know its law (the built-ins, not plug-ins)."""
    return controller in LINEAR_MODELS


def presets_of(controller: str) -> list[str]:
    """The gain presets it has, in PRESETS order ("tuned" always; "thesis" if declared)."""
    cls = REGISTRY[controller]
    return [g for g in PRESETS if cls.preset(g) is not None]


# --------------------------------------------------------------------------- scenarios


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    axis: str
    step: float
    """A: the size of the step [rad or m]."""
    force_nwu_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pulse_s: float = 0.0
    """Duration of the disturbance pulse at t = DIST_T_S (0: no disturbance)."""

    @property
    def unit(self) -> str:
        return _AXIS_UNIT[self.axis]

    @property
    def disturbed(self) -> bool:
        return self.pulse_s > 0.0

    def hold_reference(self) -> Reference:
        """Before the step: level at 10 m (attitude steps: x/y in ATTITUDE mode), or
        holding (0, 0, 10) m (the others); ψ = 0."""
        xy = XyMode.ATTITUDE if self.axis in ("roll", "pitch") else XyMode.POSITION
        return Reference(xy_mode=xy, z_mode=ZMode.POSITION, pos_nwu_m=(0.0, 0.0, START_ALT_M))

    def step_reference(self) -> Reference:
        a = self.step
        if self.axis in ("roll", "pitch"):
            return Reference(xy_mode=XyMode.ATTITUDE, z_mode=ZMode.POSITION,
                             pos_nwu_m=(0.0, 0.0, START_ALT_M),
                             roll_rad=a if self.axis == "roll" else 0.0,
                             pitch_rad=a if self.axis == "pitch" else 0.0)
        pos = {"z": (0.0, 0.0, START_ALT_M + a), "x": (a, 0.0, START_ALT_M),
               "y": (0.0, a, START_ALT_M)}.get(self.axis, (0.0, 0.0, START_ALT_M))
        return Reference(xy_mode=XyMode.POSITION, z_mode=ZMode.POSITION, pos_nwu_m=pos,
                         yaw_rad=a if self.axis == "yaw" else 0.0)

    @property
    def pre_step_value(self) -> float:
        return START_ALT_M if self.axis == "z" else 0.0

    def describe(self) -> dict[str, Any]:
        r = self.step_reference()
        d: dict[str, Any] = {
            "axis": self.axis, "step": self.step, "unit": self.unit,
            "xy_mode": r.xy_mode.name, "z_mode": r.z_mode.name,
            "reference": {"pos_nwu_m": list(r.pos_nwu_m), "roll_rad": r.roll_rad,
                          "pitch_rad": r.pitch_rad, "yaw_rad": r.yaw_rad},
        }
        if self.disturbed:
            d["disturbance"] = {"t_s": DIST_T_S, "duration_s": self.pulse_s,
                                "force_nwu_n": list(self.force_nwu_n),
                                "torque_n": list(self.torque_n)}
        return d


def _scenarios() -> dict[str, Scenario]:
    out: dict[str, Scenario] = {}
    steps = {"roll": 0.5, "pitch": 0.5, "yaw": 1.0, "z": 10.0, "x": 10.0, "y": 10.0}
    for axis in AXES:
        out[axis] = Scenario(axis, axis, steps[axis])
    for axis in AXES:
        kw: dict[str, Any]
        if axis in ("roll", "pitch", "yaw"):
            tq = {"roll": (0.5, 0.0, 0.0), "pitch": (0.0, 0.5, 0.0), "yaw": (0.0, 0.0, 0.1)}
            kw = {"torque_n": tq[axis], "pulse_s": 0.1}
        else:
            f = {"x": (5.0, 0.0, 0.0), "y": (0.0, 5.0, 0.0), "z": (0.0, 0.0, 5.0)}
            kw = {"force_nwu_n": f[axis], "pulse_s": 0.2}
        out[f"{axis}_dist"] = Scenario(f"{axis}_dist", axis, steps[axis], **kw)
    return out


SCENARIOS: dict[str, Scenario] = _scenarios()


# --------------------------------------------------------------------------- metrics


def step_metrics(t: np.ndarray, y: np.ndarray, step: float,
                 dist_t_s: float | None = None) -> dict[str, float | None]:
    """The metrics of the module docstring for a response ``y`` (relative to the pre-step
    value) to a step of size ``step`` sampled at times ``t`` (t[0] = 0, the step)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    e = step - y
    rel = y / step
    lo, hi = RISE_LIMITS
    reached = bool(np.any(rel >= hi))
    if reached:
        info = control.step_info(y, t, yfinal=step, SettlingTimeThreshold=SETTLING_BAND,
                                 RiseTimeLimits=RISE_LIMITS)
        rise: float | None = info["RiseTime"]
        settle: float | None = info["SettlingTime"]
        overshoot: float | None = info["Overshoot"]
    else:
        rise = settle = None
        overshoot = 0.0
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    n_ss = max(1, int(round(SS_WINDOW_S / dt))) if dt > 0 else 1
    out: dict[str, float | None] = {
        "rise_s": _num(rise),
        "settling_s": _num(settle),
        "overshoot_pct": _num(overshoot),
        "ss_error": float(np.mean(e[-n_ss:])),
        "rms_error": float(np.sqrt(np.mean(e * e))),
    }
    if dist_t_s is not None:
        after = t >= dist_t_s
        out["dist_peak_error"] = float(np.max(np.abs(e[after]))) if after.any() else None
        outside = np.nonzero(after & (np.abs(rel - 1.0) >= SETTLING_BAND))[0]
        if outside.size == 0:
            out["dist_recovery_s"] = 0.0
        elif outside[-1] + 1 < len(t):
            out["dist_recovery_s"] = float(t[outside[-1] + 1] - dist_t_s)
        else:
            out["dist_recovery_s"] = None
    return out


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


# --------------------------------------------------------------------------- one run


@dataclass(slots=True)
class RunResult:
    controller: str
    gains: str
    scenario: str
    sensors: str
    seed: int
    metrics: dict[str, float | None] = field(default_factory=dict)
    saturation_s: float = 0.0
    saturation_kinds_s: dict[str, float] = field(default_factory=dict)
    max_tilt_rad: float = 0.0
    chatter_rads: float = 0.0
    diverged: dict[str, Any] | None = None
    overrides: dict[str, float] = field(default_factory=dict)
    bound_s: float | None = None
    """Time-optimal lower bound on the settling time for the same limits [s]
    (``mavquad.bounds``)."""
    t: np.ndarray | None = None
    y: np.ndarray | None = None
    """Response (stepped axis, relative to its pre-step value) at the times ``t``."""
    state: np.ndarray | None = None
    """True plant state at ``t`` (rows, mavquad.sim_plant.dynamics order)."""
    omega_cmd: np.ndarray | None = None
    """Rotor speed commands M1..M4 of the tick ending at ``t``."""

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("t", "y", "state", "omega_cmd"):
            d.pop(k)
        scn = SCENARIOS[self.scenario]
        d["axis"], d["step"], d["unit"] = scn.axis, scn.step, scn.unit
        return _finite(d)


def _finite(v: Any) -> Any:
    """JSON-safe copy: NaN and infinities (a run that blew up) become None."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


_SAT_KINDS = ("limit_rp", "limit_yaw", "limit_thrust_upper", "limit_thrust_lower",
              "rotor_at_limit")


def run_scenario(
    controller: str,
    gains: str,
    scenario: str | Scenario,
    sensors: str = "perfect",
    seed: int = 0,
    *,
    overrides: dict[str, float] | None = None,
    duration_s: float = DURATION_S,
    settle_s: float = SETTLE_S,
    vehicle: Vehicle | None = None,
    controller_vehicle: Vehicle | None = None,
    environment: Environment | None = None,
    initial_euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> RunResult:
    """Fly one scenario (module docstring) and measure it. ``overrides`` sets flight
    parameters (gains, SIM_* faults) after the preset.

    ``mavquad sweep`` flies perturbed vehicles through here, its single-vehicle reference
    path: ``vehicle`` is the plant (default: the default vehicle), ``controller_vehicle``
    the nominal model the controller and mixer keep (default: the plant's own),
    ``environment`` the world (gusts, motor faults; default: calm, seeded by ``seed``;
    wind goes through the SIM_WIND_* ``overrides``), ``initial_euler_rad`` (φ, ϑ, ψ) the
    attitude held during the pre-roll and released at the start of the settle [rad]."""
    scn = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    sim = Simulation(SimConfig(controller=controller, gains=gains, sensors=sensors, seed=seed,
                               initial_alt_m=START_ALT_M, battery="ideal", vehicle=vehicle,
                               controller_vehicle=controller_vehicle,
                               environment=environment))
    for name, value in (overrides or {}).items():
        r = sim.params.set(name, value, save=False)
        if not r.ok:
            raise ValueError(r.reason)
    res = RunResult(controller, gains, scn.name, sensors, seed, overrides=dict(overrides or {}))
    plant, fc, dt = sim.plant, sim.fc, sim.dt_s
    res.bound_s = settling_bound_s(sim.vehicle, scn.axis, scn.step, fc.tilt_limit_rad)
    plant.reset(pos_nwu_m=(0.0, 0.0, START_ALT_M), euler_rad=initial_euler_rad)
    s0 = plant.state.copy()
    w0 = sim.vehicle.airframe.hover_omega_rads
    hover = (w0, w0, w0, w0)

    # pre-roll: disarmed, plant held at hover, until the estimator is ready
    def ready() -> bool:
        e = fc.est
        return e.attitude_ok and e.altitude_ok and e.position_ok

    n_pre = 0
    while not ready():
        if n_pre * dt > PREROLL_MAX_S:
            res.diverged = {"t_s": -settle_s, "reason": "estimator not ready in the pre-roll"}
            return res
        fc.tick(sim.sensors.sample(plant))
        plant.set_motor_commands(hover)
        plant.step(dt)
        plant.state[:] = s0
        n_pre += 1

    n_settle = int(round(settle_s / dt))
    n = int(round(duration_s / dt))
    t_step = plant.t_s + n_settle * dt
    hold, stepped = scn.hold_reference(), scn.step_reference()
    half = 0.5 * dt

    def reference(t_s: float) -> Reference:
        return stepped if t_s >= t_step - half else hold

    if scn.disturbed:
        plant.environment.impulses.append(
            Impulse(t_step + DIST_T_S, scn.pulse_s, scn.force_nwu_n, scn.torque_n))
    for r in (fc.fly_reference(reference), fc.arm()):
        if not r.ok:
            res.diverged = {"t_s": -settle_s, "reason": f"could not start: {r.reason}"}
            return res

    states = np.empty((n + 1, plant.state.size))
    omegas = np.zeros((n + 1, 4))
    sat = np.zeros((n + 1, len(_SAT_KINDS) + 1), dtype=bool)
    cos_lim = math.cos(TILT_LIMIT_RAD)
    w_lo = sim.vehicle.motors.omega_min_rads + 1e-6
    w_hi = sim.vehicle.motors.omega_max_rads - 1e-6
    zlo, zhi = BOX_Z_M
    tick = sim.tick
    telemetry = fc.telemetry
    isfinite, cos = math.isfinite, math.cos

    def check() -> str:
        s = plant.state
        x, y, z, phi, th = float(s[0]), float(s[2]), float(s[4]), float(s[6]), float(s[8])
        if not isfinite(float(s.sum())):
            return "non-finite state"
        tel = telemetry()
        if tel.failsafe_reason:
            return f"supervisor stopped the motors: {tel.failsafe_reason}"
        if not tel.armed:
            return "disarmed"
        if cos(phi) * cos(th) < cos_lim:
            return (f"tilt {math.acos(max(-1.0, min(1.0, cos(phi) * cos(th)))):.2f} rad "
                    f"> {TILT_LIMIT_RAD} rad")
        if abs(x) > BOX_XY_M or abs(y) > BOX_XY_M:
            return f"left the box: x = {x:.0f} m, y = {y:.0f} m"
        if z < zlo or z > zhi:
            return f"left the box: z = {z:.2f} m"
        return ""

    # settle: hold for settle_s
    for k in range(n_settle):
        tick()
        why = check()
        if why:
            res.diverged = {"t_s": round((k + 1 - n_settle) * dt, 4), "reason": why}
            return res

    states[0] = plant.state
    omegas[0] = telemetry().mixer.omega_cmd_rads
    last = n
    for k in range(1, n + 1):
        tick()
        states[k] = plant.state
        m = telemetry().mixer
        w = m.omega_cmd_rads
        omegas[k] = w
        at_limit = max(w) >= w_hi or min(w) <= w_lo
        sat[k] = (m.saturated or at_limit, m.limit_rp, m.limit_yaw, m.limit_thrust_upper,
                  m.limit_thrust_lower, at_limit)
        why = check()
        if why:
            res.diverged = {"t_s": round(k * dt, 4), "reason": why}
            last = k
            break

    t = np.arange(last + 1) * dt
    states, omegas, sat = states[: last + 1], omegas[: last + 1], sat[: last + 1]
    y = states[:, _AXIS_INDEX[scn.axis]] - scn.pre_step_value
    res.t, res.y, res.state, res.omega_cmd = t, y, states, omegas
    tilt = np.arccos(np.clip(np.cos(states[:, 6]) * np.cos(states[:, 8]), -1.0, 1.0))
    res.max_tilt_rad = float(np.nanmax(tilt))
    if last > 1:
        dw = np.diff(omegas[1:], axis=0)
        res.chatter_rads = float(np.sqrt(np.mean(dw * dw)))
    res.saturation_s = float(sat[1:, 0].sum() * dt)
    res.saturation_kinds_s = {k: float(sat[1:, i + 1].sum() * dt)
                              for i, k in enumerate(_SAT_KINDS)}
    if res.diverged is None:
        res.metrics = step_metrics(t, y, scn.step, DIST_T_S if scn.disturbed else None)
    return res


# --------------------------------------------------------------------------- linear loops


AXIS_LOOPS = ("roll", "pitch", "yaw", "z", "x", "y")
LINEAR_MODELS = ("pid", "backstepping", "smc")
"""The controllers whose laws ``_laws`` linearises."""


def _gains_of(controller: str, gains: str | dict[str, float]) -> dict[str, float]:
    cls = REGISTRY[controller]
    if isinstance(gains, str):
        return dict(cls.PRESETS[gains])
    out = dict(cls.PRESETS["tuned"])
    out.update(gains)
    return out


def _pi_tf(p: float, d: float, i: float) -> tuple[Any, Any]:
    """(d·s + p + i/s, p + i/s) as transfer functions, without a pole at 0 when i = 0."""
    tf = control.tf
    if i == 0.0:
        return tf([d, p], [1.0]), tf([p], [1.0])
    return tf([d, p, i], [1.0, 0.0]), tf([p, i], [1.0, 0.0])


def _laws(controller: str, k: dict[str, float], axis: str,
          b: dict[str, float]) -> tuple[Any, Any]:
    """(C, Cr): the law's acceleration demand per unit of error, as transfer functions of
    the measured output (C, all of the feedback) and of the reference (Cr), linearised at
    hover (the plant terms the laws cancel are left out: they cancel). ``b`` is the
    input gain of each axis (b1, b2, b3, 1/m, 1): PID laws give U, the others an
    acceleration that they divide by it."""
    if controller == "pid":
        name = {"roll": "RLL", "pitch": "PIT", "yaw": "YAW", "z": "Z", "x": "XY", "y": "XY"}[axis]
        kp, ki, kd = k[f"PID_{name}_P"], k[f"PID_{name}_I"], k[f"PID_{name}_D"]
        g = b[axis]
        # the derivative acts on the measured rate: not on the reference
        return _pi_tf(g * kp, g * kd, g * ki)
    name = {"roll": "RLL", "pitch": "PIT", "yaw": "YAW", "z": "Z", "x": "X", "y": "Y"}[axis]
    if controller == "backstepping":
        ka_n, kb_n = {"X": ("K1", "K2"), "Y": ("K3", "K4"), "Z": ("K5", "K6"),
                      "RLL": ("K7", "K8"), "PIT": ("K9", "K10"), "YAW": ("K11", "K12")}[name]
        ka, kb, lam = k[f"BS_{name}_{ka_n}"], k[f"BS_{name}_{kb_n}"], k[f"BS_{name}_LAM"]
        return _pi_tf(1.0 + ka * kb + lam, ka + kb, kb * lam)
    if controller == "smc":
        zs_n, zl_n = {"X": ("ZETA1", "ZETA2"), "Y": ("ZETA3", "ZETA4"),
                      "Z": ("ZETA5", "ZETA6"), "RLL": ("ZETA7", "ZETA8"),
                      "PIT": ("ZETA9", "ZETA10"), "YAW": ("ZETA11", "ZETA12")}[name]
        zsw, zlin = k[f"SMC_{name}_{zs_n}"], k[f"SMC_{name}_{zl_n}"]
        eta, phi = k[f"SMC_{name}_ETA"], k[f"SMC_{name}_PHI"]
        kk = zlin + (zsw / phi if phi > 0.0 else 0.0)  # gain on s inside the boundary layer
        return _pi_tf(kk * eta, kk + eta, 0.0)
    raise ValueError(_no_linear_model(controller))


def _no_linear_model(controller: str) -> str:
    return (f"no linear model of controller {controller!r}: open loops and margins are "
            f"available for {', '.join(LINEAR_MODELS)} only")


def open_loops(controller: str, gains: str | dict[str, float] = "tuned",
               tau_s: float | None = None, loop_rate_hz: float = 400.0) -> dict[str, Any]:
    """Open loop L(s), broken at the plant input, of every axis, linearised at hover: the
    law (``_laws``) × first-order rotor lag 1/(τs + 1) × a one-sample delay (3rd-order
    Padé) × the double integrator; x and y see the closed pitch and roll loops (ẍ = g·ϑ,
    ϑd = ẍd/g at hover) in place of the lag and delay. Only for the built-in laws
    (``has_linear_model``): ValueError for others."""
    if not has_linear_model(controller):
        raise ValueError(_no_linear_model(controller))
    from mavquad.sim_plant.vehicle import load_vehicle

    v = load_vehicle()
    if tau_s is None:
        tau_s = v.motors.time_constant_s
    a = v.airframe
    b = {"roll": a.arm_length_m / a.ixx_kgm2, "pitch": a.arm_length_m / a.iyy_kgm2,
         "yaw": 1.0 / a.izz_kgm2, "z": 1.0 / a.mass_kg, "x": 1.0, "y": 1.0}
    k = _gains_of(controller, gains)
    tf = control.tf
    lag = tf([1.0], [tau_s, 1.0]) if tau_s > 0 else tf([1.0], [1.0])
    num, den = control.pade(1.0 / loop_rate_hz, 3)
    act = lag * tf(num, den)
    dint = tf([1.0], [1.0, 0.0, 0.0])
    out: dict[str, Any] = {}
    closed: dict[str, Any] = {}
    for axis in ("roll", "pitch", "yaw", "z"):
        c, cr = _laws(controller, k, axis, b)
        g = act * dint
        out[axis] = c * g
        closed[axis] = control.minreal(cr * control.feedback(g, c), tol=1e-9, verbose=False)
    for axis, inner in (("x", "pitch"), ("y", "roll")):
        c, _ = _laws(controller, k, axis, b)
        out[axis] = control.minreal(c * closed[inner] * dint, tol=1e-9, verbose=False)
    return out


def loop_margins(controller: str, gains: str | dict[str, float] = "tuned",
                 tau_s: float | None = None) -> dict[str, dict[str, float | bool | None]]:
    """Per axis: closed-loop stability of the linearised loop, phase margin [deg] at the
    (lowest) gain crossover, gain margin up [dB] (how much more gain until instability)
    and, for loops with an integrator on a double integrator, gain margin down [dB] (how
    much less), and the crossover frequency [rad/s]."""
    return {axis: _margins_of(loop)
            for axis, loop in open_loops(controller, gains, tau_s).items()}


def rate_open_loops(gains: dict[str, float] | None = None, tau_s: float | None = None,
                    loop_rate_hz: float = 400.0) -> dict[str, Any]:
    """Open loop L(s) of the body-rate loop (flightcore/controllers/rate.py) per axis,
    broken at the plant input, linearised at hover: the PI law kp + ki/s [N m per rad/s]
    × first-order rotor lag × a one-sample delay (3rd-order Padé) × 1/(J s), J the axis
    inertia. ``gains``: RATE_* values over the tuned defaults."""
    from mavquad.flightcore.controllers.rate import RATE_TUNED
    from mavquad.sim_plant.vehicle import load_vehicle

    v = load_vehicle()
    if tau_s is None:
        tau_s = v.motors.time_constant_s
    a = v.airframe
    k = dict(RATE_TUNED) | (gains or {})
    tf = control.tf
    lag = tf([1.0], [tau_s, 1.0]) if tau_s > 0 else tf([1.0], [1.0])
    num, den = control.pade(1.0 / loop_rate_hz, 3)
    act = lag * tf(num, den)
    out: dict[str, Any] = {}
    for axis, name, inertia in (("roll", "RLL", a.ixx_kgm2), ("pitch", "PIT", a.iyy_kgm2),
                                ("yaw", "YAW", a.izz_kgm2)):
        c, _ = _pi_tf(k[f"RATE_{name}_P"], 0.0, k[f"RATE_{name}_I"])
        out[axis] = c * act * tf([1.0], [inertia, 0.0])
    return out


def rate_loop_margins(gains: dict[str, float] | None = None, tau_s: float | None = None
                      ) -> dict[str, dict[str, float | bool | None]]:
    """``loop_margins`` of the body-rate loop (``rate_open_loops``), per axis."""
    return {axis: _margins_of(loop) for axis, loop in rate_open_loops(gains, tau_s).items()}


def _margins_of(loop: Any) -> dict[str, float | bool | None]:
    """Stability, phase margin, gain margins up/down and crossover of open loop ``loop``."""
    # closed-loop poles: roots of den + num of L (no cancellations to trip over)
    num, den = loop.num[0][0], loop.den[0][0]
    n = max(len(num), len(den))
    char = np.pad(den, (n - len(den), 0)) + np.pad(num, (n - len(num), 0))
    stable = bool(np.all(np.real(np.roots(char)) < 0.0))
    with warnings.catch_warnings():  # NaNs in python-control's crossover search
        warnings.simplefilter("ignore", RuntimeWarning)
        gm, pm, _sm, _wpc, wgc, _wms = control.stability_margins(loop, returnall=True)
    gm, pm, wgc = np.atleast_1d(gm), np.atleast_1d(pm), np.atleast_1d(wgc)
    ups = [g for g in gm if np.isfinite(g) and g > 1.0]
    downs = [g for g in gm if np.isfinite(g) and 0.0 < g < 1.0]
    pms = [(w, p) for w, p in zip(wgc, pm, strict=False) if np.isfinite(p)]
    w_c, p_m = min(pms) if pms else (None, None)
    return {
        "stable": stable,
        "phase_margin_deg": None if p_m is None else float(p_m),
        "gain_margin_up_db": float(20 * np.log10(min(ups))) if ups else None,
        "gain_margin_down_db": float(-20 * np.log10(max(downs))) if downs else None,
        "crossover_rads": None if w_c is None else float(w_c),
    }


# --------------------------------------------------------------------------- report


def _f(v: float | None, fmt: str = "{:.2f}") -> str:
    return "–" if v is None else fmt.format(v)


def format_table(results: list[RunResult]) -> str:
    """A text table of the runs, with the thesis's Table 4.3 settling / rise beside them
    (bound: the time-optimal lower bound on settling for the same limits, ``mavquad.bounds``,
    and ×bnd the settling time over it; tilt: max tilt [rad]; chat: rotor chatter [rad/s];
    dist pk/rec: largest error after the pulse / recovery time [s]). A thesis settling time
    under the bound is marked: for x/y with the tilt it would need."""
    with_thesis = any(has_thesis_figures(r.controller) for r in results)
    head = (f"{'scenario':<11} {'controller':<12} {'gains':<6} {'rise s':>7} {'settle s':>8} "
            f"{'bound':>6} {'×bnd':>5} {'OS %':>6} {'ss err':>9} {'RMS err':>8} {'unit':>4} "
            f"{'sat s':>6} {'tilt':>5} {'chat':>5} {'dist pk/rec':>12}"
            + ("  thesis settle/rise" if with_thesis else ""))
    lines = [head, "-" * len(head)]
    prev = None
    for r in results:
        scn = SCENARIOS[r.scenario]
        if prev is not None and prev != r.scenario:
            lines.append("")
        prev = r.scenario
        th = THESIS_TABLE_4_3[scn.axis].get(r.controller)
        if scn.disturbed or not has_thesis_figures(r.controller):
            thesis = ""  # (plug-ins: not in the thesis)
        else:
            thesis = "–" if th is None else f"{th[0]:g} / {th[1]:g}"
            if th is not None and r.bound_s is not None and th[0] < r.bound_s:
                thesis += f" ({_under_bound(scn, th[0])})"
        lead = f"{r.scenario:<11} {r.controller:<12} {r.gains:<6}"
        if r.diverged is not None:
            lines.append(f"{lead} DIVERGED at t = {r.diverged['t_s']:.2f} s: "
                         f"{r.diverged['reason']} (sat {r.saturation_s:.2f} s before)"
                         f"{'  ' + thesis if thesis else ''}")
            continue
        m = r.metrics
        dist = ""
        if scn.disturbed:
            dist = f"{_f(m.get('dist_peak_error'), '{:.3g}')}/{_f(m.get('dist_recovery_s'))}"
        ratio = (None if m["settling_s"] is None or not r.bound_s
                 else m["settling_s"] / r.bound_s)
        lines.append(
            f"{lead} {_f(m['rise_s']):>7} {_f(m['settling_s']):>8} "
            f"{_f(r.bound_s):>6} {_f(ratio):>5} "
            f"{_f(m['overshoot_pct'], '{:.1f}'):>6} {_f(m['ss_error'], '{:+.1e}'):>9} "
            f"{_f(m['rms_error'], '{:.3f}'):>8} {scn.unit:>4} {r.saturation_s:>6.2f} "
            f"{r.max_tilt_rad:>5.2f} {r.chatter_rads:>5.2f} {dist:>12}"
            + (f"  {thesis}" if thesis else ""))
    return "\n".join(lines)


def _under_bound(scn: Scenario, settle_s: float) -> str:
    """Why a thesis settling time under the bound is not reachable here: for x/y the tilt
    it needs (bang-bang at g·tan θ over the step), otherwise "under the bound"."""
    if scn.axis in ("x", "y"):
        g = 9.81
        tilt = math.atan(4.0 * abs(scn.step) / (settle_s * settle_s) / g)
        return f"needs tilt {tilt:.2f} rad"
    return "under the bound"


def format_margins(margins: dict[str, dict[str, dict[str, dict[str, Any]]]]) -> str:
    """Phase margin [deg] / upward gain margin [dB] of each linearised loop (rotor lag and
    a one-sample delay included; "unstable" where the closed loop is)."""
    lines = ["linearised loops (20 ms rotor lag, one-sample delay): phase margin deg / "
             "gain margin dB",
             f"{'controller':<12} {'gains':<6} " + " ".join(f"{a:>11}" for a in AXIS_LOOPS)]
    for c, by_gains in margins.items():
        for g, axes in by_gains.items():
            cells = []
            for a in AXIS_LOOPS:
                m = axes[a]
                if not m["stable"]:
                    cells.append(f"{'unstable':>11}")
                else:
                    cells.append(f"{_f(m['phase_margin_deg'], '{:.0f}'):>5} / "
                                 f"{_f(m['gain_margin_up_db'], '{:.0f}'):<3}")
            lines.append(f"{c:<12} {g:<6} " + " ".join(cells))
    return "\n".join(lines)


def format_scenarios() -> str:
    lines = [f"{'scenario':<11} {'axis':<5} {'step':>6} {'unit':<4} {'x/y, z':<20} "
             f"disturbance at t = {DIST_T_S:g} s"]
    for s in SCENARIOS.values():
        r = s.step_reference()
        dist = "–"
        if s.disturbed:
            what = (f"torque {max(s.torque_n, key=abs):g} N m" if any(s.torque_n)
                    else f"force {max(s.force_nwu_n, key=abs):g} N")
            dist = f"{what} on {s.axis} for {s.pulse_s:g} s"
        lines.append(f"{s.name:<11} {s.axis:<5} {s.step:>6g} {s.unit:<4} "
                     f"{r.xy_mode.name + ', ' + r.z_mode.name:<20} {dist}")
    lines.append(f"initial state: at rest at (0, 0, {START_ALT_M:g}) m, hover rotor speeds; "
                 f"{SETTLE_S:g} s of position hold, then the step; {DURATION_S:g} s measured")
    return "\n".join(lines)


SERIES_MAX_HZ = 100.0
"""``--series``: the time series are decimated to at most this rate [Hz]."""


def response_of(r: RunResult) -> np.ndarray | None:
    """The stepped axis's response as plotted and exported: y + the pre-step value, in
    the axis's unit; yaw unwrapped (continuous through ±π, never folded back)."""
    if r.y is None:
        return None
    y = r.y + SCENARIOS[r.scenario].pre_step_value
    if SCENARIOS[r.scenario].axis == "yaw":
        finite = np.isfinite(y)
        y = y.copy()
        y[finite] = np.unwrap(y[finite])
    return y


def series_of(r: RunResult, max_hz: float = SERIES_MAX_HZ) -> dict[str, Any] | None:
    """The run's time series for ``--series`` (shape in the module docstring): every
    q-th sample of the response (q the smallest integer that brings the loop rate to
    ≤ ``max_hz``), and the largest of the four rotor commands over the q ticks up to each
    sample (so saturation spikes survive the decimation)."""
    y = response_of(r)
    if r.t is None or y is None or not len(r.t):
        return None
    dt = float(r.t[1] - r.t[0]) if len(r.t) > 1 else 1.0 / max_hz
    q = max(1, math.ceil(1.0 / (dt * max_hz) - 1e-9))
    idx = np.arange(0, len(r.t), q)
    scn = SCENARIOS[r.scenario]
    out: dict[str, Any] = {
        "rate_hz": round(1.0 / (q * dt), 6),
        "t_s": np.round(r.t[idx], 6).tolist(),
        "reference": [scn.pre_step_value + scn.step] * len(idx),
        "response": _sig(y[idx]),
    }
    if r.omega_cmd is not None:
        w = r.omega_cmd.max(axis=1)
        padded = np.concatenate([np.full(q - 1, w[0]), w])
        out["omega_max_cmd_rads"] = _sig(
            np.lib.stride_tricks.sliding_window_view(padded, q).max(axis=1)[idx])
    return out


def _sig(a: np.ndarray) -> list[float | None]:
    """6 significant digits; NaN and infinities become None (JSON null)."""
    return [float(f"{v:.6g}") if math.isfinite(v) else None for v in a.tolist()]


# line style, marker and width per controller: overlapping curves stay distinguishable
# without colour (the widest is drawn first, underneath)
_STYLES = {
    "pid": {"color": "tab:green", "ls": "-", "marker": "o", "lw": 2.6},
    "backstepping": {"color": "tab:blue", "ls": "--", "marker": "s", "lw": 1.8},
    "smc": {"color": "tab:red", "ls": "-.", "marker": "^", "lw": 1.3},
}
_OTHER_STYLES = [{"color": c, "ls": ":", "marker": m, "lw": 1.3}
                 for c, m in (("tab:purple", "D"), ("tab:brown", "v"), ("tab:olive", "P"))]


@dataclass(slots=True)
class StepFigure:
    """What :func:`write_plots` drew in one figure (for tests and callers)."""

    path: Path
    labels: list[str]
    """Legend entries of the response panel, in order (the desired value first)."""
    rotor_lines: list[str]
    """Labels of the reference lines on the rotor panel (Ω_max, hover)."""
    texts: list[str]
    """The per-controller metrics printed on the figure."""
    off_scale: list[str] = field(default_factory=list)
    """Controllers whose response leaves the drawn range (marked with an arrow)."""
    styles: dict[str, tuple[str, str]] = field(default_factory=dict)
    """(line style, marker) each controller's response was drawn with."""


def _metrics_text(r: RunResult, unit: str) -> str:
    if r.diverged is not None:
        return f"diverged at {r.diverged['t_s']:.2f} s: {r.diverged['reason']}"
    m = r.metrics

    def val(key: str, fmt: str, unit: str, none: str) -> str:
        v = m.get(key)
        return none if v is None else fmt.format(v) + unit

    text = (f"rise {val('rise_s', '{:.2f}', ' s', '– (90 % not reached)')}, "
            f"settle {val('settling_s', '{:.2f}', ' s', '– (not settled)')}, "
            f"OS {val('overshoot_pct', '{:.1f}', ' %', '–')}")
    if "dist_peak_error" in m:
        text += (f"\ndist peak {val('dist_peak_error', '{:.3g}', ' ' + unit, '–')}, "
                 f"recovery {val('dist_recovery_s', '{:.2f}', ' s', '– (not recovered)')}")
    return text


def write_plots(results: list[RunResult], out_dir: Path) -> list[StepFigure]:
    """One PNG per (scenario, gains, sensing): desired vs actual for every controller
    (upper panel, as the thesis's Fig. 4.11/4.12; each controller its own line style and
    marker, and its rise / settling time / overshoot in the legend) and the largest
    rotor command with the Ω_max and hover-speed lines (lower). Yaw is drawn unwrapped.
    The range shows the excursions up to two steps beyond the band of the step (yaw: at
    least 2π); a response leaving it is marked with an arrow at the edge and its
    extreme value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mavquad.sim_plant.vehicle import load_vehicle

    v = load_vehicle()
    w_max, w_hover = v.motors.omega_max_rads, v.airframe.hover_omega_rads
    out_dir.mkdir(parents=True, exist_ok=True)
    groups: dict[tuple[str, str, str], list[RunResult]] = {}
    for r in results:
        groups.setdefault((r.scenario, r.gains, r.sensors), []).append(r)
    drawn: list[StepFigure] = []
    for (scenario, gains, sensors), runs in groups.items():
        scn = SCENARIOS[scenario]
        fig, (ax, ax2) = plt.subplots(2, 1, figsize=(11, 6), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 1.2]})
        base = scn.pre_step_value
        ax.plot([0.0, 0.0, DURATION_S], [base, base + scn.step, base + scn.step], "k--",
                lw=1.0, label=f"desired {scn.axis}", zorder=5)
        responses = {id(r): response_of(r) for r in runs}
        texts: list[str] = []
        styles: dict[str, tuple[str, str]] = {}
        for i, r in enumerate(sorted(runs, key=lambda r: -_style(r.controller, 0)["lw"])):
            st = _style(r.controller, i)
            styles[r.controller] = (st["ls"], st["marker"])
            text = _metrics_text(r, scn.unit)
            texts.append(f"{r.controller}: {text}")
            label = f"{r.controller}\n{text}"
            y = responses[id(r)]
            line_kw = {"color": st["color"], "ls": st["ls"], "lw": st["lw"]}
            if r.t is not None and y is not None and len(r.t):
                n = len(r.t)
                every = max(1, n // 10)
                ax.plot(r.t, y, label=label, marker=st["marker"], markersize=6,
                        markevery=(min(n - 1, (i * every) // 3), every), **line_kw)
                if r.diverged is not None:
                    ax.plot(r.t[-1], y[-1], "x", color=st["color"], markersize=10, mew=2)
                if r.omega_cmd is not None:
                    # solid: a chattering command drawn dashed is a blur
                    ax2.plot(r.t, r.omega_cmd.max(axis=1), color=st["color"],
                             lw=0.45 * st["lw"], alpha=0.85)
            else:
                ax.plot([], [], label=label, marker=st["marker"], **line_kw)
        if scn.disturbed:
            for a in (ax, ax2):
                a.axvspan(DIST_T_S, DIST_T_S + scn.pulse_s, color="0.85", zorder=0)
        ax.set_ylabel(f"{scn.axis} [{scn.unit}]" + (" (unwrapped)" if scn.axis == "yaw"
                                                      else ""))
        ax.set_title(f"{scenario}: {gains} gains, {sensors} sensing")
        ax.grid(True, alpha=0.4)
        lo, hi = sorted((base, base + scn.step))
        span = hi - lo
        reach = max(2.0 * span, 2.0 * math.pi) if scn.axis == "yaw" else 2.0 * span
        ys = [y for y in responses.values() if y is not None and len(y)]
        if ys:  # show the excursions, up to ``reach`` beyond the band of the step
            data = np.concatenate(ys)
            data = data[np.isfinite(data)]
            if data.size:
                lo = max(min(lo, float(data.min())), lo - reach)
                hi = min(max(hi, float(data.max())), hi + reach)
        y_lo, y_hi = lo - 0.15 * span, hi + 0.15 * span
        ax.set_ylim(y_lo, y_hi)
        off: list[str] = []
        for r in runs:
            y = responses[id(r)]
            if y is None or r.t is None or not len(y):
                continue
            with np.errstate(invalid="ignore"):
                above, below = y > y_hi, y < y_lo
            for mask, edge, arrow, extreme in ((above, y_hi, "↑", np.nanmax),
                                               (below, y_lo, "↓", np.nanmin)):
                if mask.any():
                    k = int(np.argmax(mask))
                    off.append(r.controller)
                    ax.annotate(f"{arrow} {r.controller} off scale "
                                f"({extreme(y):.3g} {scn.unit})",
                                (r.t[k], edge), xytext=(4, -12 if arrow == "↑" else 4),
                                textcoords="offset points", fontsize=8,
                                color=_style(r.controller, 0)["color"])
        ax2.axhline(w_max, color="k", lw=0.9, ls=":", label=f"Ω_max {w_max:.0f} rad/s")
        ax2.axhline(w_hover, color="0.4", lw=0.9, ls="--",
                    label=f"hover {w_hover:.0f} rad/s")
        ax2.set_ylim(min(w_hover * 0.8, ax2.get_ylim()[0]), w_max * 1.08)
        ax2.set_ylabel("max Ω cmd\n[rad/s]")
        ax2.set_xlabel("time since the step [s]")
        ax2.grid(True, alpha=0.4)
        ax2.set_xlim(0.0, DURATION_S)
        leg = ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                        handlelength=3.5, labelspacing=1.0, borderaxespad=0.0)
        ax2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                   borderaxespad=0.0)
        fig.tight_layout()
        p = out_dir / f"step_{scenario}_{gains}_{sensors}.png"
        fig.savefig(p, dpi=110)
        drawn.append(StepFigure(
            p, [t.get_text() for t in leg.get_texts()],
            [ln.get_label() for ln in ax2.get_lines() if ln.get_label().startswith(("Ω", "h"))],
            texts, off, styles))
        plt.close(fig)
    return drawn


def _style(controller: str, i: int) -> dict[str, Any]:
    return _STYLES.get(controller) or _OTHER_STYLES[i % len(_OTHER_STYLES)]


_NUMBER_LIST = re.compile(r"\[\n\s*([-+0-9.eE,nul\s]+?)\n\s*\]")


def _dumps(doc: dict[str, Any]) -> str:
    """JSON with one key per line, but lists of numbers on one line each (a --series
    run is thousands of numbers)."""
    text = json.dumps(doc, indent=1, allow_nan=False)
    return _NUMBER_LIST.sub(lambda m: "[" + " ".join(m.group(1).split()) + "]", text)


def main(args: argparse.Namespace) -> int:
    if getattr(args, "list", False):
        print(format_scenarios())
        return 0
    controllers = args.controller or controller_names()
    gains_list = args.gains or list(PRESETS)
    names = args.scenario or list(SCENARIOS)
    unknown = [s for s in names if s not in SCENARIOS]
    if unknown:
        print(f"mavquad step: unknown scenario(s) {', '.join(unknown)}; "
              f"known: {', '.join(SCENARIOS)}", file=sys.stderr)
        return 2
    series = getattr(args, "series", False)
    if series and args.json is None:
        print("mavquad step: --series goes with --json FILE", file=sys.stderr)
        return 2
    # a plug-in without a "thesis" preset flies its tuned gains only
    runs = [(c, g) for g in gains_list for c in controllers if g in presets_of(c)]
    for c in controllers:
        missing = [g for g in gains_list if g not in presets_of(c)]
        if missing:
            print(f"mavquad step: {c} has no {'/'.join(missing)} preset: not run with it",
                  file=sys.stderr)
    if not runs:
        print("mavquad step: nothing to run", file=sys.stderr)
        return 2
    wall0 = time.perf_counter()
    results = []
    bar = progress_bar(len(names) * len(runs), "step", "run")
    from mavquad.testpoint import pause_point

    for name in names:
        for ctrl, gains in runs:
            pause_point("step")
            bar.set_description(f"step {name} {gains} {ctrl}")
            results.append(run_scenario(ctrl, gains, name, args.sensors, args.seed))
            bar.update(1)
    bar.close()
    wall = time.perf_counter() - wall0
    print(f"step scenarios: {args.sensors} sensing, seed {args.seed}, "
          f"{len(results)} runs in {wall:.1f} s")
    print(format_table(results))
    margins = {c: {g: loop_margins(c, g) for g in gains_list if g in presets_of(c)}
               for c in controllers if has_linear_model(c)}
    if margins:
        print()
        print(format_margins(margins))
    rate_margins = rate_loop_margins()
    print("body-rate loop (GUIDED rate targets, ACRO), tuned: "
          + ", ".join(f"{a} {_f(m['phase_margin_deg'], '{:.0f}')} / "
                      f"{_f(m['gain_margin_up_db'], '{:.0f}')}"
                      for a, m in rate_margins.items()))
    no_model = [c for c in controllers if not has_linear_model(c)]
    if no_model:
        print(f"\nlinearised loops: not available for {', '.join(no_model)} (defined for the "
              f"built-in laws {', '.join(LINEAR_MODELS)} only)")
    if args.json is not None:
        doc = {
            "sensors": args.sensors,
            "seed": args.seed,
            "duration_s": DURATION_S,
            "settle_s": SETTLE_S,
            "loop_rate_hz": SimConfig().loop_rate_hz,
            "scenarios": {n: SCENARIOS[n].describe() for n in names},
            "thesis_table_4_3": {a: {c: (None if v is None else
                                         {"settling_s": v[0], "rise_s": v[1]})
                                     for c, v in row.items()}
                                 for a, row in THESIS_TABLE_4_3.items()},
            "runs": [r.summary() | ({"series": series_of(r)} if series else {})
                     for r in results],
            "loop_margins": _finite(margins),
            "rate_loop_margins": _finite(rate_margins),
        }
    # outputs are written last and all at once (figures drawn into a temporary folder,
    # then moved), so Ctrl-C at any earlier moment leaves no partial file behind
    import os
    import shutil
    import tempfile

    from mavquad.flightcore.params import write_atomic

    paths: list[Path] = []
    tmp_dir = None
    try:
        if args.plot is not None:
            args.plot.mkdir(parents=True, exist_ok=True)
            tmp_dir = Path(tempfile.mkdtemp(prefix=".step-figures-", dir=args.plot))
            paths = [f.path for f in write_plots(results, tmp_dir)]
        if args.json is not None:
            write_atomic(args.json, _dumps(doc) + "\n")
        for p in paths:
            os.replace(p, args.plot / p.name)
    finally:
        if tmp_dir is not None:
            shutil.rmtree(tmp_dir, ignore_errors=True)
    if args.plot is not None:
        print(f"{len(paths)} figures in {args.plot}")
    return 0
