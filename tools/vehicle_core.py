"""The vehicle core: one simulated vehicle's flight loop run several ticks per compiled call
whenever nothing but the flight core has work to do (lockstep and ``run_for``).

``Simulation.tick`` stays the reference and runs every tick in which anything else must
happen; :class:`VehicleCore` runs the ticks between in ``core_kernel.coast`` (see its
docstring for what a coasted tick computes and when a call ends), then leaves the plant,
the sensors and the flight controller as those ticks would have (bit for bit,
``tests/test_vehicle_core.py``). Where the shell does its work, beside ArduCopter's
``scheduler_tasks[]`` (which runs every task at its rate in every 400 Hz loop):

=====================================  ==================  ============================
work                                   ArduCopter          here, in lockstep
=====================================  ==================  ============================
estimator, mode, attitude/position     400 Hz              every tick (core or Python)
control, motors, land detector
GCS input (``gcs_check_input``)        400 Hz              every ``POLL_TICKS`` ticks
                                                           (10 ms simulated), as
                                                           ``Emulator.call``
GCS output (streams, queued answers)   400 Hz, at stream   the tick a stream or answer
                                       rates               is due
failsafes, EKF check, fence            10 Hz               their ticks, after the
                                                           tick's motor commands
                                                           (``FlightController.checks``)
battery monitor                        10 Hz               its sensor's ticks, at the
                                                           top of a core call
onboard log                            at its rates        its ticks, Python
monitors (impact detector)             —                   20 Hz, after their tick
=====================================  ==================  ============================

So a command or setpoint that arrives in lockstep is read within ``POLL_TICKS`` ticks
(10 ms of simulated time; in real time and at a speed-up every tick is polled, as
before), and everything else happens at its own tick, as before.

The core is compiled per law from ``tools/core_kernel.py`` into the cache directory (as the
batch kernels: a file named by a hash of every source it depends on, so numba's disk
cache cannot go stale) on first use; plug-in controllers, the plain path
(``MAVQUAD_COMPILED=0``), perfect and feedback-noise sensing, faults, wind and every state
``flightcore/coast.py`` does not coast run ``Simulation.tick`` every tick.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from mavquad.flightcore import coast as fcc
from mavquad.flightcore.laws.records import M_BARO, M_GPS, M_IMU, M_MAG
from mavquad.sim_plant.environment import NO_DISTURBANCE
from mavquad.sim_plant.plant import BATTERY_STEP_S
from mavquad.sim_plant.sensors import samples_of

if TYPE_CHECKING:
    from mavquad.simulation import Simulation

POLL_TICKS = 4
"""Ticks between two reads of the MAVLink links while coasting in lockstep (10 ms at
400 Hz)."""

_TEMPLATE = Path(__file__).with_name("core_kernel.py")
_loaded: dict[str, ModuleType] = {}


def sources() -> list[Path]:
    """The files the core's machine code depends on."""
    import mavquad.flightcore as fc_pkg
    import mavquad.flightcore.laws as laws_pkg
    import mavquad.sim_plant as plant_pkg

    plant = Path(plant_pkg.__file__).parent
    return [_TEMPLATE, Path(fc_pkg.__file__).parent / "coast.py",
            *sorted(Path(laws_pkg.__file__).parent.glob("*.py")),
            plant / "fast_dynamics.py", plant / "dynamics.py", plant / "noise_rng.py",
            plant / "sensor_core.py"]


def kernel(law: str) -> ModuleType:
    """The core of controller ``law`` ("pid", "backstepping", "smc"): generated, imported
    and its ``coast`` compiled (or loaded from numba's cache) once per process."""
    mod = _loaded.get(law)
    if mod is not None:
        return mod
    from mavquad.flightcore.jitcache import load_law_template
    from mavquad.flightcore.laws import common

    common.make_jitable()
    mod = load_law_template(
        "core", _TEMPLATE, law, sources(), ("coast",),
        f"the vehicle core for {law} (once per release and machine; a few seconds)",
        "\n\nfrom numba import njit  # noqa: E402\n\n_keep = njit(_keep)\n"
        "coast = njit(cache=True)(coast)\n")
    _warm_up(mod, law)
    _loaded[law] = mod
    return mod


def _warm_up(mod: ModuleType, law: str) -> None:
    """Compile (or load from numba's cache) ``coast`` for the argument types the shell
    passes, by a call that flies no tick."""
    from mavquad.flightcore.laws import records

    f = np.zeros
    st = f(1, records.LAW_STATE[law])
    mod.coast(0, 0, 0, f(1), f(12), f(4), f(4), 0.02, np.ones(4), f(6), f(9), f(1), f(1),
              f((1, 6), dtype=np.int64), f(1), f(records.N_M), f(1), f(1), f(1), f(1),
              f(1, records.LAW_GAINS[law]), st, st.view(np.float64),
              f(1, records.MODEL_DTYPE), f(fcc.N_P), f(fcc.N_IO), f(records.N_M),
              f(400), f(6, dtype=np.int64))


def warm_up(laws: tuple[str, ...] = ("pid", "backstepping", "smc")) -> None:
    """Load (or compile) the core of each law now (the test suite does, before its
    first test, so that no vehicle process waits for the compiler mid-test)."""
    for law in laws:
        kernel(law)


def _never() -> bool:
    return False


class VehicleCore:
    """Coasts one :class:`~mavquad.simulation.Simulation` (see the module docstring).

    :meth:`advance` runs at least one tick and at most ``limit``; ticks it cannot coast
    are ``Simulation.tick``."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        self.p = np.zeros(fcc.N_P)
        self.io = np.zeros(fcc.N_IO)
        self._arrays: tuple[Any, ...] | None = None
        self._key: tuple[int, ...] = ()
        self._coast: Any = None
        self.coasted = 0
        """Ticks flown by the core (the rest were ``Simulation.tick``)."""
        self._last = np.zeros(0)
        self.calls = 0
        """Calls of the compiled core."""
        self._paced = False

    # ------------------------------------------------------------------ eligibility
    def _bind(self) -> bool:
        """Find the arrays of the present plant, sensors, estimator and law (they change
        on a reboot or a controller change); False where they cannot be coasted."""
        sim = self.sim
        fc = sim.fc
        sensors = sim.sensors
        est = fc.estimator
        ctl = fc.controller
        key = (id(sim.plant), id(sim.plant.state), id(sensors), id(est), id(ctl),
               id(getattr(ctl, "_s_rec", None)))
        if key == self._key:
            return self._arrays is not None
        self._key = key
        self._arrays = None
        from mavquad.sim_plant.sensors import SensorSuite

        law = fcc.law_name(fc)
        plant = sim.plant
        if (law is None or not isinstance(sensors, SensorSuite) or not sensors.compiled
                or not plant.compiled or plant.substeps != 1 or plant.tau_s <= 0.0
                or not getattr(est, "compiled", False) or not hasattr(est, "_es")):
            return False
        try:
            self._coast = kernel(law).coast
        except Exception as exc:  # noqa: BLE001 - any failure: fly Simulation.tick
            import warnings

            warnings.warn(f"vehicle core unavailable, ticking in Python: {exc}",
                          RuntimeWarning, stacklevel=2)
            return False
        n_f = (plant.state.size + 4 + 4 + plant._acc.size + sensors._st.size
               + sensors._q.size + est._es.size + est._hist.size + est._out.size
               + fcc.N_P + sensors._out.size)
        self._last = np.full(sensors._out.size, -1.0)
        self._eo = est._out
        self._arrays = (
            plant._packed, plant.state, plant.omega_rads, plant._cmd, plant.tau_s,
            plant._eff, plant._ext, plant._acc,
            sensors._sp, sensors._st, sensors._rng, sensors._q, sensors._out,
            est._es, est._hist, est._gn, est._out,
            ctl._g_rec, ctl._s_rec, ctl._s_rec.view(np.float64), ctl._m_rec,
            self.p, self.io, self._last,
            np.zeros(n_f + len(ctl._s_rec.dtype.names)),
            np.zeros(sensors._rng.size, dtype=sensors._rng.dtype),
        )
        return True

    def _budget(self, limit: int) -> int:
        """Ticks the core may fly now (0: this tick is Python's)."""
        sim = self.sim
        paced = sim.bridge is not None
        for h in sim.hooks:  # (a hook that is done costs nothing; one that is coastable
            if getattr(h, "coastable", False):  # runs at the top of each call)
                paced = True
            elif not getattr(h, "done", False):
                return 0
        self._paced = paced
        plant = sim.plant
        if (plant.on_ground or plant.crashed or not plant.environment.is_calm
                or plant._last_disturbance is not NO_DISTURBANCE):
            return 0  # (the last: a world just calmed, its force still in the plant's step)
        sensors = sim.sensors
        if not getattr(sensors, "_started", False) or (
                sensors.faults is not None and sensors.faults.active):
            return 0
        n = min(limit, sim._next_monitor_tick - sim.ticks, sim.fc._fs_countdown)
        log = sim.onboard_log
        if log is not None:
            n = min(n, log.coast_budget())
        return n

    # ------------------------------------------------------------------ the loop
    def advance(self, limit: int) -> int:
        """Fly at least one and at most ``limit`` ticks; returns how many. A call that
        coasts does the top of its first tick as ``Simulation.tick`` (the links' poll, the
        hooks), then the ticks, then the bottom of its last (the onboard log, events,
        monitors, telemetry)."""
        sim = self.sim
        fc = sim.fc
        if not fc.armed or fc.landed:  # (the commonest state not coasted: at once)
            sim.tick()
            return 1
        n = self._budget(limit)
        if n <= 0 or not self._bind():
            sim.tick()
            return 1
        bridge = sim.bridge
        if bridge is not None:
            bridge.poll()
        for hook in sim.hooks:
            hook(sim)
        p = self.p
        if not fcc.program(fc, p):
            sim.tick(top=False)
            return 1
        plant = sim.plant
        sensors = sim.sensors
        if sensors.battery_due(plant):
            # the battery monitor's reading, at the top of FlightController.tick: taken
            # here; where it raises a failsafe (or anything else changes), the tick is
            # Python's, without a second reading
            level, mode = fc.battery.failsafe, fc.mode
            fc.t_s = plant.t_s  # (the tick's time, as FlightController.tick sets it first)
            fc.battery_reading(sensors.take_battery(plant))
            if (fc.battery.failsafe != level or fc.mode is not mode or not fc.armed
                    or not fcc.program(fc, p)):
                sim.tick(top=False)
                return 1
        p[fcc.P_BATT_NEXT] = sensors._battery.next_s
        p[fcc.P_SEND_AT] = bridge._next_due if bridge is not None else math.inf
        log = sim.onboard_log
        p[fcc.P_STOP_ON_GPS] = 1.0 if log is not None and log.recording else 0.0
        p[fcc.P_BDT] = plant._battery_dt_s
        p[fcc.P_WMIN] = plant.omega_min
        p[fcc.P_WMAX] = plant.omega_max
        p[fcc.P_BSTEP] = BATTERY_STEP_S
        last = self._last
        last[M_IMU] = last[M_MAG] = last[M_BARO] = last[M_GPS] = -1.0
        a = self._arrays
        assert a is not None
        coast = self._coast
        io = self.io
        n0 = plant._n_steps
        paced = self._paced
        done = air = sat = 0
        while True:
            # in runs of POLL_TICKS where something may arrive: nothing did, on we go
            # (no Python object needs to see the ticks between)
            m = min(n - done, POLL_TICKS) if paced else n - done
            coast(n0 + done, m, 0, *a)
            why = int(io[fcc.IO_WHY])
            k = int(io[fcc.IO_K])
            if why == fcc.WHY_GUARD:
                coast(n0 + done, k, 1, *a)  # the ticks before the guard, again from the copy
            self.calls += 1
            done += k
            air += int(io[fcc.IO_AIR])
            sat += int(io[fcc.IO_SAT])
            nb = int(io[fcc.IO_NB])
            if nb:  # Plant.step's battery steps, in their order
                b = io[fcc.IO_B0:fcc.IO_B0 + 5 * nb].tolist()
                step = plant.battery.step
                for j in range(0, 5 * nb, 5):
                    step(b[j], b[j + 1:j + 5])
            if why != fcc.WHY_BUDGET or done >= n or (paced and self._pending()):
                break
        if done:
            io[fcc.IO_AIR] = air
            io[fcc.IO_SAT] = sat
            self._take_back(done)
        if why == fcc.WHY_GUARD or (why == fcc.WHY_DUE and not done):
            sim.tick(top=done > 0)  # (the top of a first tick ran above)
            return done + 1
        return done  # (a tick that is due: the next call starts with it)

    def _pending(self) -> bool:
        """Input waits on a link, or a coastable hook has work (``Emulator.call``)."""
        sim = self.sim
        bridge = sim.bridge
        if bridge is not None and bridge.input_pending():
            return True
        return any(getattr(h, "pending", _never)() for h in sim.hooks)

    def _take_back(self, k: int) -> None:
        """Leave plant, sensors, flight controller and simulation as ``k`` ticks of
        ``Simulation.tick`` would have."""
        sim = self.sim
        plant = sim.plant
        fc = sim.fc
        io = self.io[:fcc.IO_B0].tolist()
        p = self.p.tolist()
        self.coasted += k
        # the plant (Plant.step's bookkeeping; the state arrays are written in place)
        plant._n_steps += k
        h = sim.dt_s
        plant.t_s = plant._n_steps * h
        t_last = (plant._n_steps - 1) * h
        plant._battery_dt_s = float(p[fcc.P_BDT])
        plant._truth = None
        ax, ay, az, pr, qr, rr, fx, fy, fz = plant._acc.tolist()
        plant._accel_nwu = (ax, ay, az)
        plant._rates = (pr, qr, rr)
        plant._sf = (fx, fy, fz)
        c = plant._cmd.tolist()
        plant.omega_cmd_rads = (c[0], c[1], c[2], c[3])
        # the sensors' latest samples, as FlightController._keep_samples keeps them
        o = self._last.tolist()
        t_imu, t_baro, t_mag = o[M_IMU], o[M_BARO], o[M_MAG]
        imu, baro, mag, gps = samples_of(o, t_imu if t_imu >= 0.0 else None,
                                         t_baro if t_baro >= 0.0 else None,
                                         t_mag if t_mag >= 0.0 else None, o[M_GPS] >= 0.0)
        if imu is not None:
            fc.last_imu = imu
        if baro is not None:
            fc.last_baro = baro
        if mag is not None:
            fc.last_mag = mag
        if gps is not None:
            fc.last_gps = gps
        fcc.take_back(fc, p, io, k, t_last, self._eo.tolist())
        # the simulation's own per-tick work, for the last tick (Simulation.tick's order)
        log = sim.onboard_log
        if log is not None and log.recording:
            log.coast_skip(k - 1)
            log.tick()
        if sim._fc_events and sim.event_sinks:  # (said by the last tick's checks)
            sim.publish_events()
        sim.ticks += k
        if sim.ticks >= sim._next_monitor_tick:
            sim._run_monitors()
        if sim.bridge is not None:
            sim.bridge.send_due()
