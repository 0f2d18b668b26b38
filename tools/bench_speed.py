"""``mavquad bench``'s ``speed`` figures: one vehicle's lockstep speed with the default
telemetry, the default (compiled) path beside the all-plain-Python one, and per stage what
stands between that figure and the 300× aim.

- ``lockstep_with_telemetry_x``: simulated seconds per wall second of the full stack (400 Hz,
  noisy sensors and the estimator, hovering at 10 m after a take-off) with the bridge
  streaming its default telemetry to one UDP link, for ``compiled`` (the plant's RK4 in
  numba, the default) and ``plain`` (the very same functions as plain Python,
  ``Plant(compiled=False)``: nothing compiled anywhere). The two vehicles fly in turns of
  ``CHUNK_S`` simulated seconds in one process, so the machine's load falls on both alike.
  ``..._cpu_x`` is the same per second of this thread's CPU time (``time.thread_time``):
  another process's load does not lower it, as it lowers the wall figure.
- ``stages``: per stage, its cost per tick [µs] (mean over a timed lockstep run of each
  path, the two in turns, ``mavquad.bench.StageTimer``), its share of the tick, and
  ``x_if_free``: the lockstep speed the loop would reach if that stage cost nothing (the
  rest unchanged), i.e. the measured speed × tick / (tick − stage).
  ``flight_core_other`` is the flight controller's tick less its four timed stages
  (supervisor, land detector, fence, EKF check, failsafes, battery monitor); ``loop_other``
  the tick less every timed stage (the simulation's own wiring).
- ``budget_us_at_300x``: what one 400 Hz tick may cost for 300× real time (dt / 300).

The first HEARTBEAT after a process start stays in the ``mavlink`` figures
(``tools/bench_mavlink.py``).
"""

from __future__ import annotations

import socket
import time
from typing import Any

CHUNK_S = 1.0
"""Simulated seconds each path flies before the other takes its turn [s]."""
AIM_X = 300.0
"""The single-vehicle lockstep aim (issue 7) [× real time]."""
PATHS = ("compiled", "plain")
STAGES = ("plant", "sensors", "estimator", "mode", "controller", "mixer",
          "flight_core_other", "bridge_poll", "bridge_send", "loop_other")
"""The stages of one tick, in the order of Simulation.tick (``flight_core_other`` and
``loop_other`` are derived; see the module docstring)."""


def _sink() -> socket.socket:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    return sink


def telemetry_speed(seconds: float) -> dict[str, Any]:
    """Lockstep speed with the default telemetry, compiled and plain, flown in turns."""
    from mavquad.bench import _drain, _hovering_sim
    from mavquad.simulation import Runner

    sinks = {p: _sink() for p in PATHS}
    sims = {p: _hovering_sim(bridge=True, sink=sinks[p], compiled=(p == "compiled"))
            for p in PATHS}
    runners = {p: Runner(sims[p], None) for p in PATHS}
    wall = dict.fromkeys(PATHS, 0.0)
    cpu = dict.fromkeys(PATHS, 0.0)
    msgs = dict.fromkeys(PATHS, 0)
    for p in PATHS:
        # a runner's first run collects and freezes the heap (tens of ms): not timed
        runners[p].run(sims[p].dt_s)
        _drain(sinks[p])
    done = 0.0
    chunk = min(CHUNK_S, seconds)
    while done < seconds - 1e-9:
        for p in PATHS:
            c0, w0 = time.thread_time(), time.perf_counter()
            runners[p].run(chunk)
            wall[p] += time.perf_counter() - w0
            cpu[p] += time.thread_time() - c0
            msgs[p] += _drain(sinks[p])
        done += chunk
    out: dict[str, Any] = {"sim_seconds": round(done, 3)}
    for p in PATHS:
        msgs[p] += _drain(sinks[p])
        sims[p].bridge.close()
        sinks[p].close()
        out[p] = {"lockstep_with_telemetry_x": round(done / wall[p], 1),
                  "lockstep_with_telemetry_cpu_x": round(done / max(cpu[p], 1e-9), 1),
                  "tick_us": round(wall[p] / (done / sims[p].dt_s) * 1e6, 1),
                  "telemetry_msgs_per_sim_s": round(msgs[p] / done, 1),
                  "hover_alt_m": round(sims[p].plant.truth().pos_nwu_m[2], 3)}
    return out


def stage_table(costs: dict[str, dict[str, float]], speed_x: dict[str, float],
                dt_s: float) -> list[dict[str, Any]]:
    """Rows of the per-stage table from ``mavquad.bench.stage_costs`` figures per path.
    ``x_if_free`` scales the path's measured lockstep speed ``speed_x[path]`` by
    tick / (tick − stage), the shares taken from the timed run (whose timers make every
    tick a little longer than an untimed one); ``timed_x`` is dt / tick of the timed run."""
    rows: list[dict[str, Any]] = []
    derived: dict[str, dict[str, float]] = {}
    for p, c in costs.items():
        fc_parts = sum(c.get(k, 0.0) for k in ("estimator", "mode", "controller", "mixer"))
        d = dict(c)
        d["flight_core_other"] = max(0.0, c["flight_controller_tick"] - fc_parts)
        timed = sum(c.get(k, 0.0) for k in ("plant", "sensors", "flight_controller_tick",
                                             "bridge_poll", "bridge_send"))
        d["loop_other"] = max(0.0, c["whole_tick"] - timed)
        derived[p] = d
    for stage in (*STAGES, "whole_tick"):
        row: dict[str, Any] = {"stage": stage}
        for p, d in derived.items():
            us = d.get(stage, 0.0)
            tick = d["whole_tick"]
            row[f"{p}_us"] = round(us, 2)
            if stage != "whole_tick":
                row[f"{p}_share"] = round(us / tick, 3) if tick > 0 else 0.0
                rest = tick - us
                row[f"{p}_x_if_free"] = (round(speed_x[p] * tick / rest, 1) if rest > 0
                                         else None)
            else:
                row[f"{p}_x"] = speed_x[p]
                row[f"{p}_timed_x"] = round(dt_s / (tick * 1e-6), 1) if tick > 0 else None
        rows.append(row)
    return rows


def speed_figures(seconds: float = 60.0, stage_seconds: float = 10.0) -> dict[str, Any]:
    """The figures of the module docstring."""
    from mavquad.bench import StageTimer

    out: dict[str, Any] = telemetry_speed(seconds)
    dt_s = 1.0 / 400.0
    timers = {p: StageTimer(compiled=(p == "compiled")) for p in PATHS}
    done = 0.0
    chunk = min(CHUNK_S, stage_seconds)
    while done < stage_seconds - 1e-9:  # in turns, as the speed figures
        for p in PATHS:
            timers[p].run(chunk)
        done += chunk
    for t in timers.values():
        t.close()
    costs = {p: timers[p].result() for p in PATHS}
    out["stages"] = stage_table(
        costs, {p: out[p]["lockstep_with_telemetry_x"] for p in PATHS}, dt_s)
    out["stage_sim_seconds"] = stage_seconds
    out["budget_us_at_300x"] = round(dt_s / AIM_X * 1e6, 2)
    return out


def format_speed(fig: dict[str, Any]) -> str:
    """The figures as a text table (``mavquad bench`` prints it on stderr)."""
    lines = [f"lockstep with default telemetry, {fig['sim_seconds']:g} s in turns "
             f"(wall / CPU):"]
    for p in PATHS:
        f = fig[p]
        lines.append(f"  {p:8s} {f['lockstep_with_telemetry_x']:7.1f}x / "
                     f"{f['lockstep_with_telemetry_cpu_x']:7.1f}x  ({f['tick_us']:.1f} us/tick)")
    lines.append(f"per stage (a timed run, us per tick; x if free: the speed above if that "
                 f"stage cost nothing; 300x needs {fig['budget_us_at_300x']:.2f} us/tick):")
    lines.append(f"  {'stage':18s} {'compiled':>9s} {'x if free':>9s} {'plain':>9s} "
                 f"{'x if free':>9s}")
    for r in fig["stages"]:
        if r["stage"] == "whole_tick":
            lines.append(f"  {'whole tick':18s} {r['compiled_us']:9.2f} {r['compiled_x']:8.1f}x"
                         f" {r['plain_us']:9.2f} {r['plain_x']:8.1f}x")
            continue
        lines.append(f"  {r['stage']:18s} {r['compiled_us']:9.2f} "
                     f"{r['compiled_x_if_free'] or 0:8.1f}x {r['plain_us']:9.2f} "
                     f"{r['plain_x_if_free'] or 0:8.1f}x")
    return "\n".join(lines)
