"""``mavquad bench``'s ``onboard_log`` figures: what the onboard DataFlash log costs the
flight loop (tools/onboard_log.py).

A vehicle hovering at 5 m after an automatic take-off (armed, so the log is written)
flies ``seconds`` of simulated time in lockstep with each LOG_BITMASK below, in chunks
with and without the logger in turn: ``tick_us`` is what the logger adds to the flight
loop's CPU time per tick (packing included; the file writes happen in the writer thread
and are not in it), ``no_log_tick_us`` the loop's own; ``x`` figures are lockstep speeds
(simulated seconds per wall second) with and without it; ``bytes_per_s`` log bytes per
simulated second.
"""

from __future__ import annotations

import gc
import tempfile
import time
from pathlib import Path
from typing import Any

CHUNK_S = 1.0
"""Simulated seconds flown with, then without, the logger in the loop [s]."""
BITMASKS = {"default": None, "fast": 176126 | 1 | (1 << 18)}
"""ArduCopter's default LOG_BITMASK, and the same with ATTITUDE_FAST and IMU_FAST (ATT,
RATE, QCTL and IMU at the 400 Hz loop rate)."""


def onboard_log_figures(seconds: float = 20.0) -> dict[str, Any]:
    """The figures of the module docstring: one hovering vehicle, flown in chunks of
    ``CHUNK_S`` with the logger in and out of the loop in turn; CPU time of the flight
    loop's thread (``time.thread_time``: the writer thread's is not in it, and another
    process's load does not inflate it as wall time would)."""
    from mavquad.launch import AutoTakeoff
    from mavquad.onboard_log import OnboardLog
    from mavquad.simulation import SimConfig, Simulation

    out: dict[str, Any] = {"sim_seconds": seconds}
    sim = Simulation(SimConfig(battery="ideal"))
    sim.hooks.append(AutoTakeoff(5.0, lambda _t: None))
    sim.run_for(8.0)  # armed, airborne, near 5 m
    gc.collect()
    gc.freeze()  # as the Runner does before a run (tools/simulation.py)
    chunks = max(2, round(seconds / CHUNK_S))
    for name, mask in BITMASKS.items():
        sim.params.set("LOG_BITMASK", 176126 if mask is None else mask)
        with tempfile.TemporaryDirectory(prefix="mavquad-bench-log-") as tmp:
            log = OnboardLog(sim.fc, Path(tmp), sim.cfg.loop_rate_hz)
            cpu = {True: 0.0, False: 0.0}
            wall = {True: 0.0, False: 0.0}
            ticks = {True: 0, False: 0}
            for k in range(2 * chunks):
                on = k % 2 == 0
                sim.onboard_log = log if on else None
                n0, c0, w0 = sim.ticks, time.thread_time(), time.perf_counter()
                sim.run_for(seconds / chunks)
                cpu[on] += time.thread_time() - c0
                wall[on] += time.perf_counter() - w0
                ticks[on] += sim.ticks - n0
            sim.onboard_log = None
            log.shutdown()
            base = cpu[False] / ticks[False] * 1e6
            out["no_log_tick_us"] = round(base, 2)
            out[f"{name}_tick_us"] = round(cpu[True] / ticks[True] * 1e6 - base, 2)
            out[f"{name}_x"] = round(seconds / wall[True], 1)
            out["no_log_x"] = round(seconds / wall[False], 1)
            out[f"{name}_bytes_per_s"] = round(log.writer.bytes_written / seconds)
            out[f"{name}_dropped"] = log.writer.dropped
    gc.unfreeze()
    return out
