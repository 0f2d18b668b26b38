"""``mavquad bench``: measured figures, printed as JSON (nothing here asserts a target).

- ``lockstep``: simulated seconds per wall second of the full stack at the default rates
  (400 Hz loop, noisy sensors and the estimator on), hovering at 10 m after a take-off;
  measured side by side without MAVLink, and with the bridge streaming its default
  telemetry to one UDP link (a local socket that drains it); ``coasted_share``: the
  ticks the vehicle core flew (``tools/vehicle_core.py``), the rest ``Simulation.tick``.
- ``stages_us``: mean cost per call of each stage (plant step, sensors, estimator, flight
  mode, controller, mixer, bridge), timed around each call in a separate lockstep run.
- ``speed``: the lockstep speed with the default telemetry of the default (compiled) path
  beside the all-plain-Python path, flown in turns, and per stage its µs per tick and the
  speed the loop would reach if that stage cost nothing (``tools/bench_speed.py``; also
  printed as a table on stderr).
- ``pacing``: a real-time run at 400 Hz: lateness of each tick against its absolute
  deadline (p50/p99/max), missed deadlines, and drift between wall and simulated time.
- ``startup_s``: importing the stack and building a vehicle (numba's cache warm), and
  the same with empty caches (``cold_compile_s``: the first start after installing;
  ``core_cold_compile_s``: the vehicle core of one law, compiled on the first lockstep
  run after installing).
- ``mavlink``: first heartbeat, COMMAND_ACK latency, parameter download and a packet
  flood against an emulator process (``tools/bench_mavlink.py``).
- ``memory``: resident memory after the first simulated minute and at the end of a long
  lockstep flight (``--memory-seconds``, e.g. 3600 for the one-hour check).
- ``swarm``: many vehicles in one run (``mavquad run --count N``, ``tools/bench_swarm.py``):
  lockstep vehicle-steps per second for N = 1, 10, 50, in one process and with worker
  processes, and the largest N that holds real time at 400 Hz.
- ``fuzz``: inputs per second of the MAVLink fuzzer (10,000 random and mutated packets of
  every handled message type, in-process over loopback UDP, lockstep;
  ``tools/bench_mavlink.py`` ``fuzz_figures``), the slowest tick and handler errors.
- ``onboard_log``: the onboard DataFlash log's cost per tick and its effect on lockstep
  speed, at ArduCopter's default LOG_BITMASK and with the 400 Hz bits
  (``tools/bench_log.py``).
- ``batch``: the batch engine's closed-loop vehicle-steps per second with perfect sensing
  for N = 1, 100, 1,000, 10,000 vehicles (10 s at 400 Hz each), with the feedback noise
  at 1,000 and with the noisy sensors and the estimator at the largest N, its kernel's
  cold compile and cache load apart, and one plain flight for comparison
  (``tools/bench_batch.py``).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def _rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


def _hovering_sim(bridge: bool = False, sink: socket.socket | None = None,
                  battery: str | None = None, compiled: bool = True):
    """A vehicle hovering at 10 m after a take-off; ``compiled=False``: the plant, the
    sensor models, the estimator, the laws and the mixer run their plain-Python reference
    (built with ``MAVQUAD_COMPILED=0``: nothing compiled anywhere)."""
    import os

    from mavquad.launch import AutoTakeoff
    from mavquad.simulation import SimConfig, Simulation

    old = os.environ.get("MAVQUAD_COMPILED")
    if not compiled:
        os.environ["MAVQUAD_COMPILED"] = "0"
    try:
        sim = Simulation(SimConfig(battery=battery))
    finally:
        if old is None:
            os.environ.pop("MAVQUAD_COMPILED", None)
        else:
            os.environ["MAVQUAD_COMPILED"] = old
    sim.plant.compiled = compiled and sim.plant.compiled
    if bridge:
        from mavquad.mavlink_bridge.bridge import Bridge

        assert sink is not None
        port = sink.getsockname()[1]
        sim.attach_bridge(Bridge(sim.fc, sim.clock, [f"udpout:127.0.0.1:{port}"]))
    sim.hooks.append(AutoTakeoff(10.0, lambda _t: None))
    sim.run_for(20.0)  # estimator ready, airborne, holding 10 m
    return sim


def _drain(sink: socket.socket) -> int:
    n = 0
    while True:
        try:
            sink.recv(65536)
            n += 1
        except BlockingIOError:
            return n


def lockstep_speed(seconds: float) -> dict[str, Any]:
    out: dict[str, Any] = {}
    from mavquad.simulation import Runner

    sim = _hovering_sim()
    runner = Runner(sim, None)
    runner.run(sim.dt_s)  # (a runner's first run collects and freezes the heap: untimed)
    t0 = time.perf_counter()
    runner.run(seconds)  # lockstep, as `mavquad run --speedup max`
    wall = time.perf_counter() - t0
    out["no_mavlink_x"] = round(seconds / wall, 1)
    out["hover_alt_m"] = round(sim.plant.truth().pos_nwu_m[2], 3)
    core = sim.core
    if core is not None:  # (the share of ticks the vehicle core flew, take-off included)
        out["coasted_share"] = round(core.coasted / max(1, sim.ticks), 3)
    try:
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        sink.setblocking(False)
        sim = _hovering_sim(bridge=True, sink=sink)
        runner = Runner(sim, None)
        runner.run(sim.dt_s)
        _drain(sink)
        msgs = 0
        t0 = time.perf_counter()
        chunk = max(1.0, seconds / 20)
        done = 0.0
        while done < seconds:
            runner.run(chunk)
            done += chunk
            msgs += _drain(sink)
        wall = time.perf_counter() - t0
        msgs += _drain(sink)
        out["with_telemetry_x"] = round(done / wall, 1)
        out["telemetry_msgs_per_sim_s"] = round(msgs / done, 1)
        if sim.core is not None:
            out["with_telemetry_coasted_share"] = round(sim.core.coasted / max(1, sim.ticks), 3)
        sim.bridge.close()
        sink.close()
    except ImportError as exc:  # the bridge is optional for the flight core
        out["with_telemetry_x"] = f"unavailable: {exc}"
    out["sim_seconds"] = seconds
    return out


def stage_costs(seconds: float = 10.0, compiled: bool = True) -> dict[str, float]:
    """Wrap each stage's call with a timer for one lockstep run; mean µs per call
    (``compiled=False``: the all-plain path)."""
    timer = StageTimer(compiled)
    try:
        timer.run(seconds)
    finally:
        timer.close()
    return timer.result()


class StageTimer:
    """A hovering vehicle whose tick times each stage (the same tick as Simulation.tick,
    with a timer around each stage); :meth:`run` may be called in turns with another."""

    def __init__(self, compiled: bool = True) -> None:
        self.sink = sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        sink.setblocking(False)
        try:
            sim = _hovering_sim(bridge=True, sink=sink, compiled=compiled)
        except ImportError:
            sim = _hovering_sim(compiled=compiled)
        self.sim = sim
        self.totals: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        totals, counts = self.totals, self.counts
        clock = time.perf_counter_ns

        class Timed:
            """Stands in for a stage object: times one method, passes the rest through."""

            def __init__(self, name: str, inner: Any, method: str) -> None:
                totals[name] = 0.0
                counts[name] = 0
                fn = getattr(inner, method)

                def call(*a, **k):
                    t = clock()
                    r = fn(*a, **k)
                    totals[name] += clock() - t
                    counts[name] += 1
                    return r

                self.__dict__["_inner"] = inner
                self.__dict__[method] = call

            def __getattr__(self, attr: str) -> Any:
                return getattr(self.__dict__["_inner"], attr)

            def __setattr__(self, attr: str, value: Any) -> None:
                setattr(self.__dict__["_inner"], attr, value)

        fc = sim.fc
        self.sensors = Timed("sensors", sim.sensors, "sample")
        fc.estimator = Timed("estimator", fc.estimator, "update")
        fc.mode = Timed("mode", fc.mode, "run")
        fc.controller = Timed("controller", fc.controller, "update")
        fc.mixer = Timed("mixer", fc.mixer, "mix")
        for name in ("plant", "flight_controller_tick", "bridge_poll", "bridge_send",
                     "whole_tick"):
            totals[name] = 0.0
            counts[name] = 0

    def run(self, seconds: float) -> None:
        """Fly ``seconds`` of simulated time, timing every stage."""
        sim, sink, sensors = self.sim, self.sink, self.sensors
        totals, counts = self.totals, self.counts
        clock = time.perf_counter_ns
        fc = sim.fc
        plant = sim.plant
        bridge = sim.bridge
        dt = sim.dt_s
        n = int(round(seconds / dt))
        for k in range(n):
            t_start = clock()
            if bridge is not None:
                t = clock()
                bridge.poll()
                totals["bridge_poll"] += clock() - t
                counts["bridge_poll"] += 1
            frame = sensors.sample(plant)
            t = clock()
            omega = fc.tick(frame)
            totals["flight_controller_tick"] += clock() - t
            counts["flight_controller_tick"] += 1
            t = clock()
            plant.set_motor_commands(omega)
            plant.step(dt)
            totals["plant"] += clock() - t
            counts["plant"] += 1
            if bridge is not None:
                t = clock()
                bridge.send_due()
                totals["bridge_send"] += clock() - t
                counts["bridge_send"] += 1
            totals["whole_tick"] += clock() - t_start
            counts["whole_tick"] += 1
            if k % 400 == 0:
                _drain(sink)

    def close(self) -> None:
        if self.sim.bridge is not None:
            self.sim.bridge.close()
        self.sink.close()

    def result(self) -> dict[str, float]:
        """Mean µs per call of each stage so far."""
        clock = time.perf_counter_ns
        # timer overhead: one perf_counter_ns pair, subtracted from every figure
        t = clock()
        for _ in range(10000):
            clock()
        overhead = (clock() - t) / 10000
        totals, counts = self.totals, self.counts
        return {k: round(max(0.0, totals[k] / counts[k] - overhead) / 1000.0, 2)
                for k in totals if counts[k]}


class _NoWork:
    """A stand-in simulation whose tick does nothing: pacing it measures what the machine's
    timers and scheduler allow, the floor under the emulator's own figures."""

    class fc:  # noqa: N801  (the runner only calls fc.note_overrun)
        @staticmethod
        def note_overrun() -> None:
            pass

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self.t_s = 0.0
        self._n = 0

    def tick(self) -> None:
        self._n += 1
        self.t_s = self._n * self.dt_s


def pacing(seconds: float) -> dict[str, Any]:
    """The emulator paced in real time, then the same pacing of a tick that does nothing,
    side by side: on a virtual machine the second shows how much lateness the host's
    scheduling alone causes."""
    from mavquad.simulation import Runner

    sim = _hovering_sim()
    runner = Runner(sim, 1.0)
    runner.run(seconds)
    out = runner.pacing()
    out["seconds"] = seconds
    out["rate_hz"] = 1.0 / sim.dt_s
    floor = Runner(_NoWork(sim.dt_s), 1.0)  # type: ignore[arg-type]
    floor.run(seconds)
    f = floor.pacing()
    out["machine_floor_no_work"] = {k: f[k] for k in (
        "lateness_p50_us", "lateness_p99_us", "lateness_max_us", "missed_deadlines")}
    return out


def startup() -> dict[str, float]:
    code = ("import time; t=time.perf_counter();"
            "from mavquad.simulation import Simulation, SimConfig; s=Simulation(SimConfig());"
            "s.run_for(0.01); print(time.perf_counter()-t)")
    import tempfile

    env = dict(os.environ)
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, env=env)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                       text=True, env=env)
    out = {"import_and_build_s": round(float(r.stdout.strip()), 3),
           "process_total_s": round(time.perf_counter() - t0, 3)}
    with tempfile.TemporaryDirectory(prefix="mavquad-cold-") as cold:
        # the first start after installing: empty caches for the laws and the plant
        env = dict(os.environ, MAVQUAD_CACHE_DIR=str(Path(cold) / "mavquad"),
                   NUMBA_CACHE_DIR=str(Path(cold) / "numba"))
        core = code + ("; t=time.perf_counter(); from mavquad import vehicle_core;"
                       " vehicle_core.kernel('pid'); print(time.perf_counter()-t)")
        r = subprocess.run([sys.executable, "-c", core], check=True, capture_output=True,
                           text=True, env=env)
        lines = r.stdout.strip().splitlines()
        out["cold_compile_s"] = round(float(lines[-2]), 3)
        # the vehicle core, compiled on the first lockstep run (one law)
        out["core_cold_compile_s"] = round(float(lines[-1]), 3)
    return out


def memory(seconds: float) -> dict[str, Any]:
    sim = _hovering_sim(battery="ideal")  # a pack that cannot run out: an hour of hover
    sim.run_for(60.0)
    first = _rss_kib()
    sim.run_for(max(0.0, seconds - 80.0))
    last = _rss_kib()
    return {"sim_seconds": seconds, "rss_after_first_minute_kib": first,
            "rss_at_end_kib": last, "growth_kib": last - first}


def battery_figures(max_sim_s: float = 3600.0) -> dict[str, Any]:
    """Hover time of the default pack, measured: lockstep hover at 10 m (full stack, noisy
    sensors; the low failsafe's action switched off) until the low and then the critical
    battery failsafe (whose LAND ends the hover), beside the model's own
    integration (``mavquad.sim_plant.battery.hover_estimate`` to BATT_CRT_VOLT); and the cost of
    ``Battery.step`` per tick [µs]."""
    from mavquad.sim_plant.battery import Battery, hover_estimate

    sim = _hovering_sim()
    sim.params.set("BATT_FS_LOW_ACT", 0, save=False)  # hover on past the low level
    wall0 = time.perf_counter()
    # (_hovering_sim flew the first 20 s; the pack was full at t = 0)
    sim.run_until(lambda s: s.fc.battery.failsafe >= 1, max_sim_s)
    low_s = sim.t_s
    sim.run_until(lambda s: s.fc.battery.failsafe >= 2, max_sim_s)
    measured = sim.t_s
    wall = time.perf_counter() - wall0
    v, a = sim.vehicle, sim.vehicle.airframe
    est = hover_estimate(v.battery, a.mass_kg, a.gravity_mss, a.thrust_coeff_b, a.drag_coeff_d,
                         sim.params["BATT_CRT_VOLT"] / v.battery.cells)
    bat = Battery(v.battery, a.drag_coeff_d)
    w = [a.hover_omega_rads] * 4
    n = 200_000
    t0 = time.perf_counter()
    for _ in range(n):
        bat.step(0.0025, w)
    step_us = (time.perf_counter() - t0) / n * 1e6
    return {"pack": f"{v.battery.cells}S {v.battery.capacity_mah:.0f} mAh",
            "hover_current_a": round(est["current_a"], 2),
            "hover_power_w": round(est["electrical_power_w"], 1),
            "hover_to_low_s_measured": round(low_s, 1),
            "hover_to_critical_s_measured": round(measured, 1),
            "hover_to_critical_s_model": est["hover_time_s"],
            "consumed_mah_at_critical": round(sim.fc.battery.consumed_mah, 0),
            "mode_after_critical": sim.fc.mode.name,
            "lockstep_wall_s": round(wall, 1),
            "battery_step_us": round(step_us, 3)}


def failsafe_reaction(speedups: tuple[float, ...] = (1.0, 10.0), timeout_s: float = 2.0
                      ) -> dict[str, dict[str, float]]:
    """GCS failsafe reaction time: a ground station (sysid 255) heartbeats at 1 Hz of wall
    time for 3 s and stops; the time from its last heartbeat to the mode change (LAND,
    FS_GCS_TIMEOUT = ``timeout_s``), in wall and simulated seconds, at each speed-up."""
    from mavquad.simulation import Runner

    out: dict[str, dict[str, float]] = {}
    for speedup in speedups:
        sim = _hovering_sim()
        sim.params.set("FS_GCS_TIMEOUT", timeout_s, save=False)
        sim.params.set("FS_GCS_ENABLE", 5, save=False)
        runner = Runner(sim, speedup)
        start = time.monotonic()
        last = {"wall": -1.0, "sim": 0.0}
        result: dict[str, float] = {}

        def gcs(s, runner=runner, start=start, last=last, result=result) -> None:
            now = time.monotonic()
            if now - start < 3.0 and now - last["wall"] >= 1.0:
                last["wall"], last["sim"] = now, s.t_s
                s.fc.note_gcs_seen(255, s.t_s, now)
            elif s.fc.mode.name == "LAND" and not result:
                result["wall_s"] = now - last["wall"]
                result["sim_s"] = s.t_s - last["sim"]
                runner.stop_requested = True

        sim.hooks.append(gcs)
        runner.run(duration_s=(timeout_s + 10.0) * speedup)
        out[f"speedup_{speedup:g}"] = result or {"wall_s": float("nan"), "sim_s": float("nan")}
    return out


def _speed(seconds: float) -> dict[str, Any]:
    from mavquad.bench_speed import speed_figures

    return speed_figures(seconds)


def _onboard_log(seconds: float) -> dict[str, Any]:
    from mavquad.bench_log import onboard_log_figures

    return onboard_log_figures(seconds)


def main(args) -> int:
    from mavquad.progress import progress_bar

    report: dict[str, Any] = {"python": sys.version.split()[0]}
    phases: list[tuple[str, str, Any]] = [
        ("startup_s", "startup", startup),
        ("lockstep", f"lockstep {args.lockstep_seconds:g} s", lambda: lockstep_speed(
            args.lockstep_seconds)),
        ("stages_us", "stage costs", stage_costs),
        ("speed", "speed, compiled and plain", lambda: _speed(args.lockstep_seconds)),
        ("pacing", f"pacing {args.pacing_seconds:g} s", lambda: pacing(args.pacing_seconds)),
        ("gcs_failsafe_reaction", "failsafe reaction", failsafe_reaction),
        ("battery", "battery hover time", battery_figures),
        ("onboard_log", "onboard log", lambda: _onboard_log(min(args.lockstep_seconds, 20.0))),
    ]
    if args.memory_seconds > 0:
        phases.append(("memory", f"memory {args.memory_seconds:g} s",
                       lambda: memory(args.memory_seconds)))
    if args.flood_seconds > 0:
        def flood() -> dict[str, Any]:
            from mavquad.bench_mavlink import mavlink_figures

            return mavlink_figures(args.flood_seconds, args.flood_rate)

        phases.append(("mavlink", f"mavlink {args.flood_seconds:g} s", flood))
    def fuzz() -> dict[str, Any]:
        from mavquad.bench_mavlink import fuzz_figures

        return fuzz_figures(int(getattr(args, "fuzz_inputs", 10_000)))

    phases.append(("fuzz", "fuzz", fuzz))
    sizes = tuple(getattr(args, "swarm_sizes", None) or ())
    if sizes:
        def swarm() -> dict[str, Any]:
            from mavquad.bench_swarm import swarm_figures

            return swarm_figures(sizes, args.swarm_workers, args.swarm_lockstep_seconds,
                                 args.swarm_seconds, args.swarm_max)

        phases.append(("swarm", "swarm", swarm))
    batch_sizes = tuple(getattr(args, "batch_sizes", None) or ())
    if batch_sizes:
        def batch() -> dict[str, Any]:
            from mavquad.bench_batch import batch_figures

            return batch_figures(batch_sizes)

        phases.append(("batch", "batch engine", batch))
    # one tick per phase (stderr, terminals only); the bar is idle while a phase runs, so
    # it does not disturb the pacing figures
    with progress_bar(len(phases), "bench", "phase") as bar:
        from mavquad.testpoint import pause_point

        for key, desc, fn in phases:
            pause_point("bench")
            bar.set_description(f"bench: {desc}")
            report[key] = fn()
            bar.update(1)
    text = json.dumps(report, indent=2)
    print(text)
    if "speed" in report:
        from mavquad.bench_speed import format_speed

        print(format_speed(report["speed"]), file=sys.stderr)
    if args.out:
        from mavquad.flightcore.params import write_atomic

        write_atomic(Path(args.out), text + "\n")  # whole or not at all (Ctrl-C, a crash)
    return 0
