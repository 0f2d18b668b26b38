"""``mavquad bench``'s batch figures (tools/batch): closed-loop vehicle-steps per second of
the batch engine with perfect sensing, the kernel's cold compile and cache load apart.

- ``vehicle_steps_per_s``: N vehicles (PID, tuned gains, the ``z`` step scenario: 3 s of
  settle + 7 s measured = 10 s at 400 Hz, 4,000 ticks each) for each N; wall time of the
  whole call (set-up in Python, kernel launches of ``chunk`` vehicles, results) and of
  the kernel launches alone (the set-up of the next chunk runs beside a launch, so the
  launches' time includes the share of the cores the set-up takes); CPU seconds per
  vehicle-step (this process, all threads).
- ``cold_compile_s`` / ``cache_load_s``: a fresh process with an empty cache directory
  compiles the PID kernel; a second one loads it (``import_s``, the imports of the engine
  and of ``mavquad.step``, counted apart).
- ``feedback_noise``: the same at N = min(largest N, 1000) with ``sensors =
  "feedback-noise"`` (sim_plant/feedback_noise.py), beside perfect sensing at that N.
- ``noisy``: the same at the largest N with ``sensors = "noisy"`` (the sensor models and
  the estimator in the kernel); its ``ticks_per_vehicle`` counts the closed-loop ticks
  only, as for perfect sensing: each vehicle also flies the pre-roll until its estimate
  is ready (``preroll_ticks``, 1.1 s with the default sensors), which the figure leaves
  out of the count and keeps in the time.
- ``plain_vehicle_s``: one such flight through ``mavquad.step.run_scenario`` (the path a
  plug-in controller takes in a batch) against the batch's wall time per vehicle;
  ``noisy_vehicle_s`` one with the noisy sensors and the estimator.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

_PROBE = r"""
import json, time
t0 = time.perf_counter()
from mavquad.batch import engine
import mavquad.step  # (scipy and python-control: imported by the first flight otherwise)
t1 = time.perf_counter()
engine.tiny_flight("pid")
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_flight_s": t2 - t1}))
"""


def _probe(cache: str) -> dict[str, float]:
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, MAVQUAD_CACHE_DIR=cache)
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, cwd=root, check=True,
                         capture_output=True, text=True, timeout=1800).stdout
    return json.loads(out.strip().splitlines()[-1])


def compile_figures() -> dict[str, float]:
    """Cold compile and cache load of the PID kernel, each in a fresh process [s]."""
    with tempfile.TemporaryDirectory(prefix="mavquad-bench-") as cache:
        cold = _probe(cache)
        warm = _probe(cache)
    return {"import_s": round(warm["import_s"], 3),
            "cold_compile_s": round(cold["first_flight_s"], 3),
            "cache_load_s": round(warm["first_flight_s"], 3)}


def throughput(sizes: tuple[int, ...], seconds: float = 10.0, settle_s: float = 3.0,
               chunk: int | None = None, sensors: str = "perfect") -> dict[str, Any]:
    """Vehicle-steps per second at each N (module docstring)."""
    import numba

    from mavquad import batch
    from mavquad.batch import compiled
    from mavquad.batch.engine import DEFAULT_CHUNK, Flight, _threads, run_flights

    compiled.warm_up(("pid",))
    chunk = chunk or DEFAULT_CHUNK
    ticks = int(round(seconds * 400.0))
    out: dict[str, Any] = {"threads": _threads(), "threading_layer": None, "chunk": chunk,
                           "ticks_per_vehicle": ticks, "sensors": sensors, "runs": {}}
    for n in sizes:
        flights = [Flight("pid", "tuned", "z", seed=i, sensors=sensors) for i in range(n)]
        k0, c0, t0 = batch.KERNEL_S[0], time.process_time(), time.perf_counter()
        run_flights(flights, duration_s=seconds - settle_s, settle_s=settle_s,
                    chunk_size=chunk)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        kern = batch.KERNEL_S[0] - k0
        steps = n * ticks
        out["runs"][str(n)] = {
            "wall_s": round(wall, 3), "kernel_s": round(kern, 3),
            "vehicle_steps_per_s": round(steps / wall),
            "kernel_vehicle_steps_per_s": round(steps / kern) if kern > 0 else None,
            "cpu_ns_per_vehicle_step": round(cpu / steps * 1e9, 1)}
    try:
        out["threading_layer"] = numba.threading_layer()
    except ValueError:
        pass
    return out


def plain_figure(seconds: float = 10.0, settle_s: float = 3.0,
                 sensors: str = "perfect") -> float:
    """Wall seconds of one flight through ``run_scenario``."""
    from mavquad.step import run_scenario

    t0 = time.perf_counter()
    run_scenario("pid", "tuned", "z", sensors, duration_s=seconds - settle_s,
                 settle_s=settle_s)
    return time.perf_counter() - t0


def batch_figures(sizes: tuple[int, ...] = (1, 100, 1000, 10_000)) -> dict[str, Any]:
    """Every figure of the module docstring."""
    fig: dict[str, Any] = {"kernel": compile_figures()}
    fig.update(throughput(sizes))
    if sizes:  # feedback noise against perfect sensing, side by side at one N
        n_fb = min(max(sizes), 1000)
        pair = {s: throughput((n_fb,), sensors=s)["runs"][str(n_fb)]
                for s in ("perfect", "feedback-noise")}
        fig["feedback_noise"] = {
            "n": n_fb, "vehicle_steps_per_s": pair["feedback-noise"]["vehicle_steps_per_s"],
            "perfect_vehicle_steps_per_s": pair["perfect"]["vehicle_steps_per_s"],
            "cpu_ns_per_vehicle_step": pair["feedback-noise"]["cpu_ns_per_vehicle_step"],
            "perfect_cpu_ns_per_vehicle_step": pair["perfect"]["cpu_ns_per_vehicle_step"]}
        from mavquad.batch.engine import _default_vehicle, _noisy_preroll_ticks

        fig["noisy"] = throughput((max(sizes),), sensors="noisy")["runs"][str(max(sizes))]
        fig["noisy"]["n"] = max(sizes)
        fig["noisy"]["preroll_ticks"] = _noisy_preroll_ticks(_default_vehicle(), 1 / 400.0)
    plain = plain_figure()
    fig["plain_vehicle_s"] = round(plain, 3)
    fig["noisy_vehicle_s"] = round(plain_figure(sensors="noisy"), 3)
    big = fig["runs"].get(str(max(sizes))) if sizes else None
    if big:
        per = big["wall_s"] / max(sizes)
        fig["plain_over_batch_per_vehicle"] = round(plain / per, 1)
    return fig


if __name__ == "__main__":
    sizes = tuple(int(a) for a in sys.argv[1:]) or (1, 100, 1000, 10_000)
    print(json.dumps(batch_figures(sizes), indent=2))
