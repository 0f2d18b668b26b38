"""``mavquad sweep``: many flights — controllers × gain sets × scenarios over a population
of perturbed vehicles — on Dask, streamed to Parquet, with a summary and figures.

The spec file (TOML)
--------------------

Every key is optional except ``controllers`` and ``scenarios``; units are SI::

    seed = 1                     # the population's seed (vehicle i draws from
                                 # numpy default_rng([seed, i]): chunking-independent)
    controllers = ["pid", "backstepping", "smc"]
    sensors = ["perfect"]        # "perfect", "feedback-noise" (the true state plus the
                                 # estimator's measured errors, sim_plant/feedback_noise.py)
                                 # and/or "noisy" (a dimension of the sweep)
    duration_s = 10.0            # measured time after the step [s] (default 10)
    settle_s = 3.0               # hold before the step [s] (default 3)
    chunk_size = 16              # vehicles per task (default 16; --chunk-size overrides)
    engine = "batch"             # the chunk runner (RUNNERS): "batch" (default) flies a
                                 # chunk at once in the compiled kernel (tools/batch;
                                 # "noisy" sensing and plug-ins fall back to "plain");
                                 # "plain": one vehicle at a time through
                                 # mavquad.step.run_scenario

    scenarios = ["z", "x"]       # step scenarios of `mavquad step` by name, and/or
                                 # tables (inline, or [[scenarios]] instead of the list):
    # { name = "x_wind",         the label in the results
    #   step = "x",              the step scenario it flies (default: name)
    #   wind_speed_ms = 5.0,     SIM_WIND_SPD   ┐ set for every vehicle; a population
    #   wind_dir_deg = 90.0,     SIM_WIND_DIR   │ draw of the same quantity is
    #   wind_turb_ms = 1.0,      SIM_WIND_TURB  │ ignored in this scenario
    #   gust_peak_n = 0.5,       discrete gusts ┘ (mavquad.sim_plant.environment) [N]
    #   engine_fail = 1,         SIM_ENGINE_FAIL (bitmask, bit 0 = motor 1)
    #   engine_mul = 0.8 }       SIM_ENGINE_MUL (thrust multiplier of those motors)

    [[gains]]                    # gain sets; default: one, the "tuned" preset
    name = "tuned"               # a preset alone ("tuned" or "thesis")
    preset = "tuned"
    [[gains]]
    name = "zgrid"               # a full grid over named parameters: "zgrid[0]" ... in
    preset = "tuned"             # row-major order of the keys as written
    controllers = ["pid"]        # which controllers fly it (default: every controller
                                 # that has all its parameters)
    grid = { PID_Z_P = [2.0, 4.0, 6.0], PID_Z_D = [2.0, 3.0] }
    [[gains]]
    name = "zrand"               # a seeded uniform random design over ranges
    controllers = ["pid"]
    random = { n = 8, seed = 3, PID_Z_P = [1.0, 6.0] }
    [[gains]]
    name = "mine"                # an explicit list
    list = [{ SMC_Z_ETA = 2.0 }, { SMC_Z_ETA = 3.0 }]

    [population]                 # N perturbed vehicles; each key: a number (fixed),
    n = 100                      # [lo, hi] (uniform) or { normal = [mean, sd] }
    mass_scale = [0.7, 1.3]      # × mass of the plant (the controller keeps nominal)
    inertia_scale = [0.7, 1.3]   # × Ixx, Iyy, Izz
    arm_scale = 1.0              # × arm length
    thrust_scale = 1.0           # × thrust coefficient b
    drag_scale = 1.0             # × rotor drag coefficient d
    rotor_tau_s = [0.01, 0.04]   # rotor time constant [s] (nominal 0.02)
    wind_speed_ms = [0.0, 8.0]   # SIM_WIND_SPD [m/s]
    wind_dir_deg = [0.0, 360.0]  # SIM_WIND_DIR [deg]
    wind_turb_ms = 0.0           # SIM_WIND_TURB [m/s]
    gust_peak_n = 0.0            # gust peak force [N]
    roll0_rad = 0.0              # initial attitude, released at the start of the settle
    pitch0_rad = 0.0
    yaw0_rad = 0.0
    motor_efficiency = [0.7, 1.0]  # of one motor (thrust and torque share)
    motor = 1                    # which one: 1..4, or "random"

Every vehicle also draws its sensor seed (noise of the noisy sensors, turbulence and
gusts). The plant gets the perturbed vehicle; the flight controller keeps the nominal
model (``SimConfig.controller_vehicle``). Every draw is made whether the key is given or
not, in a fixed order, so adding a perturbation never changes the others' values.
Mistakes are all reported, one line each (``mavquad: error: FILE: [section] key: ...``).

Execution
---------

A task is a chunk: (controller, gain set, scenario, sensing) × a run of vehicle indices
(``chunk_size`` of them). :func:`run_chunk` flies it with the spec's engine (the seam for
a vectorised runner: :data:`RUNNERS`, name → "module:function"; the function takes
(spec, chunk) and returns rows with the same columns, in vehicle order). Chunks go to
Dask: an embedded ``LocalCluster`` of processes (one single-threaded worker per core by
default, ``workers``), or an existing cluster (``scheduler="tcp://HOST:PORT"``); at most
``2 × workers`` chunks are in flight or waiting to be written, so memory is bounded by the
chunk size, not by N. Each task is retried (``retries=3``) and a task whose worker dies
is rescheduled by Dask on another one; the result is the same. Rows are written to
``results.parquet`` in task order (combination-major, vehicle-minor), whatever the
completion order, so the file does not depend on the number of workers or the chunk size.
``workers=0`` runs the chunks in this process, without Dask.

Output (``out_dir``)
--------------------

- ``results.parquet``: one row per flight: ``controller, gains, scenario, sensors,
  vehicle, sensor_seed``, the drawn parameters (``p_*``), the gain overrides (JSON),
  the metrics of ``mavquad step`` (``rise_s, settling_s, overshoot_pct, ss_error,
  rms_error, dist_peak_error, dist_recovery_s, saturation_s, max_tilt_rad,
  chatter_rads, bound_s``), ``diverged, diverged_t_s, diverged_reason`` and ``success``
  (not diverged and settled);
- ``spec.toml`` (the file as given) and ``spec.json`` (resolved: gain sets expanded,
  defaults filled in);
- ``summary.json`` / ``summary.csv``: per controller × gain set × scenario × sensing:
  runs, success rate, diverged rate, p5/p50/p95 and the worst of every metric;
- with ``plot``: ``settling_<scenario>.png`` (histogram + empirical CDF per controller),
  ``heatmap_<gains>_<controller>_<scenario>.png`` (a two-parameter grid: median settling
  time and success rate), ``worst_median_<scenario>.png`` (the worst and the median run
  of each controller, flown again from their seeds).
"""

from __future__ import annotations

import importlib
import itertools
import json
import math
import os
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mavquad.sim_plant.vehicle import SENSOR_MODELS

RUNNERS: dict[str, str] = {"plain": "mavquad.sweep:run_chunk_plain",
                           "batch": "mavquad.batch.sweep:run_chunk_batch"}
"""Chunk runners by name (the spec's ``engine``): "module:function", imported on the
worker. A vectorised engine registers itself here with the same signature."""

METRICS = ("rise_s", "settling_s", "overshoot_pct", "ss_error", "rms_error",
           "dist_peak_error", "dist_recovery_s", "saturation_s", "max_tilt_rad",
           "chatter_rads", "bound_s")
"""Per-run metrics (``mavquad step``'s); None where undefined (diverged, not settled)."""

PERTURBATIONS: dict[str, float] = {
    # key: nominal value (what the vehicle gets when the spec does not draw it)
    "mass_scale": 1.0, "inertia_scale": 1.0, "arm_scale": 1.0, "thrust_scale": 1.0,
    "drag_scale": 1.0, "rotor_tau_s": math.nan, "wind_speed_ms": 0.0,
    "wind_dir_deg": 180.0, "wind_turb_ms": 0.0, "gust_peak_n": 0.0, "roll0_rad": 0.0,
    "pitch0_rad": 0.0, "yaw0_rad": 0.0, "motor_efficiency": 1.0,
}
"""The population's perturbations, in draw order (rotor_tau_s nominal: the vehicle's)."""
_POSITIVE = {"mass_scale", "inertia_scale", "arm_scale", "thrust_scale", "drag_scale",
             "rotor_tau_s"}
_RANGES = {"wind_speed_ms": (0.0, 40.0), "wind_dir_deg": (0.0, 360.0),
           "wind_turb_ms": (0.0, 20.0), "gust_peak_n": (0.0, 100.0),
           "motor_efficiency": (0.0, 1.0), "roll0_rad": (-1.0, 1.0),
           "pitch0_rad": (-1.0, 1.0), "yaw0_rad": (-math.pi, math.pi)}
_SCENARIO_ENV = {"wind_speed_ms": "SIM_WIND_SPD", "wind_dir_deg": "SIM_WIND_DIR",
                 "wind_turb_ms": "SIM_WIND_TURB", "gust_peak_n": None,
                 "engine_fail": "SIM_ENGINE_FAIL", "engine_mul": "SIM_ENGINE_MUL"}
_TOP_KEYS = {"seed", "controllers", "sensors", "duration_s", "settle_s", "chunk_size",
             "engine", "scenarios", "gains", "population"}


class SpecError(ValueError):
    """A sweep spec that cannot be used: :attr:`lines`, one per mistake."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


# --------------------------------------------------------------------------- the spec


@dataclass(frozen=True, slots=True)
class Dist:
    """One perturbation: fixed (``lo`` = ``hi``), uniform [lo, hi], or normal (mean, sd)."""

    kind: str  # "fixed" | "uniform" | "normal"
    a: float
    b: float = 0.0

    def value(self, u: float, z: float) -> float:
        """The draw from a uniform ``u`` in [0, 1) and a standard normal ``z``."""
        if self.kind == "uniform":
            return self.a + (self.b - self.a) * u
        if self.kind == "normal":
            return self.a + self.b * z
        return self.a


@dataclass(frozen=True, slots=True)
class GainSet:
    """A named set of gains: a preset plus parameter overrides, flown by ``controllers``."""

    name: str
    preset: str
    overrides: dict[str, float]
    controllers: tuple[str, ...]
    family: str
    """The [[gains]] entry it came from (a grid's points share it)."""
    grid: dict[str, float] | None = None
    """For a grid point: its coordinates (the grid's parameters)."""


@dataclass(frozen=True, slots=True)
class ScenarioSpec:
    name: str
    step: str
    params: dict[str, float] = field(default_factory=dict)
    """SIM_* parameters set for every vehicle (wind, engine failure)."""
    gust_peak_n: float | None = None


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """A resolved spec (module docstring): every default filled in, gain sets expanded."""

    seed: int
    controllers: tuple[str, ...]
    sensors: tuple[str, ...]
    scenarios: tuple[ScenarioSpec, ...]
    gains: tuple[GainSet, ...]
    n: int
    population: dict[str, Dist]
    motor: int | None
    """1..4, or None: drawn per vehicle."""
    duration_s: float = 10.0
    settle_s: float = 3.0
    chunk_size: int = 16
    engine: str = "batch"
    text: str = ""
    """The TOML as given."""
    source: str = "spec"

    def combos(self) -> list[tuple[str, GainSet, ScenarioSpec, str]]:
        """(controller, gain set, scenario, sensing) in the order of the results."""
        out = []
        for c in self.controllers:
            for g in self.gains:
                if c not in g.controllers:
                    continue
                for s in self.scenarios:
                    for sens in self.sensors:
                        out.append((c, g, s, sens))
        return out

    def resolved(self) -> dict[str, Any]:
        """JSON-ready resolved values (``spec.json``)."""
        d = asdict(self)
        d.pop("text")
        d["population"] = {k: asdict(v) for k, v in self.population.items()}
        d["combinations"] = len(self.combos())
        d["runs"] = len(self.combos()) * self.n
        return _json_safe(d)


def _json_safe(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.generic):
        return v.item()
    return v


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a spec file; :class:`SpecError` lists every mistake."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SpecError([f"{path}: no such file"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError([f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})"]
                        ) from None
    return parse_spec(text, str(path))


def parse_spec(text: str, source: str = "spec") -> SweepSpec:
    """Parse and check spec TOML ``text`` (``source`` names it in the errors)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError([f"{source}: not valid TOML: {exc}"]) from None
    return _Checker(source).spec(doc, text)


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


class _Checker:
    """Builds a :class:`SweepSpec`, collecting one line per mistake."""

    def __init__(self, source: str) -> None:
        self.src = source
        self.errors: list[str] = []

    def err(self, where: str, msg: str) -> None:
        self.errors.append(f"{self.src}: {where}: {msg}")

    def spec(self, doc: dict[str, Any], text: str) -> SweepSpec:
        from mavquad.flightcore.controllers.base import REGISTRY
        from mavquad.step import SCENARIOS

        for k in doc:
            if k not in _TOP_KEYS:
                self.err(k, f"unknown key{_suggest(k, sorted(_TOP_KEYS))}")
        seed = self.integer(doc, "seed", 0, lo=0)
        ctrls = doc.get("controllers")
        controllers: list[str] = []
        if ctrls is None:
            self.err("controllers", f"missing (a list of: {', '.join(REGISTRY)})")
        elif not isinstance(ctrls, list) or not ctrls:
            self.err("controllers", f"must be a non-empty list of names, got {ctrls!r}")
        else:
            for c in ctrls:
                if c not in REGISTRY:
                    self.err("controllers", f"unknown controller {c!r}"
                             f"{_suggest(str(c), sorted(REGISTRY))}; known: "
                             f"{', '.join(REGISTRY)}")
                elif c not in controllers:
                    controllers.append(c)
        sensors = doc.get("sensors", ["perfect"])
        if isinstance(sensors, str):
            sensors = [sensors]
        if (not isinstance(sensors, list) or not sensors
                or any(s not in SENSOR_MODELS for s in sensors)):
            self.err("sensors", f"must be a list of {', '.join(SENSOR_MODELS)}, got {sensors!r}")
            sensors = ["perfect"]
        duration = self.number(doc, "duration_s", 10.0, lo=0.1, hi=600.0)
        settle = self.number(doc, "settle_s", 3.0, lo=0.0, hi=60.0)
        chunk = self.integer(doc, "chunk_size", 16, lo=1)
        engine = doc.get("engine", "batch")
        if engine not in RUNNERS:
            self.err("engine", f"unknown engine {engine!r}; known: {', '.join(RUNNERS)}")
        scenarios = self.scenarios(doc.get("scenarios"), SCENARIOS)
        gains = self.gains(doc.get("gains"), controllers, REGISTRY)
        n, pop, motor = self.population(doc.get("population", {}))
        if not self.errors and controllers and gains:
            flown = {c for c in controllers for g in gains if c in g.controllers}
            for c in controllers:
                if c not in flown:
                    self.err("gains", f"no gain set applies to controller {c!r}")
        if self.errors:
            raise SpecError(self.errors)
        return SweepSpec(seed=seed, controllers=tuple(controllers), sensors=tuple(sensors),
                         scenarios=tuple(scenarios), gains=tuple(gains), n=n,
                         population=pop, motor=motor, duration_s=duration,
                         settle_s=settle, chunk_size=chunk, engine=engine, text=text,
                         source=self.src)

    # ---------------------------------------------------------------- scalars
    def number(self, d: dict[str, Any], key: str, default: float, lo: float | None = None,
               hi: float | None = None, where: str = "") -> float:
        v = d.get(key, default)
        at = f"{where}{key}"
        if not _is_num(v):
            self.err(at, f"must be a number, got {v!r}")
            return default
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self.err(at, f"must be in [{lo:g}, {hi:g}], got {v!r}" if hi is not None
                     else f"must be >= {lo:g}, got {v!r}")
            return default
        return float(v)

    def integer(self, d: dict[str, Any], key: str, default: int, lo: int | None = None,
                where: str = "") -> int:
        v = d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.err(f"{where}{key}", f"must be a whole number, got {v!r}")
            return default
        if lo is not None and v < lo:
            self.err(f"{where}{key}", f"must be >= {lo}, got {v!r}")
            return default
        return v

    # ---------------------------------------------------------------- scenarios
    def scenarios(self, raw: Any, known: dict[str, Any]) -> list[ScenarioSpec]:
        if raw is None:
            self.err("scenarios", f"missing (step scenarios: {', '.join(known)})")
            return []
        if not isinstance(raw, list) or not raw:
            self.err("scenarios", f"must be a non-empty list, got {raw!r}")
            return []
        out: list[ScenarioSpec] = []
        names: set[str] = set()
        for i, item in enumerate(raw):
            at = f"scenarios[{i}]"
            if isinstance(item, str):
                item = {"name": item}
            if not isinstance(item, dict):
                self.err(at, f"must be a scenario name or a table, got {item!r}")
                continue
            name = item.get("name", item.get("step"))
            step = item.get("step", name)
            if not isinstance(name, str) or not name:
                self.err(at, "needs a name (or a step)")
                continue
            at = f"scenarios[{i}] ({name})"
            if step not in known:
                self.err(at, f"unknown step scenario {step!r}"
                         f"{_suggest(str(step), list(known))}; known: {', '.join(known)}")
                continue
            if name in names:
                self.err(at, "a second scenario of this name")
            names.add(name)
            params: dict[str, float] = {}
            gust = None
            for k, v in item.items():
                if k in ("name", "step"):
                    continue
                if k not in _SCENARIO_ENV:
                    self.err(f"{at} {k}", "unknown key"
                             f"{_suggest(k, sorted(_SCENARIO_ENV) + ['name', 'step'])}")
                    continue
                if k == "engine_fail":
                    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 15:
                        self.err(f"{at} {k}", f"must be a motor bitmask 0..15, got {v!r}")
                        continue
                    params["SIM_ENGINE_FAIL"] = float(v)
                    continue
                lo, hi = _RANGES.get(k, (0.0, 1.0))
                if not _is_num(v) or not lo <= v <= hi:
                    self.err(f"{at} {k}", f"must be a number in [{lo:g}, {hi:g}], got {v!r}")
                    continue
                if k == "gust_peak_n":
                    gust = float(v)
                else:
                    params[_SCENARIO_ENV[k]] = float(v)  # type: ignore[index]
            out.append(ScenarioSpec(name, step, params, gust))
        return out

    # ---------------------------------------------------------------- gains
    def gains(self, raw: Any, controllers: list[str], registry: dict[str, Any]
              ) -> list[GainSet]:
        from mavquad.flightcore.flight_controller import PRESETS
        from mavquad.simulation import simulation_param_defs

        defs = {d.name: d for d in simulation_param_defs()}
        owner = {d.name: c for c, cls in registry.items() for d in cls.param_defs()}
        if raw is None:
            raw = [{"name": "tuned", "preset": "tuned"}]
        if isinstance(raw, dict):
            raw = [raw]
        if not isinstance(raw, list) or not raw:
            self.err("gains", f"must be a list of [[gains]] tables, got {raw!r}")
            return []
        out: list[GainSet] = []
        seen: set[str] = set()
        for i, g in enumerate(raw):
            at = f"gains[{i}]"
            if isinstance(g, str):
                g = {"name": g, "preset": g}
            if not isinstance(g, dict):
                self.err(at, f"must be a table or a preset name, got {g!r}")
                continue
            allowed = {"name", "preset", "controllers", "grid", "random", "list"}
            for k in g:
                if k not in allowed:
                    self.err(f"{at} {k}", f"unknown key{_suggest(k, sorted(allowed))}")
            name = g.get("name", g.get("preset"))
            if not isinstance(name, str) or not name:
                self.err(at, "needs a name")
                continue
            at = f"gains[{i}] ({name})"
            if name in seen:
                self.err(at, "a second gain set of this name")
            seen.add(name)
            preset = g.get("preset", "tuned")
            if preset not in PRESETS:
                self.err(f"{at} preset", f"must be one of {', '.join(PRESETS)}, got {preset!r}")
                continue
            designs = [k for k in ("grid", "random", "list") if k in g]
            if len(designs) > 1:
                self.err(at, f"one of grid, random, list, not {' and '.join(designs)}")
                continue
            points, grid_keys = self.design(g, designs[0] if designs else None, at, defs)
            if points is None:
                continue
            names = sorted({k for p in points for k in p})
            mine = {owner[k] for k in names if k in owner}
            if len(mine) > 1:
                self.err(at, f"parameters of several controllers ({', '.join(sorted(mine))})")
                continue
            want = g.get("controllers")
            if want is not None:
                if (not isinstance(want, list)
                        or any(c not in registry for c in want)):
                    self.err(f"{at} controllers", f"must be a list of controller names, "
                             f"got {want!r}")
                    continue
                bad = [c for c in want if mine and c not in mine]
                if bad:
                    self.err(f"{at} controllers", f"{', '.join(bad)} has none of "
                             f"{', '.join(names)}")
                    continue
                ctrls = tuple(c for c in controllers if c in want)
            else:
                ctrls = tuple(c for c in controllers if not mine or c in mine)
            ctrls = tuple(c for c in ctrls if registry[c].preset(preset) is not None)
            for j, p in enumerate(points):
                label = name if not designs else f"{name}[{j}]"
                coords = {k: p[k] for k in grid_keys} if grid_keys else None
                out.append(GainSet(label, preset, p, ctrls, name, coords))
        return out

    def design(self, g: dict[str, Any], kind: str | None, at: str, defs: dict[str, Any]
               ) -> tuple[list[dict[str, float]] | None, list[str]]:
        """The points of a [[gains]] entry (None after an error) and the grid's keys."""
        ok = True

        def check(name: str, v: Any, where: str) -> bool:
            d = defs.get(name)
            if d is None:
                self.err(where, f"unknown parameter {name!r}{_suggest(name, sorted(defs))}")
                return False
            if not _is_num(v) or not d.min <= v <= d.max:
                self.err(where, f"{name} must be a number in [{d.min:g}, {d.max:g}], "
                         f"got {v!r}")
                return False
            return True

        if kind is None:
            return [{}], []
        body = g[kind]
        if kind == "grid":
            if not isinstance(body, dict) or not body:
                self.err(f"{at} grid", "must be a table NAME = [values]")
                return None, []
            for k, vals in body.items():
                if not isinstance(vals, list) or not vals:
                    self.err(f"{at} grid {k}", f"must be a non-empty list, got {vals!r}")
                    ok = False
                    continue
                ok = all([check(k, v, f"{at} grid {k}") for v in vals]) and ok
            if not ok:
                return None, []
            keys = list(body)
            pts = [dict(zip(keys, map(float, combo), strict=True))
                   for combo in itertools.product(*(body[k] for k in keys))]
            return pts, keys
        if kind == "random":
            if not isinstance(body, dict):
                self.err(f"{at} random", "must be a table { n, seed, NAME = [lo, hi] }")
                return None, []
            n = self.integer(body, "n", 0, lo=1, where=f"{at} random ")
            rseed = self.integer(body, "seed", 0, lo=0, where=f"{at} random ")
            ranges = {k: v for k, v in body.items() if k not in ("n", "seed")}
            if "n" not in body:
                self.err(f"{at} random", "needs n (the number of points)")
                ok = False
            if not ranges:
                self.err(f"{at} random", "needs at least one NAME = [lo, hi]")
                ok = False
            for k, v in ranges.items():
                if not isinstance(v, list) or len(v) != 2:
                    self.err(f"{at} random {k}", f"must be [lo, hi], got {v!r}")
                    ok = False
                    continue
                good = check(k, v[0], f"{at} random {k}")
                good = check(k, v[1], f"{at} random {k}") and good
                ok = ok and good
                if good and not v[0] <= v[1]:
                    self.err(f"{at} random {k}", f"lo must not exceed hi, got {v!r}")
                    ok = False
            if not ok:
                return None, []
            rng = np.random.default_rng(rseed)
            u = rng.random((n, len(ranges)))
            pts = [{k: float(lo + (hi - lo) * u[i, j])
                    for j, (k, (lo, hi)) in enumerate(ranges.items())} for i in range(n)]
            return pts, []
        if not isinstance(body, list) or not body or not all(isinstance(p, dict)
                                                             for p in body):
            self.err(f"{at} list", "must be a non-empty list of tables { NAME = value }")
            return None, []
        for j, p in enumerate(body):
            for k, v in p.items():
                ok = check(k, v, f"{at} list[{j}] {k}") and ok
        if not ok:
            return None, []
        return [{k: float(v) for k, v in p.items()} for p in body], []

    # ---------------------------------------------------------------- population
    def population(self, raw: Any) -> tuple[int, dict[str, Dist], int | None]:
        at = "[population]"
        if not isinstance(raw, dict):
            self.err(at, f"must be a table, got {raw!r}")
            return 1, {}, 1
        n = self.integer(raw, "n", 1, lo=1, where=f"{at} ")
        motor: int | None = 1
        m = raw.get("motor", 1)
        if m == "random":
            motor = None
        elif isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= 4:
            self.err(f"{at} motor", f"must be 1..4 or \"random\", got {m!r}")
        else:
            motor = m
        pop: dict[str, Dist] = {}
        for k, v in raw.items():
            if k in ("n", "motor"):
                continue
            if k not in PERTURBATIONS:
                self.err(f"{at} {k}", "unknown key"
                         f"{_suggest(k, sorted(PERTURBATIONS) + ['n', 'motor'])}")
                continue
            d = self.dist(v, f"{at} {k}")
            if d is None:
                continue
            if d.kind != "normal":
                lo, hi = min(d.a, d.b if d.kind == "uniform" else d.a), max(d.a, d.b if
                                                                            d.kind == "uniform"
                                                                            else d.a)
                if k in _POSITIVE and lo <= 0.0:
                    self.err(f"{at} {k}", f"must be positive, got {v!r}")
                    continue
                r = _RANGES.get(k)
                if r is not None and not (r[0] <= lo and hi <= r[1]):
                    self.err(f"{at} {k}", f"must lie in [{r[0]:g}, {r[1]:g}], got {v!r}")
                    continue
            pop[k] = d
        return n, pop, motor

    def dist(self, v: Any, at: str) -> Dist | None:
        if _is_num(v):
            return Dist("fixed", float(v))
        if isinstance(v, list) and len(v) == 2 and all(_is_num(x) for x in v):
            if v[0] > v[1]:
                self.err(at, f"[lo, hi] with lo <= hi, got {v!r}")
                return None
            return Dist("uniform", float(v[0]), float(v[1]))
        if isinstance(v, dict) and len(v) == 1:
            (kind, ab), = v.items()
            if (kind in ("uniform", "normal") and isinstance(ab, list) and len(ab) == 2
                    and all(_is_num(x) for x in ab)):
                if kind == "normal" and ab[1] < 0:
                    self.err(at, f"normal = [mean, sd] with sd >= 0, got {ab!r}")
                    return None
                if kind == "uniform" and ab[0] > ab[1]:
                    self.err(at, f"[lo, hi] with lo <= hi, got {ab!r}")
                    return None
                return Dist(kind, float(ab[0]), float(ab[1]))
        self.err(at, f"must be a number, [lo, hi] or {{ normal = [mean, sd] }}, got {v!r}")
        return None


def _suggest(word: str, choices: list[str]) -> str:
    import difflib

    close = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


# --------------------------------------------------------------------------- vehicles


@dataclass(frozen=True, slots=True)
class Draw:
    """One vehicle of the population: its drawn values (keys of :data:`PERTURBATIONS`),
    the motor whose efficiency is drawn, and its sensor seed."""

    index: int
    values: dict[str, float]
    motor: int
    sensor_seed: int


def draw_vehicle(spec: SweepSpec, index: int) -> Draw:
    """Vehicle ``index``'s draw from its own stream ``default_rng([seed, index])``: a
    uniform and a normal per perturbation in :data:`PERTURBATIONS` order (made whether
    drawn or not), then the motor (1..4) and the sensor seed."""
    rng = np.random.default_rng([spec.seed, index])
    u = rng.random(len(PERTURBATIONS))
    z = rng.standard_normal(len(PERTURBATIONS))
    motor = int(rng.integers(1, 5))
    sensor_seed = int(rng.integers(0, 2**31 - 1))
    values = {}
    for i, (k, nominal) in enumerate(PERTURBATIONS.items()):
        d = spec.population.get(k)
        values[k] = nominal if d is None else d.value(float(u[i]), float(z[i]))
    return Draw(index, values, spec.motor or motor, sensor_seed)


def perturbed_vehicle(nominal: Any, values: dict[str, float]) -> Any:
    """The plant of a draw: the nominal vehicle with its mass, inertia, arm length,
    b, d scaled and its rotor time constant set."""
    a, m = nominal.airframe, nominal.motors
    ks = values["inertia_scale"]
    air = replace(a, mass_kg=a.mass_kg * values["mass_scale"],
                  ixx_kgm2=a.ixx_kgm2 * ks, iyy_kgm2=a.iyy_kgm2 * ks, izz_kgm2=a.izz_kgm2 * ks,
                  arm_length_m=a.arm_length_m * values["arm_scale"],
                  thrust_coeff_b=a.thrust_coeff_b * values["thrust_scale"],
                  drag_coeff_d=a.drag_coeff_d * values["drag_scale"])
    tau = values["rotor_tau_s"]
    motors = m if not math.isfinite(tau) else replace(m, time_constant_s=tau, model="lag")
    return replace(nominal, airframe=air, motors=motors, source="perturbed")


# --------------------------------------------------------------------------- tasks


@dataclass(frozen=True, slots=True)
class Chunk:
    """One task: combination ``combo`` (index into ``spec.combos()``), vehicles
    ``start`` .. ``stop - 1``; ``seq`` is its place in the results."""

    seq: int
    combo: int
    start: int
    stop: int


def make_chunks(spec: SweepSpec, chunk_size: int | None = None) -> list[Chunk]:
    """The tasks in result order (combination-major, vehicle-minor)."""
    c = chunk_size or spec.chunk_size
    out = []
    for k in range(len(spec.combos())):
        for start in range(0, spec.n, c):
            out.append(Chunk(len(out), k, start, min(spec.n, start + c)))
    return out


def run_chunk(spec: SweepSpec, chunk: Chunk) -> list[dict[str, Any]]:
    """Fly one chunk with the spec's engine (:data:`RUNNERS`): its rows, vehicle order."""
    mod, fn = RUNNERS[spec.engine].split(":")
    runner: Callable[[SweepSpec, Chunk], list[dict[str, Any]]] = getattr(
        importlib.import_module(mod), fn)
    return runner(spec, chunk)


def fly(spec: SweepSpec, combo: tuple[str, GainSet, ScenarioSpec, str], draw: Draw,
        **kw: Any) -> Any:
    """One vehicle of the sweep through ``mavquad.step.run_scenario``: the perturbed plant,
    the nominal model in the controller, the drawn world. Returns the RunResult."""
    from mavquad.step import run_scenario

    return run_scenario(**flight_args(spec, combo, draw), **kw)


def flight_args(spec: SweepSpec, combo: tuple[str, GainSet, ScenarioSpec, str], draw: Draw,
                nominal: Any = None) -> dict[str, Any]:
    """``mavquad.step.run_scenario``'s arguments for one vehicle of the sweep (what
    :func:`fly` flies, and what the batch engine reads); ``nominal``: the default vehicle
    (loaded when not given)."""
    from mavquad.sim_plant.environment import Environment, MotorFault
    from mavquad.sim_plant.vehicle import load_vehicle

    controller, gains, scn, sensors = combo
    nominal = nominal if nominal is not None else load_vehicle()
    v = draw.values
    params = {"SIM_WIND_SPD": v["wind_speed_ms"], "SIM_WIND_DIR": v["wind_dir_deg"],
              "SIM_WIND_TURB": v["wind_turb_ms"]}
    params.update(scn.params)  # the scenario's own world wins
    params.update(gains.overrides)
    gust = v["gust_peak_n"] if scn.gust_peak_n is None else scn.gust_peak_n
    env = Environment(seed=draw.sensor_seed, gust_peak_n=gust)
    if v["motor_efficiency"] != 1.0:
        env.motor_faults.append(MotorFault(0.0, draw.motor, v["motor_efficiency"]))
    return {"controller": controller, "gains": gains.preset, "scenario": scn.step,
            "sensors": sensors, "seed": draw.sensor_seed, "overrides": params,
            "duration_s": spec.duration_s, "settle_s": spec.settle_s,
            "vehicle": perturbed_vehicle(nominal, v), "controller_vehicle": nominal,
            "environment": env,
            "initial_euler_rad": (v["roll0_rad"], v["pitch0_rad"], v["yaw0_rad"])}


def result_row(spec: SweepSpec, combo: tuple[str, GainSet, ScenarioSpec, str], draw: Draw,
               res: Any) -> dict[str, Any]:
    """The Parquet row of one flight (columns: :func:`schema`)."""
    controller, gains, scn, sensors = combo
    row: dict[str, Any] = {"controller": controller, "gains": gains.name,
                           "scenario": scn.name, "sensors": sensors, "vehicle": draw.index,
                           "sensor_seed": draw.sensor_seed, "motor": draw.motor}
    for k, x in draw.values.items():
        row[f"p_{k}"] = x if math.isfinite(x) else None
    row["overrides"] = json.dumps(gains.overrides, sort_keys=True)
    m = res.metrics
    for k in METRICS:
        if k == "bound_s":
            x = res.bound_s
        elif k in ("saturation_s", "max_tilt_rad", "chatter_rads"):
            x = getattr(res, k) if res.diverged is None else None
        else:
            x = m.get(k)
        row[k] = None if x is None or not math.isfinite(x) else float(x)
    d = res.diverged
    row["diverged"] = d is not None
    row["diverged_t_s"] = None if d is None else float(d["t_s"])
    row["diverged_reason"] = None if d is None else str(d["reason"])
    row["success"] = d is None and row["settling_s"] is not None
    return row


def run_chunk_plain(spec: SweepSpec, chunk: Chunk) -> list[dict[str, Any]]:
    """The plain engine: each vehicle of the chunk, one after the other, through
    :func:`fly` (``mavquad.step.run_scenario``, the single-vehicle reference path)."""
    combo = spec.combos()[chunk.combo]
    rows = []
    for i in range(chunk.start, chunk.stop):
        draw = draw_vehicle(spec, i)
        rows.append(result_row(spec, combo, draw, fly(spec, combo, draw)))
    return rows


def schema(spec: SweepSpec) -> Any:
    """The Parquet schema of the results (fixed, whatever the rows hold)."""
    import pyarrow as pa

    cols = [("controller", pa.string()), ("gains", pa.string()), ("scenario", pa.string()),
            ("sensors", pa.string()), ("vehicle", pa.int64()), ("sensor_seed", pa.int64()),
            ("motor", pa.int64())]
    cols += [(f"p_{k}", pa.float64()) for k in PERTURBATIONS]
    cols += [("overrides", pa.string())]
    cols += [(k, pa.float64()) for k in METRICS]
    cols += [("diverged", pa.bool_()), ("diverged_t_s", pa.float64()),
             ("diverged_reason", pa.string()), ("success", pa.bool_())]
    return pa.schema(cols)


# --------------------------------------------------------------------------- running


def default_workers() -> int:
    """One single-threaded worker process per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _results_inline(spec: SweepSpec, chunks: list[Chunk]
                    ) -> Iterator[tuple[Chunk, list[dict[str, Any]]]]:
    for c in chunks:
        yield c, run_chunk(spec, c)


def _results_dask(spec: SweepSpec, chunks: list[Chunk], client: Any, window: int
                  ) -> Iterator[tuple[Chunk, list[dict[str, Any]]]]:
    """(chunk, rows) in completion order, at most ``window`` submitted and unconsumed."""
    import uuid

    from distributed import as_completed

    todo = iter(chunks)
    tag = uuid.uuid4().hex[:12]
    futures = {}

    def submit() -> Any:
        c = next(todo, None)
        if c is None:
            return None
        # the spec travels with each task (a few kB): no scattered data to lose with a
        # worker
        f = client.submit(run_chunk, spec, c, key=f"sweep-{tag}-{c.seq}", retries=3)
        futures[f.key] = c
        return f

    first = [f for f in (submit() for _ in range(window)) if f is not None]
    ac = as_completed(first)
    for f in ac:
        rows = f.result()
        c = futures.pop(f.key)
        f.release()
        yield c, rows
        nxt = submit()
        if nxt is not None:
            ac.add(nxt)


def run_sweep(spec: SweepSpec | str | Path, out_dir: str | Path, *,
              scheduler: str | None = None, workers: int | None = None,
              chunk_size: int | None = None, plot: bool = False, quiet: bool = False,
              on_chunk: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run a sweep (module docstring) into ``out_dir`` and return the summary
    (``summary.json``'s content).

    ``spec``: a :class:`SweepSpec` or a spec file; ``scheduler``: a Dask scheduler address
    (``tcp://HOST:PORT``; None starts a LocalCluster of ``workers`` single-threaded
    processes, default one per core); ``workers=0`` with no scheduler runs in this process;
    ``chunk_size`` overrides the spec's; ``plot`` draws the figures; ``on_chunk(done,
    total)`` is called after each chunk is written (progress, tests)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from mavquad.progress import progress_bar

    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    if chunk_size is not None:
        spec = replace(spec, chunk_size=int(chunk_size))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    chunks = make_chunks(spec)
    total_runs = spec.n * len(spec.combos())
    sch = schema(spec)
    tmp = out / ".results.parquet.part"
    t0 = time.perf_counter()
    client = cluster = None
    timing: dict[str, Any] = {}
    try:
        if scheduler is None and workers == 0:
            stream = _results_inline(spec, chunks)
            n_workers = 0
        else:
            from distributed import Client, LocalCluster

            if scheduler is None:
                n_workers = workers or default_workers()
                cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1,
                                       processes=True, dashboard_address=None,
                                       silence_logs=40)
                client = Client(cluster)
            else:
                client = Client(scheduler, timeout=30)
                n_workers = len(client.scheduler_info(n_workers=-1)["workers"])
            # the imports (scipy, python-control) and the plant kernel's load, on every
            # worker now: counted in the cluster's start, not in the flying
            if spec.engine == "batch":  # compile the kernels once, then load them
                first = next(iter(client.scheduler_info(n_workers=-1)["workers"]), None)
                if first is not None:
                    client.run(warm_worker, spec.engine, spec.controllers, workers=[first])
            client.run(warm_worker, spec.engine, spec.controllers)
            timing["cluster_start_s"] = round(time.perf_counter() - t0, 3)
            stream = _results_dask(spec, chunks, client, max(2, 2 * max(1, n_workers)))
        cpu0 = _cpu_s(client)
        t_fly = time.perf_counter()
        bar = progress_bar(total_runs, "sweep", "run", quiet=quiet)
        pending: dict[int, list[dict[str, Any]]] = {}
        nxt = 0
        done = 0
        with pq.ParquetWriter(tmp, sch) as writer:
            for c, rows in stream:
                pending[c.seq] = rows
                while nxt in pending:  # in task order, whatever the completion order
                    block = pending.pop(nxt)
                    writer.write_table(pa.Table.from_pylist(block, schema=sch))
                    nxt += 1
                    done += 1
                    bar.update(len(block))
                    if on_chunk is not None:
                        on_chunk(done, len(chunks))
        bar.close()
        os.replace(tmp, out / "results.parquet")
        wall = time.perf_counter() - t_fly
        cpu = _cpu_s(client) - cpu0
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        tmp.unlink(missing_ok=True)
    # the other files once the results are complete: an interrupted sweep leaves none
    (out / "spec.toml").write_text(spec.text)
    (out / "spec.json").write_text(json.dumps(spec.resolved(), indent=1) + "\n")
    steps = _vehicle_steps(spec) * total_runs
    timing.update({"fly_s": round(wall, 3), "runs": total_runs, "workers": n_workers,
                   "vehicle_steps": steps,
                   "vehicle_steps_per_s": round(steps / wall, 1) if wall > 0 else None,
                   "cpu_s": round(cpu, 3),
                   "vehicle_steps_per_cpu_s": round(steps / cpu, 1) if cpu > 0 else None})
    summary = summarise(out / "results.parquet")
    doc = {"spec": spec.source, "timing": timing, "groups": summary}
    (out / "summary.json").write_text(json.dumps(_json_safe(doc), indent=1) + "\n")
    _write_csv(summary, out / "summary.csv")
    if plot:
        doc["figures"] = [str(p.name) for p in write_figures(spec, out)]
    return doc


def warm_worker(engine: str = "plain", controllers: tuple[str, ...] = ()) -> None:
    """Import what a chunk needs and load the compiled plant kernel, and for the batch
    engine the controllers' batch kernels (run on each worker before the sweep's clock
    starts)."""
    import mavquad.step  # noqa: F401
    from mavquad.sim_plant.fast_dynamics import warm_up

    warm_up()
    if engine == "batch":
        from mavquad.batch import compiled

        compiled.warm_up(tuple(c for c in controllers if c in compiled.LAW_MODULES))


def _cpu_s(client: Any) -> float:
    """CPU seconds used so far by the processes that fly: this one (no Dask) or the
    workers (summed; a worker that died takes its share with it)."""
    if client is None:
        return time.process_time()
    try:
        return float(sum(client.run(time.process_time).values()))
    except Exception:  # a worker lost while asked: the figure is only informative
        return math.nan


def _vehicle_steps(spec: SweepSpec) -> int:
    """Loop ticks of one run (settle + measured; the pre-roll is not counted)."""
    return int(round((spec.settle_s + spec.duration_s) * 400.0))


# --------------------------------------------------------------------------- summary

GROUP = ("controller", "gains", "scenario", "sensors")
_WORST_IS_MIN: set[str] = set()
"""Metrics whose worst case is the smallest value (none today: larger is worse)."""


def summarise(parquet: Path) -> list[dict[str, Any]]:
    """Per controller × gain set × scenario × sensing: runs, success and divergence
    rates, p5/p50/p95 and the worst of each metric (over the runs where it is
    defined; ``ss_error`` by its magnitude), in the results' order."""
    import pandas as pd

    df = pd.read_parquet(parquet, columns=list(GROUP) + list(METRICS)
                         + ["success", "diverged", "diverged_reason", "vehicle"])
    out = []
    for key, g in df.groupby(list(GROUP), sort=False):
        d: dict[str, Any] = dict(zip(GROUP, key, strict=True))
        d["runs"] = int(len(g))
        d["success_rate"] = float(g["success"].mean())
        d["diverged_rate"] = float(g["diverged"].mean())
        reasons = g["diverged_reason"].dropna()
        d["diverged_reasons"] = {str(k): int(v) for k, v in
                                 reasons.str.replace(r"[-0-9.]+", "#", regex=True)
                                 .value_counts().items()}
        for m in METRICS:
            x = g[m].dropna()
            if m == "ss_error":
                x = x.abs()
            if x.empty:
                d[m] = None
                continue
            p5, p50, p95 = np.percentile(x.to_numpy(), [5, 50, 95])
            worst = x.idxmin() if m in _WORST_IS_MIN else x.idxmax()
            d[m] = {"p5": float(p5), "p50": float(p50), "p95": float(p95),
                    "worst": float(x[worst]), "worst_vehicle": int(g.loc[worst, "vehicle"]),
                    "n": int(len(x))}
        out.append(d)
    return out


def _write_csv(summary: list[dict[str, Any]], path: Path) -> None:
    import csv

    cols = list(GROUP) + ["runs", "success_rate", "diverged_rate"]
    for m in METRICS:
        cols += [f"{m}_{q}" for q in ("p5", "p50", "p95", "worst")]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for d in summary:
            row = [d[k] for k in cols[:len(GROUP) + 3]]
            for m in METRICS:
                row += [None if d[m] is None else d[m][q] for q in ("p5", "p50", "p95",
                                                                    "worst")]
            w.writerow(["" if v is None else v for v in row])


def format_summary(doc: dict[str, Any]) -> str:
    """The terminal table: one line per group."""
    lines = [f"{'controller':<13}{'gains':<14}{'scenario':<11}{'sensing':<15}{'runs':>5} "
             f"{'success':>8} {'settle p5/p50/p95 [s]':>23} {'worst':>7} {'bound':>6} "
             f"{'OS p95 %':>8} {'tilt max':>8}"]

    def q(d: Any, k: str, fmt: str = "{:.2f}") -> str:
        return "–" if d is None else fmt.format(d[k])

    for d in doc["groups"]:
        st = d["settling_s"]
        settle = "–" if st is None else f"{st['p5']:.2f}/{st['p50']:.2f}/{st['p95']:.2f}"
        lines.append(
            f"{d['controller']:<13}{d['gains']:<14}{d['scenario']:<11}{d['sensors']:<15}"
            f"{d['runs']:>5} {100 * d['success_rate']:>7.1f}% {settle:>23} "
            f"{q(st, 'worst'):>7} {q(d['bound_s'], 'p50'):>6} "
            f"{q(d['overshoot_pct'], 'p95', '{:.1f}'):>8} "
            f"{q(d['max_tilt_rad'], 'worst'):>8}")
        for why, k in d["diverged_reasons"].items():
            lines.append(f"{'':<13}diverged {k}×: {why}")
    t = doc.get("timing", {})
    if t:
        per_cpu = t.get("vehicle_steps_per_cpu_s")
        per_cpu = f", {per_cpu:,.0f} per CPU-second" if per_cpu and per_cpu == per_cpu else ""
        lines.append(f"{t['runs']} runs on {t['workers'] or 'no'} workers in {t['fly_s']:.1f} s"
                     f" ({t['vehicle_steps_per_s'] or 0:,.0f} vehicle-steps/s{per_cpu}"
                     + (f"; cluster start {t['cluster_start_s']:.1f} s" if
                        "cluster_start_s" in t else "") + ")")
    return "\n".join(lines)


# --------------------------------------------------------------------------- figures


def write_figures(spec: SweepSpec, out: Path) -> list[Path]:
    """The figures of the module docstring; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    df = pd.read_parquet(out / "results.parquet")
    paths: list[Path] = []
    several = len(spec.sensors) > 1  # (then each sensing is a curve of its own)
    for scn, g in df.groupby("scenario", sort=False):
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
        for (ctrl, gains, sens), h in g.groupby(["controller", "gains", "sensors"],
                                                 sort=False):
            x = np.sort(h["settling_s"].dropna().to_numpy())
            label = f"{ctrl} {gains}{f' {sens}' if several else ''} ({len(x)}/{len(h)} settled)"
            if len(x):
                ax1.hist(x, bins=min(30, max(5, len(x) // 3)), alpha=0.5, label=label)
                ax2.step(x, np.arange(1, len(x) + 1) / len(h), where="post", label=label)
            else:
                ax2.plot([], [], label=label)
        ax1.set_xlabel("settling time [s]")
        ax1.set_ylabel("runs")
        ax1.set_title(f"{scn}: settling time")
        ax2.set_xlabel("settling time [s]")
        ax2.set_ylabel("fraction of runs settled by then")
        ax2.set_ylim(0, 1.02)
        ax2.set_title(f"{scn}: empirical CDF (unsettled runs never reach it)")
        for a in (ax1, ax2):
            a.grid(True, alpha=0.4)
        ax2.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        p = out / f"settling_{_safe(scn)}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    paths += _heatmaps(spec, df, out, plt)
    paths += _worst_median(spec, df, out, plt)
    return paths


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in str(s))


def _heatmaps(spec: SweepSpec, df: Any, out: Path, plt: Any) -> list[Path]:
    paths = []
    families: dict[str, list[GainSet]] = {}
    for g in spec.gains:
        if g.grid is not None and len(g.grid) == 2:
            families.setdefault(g.family, []).append(g)
    for fam, sets in families.items():
        kx, ky = list(sets[0].grid or {})
        xs = sorted({g.grid[kx] for g in sets if g.grid})
        ys = sorted({g.grid[ky] for g in sets if g.grid})
        combos = [(c, sc, se) for c in sets[0].controllers for sc in spec.scenarios
                  for se in spec.sensors]
        for ctrl, scn, sens in combos:  # one figure per controller, scenario, sensing
            tag = f"_{_safe(sens)}" if len(spec.sensors) > 1 else ""
            med = np.full((len(ys), len(xs)), np.nan)
            ok = np.full((len(ys), len(xs)), np.nan)
            for g in sets:
                h = df[(df.gains == g.name) & (df.controller == ctrl)
                       & (df.scenario == scn.name) & (df.sensors == sens)]
                if h.empty or not g.grid:
                    continue
                i, j = ys.index(g.grid[ky]), xs.index(g.grid[kx])
                s = h["settling_s"].dropna()
                med[i, j] = s.median() if len(s) else np.nan
                ok[i, j] = h["success"].mean()
            fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
            for ax, data, title, cmap in ((axs[0], med, "median settling time [s]",
                                           "viridis_r"),
                                          (axs[1], ok, "success rate", "RdYlGn")):
                im = ax.imshow(data, origin="lower", cmap=cmap, aspect="auto")
                ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
                ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
                ax.set_xlabel(kx)
                ax.set_ylabel(ky)
                ax.set_title(f"{ctrl}, {scn.name}{', ' + sens if tag else ''}: {title}")
                for (i, j), v in np.ndenumerate(data):
                    ax.text(j, i, "–" if not np.isfinite(v) else f"{v:.2f}",
                            ha="center", va="center", fontsize=8, color="k",
                            bbox={"facecolor": "w", "alpha": 0.7, "lw": 0})
                fig.colorbar(im, ax=ax)
            fig.tight_layout()
            p = out / f"heatmap_{_safe(fam)}_{ctrl}_{_safe(scn.name)}{tag}.png"
            fig.savefig(p, dpi=100)
            plt.close(fig)
            paths.append(p)
    return paths


def _pick(h: Any) -> dict[str, Any]:
    """The worst run (the earliest divergence, else the slowest or an unsettled one)
    and the median one (by settling time) of a group of rows."""
    picks: dict[str, Any] = {}
    div = h[h.diverged]
    unsettled = h[~h.diverged & h.settling_s.isna()]
    settled = h.dropna(subset=["settling_s"]).sort_values(["settling_s", "vehicle"])
    if len(div):
        picks["worst"] = div.sort_values(["diverged_t_s", "vehicle"]).iloc[0]
    elif len(unsettled):
        picks["worst"] = unsettled.sort_values(["rms_error", "vehicle"]).iloc[-1]
    elif len(settled):
        picks["worst"] = settled.iloc[-1]
    if len(settled):
        picks["median"] = settled.iloc[(len(settled) - 1) // 2]
    return picks


def _worst_median(spec: SweepSpec, df: Any, out: Path, plt: Any) -> list[Path]:
    from mavquad.step import SCENARIOS, response_of

    paths = []
    combos = spec.combos()
    for scn in spec.scenarios:
        fig, ax = plt.subplots(figsize=(10, 4.5))
        base = SCENARIOS[scn.step]
        ax.axhline(base.pre_step_value + base.step, color="k", ls="--", lw=1.0,
                   label="desired")
        for ci, combo in enumerate(combos):
            ctrl, gains, s, sens = combo
            if s.name != scn.name or ci != _first_combo(combos, ctrl, s.name, sens):
                continue  # one gain set per controller and sensing: the first
            h = df[(df.controller == ctrl) & (df.gains == gains.name)
                   & (df.scenario == s.name) & (df.sensors == sens)]
            for which, row in _pick(h).items():
                res = fly(spec, combo, draw_vehicle(spec, int(row["vehicle"])))
                y = response_of(res)
                if res.t is None or y is None:
                    continue
                st = row["settling_s"]
                tag = ("diverged" if row["diverged"] else "not settled" if st != st
                       or st is None else f"settle {st:.2f} s")
                sensing = f" {sens}" if len(spec.sensors) > 1 else ""
                ax.plot(res.t, y, ls="-" if which == "median" else ":",
                        label=f"{ctrl} {gains.name}{sensing} {which} "
                              f"(vehicle {int(row['vehicle'])}, {tag})")
        ax.set_xlabel("time since the step [s]")
        ax.set_ylabel(f"{base.axis} [{base.unit}]")
        ax.set_title(f"{scn.name}: the worst and the median run of each controller")
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        p = out / f"worst_median_{_safe(scn.name)}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def _first_combo(combos: list[Any], ctrl: str, scn: str, sens: str) -> int:
    """The index of the first combination of ``ctrl``, scenario ``scn`` and sensing
    ``sens`` (the gain set a worst/median figure draws)."""
    return next(i for i, c in enumerate(combos)
                if c[0] == ctrl and c[2].name == scn and c[3] == sens)


# --------------------------------------------------------------------------- CLI


def main(args: Any) -> int:
    """``mavquad sweep SPEC --out DIR [...]``: run, print the summary; 2 for a bad spec."""
    import sys

    try:
        spec = load_spec(args.spec)
    except SpecError as exc:
        for line in exc.lines:
            print(f"mavquad: error: {line}", file=sys.stderr)
        return 2
    doc = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                    chunk_size=args.chunk_size, plot=args.plot)
    print(format_summary(doc))
    print(f"results in {args.out}: results.parquet, summary.json, summary.csv, spec.toml, "
          f"spec.json" + (f", {len(doc.get('figures', []))} figures" if args.plot else ""))
    return 0
