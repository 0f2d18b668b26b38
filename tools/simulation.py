"""Where the parts are wired together: plant, sensors, flight controller, bridge; and the
fixed-rate runner that paces them in real time, at a speed-up, or in lockstep.

One tick, in order::

    bridge.poll()                  commands, setpoints, parameter changes (top of tick)
    frame = sensors.sample(plant)  what the hardware would measure now
    omega = fc.tick(frame)         estimator → mode → controller → mixer → supervisor
    publish_events()               only if the flight core said something this tick
    onboard_log.tick()             only with an onboard log (tools/onboard_log.py)
    plant.set_motor_commands(omega); plant.step(dt)
    monitors                       every MONITOR_RATE_HZ-th of a second only
    bridge.send_due()              telemetry due at the new simulated time

Flight events (``FlightController.event``: arming, modes, take-off, landing, supervisor
stops, …) leave the flight core at one point only, :meth:`Simulation.publish_events`:
drained once, stamped with simulated time and handed to every subscriber in
``event_sinks`` (the bridge's STATUSTEXT sender, the terminal, the run's summary). A
quiet tick pays one truth test on the event queue for this. With no subscriber the events
stay in the flight core's (bounded) queue, for ``fc.drain_events()``.

Simulated time is the plant's (a step count times dt); the bridge and the flight
controller get it through the frames and the injected clock, never from the wall.
"""

from __future__ import annotations

import copy
import gc
import math
import os
import sys
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

from mavquad.flightcore.controllers.base import REGISTRY, PlantModel
from mavquad.flightcore.estimator import ComplementaryEstimator, EstimatorGains, TruthEstimator
from mavquad.flightcore.flight_controller import PRESETS, FlightController, all_param_defs
from mavquad.flightcore.params import ParamDef, ParamStore, ParamValueError
from mavquad.flightcore.types import SensorFrame, StateEstimate, StatusEvent, Telemetry, TruthSample
from mavquad.onboard_log import OnboardLog, log_param_defs, onboard_log_dir
from mavquad.sim_plant.environment import Environment
from mavquad.sim_plant.faults import SimFaults, sim_param_defs
from mavquad.sim_plant.plant import Plant
from mavquad.sim_plant.sensors import PerfectSensing, SensorSuite
from mavquad.sim_plant.vehicle import SENSOR_MODELS, Vehicle, VehicleFileError, load_vehicle


class SensorModel(Protocol):
    def sample(self, plant: Plant) -> SensorFrame: ...


EventSink = Callable[[float, StatusEvent], None]
"""A subscriber to flight events: called with (simulated time [s], event)."""

MONITOR_RATE_HZ = 20.0
"""How often :meth:`Simulation.add_monitor` functions run [Hz of simulated time]."""


@dataclass(slots=True)
class SimConfig:
    loop_rate_hz: float = 400.0
    physics_substeps: int = 1
    """Plant RK4 steps per flight-loop tick (see README: 1 is within 1e-6 m of scipy)."""
    controller: str | None = None
    """Registry name; None keeps CTRL_TYPE (from the parameter file, else PID)."""
    gains: str | None = None
    """"tuned" or "thesis" written into the gains; None keeps the stored gains."""
    sensors: str = "noisy"
    """"noisy": the IMU/baro/mag/GPS models and the estimator; "perfect": true state;
    "feedback-noise": the true state plus the estimator's measured errors
    (sim_plant/feedback_noise.py)."""
    seed: int = 0
    vehicle_file: Path | None = None
    params_file: Path | None = None
    param_overrides: tuple[tuple[str, float], ...] = ()
    """(NAME, value) set for this run after gains and controller, not saved to the file."""
    environment: Environment | None = None
    initial_alt_m: float = 0.0
    log_dir: Path | None = None
    """Where the onboard DataFlash logs go (``NNNNNNNN.BIN`` + ``LASTLOG.TXT``); None: a
    ``logs`` directory beside ``params_file``, or no onboard log without one
    (:func:`mavquad.onboard_log.onboard_log_dir`). The log subscribes to the flight events
    (its MSG messages), so with one ``fc.drain_events()`` finds them already delivered."""
    battery: str | None = None
    """The pack's model: None keeps the vehicle file's ``[battery] model`` ("lipo" by
    default); "ideal" is a pack that cannot run out (the step scenarios and the long
    benchmark runs fly on it, so that their figures do not depend on the pack)."""
    vehicle: Vehicle | None = None
    """The plant's vehicle as an object (a perturbed one, say); None loads
    ``vehicle_file``."""
    coast: bool = True
    """In lockstep (``run_for``, ``Runner`` without a speed-up), fly the ticks in which
    the flight controller has nothing to decide in the compiled vehicle core
    (``mavquad.vehicle_core``): the same numbers, several ticks per call. False: every
    tick is :meth:`Simulation.tick` (a test that watches each tick's calls wants that;
    ``MAVQUAD_CORE=0`` does the same for every vehicle)."""
    controller_vehicle: Vehicle | None = None
    """The vehicle the flight controller believes it flies: its nominal model (the laws'
    m, I, b, d, l), its mixer and its rotor limits. None: the plant's own (no model
    mismatch). ``mavquad sweep`` flies perturbed plants with the nominal model here."""


def simulation_param_defs() -> list[ParamDef]:
    """Every parameter a simulated vehicle has: the flight core's (with the registered
    controllers') and the simulator's own (SIM_*, SYS_FAILURE_EN)."""
    return all_param_defs() + sim_param_defs() + log_param_defs()


def plant_model_of(vehicle: Vehicle) -> PlantModel:
    """The flight controller's nominal airframe model, from the vehicle description."""
    a = vehicle.airframe
    return PlantModel(
        m=a.mass_kg, g=a.gravity_mss, l=a.arm_length_m, b=a.thrust_coeff_b,
        d=a.drag_coeff_d, ixx=a.ixx_kgm2, iyy=a.iyy_kgm2, izz=a.izz_kgm2,
        ir=a.rotor_inertia_kgm2, kx=a.kx, ky=a.ky, kz=a.kz, kphi=a.kphi, ktheta=a.ktheta,
        kpsi=a.kpsi, omega_max_rads=vehicle.motors.omega_max_rads,
    )


class Simulation:
    """The whole vehicle: plant + sensors + flight controller (+ an optional bridge)."""

    def __init__(self, cfg: SimConfig | None = None) -> None:
        cfg = cfg or SimConfig()
        self.cfg = cfg
        self.vehicle = cfg.vehicle if cfg.vehicle is not None else load_vehicle(cfg.vehicle_file)
        if cfg.battery is not None:
            self.vehicle = replace(self.vehicle,
                                   battery=replace(self.vehicle.battery, model=cfg.battery))
        self.dt_s = 1.0 / cfg.loop_rate_hz
        self.plant = Plant(self.vehicle, cfg.environment or Environment(seed=cfg.seed),
                           substeps=cfg.physics_substeps)
        self.plant.reset(pos_nwu_m=(0.0, 0.0, cfg.initial_alt_m))
        self.params = ParamStore(simulation_param_defs(), path=cfg.params_file)
        # the simulator's own parameters (SIM_*, SYS_FAILURE_EN): faults of the world
        self.faults = SimFaults(self.plant.environment, seed=cfg.seed)
        self.faults.load(self.params.values())
        self.params.subscribe(self.faults.on_param)
        estimator = self._make_sensing()
        nominal = cfg.controller_vehicle or self.vehicle
        self.fc = FlightController(plant_model_of(nominal), self.params, estimator,
                                   cfg.loop_rate_hz, nominal.motors.omega_min_rads)
        self.fc.fault_injector = self.faults.inject
        # per-run overrides: in force for this run, never written to the parameter file
        # (it keeps what a ground station stored; see ParamStore.overriding)
        with self.params.overriding():
            for name, value in self.vehicle.faults.items():  # the vehicle file's [faults]
                r = self.params.set(name, value)
                if not r.ok:
                    raise VehicleFileError(f"{self.vehicle.source}: [faults] {r.reason}")
            if cfg.gains is not None:
                if cfg.gains not in PRESETS:
                    raise ValueError(f"unknown gain preset {cfg.gains!r}: {PRESETS}")
                self.params.set("CTRL_PRESET", PRESETS.index(cfg.gains))
            if cfg.controller is not None:
                if cfg.controller not in REGISTRY:
                    raise ValueError(f"unknown controller {cfg.controller!r}: "
                                     f"{sorted(REGISTRY)}")
                self.params.set("CTRL_TYPE", REGISTRY[cfg.controller].number)
            for name, value in cfg.param_overrides:  # --param, last
                r = self.params.set(name, value)
                if not r.ok:
                    raise ParamValueError(f"{name}={value}: {r.reason}")
        self.plant.battery.follow_params(self.params)  # SIM_BATT_VOLTAGE
        self.fc.drain_events()
        self.fc.wall_clock = time.monotonic
        self.bridge: Any = None
        self.ticks = 0
        self._core: Any = False
        self.hooks: list[Callable[[Simulation], None]] = []
        self.event_sinks: list[EventSink] = []
        self._fc_events = self.fc.event_queue
        self.monitors: list[Callable[[Simulation], None]] = []
        self._monitor_every = max(1, round(cfg.loop_rate_hz / MONITOR_RATE_HZ))
        self._next_monitor_tick = sys.maxsize
        self._crash_told = False
        self.add_monitor(Simulation._watch_crash)
        self.onboard_log: OnboardLog | None = None
        """The onboard DataFlash log (None without a log directory)."""
        log_dir = onboard_log_dir(cfg.log_dir, cfg.params_file)
        if log_dir is not None:
            self.onboard_log = OnboardLog(self.fc, log_dir, cfg.loop_rate_hz)
            self.event_sinks.append(self.onboard_log.on_event)

    def _make_sensing(self) -> Any:
        """Build the sensor model (``self.sensors``) and return its estimator."""
        cfg = self.cfg
        if cfg.sensors == "perfect":
            self.sensors: SensorModel = PerfectSensing(self.vehicle.sensors)
            return TruthEstimator(self.vehicle.airframe.gravity_mss)
        if cfg.sensors == "noisy":
            self.sensors = SensorSuite(self.vehicle.sensors, seed=cfg.seed)
            self.sensors.faults = self.faults
            return ComplementaryEstimator(
                EstimatorGains(), gravity_mss=self.vehicle.airframe.gravity_mss,
                mag_declination_rad=self.sensors.mag_declination_rad)
        if cfg.sensors == "feedback-noise":
            from mavquad.sim_plant.feedback_noise import FeedbackNoiseEstimator

            self.sensors = PerfectSensing(self.vehicle.sensors)
            return FeedbackNoiseEstimator(self.vehicle.sensors, 1.0 / cfg.loop_rate_hz,
                                          cfg.seed, self.vehicle.airframe.gravity_mss)
        raise ValueError(f"unknown sensor model {cfg.sensors!r} "
                         f"(one of {', '.join(SENSOR_MODELS)})")

    def _watch_crash(self) -> None:
        """The simulator's impact detector (a monitor): a touchdown beyond the airframe's
        crash limits (plant GroundEvent "crash") is reported to the flight core as a
        crash, which disarms it (never "Landed")."""
        if not self.plant.crashed or self._crash_told:
            return
        self._crash_told = True
        ev = next((e for e in reversed(self.plant.events) if e.kind == "crash"), None)
        g = self.vehicle.ground
        if ev is not None and ev.speed_ms > g.crash_speed_ms:
            why = f"Impact={ev.speed_ms:.1f}>{g.crash_speed_ms:.1f} m/s"
        elif ev is not None:
            why = f"Tilt={math.degrees(ev.tilt_rad):.0f}>" \
                  f"{math.degrees(g.crash_tilt_rad):.0f} deg at impact"
        else:
            why = "hit the ground"
        self.fc.report_crash(why)
        self.publish_events()

    def reset(self) -> None:
        """Reboot the vehicle without restarting the process (after a crash, say): the
        plant back at home, on the ground, at rest; sensors, estimator and flight
        controller fresh (disarmed, STABILIZE); parameters, the mission, the links and
        the simulated clock (it keeps counting) kept. PREFLIGHT_REBOOT_SHUTDOWN runs
        this too."""
        self.plant.reset(pos_nwu_m=(0.0, 0.0, 0.0))
        self.faults.clear_injected()  # INJECT_FAILURE's faults; the SIM_* ones stay
        self.fc.reboot(self._make_sensing())
        self._fc_events = self.fc.event_queue
        self._crash_told = False
        if self.onboard_log is not None:
            self.onboard_log.reboot()
        self.publish_events()

    reboot = reset

    def close(self) -> None:
        """End the run: the onboard log's last bytes go to its file (waits for them)."""
        if self.onboard_log is not None:
            self.onboard_log.shutdown()

    @property
    def t_s(self) -> float:
        """Simulated time since boot [s]."""
        return self.plant.t_s

    def clock(self) -> float:
        return self.plant.t_s

    def attach_bridge(self, bridge: Any) -> None:
        """Wire ``bridge`` in: it is polled and served every tick, sends every flight
        event as STATUSTEXT (first among the subscribers), and its own requests for
        pending events (after a COMMAND_ACK) come here, so every subscriber sees them."""
        self.bridge = bridge
        bridge.store_wait = True  # lockstep unless a paced Runner says otherwise
        self.event_sinks.insert(0, bridge.on_event)
        bridge.wall_clock = self.fc.wall_clock
        bridge.reboot_handler = self.reset
        bridge.take_events_from(self.publish_events)
        if self.onboard_log is not None:
            self.onboard_log.to_global = bridge.origin.global_from_nwu
            self.onboard_log.boot_epoch_s = bridge.boot_epoch_us / 1e6
            bridge.attach_onboard_log(self.onboard_log)

    def publish_events(self) -> int:
        """Drain the flight core's pending events, stamp them with the simulated time
        and hand each to every subscriber, in order; returns how many. With no
        subscriber they stay queued in the flight core (``fc.drain_events()``)."""
        queue = self._fc_events
        if not queue or not self.event_sinks:
            return 0
        t = self.plant.t_s
        sinks = self.event_sinks
        n = 0
        while queue:
            ev = queue.popleft()
            n += 1
            for sink in sinks:
                sink(t, ev)
        return n

    def announce(self, severity: int, text: str) -> None:
        """An event from outside the flight core (a monitor's warning): to every
        subscriber at once, as the flight core's own (STATUSTEXT: ≤ 50 characters)."""
        self.publish_events()  # keep the order in which things were said
        ev = StatusEvent(int(severity), text[:50])
        t = self.plant.t_s
        for sink in self.event_sinks:
            sink(t, ev)

    def add_monitor(self, monitor: Callable[[Simulation], None]) -> None:
        """Call ``monitor(sim)`` at :data:`MONITOR_RATE_HZ` (after the plant step), so
        a per-tick cost stays one integer comparison."""
        self.monitors.append(monitor)
        self._next_monitor_tick = min(self._next_monitor_tick, self.ticks + 1)

    @property
    def monitor_period_s(self) -> float:
        """Simulated time between two monitor calls [s]."""
        return self._monitor_every * self.dt_s

    def _run_monitors(self) -> None:
        self._next_monitor_tick = self.ticks + self._monitor_every
        for monitor in self.monitors:
            monitor(self)

    def tick(self, top: bool = True) -> None:
        """One flight-loop iteration (see the module docstring); ``top=False``: the top
        of the tick (the links' poll, the hooks) ran already (in the vehicle core)."""
        bridge = self.bridge
        if top:
            if bridge is not None:
                bridge.poll()
            for hook in self.hooks:
                hook(self)
        frame = self.sensors.sample(self.plant)
        omega = self.fc.tick(frame)
        onboard_log = self.onboard_log
        if onboard_log is not None:
            onboard_log.tick()
        if self._fc_events and self.event_sinks:  # said this tick, and someone listens
            self.publish_events()
        self.plant.set_motor_commands(omega)
        self.plant.step(self.dt_s)
        self.ticks += 1
        if self.ticks >= self._next_monitor_tick:
            self._run_monitors()
        if bridge is not None:
            bridge.send_due()

    def run_for(self, seconds: float) -> None:
        """Lockstep: ``seconds`` of simulated time as fast as the machine goes."""
        self.run_ticks(int(round(seconds / self.dt_s)))

    def run_ticks(self, n: int) -> None:
        """Lockstep: ``n`` ticks, as many of them as it can in the vehicle core
        (``mavquad.vehicle_core``: the same numbers as ``n`` calls of :meth:`tick`)."""
        core = self.core
        if core is None:
            tick = self.tick
            for _ in range(n):
                tick()
            return
        advance = core.advance
        while n > 0:
            n -= advance(n)

    @property
    def core(self) -> Any:
        """The vehicle core that coasts this simulation in lockstep
        (``mavquad.vehicle_core.VehicleCore``), or None (``SimConfig.coast`` False,
        ``MAVQUAD_CORE=0``, or no compiled path)."""
        core = self._core
        if core is False:
            from mavquad.flightcore.compiled import use_compiled

            core = None
            if (self.cfg.coast and use_compiled()
                    and os.environ.get("MAVQUAD_CORE", "1") != "0"):
                from mavquad.vehicle_core import VehicleCore

                core = VehicleCore(self)
            self._core = core
        return core

    def run_until(self, predicate: Callable[[Simulation], bool], timeout_s: float) -> bool:
        """Lockstep until ``predicate(sim)`` holds (checked after every tick) or
        ``timeout_s`` simulated seconds pass; True if it held."""
        end = self.t_s + timeout_s
        while self.t_s < end:
            self.tick()
            if predicate(self):
                return True
        return False

    # ---------------------------------------------------------------- reading the state
    def truth(self) -> TruthSample:
        """The plant's true state now (NWU position [m], velocity [m/s], Euler angles
        (φ, ϑ, ψ) [rad], their rates [rad/s])."""
        return self.plant.truth()

    def estimate(self) -> StateEstimate:
        """What the flight controller believes (from the sensors through the estimator;
        the truth itself with ``sensors="perfect"``); a copy, kept as it is."""
        return copy.copy(self.fc.est)

    def telemetry(self) -> Telemetry:
        """The flight controller's snapshot: mode, armed, estimate, reference, effort,
        mixer output, sensor samples, failsafe reason (what the MAVLink streams send)."""
        return self.fc.telemetry()


# --------------------------------------------------------------------------- pacing


@dataclass(slots=True)
class PacingStats:
    """Real-time pacing figures: lateness of each tick's start against its absolute
    deadline (kept for the last ``window`` ticks, so memory stays bounded)."""

    window: int = 24000
    lateness_s: array = field(default_factory=lambda: array("d"))
    ticks: int = 0
    missed: int = 0
    """Ticks that started more than one period late."""
    resyncs: int = 0
    """Times the schedule was abandoned and restarted (more than 0.5 s behind)."""
    wall_start_s: float = 0.0
    sim_start_s: float = 0.0
    first_tick_wall_s: float = 0.0
    last_tick_wall_s: float = 0.0
    last_tick_index: int = 0
    period_s: float = 0.0

    def record(self, late_s: float, period_s: float) -> None:
        self.ticks += 1
        if late_s > period_s:
            self.missed += 1
        if len(self.lateness_s) < self.window:
            self.lateness_s.append(late_s)
        else:
            self.lateness_s[self.ticks % self.window] = late_s

    def summary(self, wall_now_s: float, sim_now_s: float, speedup: float) -> dict[str, float]:
        import numpy as np

        lat = np.asarray(self.lateness_s) * 1e6 if len(self.lateness_s) else np.zeros(1)
        # drift: how far the last tick's start strayed from where an ideal clock puts it,
        # counted from the first tick (absolute deadlines keep this at the lateness noise)
        ideal = self.last_tick_index * self.period_s
        drift_s = (self.last_tick_wall_s - self.first_tick_wall_s) - ideal
        return {
            "ticks": self.ticks,
            "lateness_p50_us": float(np.percentile(lat, 50)),
            "lateness_p99_us": float(np.percentile(lat, 99)),
            "lateness_max_us": float(lat.max()),
            "missed_deadlines": self.missed,
            "missed_fraction": self.missed / max(1, self.ticks),
            "resyncs": self.resyncs,
            "drift_ms": drift_s * 1e3,
            "wall_s": wall_now_s - self.wall_start_s,
            "sim_s": sim_now_s - self.sim_start_s,
        }


class Runner:
    """Paces a :class:`Simulation`: ``speedup`` None = lockstep (as fast as possible),
    1 = real time, X = X times real time. Deadlines are absolute (t0 + k·dt/X), so time
    does not drift; a late tick runs at once and the next keeps its own deadline; more than
    0.5 s behind, the schedule restarts and the resync is counted (and reported)."""

    SPIN_MIN_S = 0.0001
    SPIN_MAX_S = 0.0015
    """The runner sleeps until a margin before each deadline, then spins: a plain sleep
    overshoots by ~100 µs typically and 300-400 µs at its 99th percentile on a virtual
    machine (measured), more than the 250 µs p99 lateness target. The margin adapts to the
    sleep overshoot measured over the last 256 ticks (its 99th percentile + 50 µs), within
    these bounds, so the spinning costs only what this machine's timers make necessary."""

    def __init__(
        self,
        sim: Simulation,
        speedup: float | None,
        wall: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.sim = sim
        self.speedup = speedup
        self.wall = wall
        self.sleep = sleep
        self.stats = PacingStats()
        self.stop_requested = False
        self.on_progress: Callable[[float], None] | None = None
        """Lockstep runs with a duration call this with the simulated seconds done so far
        [s], every ``progress_every_s`` of simulated time (``mavquad run``'s bar)."""
        self.progress_every_s = 1.0
        self.spin_s = 0.0003
        self._frozen = False
        self._overshoot = array("d", [0.0] * 256)
        _reduce_timer_slack()

    def run(self, duration_s: float | None = None) -> None:
        sim = self.sim
        end = math.inf if duration_s is None else sim.t_s + duration_s - 1e-9
        # everything built so far lives for the whole run: move it out of the cyclic
        # collector's reach, or a full collection over numpy/scipy/pymavlink's objects
        # stalls a tick by milliseconds (measured: max lateness 5-6 ms without this)
        bridge = getattr(sim, "bridge", None)
        if bridge is not None:
            # lockstep waits for the stored files' writes (the same seed, the same
            # flight); paced runs answer whenever a write is durable
            bridge.store_wait = self.speedup is None
        if not self._frozen:
            gc.collect()
            gc.freeze()
            self._frozen = True
        if self.speedup is None:
            hook = self.on_progress
            if hook is None or not math.isfinite(end):
                self._lockstep(end)
                return
            # in chunks of progress_every_s simulated seconds: the hook costs nothing per tick
            t_start = sim.t_s
            while sim.t_s < end and not self.stop_requested:
                self._lockstep(min(end, sim.t_s + self.progress_every_s))
                hook(sim.t_s - t_start)
            return
        period = sim.dt_s / self.speedup
        wall, sleep, stats = self.wall, self.sleep, self.stats
        t0 = wall()
        stats.wall_start_s, stats.sim_start_s = t0, sim.t_s
        stats.period_s = period
        k = 0
        while sim.t_s < end and not self.stop_requested:
            deadline = t0 + k * period
            now = wall()
            wake = deadline - self.spin_s
            if wake > now:
                sleep(wake - now)
                self._overshoot[k & 255] = wall() - wake
                if k & 255 == 255:
                    self._adapt_spin()
            while wall() < deadline:
                pass
            late = wall() - deadline
            if late > 0.5:
                stats.resyncs += 1
                t0 = wall() - k * period
            stats.record(late, period)
            if k == 0:
                stats.first_tick_wall_s = deadline + late
            stats.last_tick_wall_s = deadline + late
            stats.last_tick_index = k
            if late > period:
                sim.fc.note_overrun()
            sim.tick()
            k += 1

    def _lockstep(self, end: float) -> None:
        """Lockstep until simulated time ``end`` [s] (or a stop request): through the
        vehicle core where it can coast (``Simulation.run_ticks``), in runs of at most a
        second so that a stop request is seen."""
        sim = self.sim
        dt = sim.dt_s
        tick = sim.tick
        core = getattr(sim, "core", None)  # (a swarm's vehicles tick as one, without)
        while sim.t_s < end and not self.stop_requested:
            if core is None:
                tick()
                continue
            left = (end - sim.t_s) / dt
            n = int(min(left, 400.0))
            if n >= 1:
                sim.run_ticks(n)
            else:
                tick()

    def _adapt_spin(self) -> None:
        worst = sorted(self._overshoot)[-3]  # ≈ the 99th percentile of 256
        self.spin_s = min(self.SPIN_MAX_S, max(self.SPIN_MIN_S, worst + 5e-5))

    def pacing(self) -> dict[str, float]:
        return self.stats.summary(self.wall(), self.sim.t_s, self.speedup or 1.0)


def _reduce_timer_slack() -> None:
    """Ask Linux for 1 ns timer slack (default 50 µs) so sleeps end closer to their
    deadline; elsewhere, or if refused, nothing changes."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass
