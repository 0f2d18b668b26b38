"""``mavquad bench``'s ``swarm`` figures: many vehicles in one run (tools/swarm.py).

Every figure comes from ``mavquad run --count N`` itself, started as a process with the
swarm's links as a user would have them: the shared links (two ``--out`` ports, where
sockets of this process are bound and never read, as a ground station that is not
looking; one ``--listen``), and each vehicle's own two ports (nobody on them).

- ``lockstep``: for N = 1, 10, 50 (``--swarm-sizes``): vehicle-steps per wall second and
  the speed of each vehicle against real time (simulated seconds per wall second), one
  process and ``--workers K`` processes;
- ``realtime``: the largest N that holds real time at 400 Hz (missed deadlines ≤ 0.5 %
  of the ticks) in one process and with K workers, found by a search started from the
  lockstep cost (each trial a ``--speedup 1`` run of ``--swarm-seconds`` wall seconds);
- ``tick_us_per_vehicle``: the lockstep wall time of one vehicle's tick inside a swarm
  (one process, the largest N), ``cpu_us_per_vehicle_tick`` its CPU time, and from that
  ``cpu_bound_n_one_core`` / ``_all_cores``: how many vehicles 400 Hz leaves room for
  on one core / on all of this machine's, with nothing else running;
- ``load_average``: the machine's 1-minute load when the phase started (other work on
  the machine shows in every wall-clock figure here).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from typing import Any

MISSED_LIMIT = 0.005
"""Real time holds when at most this fraction of the ticks missed its deadline."""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    return env


def _free_base(count: int, step: int = 10) -> int:
    """A port base whose whole plan is free now (:func:`mavquad.swarm.free_port_base`)."""
    from mavquad.swarm import free_port_base

    return free_port_base(count, step)


def swarm_run(count: int, workers: int, speedup: str, seconds: float,
              timeout_s: float = 900.0) -> dict[str, Any]:
    """One ``mavquad run --count N`` (``--takeoff 5``): its JSON summary."""
    sinks = []
    try:
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            sinks.append(s)
        listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        listen.bind(("127.0.0.1", 0))
        listen_port = listen.getsockname()[1]
        cmd = [sys.executable, "-m", "mavquad.cli", "run", "--speedup", speedup,
               "--duration", f"{seconds:g}", "--takeoff", "5", "--quiet",
               "--listen", f"udp:127.0.0.1:{listen_port}"]
        if count > 1:  # one vehicle: the plain `mavquad run` (no own ports)
            # (the shared listen port is held while the plan is picked, so the plan
            # cannot contain it)
            cmd += ["--count", str(count), "--workers", str(workers),
                    "--port-base", str(_free_base(count))]
        listen.close()
        for s in sinks:
            cmd += ["--out", f"udp:127.0.0.1:{s.getsockname()[1]}"]
        r = subprocess.run(cmd, capture_output=True, text=True, env=_env(),
                           timeout=timeout_s)
        if r.returncode != 0:
            raise RuntimeError(f"mavquad run --count {count} failed: {r.stderr[-2000:]}")
        return json.loads(r.stdout)
    finally:
        for s in sinks:
            s.close()


def lockstep(count: int, workers: int, seconds: float) -> dict[str, Any]:
    out = swarm_run(count, workers, "max", seconds)
    wall = max(1e-9, out["wall_s"])
    steps = round(out["sim_s"] * 400.0)
    row = {"n": count, "workers": workers, "sim_s": out["sim_s"], "wall_s": wall,
           "vehicle_steps_per_s": round(count * steps / wall),
           "x_realtime_per_vehicle": round(out["sim_s"] / wall, 2),
           "tick_us_per_vehicle": round(wall / (count * steps) * 1e6, 1)}
    if "cpu_s" in out:  # the swarm's own figure (one vehicle: the plain run has none)
        row["cpu_us_per_vehicle_tick"] = round(out["cpu_s"] / (count * steps) * 1e6, 1)
    return row


def holds_realtime(count: int, workers: int, seconds: float) -> dict[str, Any]:
    out = swarm_run(count, workers, "1", seconds)
    p = out.get("pacing", {})
    frac = float(p.get("missed_fraction", 1.0))
    return {"n": count, "workers": workers, "missed_fraction": round(frac, 5),
            "lateness_p99_us": round(float(p.get("lateness_p99_us", -1)), 1),
            "ok": frac <= MISSED_LIMIT}


def largest_realtime(workers: int, first_guess: int, seconds: float,
                     cap: int = 100) -> dict[str, Any]:
    """The largest N that holds real time: up from ``first_guess`` while it holds, down
    while it does not (steps of about 20 %, then 1)."""
    trials: list[dict[str, Any]] = []
    results: dict[int, bool] = {}

    def ok(n: int) -> bool:
        if n not in results:
            t = holds_realtime(n, workers, seconds)
            trials.append(t)
            results[n] = t["ok"]
        return results[n]

    n = max(1, min(cap, first_guess))
    if ok(n):
        while n < cap:
            nxt = min(cap, max(n + 1, round(n * 1.2)))
            if not ok(nxt):
                for m in range(n + 1, nxt):
                    if not ok(m):
                        break
                    n = m
                break
            n = nxt
        best = n
    else:
        best = 0
        while n > 1:
            nxt = max(1, min(n - 1, round(n / 1.2)))
            if ok(nxt):
                best = nxt
                for m in range(nxt + 1, n):
                    if not ok(m):
                        break
                    best = m
                break
            n = nxt
    return {"largest_n": best, "trials": trials}


def swarm_figures(sizes: tuple[int, ...] = (1, 10, 50), workers: int = 2,
                  lockstep_s: float = 4.0, realtime_s: float = 10.0, cap: int = 100
                  ) -> dict[str, Any]:
    """The phase's figures (module docstring)."""
    out: dict[str, Any] = {"load_average": round(os.getloadavg()[0], 2)}
    rows = []
    for n in sizes:
        rows.append(lockstep(n, 1, lockstep_s))
        if workers > 1 and n >= workers:
            rows.append(lockstep(n, workers, lockstep_s))
    out["lockstep"] = rows
    one = [r for r in rows if r["workers"] == 1]
    big = max(one, key=lambda r: r["n"])  # the most vehicles: start-up costs amortised
    cost_s = big["tick_us_per_vehicle"] * 1e-6
    out["tick_us_per_vehicle"] = round(cost_s * 1e6, 1)
    if "cpu_us_per_vehicle_tick" in big:
        # CPU time, unlike wall time, hardly depends on what else the machine runs: the
        # N that this machine's cores could hold with nothing else running
        cpu = big["cpu_us_per_vehicle_tick"] * 1e-6
        out["cpu_us_per_vehicle_tick"] = round(cpu * 1e6, 1)
        out["cpu_bound_n_one_core"] = int((1 / 400.0) / cpu)
        out["cpu_bound_n_all_cores"] = int((os.cpu_count() or 1) / 400.0 / cpu)
    guess = max(1, int(0.7 * (1 / 400.0) / cost_s))
    out["realtime"] = {"missed_limit": MISSED_LIMIT, "seconds": realtime_s,
                       "one_process": largest_realtime(1, guess, realtime_s, cap)}
    if workers > 1:
        out["realtime"][f"workers_{workers}"] = largest_realtime(
            workers, guess * min(workers, os.cpu_count() or 1), realtime_s, cap)
    return out
