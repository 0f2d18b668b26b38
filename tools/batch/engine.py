"""The batch engine: N vehicles through the step scenarios at once, without MAVLink.

Each flight is what ``mavquad.step.run_scenario(..., sensors=...)`` flies with
``"perfect"``, ``"feedback-noise"`` (the true state plus
``mavquad.sim_plant.feedback_noise``'s noise) or ``"noisy"`` (the sensor models of
``mavquad.sim_plant.sensor_core`` and the estimator of ``mavquad.flightcore.laws.estimation``,
pre-roll included) (same vehicle, nominal model, gains, world, initial attitude, settle
and step), and comes back as the same :class:`mavquad.step.RunResult`, its metrics
streamed inside the kernel (``tools/batch/kernel.py``) rather than computed from kept
trajectories. Flights the kernel cannot fly go through ``run_scenario`` one by one (the
plain path): a plug-in controller (plain Python, not compiled), an environment with
impulses of its own or motor faults that start later than t = 0, a start leaning beyond
the arming check (run_scenario refuses it at once), SIM_* sensor faults with the noisy
sensors, and a noisy vehicle whose estimate is ready at another tick than its sensor
set's (never seen: readiness is a matter of the sensors' rates, not of their noise).

What the kernel leaves out, against the single vehicle (all of it inactive in the step
scenarios, see tests/test_batch.py): the landing detector (the
script mode marks the vehicle flying again before the next control step, so it never
changes a control output), the battery (``battery="ideal"``), the fence, the EKF check
and the failsafes (nothing triggers them in a step scenario), the mixer's per-kind
saturation times (``saturation_kinds_s`` is left empty) and the rotor commands' series;
with the noisy sensors, their SIM_* faults (refused, above) and the battery sensor.

Memory is bounded by the chunk size, not by N: per vehicle about 1 kB of records, state
and metrics, plus, where the vehicle has turbulence, its pre-drawn normals (2 floats a
tick: 83 kB for 13 s at 400 Hz), plus 12 floats a tick for a kept trajectory; two chunks
are alive at once (one flying, the next being set up).

Per chunk: :func:`_prepare_chunk` (Python: the flights' arrays), :func:`_launch` (the
kernel, which releases the GIL, in a thread of its own) and :func:`_finish_chunk` (the
RunResults). :func:`run_flights` sets up chunk k + 1 while chunk k flies.
"""

from __future__ import annotations

import functools
import math
import random
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavquad.batch import compiled
from mavquad.flightcore.laws import records
from mavquad.flightcore.types import Reference
from mavquad.sim_plant import feedback_noise as fbn
from mavquad.sim_plant.dynamics import ModelCoefficients
from mavquad.sim_plant.environment import Environment
from mavquad.sim_plant.fast_dynamics import pack_coefficients, rk4_step_fast
from mavquad.sim_plant.vehicle import Vehicle, load_vehicle

DEFAULT_CHUNK = 1024
"""Vehicles per kernel launch (memory: a few hundred kB per 1000 vehicles)."""


@dataclass(slots=True)
class Flight:
    """One vehicle's flight: ``mavquad.step.run_scenario``'s arguments."""

    controller: str
    gains: str
    scenario: str
    seed: int = 0
    overrides: dict[str, float] = field(default_factory=dict)
    vehicle: Vehicle | None = None
    controller_vehicle: Vehicle | None = None
    environment: Environment | None = None
    initial_euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sensors: str = "perfect"


# --------------------------------------------------------------------------- set-up


@dataclass(slots=True)
class _ControllerSetup:
    """What the flight controller of a (controller, preset, overrides, nominal vehicle)
    flies with, read from a real ``Simulation``'s flight controller."""

    gains: dict[str, float]
    model: dict[str, float]
    dt: float
    max_tilt: float
    sup_tilt_cos: float
    sup_rate: float
    mix: tuple[float, float, float, float]
    """Mixer b, d, Ω_min², Ω_max²."""
    hold0: bool
    """The mixer's saturation after the pre-roll (the first tick's ``hold``)."""
    shaper: Any = None
    """The flight controller's ``StepShaper`` as the pre-roll left it, if the gain set
    shapes steps (SHP_ENABLE), else None: :func:`shaped_references` runs a copy of it."""
    gains_rec: Any = None
    """``gains`` as a (1,) record of the law's ``records.LAW_GAINS`` dtype."""
    model_rec: Any = None
    """``model`` as a (1,) ``records.MODEL_DTYPE`` record."""


_SETUPS: dict[Any, _ControllerSetup] = {}
_SETUPS_BY_ID: dict[Any, tuple[Vehicle, _ControllerSetup]] = {}
"""The same, keyed on the nominal vehicle object's id (it is kept, so the id stays its)."""
_DEFAULT_VEHICLE: list[Vehicle] = []


def _default_vehicle() -> Vehicle:
    if not _DEFAULT_VEHICLE:
        _DEFAULT_VEHICLE.append(load_vehicle())
    return _DEFAULT_VEHICLE[0]


def _controller_setup(controller: str, gains: str, overrides: dict[str, float],
                      nominal: Vehicle, n_pre: int = 1) -> _ControllerSetup:
    """What the flight controller flies with after ``n_pre`` pre-roll ticks (1 with
    perfect sensing; :func:`_noisy_preroll_ticks` with the noisy sensors)."""
    from mavquad.sim_plant.faults import SIM_PARAM_NAMES
    from mavquad.simulation import SimConfig, Simulation

    own = tuple(sorted((k, float(v)) for k, v in overrides.items()
                       if k not in SIM_PARAM_NAMES))
    fast = (controller, gains, own, id(nominal), n_pre)
    hit = _SETUPS_BY_ID.get(fast)
    if hit is not None and hit[0] is nominal:  # (the same object: skip its repr)
        return hit[1]
    key = (controller, gains, own, repr(nominal), n_pre)
    got = _SETUPS.get(key)
    if got is not None:
        _SETUPS_BY_ID[fast] = (nominal, got)
        return got
    sim = Simulation(SimConfig(controller=controller, gains=gains, sensors="perfect",
                               initial_alt_m=10.0, battery="ideal", vehicle=nominal,
                               controller_vehicle=nominal))
    for name, value in overrides.items():  # all of them, in order, as run_scenario does
        r = sim.params.set(name, value, save=False)
        if not r.ok:
            raise ValueError(r.reason)
    fc = sim.fc
    mx = fc.mixer
    # run_scenario's pre-roll (disarmed, rotors at hover, the plant held; perfect sensing:
    # one tick): what it leaves in the mixer is the first armed tick's anti-windup flag,
    # in the step shaper its state (neither depends on the estimate: on the ground at
    # idle the flight controller commands idle thrust and resets its laws)
    plant = sim.plant
    plant.reset(pos_nwu_m=(0.0, 0.0, 10.0))
    s_hold = plant.state.copy()
    w_h = nominal.airframe.hover_omega_rads
    for _ in range(n_pre):
        fc.tick(sim.sensors.sample(plant))
        plant.set_motor_commands((w_h, w_h, w_h, w_h))
        plant.step(sim.dt_s)
        plant.state[:] = s_hold
    got = _ControllerSetup(
        gains=records.gains_dict(controller, sim.params), model=records.model_dict(fc.model),
        dt=fc.dt_s, max_tilt=fc.angle_max_rad,
        sup_tilt_cos=math.cos(sim.params["SUP_TILT_MAX"]), sup_rate=sim.params["SUP_RATE_MAX"],
        mix=(mx.b, mx.d, mx.w2_min, mx.w2_max), hold0=bool(fc.mix.saturated),
        shaper=fc.step_shaper if fc.step_shaper.enabled else None)
    got.gains_rec = records.to_record(got.gains, records.LAW_GAINS[controller])
    got.model_rec = records.to_record(got.model, records.MODEL_DTYPE)
    _SETUPS[key] = got
    _SETUPS_BY_ID[fast] = (nominal, got)
    return got


_PRE_ROLLS: dict[tuple[str, float], int] = {}


def _noisy_preroll_ticks(vehicle: Vehicle, dt: float) -> int:
    """The ticks ``run_scenario``'s pre-roll takes with the noisy sensors until the
    estimate is ready (attitude, altitude, position): a matter of the sensors' rates and
    latency and the estimator's settle times, not of the noise, so flown once per sensor
    set here (seed 0) and checked per vehicle by the kernel. 0: never ready."""
    from mavquad.simulation import SimConfig, Simulation
    from mavquad.step import PREROLL_MAX_S, START_ALT_M

    key = (repr(vehicle.sensors), dt)
    got = _PRE_ROLLS.get(key)
    if got is not None:
        return got
    sim = Simulation(SimConfig(sensors="noisy", initial_alt_m=START_ALT_M, battery="ideal",
                               vehicle=vehicle, loop_rate_hz=1.0 / dt))
    plant, fc = sim.plant, sim.fc
    plant.reset(pos_nwu_m=(0.0, 0.0, START_ALT_M))
    s_hold = plant.state.copy()
    w_h = vehicle.airframe.hover_omega_rads
    n = 0
    while not (fc.est.attitude_ok and fc.est.altitude_ok and fc.est.position_ok):
        if n * dt > PREROLL_MAX_S:
            n = 0
            break
        fc.tick(sim.sensors.sample(plant))
        plant.set_motor_commands((w_h, w_h, w_h, w_h))
        plant.step(dt)
        plant.state[:] = s_hold
        n += 1
    _PRE_ROLLS[key] = n
    return n


def ref_row(r: Reference) -> list[float]:
    """A ``Reference`` as the floats of ``records.R_*``."""
    row = [0.0] * records.N_R
    records.fill_reference(row, r)
    return row


def shaped_references(shaper: Any, hold: Reference, stepped: Reference, dt: float,
                      t_step: float, n_ticks: int, n_pre: int = 1) -> np.ndarray:
    """The references the flight controller's step shaper hands its law at each of the
    ``n_ticks`` armed ticks (``records.R_*`` rows): the raw reference is ``hold`` before
    ``t_step`` and ``stepped`` from it on, as ``mavquad.step.run_scenario`` flies them, at
    the kernel's tick times (n_pre + k)·dt after the pre-roll's ``n_pre`` ticks. The
    shaper's output depends on time and the raw references only, so one table serves
    every vehicle of a gain set. A copy of ``shaper`` (as the pre-roll left it; its
    parameter store shared) runs the ticks."""
    import copy

    sh = copy.deepcopy(shaper, {id(shaper.params): shaper.params})
    half = 0.5 * dt
    out = np.empty((n_ticks, records.N_R))
    for k in range(n_ticks):
        t = (n_pre + k) * dt
        raw = stepped if t >= t_step - half else hold
        out[k] = ref_row(sh.shape(raw, t, dt, True))
    return out


class Unsupported(ValueError):
    """A flight the kernel cannot fly (it goes the plain way)."""


@dataclass(slots=True)
class _World:
    """A flight's world as the kernel reads it."""

    flags: int = 0
    eff: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    force0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind: tuple[float, float] = (0.0, 0.0)
    drag: float = 0.0
    kwind: float = 0.0
    turb: float = 0.0
    gust_dur: float = 1.0
    gusts: list[tuple[float, float, float, float]] = field(default_factory=list)
    gauss: list[float] = field(default_factory=list)
    sensor_faults: bool = False
    """SIM_* sensor faults are set (the kernel's sensor models have none)."""


@functools.cache
def _sim_defaults() -> dict[str, float]:
    """The SIM_* parameters' defaults (read-only: ``SimFaults.load`` only reads it)."""
    from mavquad.sim_plant.faults import sim_param_defs

    return {d.name: d.default for d in sim_param_defs()}


@functools.cache
def _calm_environment() -> Environment:
    """A default ``Environment``: calm, no gusts, no turbulence (read only)."""
    env = Environment()
    assert env.is_calm and env.gust_peak_n == 0.0 and env.wind_turb_ms == 0.0
    return env


def _world(f: Flight, vehicle: Vehicle, n_ticks: int, t_end: float, disturbed: bool
           ) -> _World:
    """The flight's world from the same ``Environment`` and SIM_* parameters the single
    vehicle would have; its random streams (gusts, turbulence) drawn here, per vehicle,
    in the order ``Environment`` draws them, so a result depends on nothing but the
    flight itself (not on N, the chunk or the thread)."""
    from mavquad.sim_plant.faults import SIM_PARAM_NAMES, SimFaults

    sim_over = [(k, v) for k, v in f.overrides.items() if k in SIM_PARAM_NAMES]
    if f.environment is None and not vehicle.faults and not sim_over:
        env = _calm_environment()  # (the default world: its seed would draw nothing)
    else:
        env = f.environment if f.environment is not None else Environment(seed=f.seed)
    if env.impulses:
        raise Unsupported("an environment with its own impulses")
    if any(m.t_s > 0.0 for m in env.motor_faults):
        raise Unsupported("a motor fault after t = 0")
    if f.environment is not None or vehicle.faults or sim_over:
        env = _copy_env(env)
        faults = SimFaults(env, seed=f.seed)  # SIM_* → wind, motor multipliers (as Simulation)
        faults.load(_sim_defaults())
        for name, value in vehicle.faults.items():
            faults.on_param(name, float(value))
        for name, value in sim_over:
            faults.on_param(name, float(value))
        sensor_faults = faults.active
    else:  # a fresh calm Environment, which the SIM_* defaults leave calm
        sensor_faults = False
    w = _World(sensor_faults=sensor_faults)
    if env.is_calm and not disturbed:
        return w
    eff = list(env.motor_mul)
    for m in env.motor_faults:
        eff[m.motor - 1] = m.efficiency * env.motor_mul[m.motor - 1]
    w.eff = (eff[0], eff[1], eff[2], eff[3])
    w.force0 = env.wind_force_nwu_n
    if disturbed:
        w.flags |= 4
    if env.gust_peak_n > 0.0:
        # Environment._extend_gusts' draws, all at once up to the end of the flight
        w.flags |= 2
        w.gust_dur = env.gust_duration_s
        rng = random.Random(env.seed ^ 0x5EED)
        horizon = 0.0
        while horizon <= t_end + env.gust_duration_s:
            horizon += rng.expovariate(1.0 / env.gust_period_s)
            az = rng.uniform(-math.pi, math.pi)
            mag = env.gust_peak_n * rng.uniform(0.3, 1.0)
            w.gusts.append((horizon, mag * math.cos(az), mag * math.sin(az), 0.0))
    if env.wind_speed_ms != 0.0 or env.wind_turb_ms != 0.0:
        w.flags |= 1
        d = math.radians(env.wind_dir_deg)
        wx = -env.wind_speed_ms * math.cos(d)
        wy = env.wind_speed_ms * math.sin(d)
        w.wind = (wx, wy)
        w.drag = env.wind_drag_coeff
        w.kwind = env.wind_drag_coeff * math.hypot(wx, wy)
        w.turb = env.wind_turb_ms
        if env.wind_turb_ms > 0.0:
            g = random.Random(env.seed ^ 0x7B2B).gauss
            w.gauss = [g(0.0, 1.0) for _ in range(2 * n_ticks)]
    return w


def _copy_env(env: Environment) -> Environment:
    """A fresh Environment with ``env``'s settings (its random streams from the start)."""
    return Environment(wind_force_nwu_n=env.wind_force_nwu_n, gust_peak_n=env.gust_peak_n,
                       gust_period_s=env.gust_period_s, gust_duration_s=env.gust_duration_s,
                       motor_faults=list(env.motor_faults), seed=env.seed,
                       wind_speed_ms=env.wind_speed_ms, wind_dir_deg=env.wind_dir_deg,
                       wind_turb_ms=env.wind_turb_ms, wind_drag_coeff=env.wind_drag_coeff,
                       motor_mul=env.motor_mul)


# --------------------------------------------------------------------------- running


def _threads() -> int:
    """numba threads for a launch: 1 inside a Dask worker (Dask owns the cores), else
    numba's default (one per core), or ``$MAVQUAD_BATCH_THREADS``."""
    import os

    import numba

    env = os.environ.get("MAVQUAD_BATCH_THREADS")
    if env:
        return max(1, min(int(env), numba.config.NUMBA_NUM_THREADS))
    if "distributed" in sys.modules:
        try:
            from distributed import get_worker

            get_worker()
            return 1
        except ValueError:
            pass
    return numba.config.NUMBA_NUM_THREADS


KERNEL_SENSING = ("perfect", "feedback-noise", "noisy")
"""The sensor models the kernel flies (all of them)."""


def compilable(f: Flight) -> bool:
    """The kernel can fly it (else it goes through ``run_scenario``)."""
    return f.controller in compiled.LAW_MODULES and f.sensors in KERNEL_SENSING


def run_flights(flights: Sequence[Flight], *, duration_s: float = 10.0,
                settle_s: float = 3.0, chunk_size: int = DEFAULT_CHUNK,
                keep: Iterable[int] = (), plain_fallback: bool = True) -> list[Any]:
    """Fly ``flights`` and return one ``mavquad.step.RunResult`` each, in order.

    Flights the kernel can fly (:func:`compilable`) go in chunks of ``chunk_size``
    vehicles of the same controller and scenario; the others (and any the kernel refuses:
    :class:`Unsupported`) through ``mavquad.step.run_scenario`` when ``plain_fallback``.
    ``keep``: indices whose trajectory (``t``, ``y``, ``state``) is kept."""
    from mavquad.step import SCENARIOS, run_scenario

    keep = set(keep)
    out: list[Any] = [None] * len(flights)
    groups: dict[tuple[str, str], list[int]] = {}
    plain: list[int] = []
    for i, f in enumerate(flights):
        if f.scenario not in SCENARIOS:
            raise KeyError(f"unknown scenario {f.scenario!r}")
        (groups.setdefault((f.controller, f.scenario), []) if compilable(f)
         else plain).append(i)
    parts = [(controller, scenario, idx[a:a + chunk_size])
             for (controller, scenario), idx in groups.items()
             for a in range(0, len(idx), chunk_size)]

    def collect(part: list[int], res: list[Any], refused: list[str]) -> None:
        for j, i in enumerate(part):
            if res[j] is None:
                if not plain_fallback:
                    raise Unsupported(refused[j])
                plain.append(i)
            else:
                out[i] = res[j]

    # a pipeline: the next chunk is set up (Python, holding the GIL) while the kernel flies
    # this one in another thread (compiled, without the GIL), so no core idles during the
    # set-up; the results are the same as one chunk after another
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="mavquad-batch") as pool:
        flying: tuple[Any, ...] | None = None
        for controller, scenario, part in parts:
            chunk = _prepare_chunk(controller, SCENARIOS[scenario],
                                   [flights[i] for i in part], duration_s, settle_s,
                                   [i in keep for i in part])
            launch = pool.submit(_launch, chunk) if chunk.ok else None
            if flying is not None:
                collect(flying[0], *_finish_chunk(flying[1], flying[2]))
            flying = (part, chunk, launch)
        if flying is not None:
            collect(flying[0], *_finish_chunk(flying[1], flying[2]))
    for i in sorted(plain):
        f = flights[i]
        out[i] = run_scenario(f.controller, f.gains, f.scenario, f.sensors, f.seed,
                              overrides=dict(f.overrides), duration_s=duration_s,
                              settle_s=settle_s, vehicle=f.vehicle,
                              controller_vehicle=f.controller_vehicle,
                              environment=f.environment, initial_euler_rad=f.initial_euler_rad)
    return out


@dataclass
class _Chunk:
    """A chunk set up for one kernel launch (:func:`_prepare_chunk`)."""

    controller: str
    scn: Any
    flights: list[Flight]
    setups: list[Any]
    refused: list[str]
    ok: list[int]
    kern: Any = None
    args: tuple[Any, ...] = ()
    dt: float = 0.0
    n_settle: int = 0
    n_meas: int = 0
    n_ss: int = 1
    axis: int = 0
    outputs: tuple[Any, ...] = ()
    threads: int = 1
    pre_roll: tuple[Any, ...] = ()
    """(expected, flown) pre-roll ticks per flown vehicle."""


_LAUNCH_LOCK = threading.Lock()
"""One kernel launch at a time in a process: numba's workqueue threading layer aborts the
process on two parallel launches at once (as when several threads of a Dask worker fly
chunks), and the kernel releases the GIL that used to keep them apart."""


def _launch(chunk: _Chunk) -> None:
    """The kernel launch of a prepared chunk (in any thread: the kernel holds no GIL)."""
    import numba

    from mavquad import batch

    with _LAUNCH_LOCK:
        numba.set_num_threads(chunk.threads)  # (a setting of the calling thread, in numba)
        # vehicles handed to the threads 8 at a time, not half each: a thread the set-up of
        # the next chunk slows down then takes fewer, and none waits for the other at the end
        old_chunksize = numba.set_parallel_chunksize(8)
        t0 = time.perf_counter()
        try:
            chunk.kern.fly(*chunk.args)
        finally:
            numba.set_parallel_chunksize(old_chunksize)
    batch.LAST_LAUNCH["vehicles"] = len(chunk.ok)
    batch.LAST_LAUNCH["ticks"] = chunk.n_settle + chunk.n_meas
    batch.LAST_LAUNCH["kernel_s"] = time.perf_counter() - t0
    batch.KERNEL_S[0] += batch.LAST_LAUNCH["kernel_s"]


def _noisy_row(vehicle: Vehicle, seed: int, euler0: tuple[float, float, float],
               shared: dict[tuple[int, Any], tuple[Any, ...]]) -> tuple[Any, ...]:
    """A noisy vehicle's arrays for the kernel: the sensor core's parameters, state and
    generator (``sim_plant/sensor_core.py``, as ``SensorSuite(vehicle.sensors, seed)``
    builds them), the estimator's gains (``Simulation``'s ``EstimatorGains()``) and the
    IMU's first reading: the body rates and specific force of the plant as
    ``run_scenario`` places it (``Plant.reset``). What does not depend on the seed is
    made once per vehicle object and initial attitude, in ``shared``."""
    from mavquad.flightcore.estimator import EstimatorGains
    from mavquad.flightcore.laws import estimation
    from mavquad.sim_plant import sensor_core
    from mavquad.sim_plant.plant import Plant
    from mavquad.sim_plant.sensors import mag_declination_rad
    from mavquad.step import START_ALT_M

    key = (id(vehicle), euler0)
    if key not in shared:
        spec = vehicle.sensors
        sp = sensor_core.params(spec, 0.0)
        gn = estimation.gains_array(EstimatorGains(), vehicle.airframe.gravity_mss,
                                    mag_declination_rad(spec.mag_field_ned_gauss))
        plant = Plant(vehicle, compiled=False)
        plant.reset(pos_nwu_m=(0.0, 0.0, START_ALT_M), euler_rad=euler0)
        imu0 = (*plant.body_rate_flu_rads(), *plant.specific_force_flu_mss())
        shared[key] = (np.asarray(sp, float), np.asarray(gn, float),
                       np.asarray(imu0, float))
    sp, gn, imu0 = shared[key]
    st, rng, q = sensor_core.new_state(sp, seed)
    return (sp, np.asarray(st, float), np.asarray(rng, np.int64), np.asarray(q, float), gn,
            imu0)


def _prepare_chunk(controller: str, scn: Any, flights: list[Flight], duration_s: float,
                   settle_s: float, keep: list[bool]) -> _Chunk:
    """Set up one kernel launch: every flight's arrays, or why the kernel refuses it."""
    from mavquad.batch import layout as L
    from mavquad.step import _AXIS_INDEX, DIST_T_S, START_ALT_M

    kern = compiled.kernel(controller)
    n = len(flights)
    gdt = records.LAW_GAINS[controller]
    coef = np.zeros((n, 21))
    cfg = np.zeros((n, L.N_CFG))
    eff = np.ones((n, 4))
    gains = np.zeros(n, gdt)
    lstate = np.zeros(n, records.LAW_STATE[controller])
    model = np.zeros(n, records.MODEL_DTYPE)
    s0 = np.zeros((n, 12))
    w0 = np.zeros((n, 4))
    rates0 = np.zeros((n, 3))
    ref_hold = np.zeros((n, records.N_R))
    ref_step = np.zeros((n, records.N_R))
    tab_of = np.full(n, -1, np.int64)
    tables: dict[int, int] = {}  # id(setup) → its row in ref_tab
    tab_rows: list[np.ndarray] = []
    world = np.zeros(n, np.int64)
    impulse = np.zeros((n, 6))
    fb_seed = np.ones((n, 6), np.int64)
    fb_coef = np.zeros((n, 4, fbn.N_CH))
    n_pre_of = np.ones(n, np.int64)  # pre-roll ticks (noisy: the kernel checks them)
    noisy_rows: dict[int, tuple[Any, ...]] = {}  # j → the sensor core's and estimator's
    noisy_shared: dict[tuple[int, Any], tuple[Any, ...]] = {}  # (their seed-free parts)
    worlds: list[_World | None] = []
    refused = [""] * n
    hold_r, step_r = ref_row(scn.hold_reference()), ref_row(scn.step_reference())
    setups = []
    dt0 = None
    # (within a chunk, what many flights share is computed once: a vehicle's coefficients,
    # the pre-roll of one vehicle in one world, a settling bound)
    coef_of: dict[int, np.ndarray] = {}
    pre_roll: dict[tuple[Any, ...], tuple[np.ndarray, np.ndarray]] = {}
    for j, f in enumerate(flights):
        vehicle = f.vehicle if f.vehicle is not None else _default_vehicle()
        nominal = f.controller_vehicle if f.controller_vehicle is not None else vehicle
        su = _controller_setup(controller, f.gains, f.overrides, nominal)
        n_pre = 1  # perfect sensing is ready at once
        if f.sensors == "noisy":
            n_pre = _noisy_preroll_ticks(vehicle, su.dt)
            if n_pre > 0:
                su = _controller_setup(controller, f.gains, f.overrides, nominal, n_pre)
        setups.append((su, vehicle))
        dt = su.dt
        if dt0 is None:
            dt0 = dt
        n_settle = int(round(settle_s / dt))
        n_meas = int(round(duration_s / dt))
        # plant.t_s after the pre-roll's steps (perfect sensing: one), + the settle
        t_step = n_pre * dt + n_settle * dt
        n_all = n_pre - 1 + n_settle + n_meas  # ticks after the first pre-roll tick
        try:
            if dt != dt0:
                raise Unsupported("a loop rate unlike the chunk's")
            if n_pre == 0:
                raise Unsupported("an estimator that is not ready in the pre-roll")
            phi0, th0, _ = f.initial_euler_rad
            if math.acos(max(-1.0, min(1.0, math.cos(phi0) * math.cos(th0)))) > 0.43:
                # the arming checks refuse it ("Leaning"): run_scenario says so at once
                raise Unsupported("a start leaning beyond the arming check")
            wd = _world(f, vehicle, n_all, (n_all + 1) * dt, scn.disturbed)
            if f.sensors == "noisy" and wd.sensor_faults:
                raise Unsupported("sensor faults (SIM_*) with the noisy sensors")
        except Unsupported as exc:
            refused[j] = str(exc)
            worlds.append(None)
            continue
        worlds.append(wd)
        air, mot = vehicle.airframe, vehicle.motors
        if id(air) not in coef_of:
            coef_of[id(air)] = pack_coefficients(ModelCoefficients.from_airframe(air))
        coef[j] = coef_of[id(air)]
        gains[j] = su.gains_rec[0]
        model[j] = su.model_rec[0]
        phi0, th0, psi0 = f.initial_euler_rad
        s0[j] = (0.0, 0.0, 0.0, 0.0, START_ALT_M, 0.0, phi0, 0.0, th0, 0.0, psi0, 0.0)
        eff[j] = wd.eff
        world[j] = wd.flags
        if f.sensors == "feedback-noise":
            world[j] |= L.W_FB_NOISE
            fb_seed[j] = fbn.seed_state(f.seed)
            fb_coef[j] = fbn.coefficients(vehicle.sensors, dt)
        if f.sensors == "noisy":
            world[j] |= L.W_NOISY
            n_pre_of[j] = n_pre
            noisy_rows[j] = _noisy_row(vehicle, f.seed, f.initial_euler_rad, noisy_shared)
        t0 = t_step + DIST_T_S
        impulse[j, :3] = scn.force_nwu_n
        impulse[j, 3:] = scn.torque_n
        tau = mot.time_constant_s if mot.model == "lag" else 0.0
        cfg[j, L.C_DT] = dt
        cfg[j, L.C_HOLD0] = 1.0 if su.hold0 else 0.0
        cfg[j, L.C_W_HOVER] = min(max(air.hover_omega_rads, mot.omega_min_rads),
                                  mot.omega_max_rads)
        cfg[j, L.C_MAX_TILT] = su.max_tilt
        cfg[j, L.C_SUP_TILT_COS] = su.sup_tilt_cos
        cfg[j, L.C_SUP_RATE] = su.sup_rate
        cfg[j, L.C_MIX_B:L.C_W2MAX + 1] = su.mix
        cfg[j, L.C_WMIN] = mot.omega_min_rads
        cfg[j, L.C_WMAX] = mot.omega_max_rads
        cfg[j, L.C_TAU] = tau
        cfg[j, L.C_T_STEP] = t_step
        cfg[j, L.C_IMP_T0] = t0
        cfg[j, L.C_IMP_T1] = t0 + scn.pulse_s
        cfg[j, L.C_WIND_X], cfg[j, L.C_WIND_Y] = wd.wind
        cfg[j, L.C_DRAG] = wd.drag
        cfg[j, L.C_KWIND] = wd.kwind
        cfg[j, L.C_TURB] = wd.turb
        cfg[j, L.C_GUST_DUR] = wd.gust_dur
        cfg[j, L.C_FX0:L.C_FZ0 + 1] = wd.force0
        # the pre-roll's one plant step (run_scenario: rotors commanded to the hover speed,
        # clamped to the motors' limits; the state put back afterwards): the rotor speeds
        # it leaves, and the body rates the supervisor sees on the first tick
        w_h = air.hover_omega_rads
        w_c = mot.omega_min_rads if w_h < mot.omega_min_rads else \
            mot.omega_max_rads if w_h > mot.omega_max_rads else w_h
        pre_key = (id(vehicle), wd.force0, wd.eff, f.initial_euler_rad, dt)
        if pre_key not in pre_roll:
            s_pre, w_pre, out9 = s0[j].copy(), np.full(4, w_h), np.zeros(9)
            ext = np.array([*wd.force0, 0.0, 0.0, 0.0])
            rk4_step_fast(coef[j], s_pre, w_pre, np.full(4, w_c), tau, dt, eff[j], ext, out9)
            pre_roll[pre_key] = (w_pre, out9[3:6])
        w0[j], rates0[j] = pre_roll[pre_key]
        if f.sensors == "noisy":  # (the kernel flies the pre-roll itself, from the reset)
            w0[j] = w_h
        ref_hold[j] = hold_r
        ref_step[j] = step_r
        if su.shaper is not None:
            if id(su) not in tables:
                tables[id(su)] = len(tab_rows)
                tab_rows.append(shaped_references(su.shaper, scn.hold_reference(),
                                                  scn.step_reference(), dt, t_step,
                                                  n_settle + n_meas, n_pre))
            tab_of[j] = tables[id(su)]
    ok = [j for j in range(n) if worlds[j] is not None]
    chunk = _Chunk(controller, scn, flights, setups, refused, ok, threads=_threads())
    if not ok:
        return chunk
    assert dt0 is not None
    dt = dt0
    n_settle = int(round(settle_s / dt))
    n_meas = int(round(duration_s / dt))
    n_ss = max(1, int(round(1.0 / dt))) if dt > 0 else 1
    g_max = max([1] + [len(worlds[j].gusts) for j in ok])  # type: ignore[union-attr]
    n_gauss = max([1] + [len(worlds[j].gauss) for j in ok])  # type: ignore[union-attr]
    gusts = np.zeros((n, g_max, 4))
    n_gusts = np.zeros(n, np.int64)
    gauss = np.zeros((n, n_gauss))
    for j in ok:
        wd = worlds[j]
        assert wd is not None
        if wd.gusts:
            gusts[j, :len(wd.gusts)] = wd.gusts
            n_gusts[j] = len(wd.gusts)
        if wd.gauss:
            gauss[j, :len(wd.gauss)] = wd.gauss
    # the noisy vehicles' sensor models and estimators (zeros elsewhere: never read)
    from mavquad.flightcore.estimator import EstimatorGains
    from mavquad.flightcore.laws import estimation
    from mavquad.sim_plant import sensor_core

    rows = [noisy_rows[j] for j in ok if j in noisy_rows]
    n_sp = max([1] + [len(r[0]) for r in rows])
    n_st = max([1] + [len(r[1]) for r in rows])
    nz_sp = np.zeros((n, n_sp))
    nz_st = np.zeros((n, n_st))
    nz_rng = np.ones((n, sensor_core.N_STREAMS, sensor_core.N_WORDS), np.int64)
    nz_q = np.zeros((n, max([1] + [len(r[3]) for r in rows])))
    nz_gn = np.zeros((n, estimation.N_G))
    imu0 = np.zeros((n, 6))
    for j, (sp, st, rng, q, gn, i0) in noisy_rows.items():
        nz_sp[j, :len(sp)] = sp
        nz_st[j, :len(st)] = st
        nz_rng[j] = rng
        nz_q[j, :len(q)] = q
        nz_gn[j] = gn
        imu0[j] = i0
    n_hist = EstimatorGains().history_len
    pre_max = int(n_pre_of.max()) if len(ok) else 1
    n_pre_out = np.zeros(n, np.int64)
    slot = np.full(n, -1, np.int64)
    kept = [j for j in ok if keep[j]]
    for s_i, j in enumerate(kept):
        slot[j] = s_i
    traj = np.full((max(1, len(kept)), n_meas + 1 if kept else 1, 12), np.nan)
    acc = np.zeros((n, L.N_ACC))
    why = np.zeros(n, np.int64)
    why_k = np.zeros(n, np.int64)
    why_v = np.zeros((n, 3))
    sel = np.array(ok, np.int64)
    if len(ok) < n:  # fly only the accepted ones (compact copies)
        arrays = [a[sel] for a in (coef, cfg, eff, gains, lstate, model, s0, w0, rates0,
                                   ref_hold, ref_step, tab_of, world, gusts, n_gusts, gauss,
                                   impulse, fb_seed, fb_coef, nz_sp, nz_st, nz_rng, nz_q,
                                   nz_gn, imu0)]
        slot_k = slot[sel]
        acc_k, why_k_, whyk_k, whyv_k = acc[sel], why[sel], why_k[sel], why_v[sel]
        pre_k, pre_out_k = n_pre_of[sel], n_pre_out[sel]
    else:
        arrays = [coef, cfg, eff, gains, lstate, model, s0, w0, rates0, ref_hold, ref_step,
                  tab_of, world, gusts, n_gusts, gauss, impulse, fb_seed, fb_coef, nz_sp,
                  nz_st, nz_rng, nz_q, nz_gn, imu0]
        slot_k, acc_k, why_k_, whyk_k, whyv_k = slot, acc, why, why_k, why_v
        pre_k, pre_out_k = n_pre_of, n_pre_out
    axis = _AXIS_INDEX[scn.axis]
    dist_t = DIST_T_S if scn.disturbed else -1.0
    ref_tab = np.stack(tab_rows) if tab_rows else np.zeros((1, 1, records.N_R))
    chunk.kern = kern
    chunk.args = (*arrays, n_hist, pre_max, ref_tab, n_settle, n_meas, axis, float(scn.step),
                  float(scn.pre_step_value), dist_t, n_ss, acc_k, why_k_, whyk_k, whyv_k,
                  traj, slot_k, pre_out_k)
    chunk.pre_roll = (pre_k, pre_out_k)
    chunk.dt, chunk.n_settle, chunk.n_meas, chunk.n_ss, chunk.axis = (
        dt, n_settle, n_meas, n_ss, axis)
    chunk.outputs = (acc_k, why_k_, whyk_k, whyv_k, traj, slot_k)
    return chunk


def _finish_chunk(chunk: _Chunk, launch: Future[None] | None = None
                  ) -> tuple[list[Any], list[str]]:
    """(RunResult or None where refused, why refused) of a flown chunk; ``launch`` its
    kernel launch where it runs in another thread (waited for here)."""
    from mavquad.bounds import settling_bound_s
    from mavquad.step import RunResult

    if launch is not None:
        launch.result()
    scn, dt = chunk.scn, chunk.dt
    results: list[Any] = [None] * len(chunk.flights)
    if not chunk.ok:
        return results, chunk.refused
    acc_k, why_k_, whyk_k, whyv_k, traj, slot_k = chunk.outputs
    bounds: dict[tuple[int, float], float] = {}
    from mavquad.batch import layout as L

    expected, flown = chunk.pre_roll
    for pos, j in enumerate(chunk.ok):
        f = chunk.flights[j]
        su, vehicle = chunk.setups[j]
        if flown[pos] != expected[pos] or why_k_[pos] == L.PRE_ROLL:
            # this vehicle's estimator was ready at another tick than its sensor set's
            # (the kernel stopped it there): the plain path flies it
            chunk.refused[j] = (f"a pre-roll of {int(flown[pos])} ticks, not "
                                f"{int(expected[pos])}")
            continue
        res = RunResult(chunk.controller, f.gains, scn.name, f.sensors, f.seed,
                        overrides=dict(f.overrides))
        b_key = (id(vehicle), su.max_tilt)
        if b_key not in bounds:
            bounds[b_key] = settling_bound_s(vehicle, scn.axis, scn.step, su.max_tilt)
        res.bound_s = bounds[b_key]
        _finish(res, acc_k[pos], int(why_k_[pos]), int(whyk_k[pos]), whyv_k[pos], dt,
                chunk.n_settle, chunk.n_meas, chunk.n_ss, float(scn.step), scn.disturbed,
                traj[slot_k[pos]] if slot_k[pos] >= 0 else None, chunk.axis,
                float(scn.pre_step_value))
        results[j] = res
    return results, chunk.refused


def reason_text(code: int, v: np.ndarray) -> str:
    """The words ``mavquad.step.run_scenario`` gives a divergence of kernel code ``code``
    (values ``v``)."""
    from mavquad.batch import layout as L
    from mavquad.step import TILT_LIMIT_RAD

    if code == L.NONFINITE_STATE:
        return "non-finite state"
    if code == L.SUP_NONFINITE:
        return "supervisor stopped the motors: non-finite controller output"
    if code == L.SUP_TILT:
        return f"supervisor stopped the motors: tilt {v[0]:.2f} rad beyond SUP_TILT_MAX"
    if code == L.SUP_RATE:
        return (f"supervisor stopped the motors: body rate {v[0]:.1f} rad/s beyond "
                f"SUP_RATE_MAX")
    if code == L.TILT:
        return f"tilt {v[0]:.2f} rad > {TILT_LIMIT_RAD} rad"
    if code == L.BOX_XY:
        return f"left the box: x = {v[0]:.0f} m, y = {v[1]:.0f} m"
    return f"left the box: z = {v[0]:.2f} m"


def _finish(res: Any, a: np.ndarray, why: int, why_k: int, why_v: np.ndarray, dt: float,
            n_settle: int, n_meas: int, n_ss: int, step: float, disturbed: bool,
            traj: np.ndarray | None, axis: int, pre: float) -> None:
    """Fill a RunResult from the kernel's accumulators (tools/step.py step_metrics and
    run_scenario's arithmetic on the streamed sums)."""
    from mavquad.batch import layout as L
    from mavquad.step import DIST_T_S, _num

    if why != L.OK:
        res.diverged = {"t_s": round(why_k * dt, 4), "reason": reason_text(why, why_v)}
        if why_k <= 0:
            return  # in the settle: nothing measured
    last = int(a[L.A_LAST])
    if traj is not None:
        res.t = np.arange(last + 1) * dt
        res.state = traj[:last + 1].copy()
        res.y = res.state[:, axis] - pre
    res.max_tilt_rad = float(math.acos(max(-1.0, min(1.0, a[L.A_MIN_COS])))) \
        if math.isfinite(a[L.A_MIN_COS]) else math.nan
    if last > 1 and a[L.A_CHAT_N] > 0:
        res.chatter_rads = float(math.sqrt(a[L.A_CHAT_SUM] / a[L.A_CHAT_N]))
    res.saturation_s = float(a[L.A_SAT] * dt)
    if res.diverged is not None:
        return
    n = n_meas
    if a[L.A_REACHED] > 0.0:
        # T[up] − T[lo] with T = arange(n + 1)·dt, as control.step_info
        rise: float | None = (a[L.A_UP] * dt - a[L.A_LO] * dt) if a[L.A_UP] >= 0 else math.nan
        settled = int(a[L.A_LAST_OUT]) + 1
        settle: float | None = settled * dt if settled < n + 1 else math.nan
        dy = abs(a[L.A_YMAX]) - abs(step)
        overshoot: float | None = abs(100.0 * dy / step) if dy > 0 else 0.0
    else:
        rise = settle = None
        overshoot = 0.0
    m: dict[str, float | None] = {
        "rise_s": _num(rise), "settling_s": _num(settle), "overshoot_pct": _num(overshoot),
        "ss_error": float(a[L.A_SS_SUM] / min(n_ss, n + 1)),
        "rms_error": float(math.sqrt(a[L.A_SQ_SUM] / (n + 1))),
    }
    if disturbed:
        any_after = a[L.A_DIST_PEAK] >= 0.0  # (a sample at t >= DIST_T_S exists)
        m["dist_peak_error"] = float(a[L.A_DIST_PEAK]) if any_after else None
        lo = int(a[L.A_DIST_LAST_OUT])
        if lo < 0:
            m["dist_recovery_s"] = 0.0
        elif lo + 1 < n + 1:
            m["dist_recovery_s"] = float((lo + 1) * dt - DIST_T_S)
        else:
            m["dist_recovery_s"] = None
    res.metrics = m


def tiny_flight(law: str) -> None:
    """Fly one vehicle for a few ticks with ``law``'s kernel (loads or compiles it)."""
    run_flights([Flight(law, "tuned", "z")], duration_s=0.01, settle_s=0.01,
                plain_fallback=False)
