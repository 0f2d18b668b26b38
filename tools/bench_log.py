"""``mavquad bench``'s ``onboard_log`` figures: what the onboard DataFlash log costs the
flight loop (tools/onboard_log.py).

A vehicle hovering at 10 m after an automatic take-off (armed, so the log is written)
flies ``seconds`` of simulated time in lockstep, once with each LOG_BITMASK below; the
logger's per-tick call is timed around itself (``tick_us``: mean µs per tick, the
packing included; the file writes happen in the writer thread and are not in it), and the
whole loop's lockstep speed is measured with no onboard log and with each bitmask
(``x`` figures, simulated seconds per wall second). ``bytes_per_s``: log bytes per
simulated second.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

BITMASKS = {"default": None, "fast": 176126 | 1 | (1 << 18)}
"""ArduCopter's default LOG_BITMASK, and the same with ATTITUDE_FAST and IMU_FAST (ATT,
RATE, QCTL and IMU at the 400 Hz loop rate)."""


def _hovering(log_dir: Path | None, bitmask: int | None) -> Any:
    from tools.cli import AutoTakeoff
    from tools.simulation import SimConfig, Simulation

    overrides = () if bitmask is None else (("LOG_BITMASK", float(bitmask)),)
    sim = Simulation(SimConfig(log_dir=log_dir, param_overrides=overrides, battery="ideal"))
    sim.hooks.append(AutoTakeoff(10.0, lambda _t: None))
    sim.run_for(15.0)  # armed, airborne, holding 10 m
    return sim


def onboard_log_figures(seconds: float = 20.0) -> dict[str, Any]:
    """The figures of the module docstring."""
    out: dict[str, Any] = {"sim_seconds": seconds}
    sim = _hovering(None, None)
    t0 = time.perf_counter()
    sim.run_for(seconds)
    out["no_log_x"] = round(seconds / (time.perf_counter() - t0), 1)
    for name, mask in BITMASKS.items():
        with tempfile.TemporaryDirectory(prefix="mavquad-bench-log-") as tmp:
            sim = _hovering(Path(tmp), mask)
            log = sim.onboard_log
            assert log is not None
            inner = log.tick
            total = [0]
            clock = time.perf_counter_ns

            def timed(inner=inner, total=total, clock=clock) -> None:
                t = clock()
                inner()
                total[0] += clock() - t

            ticks0, bytes0 = sim.ticks, log.writer.bytes_written + log.writer.n
            log.tick = timed  # type: ignore[method-assign]
            t0 = time.perf_counter()
            sim.run_for(seconds)
            wall = time.perf_counter() - t0
            log.tick = inner  # type: ignore[method-assign]
            log.writer.flush()
            log.writer.wait(10.0)
            ticks = sim.ticks - ticks0
            out[f"{name}_tick_us"] = round(total[0] / 1e3 / max(1, ticks), 2)
            out[f"{name}_x"] = round(seconds / wall, 1)
            out[f"{name}_bytes_per_s"] = round(
                (log.writer.bytes_written - bytes0) / seconds)
            out[f"{name}_dropped"] = log.writer.dropped
            sim.close()
    return out
