"""The batch engine (tools/batch): its plant step and world equal the plant's and the
environment's, a batch flight equals the single vehicle's (``mavquad.step.run_scenario``,
perfect sensing: trajectories bit for bit, metrics within 1e-12), a vehicle's result does
not depend on N, the chunk or the threads, divergences are caught as the single vehicle
catches them, a plug-in flies its plain path, the kernel cache is keyed on the sources,
and a sweep runs on the embedded Dask cluster with engine="batch".

The first run compiles one kernel per law (tens of seconds each on a loaded machine);
later runs load them from the cache (tools/batch/compiled.py)."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from mavquad.batch import compiled
from mavquad.batch.engine import Flight, _world, run_flights
from mavquad.sim_plant import dynamics
from mavquad.sim_plant.environment import Environment, Impulse, MotorFault
from mavquad.sim_plant.fast_dynamics import rk4_advance_fast, rk4_advance_lag_fast, rk4_step_fast
from mavquad.sim_plant.vehicle import load_vehicle
from mavquad.step import run_scenario
from mavquad.sweep import make_chunks, parse_spec, perturbed_vehicle, run_chunk, run_sweep

ROOT = Path(__file__).resolve().parents[1]
NOMINAL = load_vehicle()
SHORT = {"duration_s": 1.5, "settle_s": 0.5}
REL = 1e-12
"""Streamed means (RMS, steady-state error, chatter) sum in another order than numpy's
pairwise sums, and max tilt is math.acos of the smallest cosine rather than np.arccos:
within this relative bound of the single vehicle's; every other metric is equal."""


def perturbed(mass: float = 1.15, inertia: float = 0.85, tau: float = 0.03) -> object:
    v = dict.fromkeys(("arm_scale", "thrust_scale", "drag_scale"), 1.0)
    v.update(mass_scale=mass, inertia_scale=inertia, rotor_tau_s=tau)
    return perturbed_vehicle(NOMINAL, v)


def flights() -> list[Flight]:
    """A varied handful: gains, scenarios, perturbed plants, wind, gusts, turbulence,
    motor efficiency, initial attitude."""
    wind = {"SIM_WIND_SPD": 4.0, "SIM_WIND_DIR": 70.0}
    return [
        Flight("pid", "tuned", "z"),
        Flight("pid", "thesis", "roll_dist"),
        Flight("pid", "tuned", "x", 3, dict(wind), perturbed(), NOMINAL,
               Environment(seed=3, motor_faults=[MotorFault(0.0, 2, 0.85)]),
               (0.05, -0.03, 0.2)),
        Flight("pid", "tuned", "y_dist", 4, {**wind, "SIM_WIND_TURB": 1.0}, perturbed(0.8),
               NOMINAL, Environment(seed=4, gust_peak_n=1.5, gust_period_s=0.7),
               (0.0, 0.02, -0.1)),
        Flight("pid", "tuned", "yaw", 5, {"SIM_ENGINE_FAIL": 1.0, "SIM_ENGINE_MUL": 0.9}),
    ]


def assert_same(a: object, b: object, trajectory: bool = True) -> None:
    """``a`` (batch) is ``b`` (single vehicle): divergence, metrics (REL where streamed),
    saturation, max tilt, chatter, bound; the trajectory bit for bit."""
    assert a.diverged == b.diverged
    assert a.bound_s == b.bound_s
    assert a.saturation_s == b.saturation_s
    assert set(a.metrics) == set(b.metrics)
    for k, v in b.metrics.items():
        if k in ("rms_error", "ss_error") and v is not None:
            assert a.metrics[k] == pytest.approx(v, rel=REL, abs=1e-15), k
        else:
            assert a.metrics[k] == v, k
    assert a.max_tilt_rad == pytest.approx(b.max_tilt_rad, rel=REL, abs=1e-15)
    assert a.chatter_rads == pytest.approx(b.chatter_rads, rel=REL, abs=1e-15)
    if b.state is None:  # (diverged in the settle: nothing measured)
        assert a.state is None
    elif trajectory:
        assert a.state.shape == b.state.shape
        assert np.array_equal(a.state, b.state)


def single(f: Flight, **kw: float) -> object:
    return run_scenario(f.controller, f.gains, f.scenario, f.sensors, f.seed,
                        overrides=dict(f.overrides), vehicle=f.vehicle,
                        controller_vehicle=f.controller_vehicle,
                        environment=f.environment, initial_euler_rad=f.initial_euler_rad,
                        **kw)


# ------------------------------------------------------------------ the kernel's parts


def test_the_kernels_plant_step_is_the_plants() -> None:
    """The kernel advances the plant with the plant's own compiled RK4 step (no copy of it);
    that step is rk4_step_fast's, and the kernel's body rates are its IMU output's."""
    kern = compiled.kernel("pid")
    assert kern.rk4_advance_lag_fast is rk4_advance_lag_fast
    assert rk4_advance_lag_fast.py_func.__code__ is dynamics.rk4_advance_lag.__code__
    assert kern.rotor_lag_factor_fast.py_func.__code__ is dynamics.rotor_lag_factor.__code__
    rng = np.random.default_rng(1)
    c = np.array(rng.uniform(0.01, 2.0, 21))
    for k in range(300):
        s = rng.uniform(-2.0, 2.0, 12)
        w = rng.uniform(0.0, 400.0, 4)
        cmd = rng.uniform(0.0, 400.0, 4)
        eff = rng.uniform(0.5, 1.0, 4)
        ext = rng.uniform(-1.0, 1.0, 6)
        tau = 0.0 if k % 5 == 0 else rng.uniform(0.005, 0.05)
        s1, w1, out = s.copy(), w.copy(), np.zeros(9)
        rk4_step_fast(c, s1, w1, cmd, tau, 0.0025, eff, ext, out)
        s2, w2, rates = s.copy(), w.copy(), np.zeros(3)
        kh = kern.rotor_lag_factor_fast(tau, 0.0025)
        rk4_advance_lag_fast(c, s2, w2, cmd, kh, 0.0025, eff, ext)
        kern.body_rates(s2, rates)
        assert np.array_equal(s1, s2) and np.array_equal(w1, w2)
        assert np.array_equal(out[3:6], rates)
        s3, w3 = s.copy(), w.copy()
        rk4_advance_fast(c, s3, w3, cmd, tau, 0.0025, eff, ext)
        assert np.array_equal(s1, s3) and np.array_equal(w1, w3)


def test_world_equals_environment_at() -> None:
    """The kernel's disturbance() against Environment.at over a flight's times."""
    from mavquad.batch import layout as L

    kern = compiled.kernel("pid")
    h, n = 0.0025, 2400
    for seed, turb in ((1, 0.0), (2, 1.5)):
        env = Environment(seed=seed, gust_peak_n=2.0, gust_period_s=0.8,
                          wind_force_nwu_n=(0.1, 0, 0))
        wind = {"SIM_WIND_SPD": 5.0, "SIM_WIND_DIR": 30.0, "SIM_WIND_TURB": turb}
        ref = Environment(seed=seed, gust_peak_n=2.0, gust_period_s=0.8, wind_speed_ms=5.0,
                          wind_dir_deg=30.0, wind_turb_ms=turb, wind_force_nwu_n=(0.1, 0, 0))
        ref.impulses.append(Impulse(2.0, 0.2, (5.0, 0.0, 0.0), (0.0, 0.1, 0.0)))
        w = _world(Flight("pid", "tuned", "x", seed, wind, environment=env), NOMINAL, n,
                   n * h, True)
        cfg = np.zeros(L.N_CFG)
        cfg[L.C_IMP_T0], cfg[L.C_IMP_T1] = 2.0, 2.0 + 0.2
        cfg[L.C_WIND_X], cfg[L.C_WIND_Y] = w.wind
        cfg[L.C_DRAG], cfg[L.C_KWIND], cfg[L.C_TURB] = w.drag, w.kwind, w.turb
        cfg[L.C_GUST_DUR] = w.gust_dur
        cfg[L.C_FX0:L.C_FZ0 + 1] = w.force0
        gusts = np.array(w.gusts)
        gauss = np.array(w.gauss or [0.0])
        turb_state, ext, kg = np.zeros(3), np.zeros(6), 0
        imp = np.array([5.0, 0.0, 0.0, 0.0, 0.1, 0.0])
        ref.at(0.0)  # the pre-roll's call
        worst = 0.0
        for k in range(1, n):
            t = k * h
            d = ref.at(t)
            kg = kern.disturbance(cfg, w.flags, gusts, len(gusts), gauss, turb_state, imp, t,
                                  ext, kg)
            want = np.array([*d.force_nwu_n, *d.torque_n])
            if turb == 0.0:
                assert np.array_equal(ext, want), k
            worst = max(worst, float(np.max(np.abs(ext - want))))
        assert worst <= 1e-12  # turbulence: numba's hypot against CPython's


# ------------------------------------------------------------------ batch = single


def test_batch_equals_the_single_vehicle() -> None:
    fl = flights()
    got = run_flights(fl, keep=range(len(fl)), **SHORT)
    for f, a in zip(fl, got, strict=True):
        assert_same(a, single(f, **SHORT))


@pytest.mark.parametrize("law", ["backstepping", "smc"])
def test_batch_equals_the_single_vehicle_for_the_model_inversion_laws(law: str) -> None:
    fl = [Flight(law, "tuned", "x", 1, {"SIM_WIND_SPD": 3.0}, perturbed(), NOMINAL, None,
                 (0.03, 0.0, 0.1)),
          Flight(law, "thesis", "pitch_dist")]
    for f, a in zip(fl, run_flights(fl, keep=[0, 1], **SHORT), strict=True):
        assert_same(a, single(f, **SHORT))


@pytest.mark.parametrize(("sensors", "moved_max_m"), [("feedback-noise", 0.2), ("noisy", 0.5)])
def test_noise_flies_in_the_kernel_as_in_the_single_vehicle(sensors: str,
                                                            moved_max_m: float) -> None:
    """sensors="feedback-noise" (sim_plant/feedback_noise.py) and "noisy" (the sensor
    models of sim_plant/sensor_core.py and the estimator of flightcore/laws/estimation.py,
    pre-roll included) are flown by the kernel, not the plain path, bit for bit as the
    single vehicle flies them (every controller, wind with turbulence and gusts, a
    perturbed plant, an initial attitude, a disturbance, the shaped and the unshaped
    presets); the noise is there (the flight is not the perfect-sensing one) and is the
    vehicle's own (seeds differ)."""
    from mavquad import batch

    wind = {"SIM_WIND_SPD": 3.0, "SIM_WIND_DIR": 200.0, "SIM_WIND_TURB": 0.5}
    fl = [Flight("pid", "tuned", "x", 3, dict(wind), perturbed(), NOMINAL,
                 Environment(seed=3, gust_peak_n=1.0), (0.02, 0.0, 0.1), sensors=sensors),
          Flight("pid", "tuned", "x", 4, dict(wind), perturbed(), NOMINAL,
                 Environment(seed=3, gust_peak_n=1.0), (0.02, 0.0, 0.1), sensors=sensors),
          Flight("pid", "thesis", "yaw", 1, sensors=sensors),
          Flight("backstepping", "tuned", "z", 2, sensors=sensors),
          Flight("smc", "tuned", "roll_dist", 5, sensors=sensors)]
    got = run_flights(fl, keep=range(len(fl)), plain_fallback=False, **SHORT)
    assert batch.LAST_LAUNCH["vehicles"] >= 1
    for f, a in zip(fl, got, strict=True):
        assert a.sensors == sensors
        assert_same(a, single(f, **SHORT))
    clean = run_flights([replace(fl[0], sensors="perfect")], keep=[0], **SHORT)[0]
    d = np.abs(got[0].state - clean.state).max(axis=0)
    assert 1e-4 < d[0] < moved_max_m  # x [m]: the noise moved the flight, a little
    assert not np.array_equal(got[0].state, got[1].state)  # seeds 3 and 4


def test_sensor_faults_with_noisy_sensors_take_the_plain_path() -> None:
    """The kernel's sensor models have no SIM_* sensor faults: such a flight is refused
    by the kernel (plain_fallback=False says why) and flown by run_scenario otherwise."""
    from mavquad.batch.engine import Unsupported

    f = Flight("pid", "tuned", "z", 1, {"SIM_BARO_DRIFT": 0.5}, sensors="noisy")
    with pytest.raises(Unsupported, match="sensor faults"):
        run_flights([f], plain_fallback=False, **SHORT)
    (a,) = run_flights([f], keep=[0], **SHORT)
    assert_same(a, single(f, **SHORT))


def test_a_vehicles_result_does_not_depend_on_n_chunk_or_threads(monkeypatch) -> None:
    fl = flights() * 2
    whole = run_flights(fl, chunk_size=len(fl), **SHORT)
    monkeypatch.setenv("MAVQUAD_BATCH_THREADS", "1")
    chunked = run_flights(fl, chunk_size=3, **SHORT)
    alone = [run_flights([f], **SHORT)[0] for f in fl[:5]]
    for a, b in zip(whole, chunked, strict=True):
        assert a.metrics == b.metrics and a.diverged == b.diverged
        assert (a.max_tilt_rad, a.chatter_rads, a.saturation_s) == \
            (b.max_tilt_rad, b.chatter_rads, b.saturation_s)
    for a, b in zip(whole[:5], alone, strict=True):
        assert a.metrics == b.metrics and a.chatter_rads == b.chatter_rads
    for a, b in zip(whole[:5], whole[5:], strict=True):  # the same flight twice in a chunk
        assert a.metrics == b.metrics


def test_threads_flying_at_once_get_the_results_of_one_after_the_other() -> None:
    """The kernel releases the GIL: run_flights from several threads at once (a Dask
    worker with several threads) must neither abort in numba's workqueue layer nor change
    a result."""
    from concurrent.futures import ThreadPoolExecutor

    fl = flights()
    alone = run_flights(fl, chunk_size=2, **SHORT)
    with ThreadPoolExecutor(max_workers=3) as pool:
        runs = list(pool.map(lambda _: run_flights(fl, chunk_size=2, **SHORT), range(3)))
    for run in runs:
        for a, b in zip(alone, run, strict=True):
            assert a.metrics == b.metrics and a.diverged == b.diverged
            assert a.chatter_rads == b.chatter_rads


def test_divergence_is_caught_as_the_single_vehicle_catches_it() -> None:
    fl = [Flight("pid", "tuned", "z", 1, {}, perturbed(mass=3.5), NOMINAL),  # falls
          Flight("pid", "tuned", "roll", 0, {"PID_RLL_P": 1000.0, "PID_RLL_D": 0.0}),
          Flight("pid", "tuned", "roll", 2, {}, None, None, None, (1.3, 0.0, 0.0)),  # leans
          Flight("pid", "thesis", "yaw", 3, {}, None, None, None, (0.4, 0.0, 0.0))]
    got = run_flights(fl, keep=range(len(fl)), duration_s=4.0, settle_s=0.5)
    reasons = []
    for f, a in zip(fl, got, strict=True):
        b = single(f, duration_s=4.0, settle_s=0.5)
        assert b.diverged is not None
        assert_same(a, b)
        reasons.append(a.diverged["reason"])
    assert reasons[0].startswith("left the box: z")
    assert "tilt" in reasons[1]
    assert reasons[2] == "could not start: Leaning"


def test_a_plugin_controller_flies_its_plain_path(registry: None) -> None:
    from mavquad.flightcore.controllers import plugins

    plugins.load_plugin(str(ROOT / "examples" / "pd_controller.py"))
    f = Flight("pd", "tuned", "z")
    t0 = time.perf_counter()
    (a,) = run_flights([f], keep=[0], **SHORT)
    assert a.controller == "pd" and a.diverged is None
    assert_same(a, single(f, **SHORT))
    assert time.perf_counter() - t0 < 120.0


# ------------------------------------------------------------------ the kernel cache


def test_the_kernel_directory_follows_the_sources(tmp_path: Path, monkeypatch) -> None:
    """An edit to any source names a new directory, so numba's cache there starts empty:
    the stale-cache pitfall cannot happen (tools/batch/compiled.py)."""
    monkeypatch.setenv("MAVQUAD_CACHE_DIR", str(tmp_path / "cache"))
    law = tmp_path / "law.py"
    law.write_text("X = 1\n")
    files = [*compiled.sources(), law]
    monkeypatch.setattr(compiled, "sources", lambda: files)
    first = compiled.kernel("pid")
    assert Path(first.__file__).parent.name == f"batch-{compiled.source_hash(files)}"
    assert compiled.kernel("pid") is first
    law.write_text("X = 2\n")  # "the law was edited"
    second = compiled.kernel("pid")
    assert second is not first
    assert Path(second.__file__).parent != Path(first.__file__).parent
    assert not list(Path(second.__file__).parent.rglob("*.nbi"))  # no numba cache there yet
    assert "from mavquad.flightcore.laws import pid as law" in Path(second.__file__).read_text()
    assert "import smc as law" in Path(compiled.kernel("smc").__file__).read_text()
    for src in compiled.sources():
        assert src.exists(), src
    names = {p.name for p in files}
    assert {"pid.py", "mixer.py", "common.py", "fast_dynamics.py", "kernel.py"} <= names


# ------------------------------------------------------------------ the sweep


SWEEP = """
seed = 11
controllers = ["pid"]
duration_s = 0.6
settle_s = 0.2
engine = "batch"
scenarios = ["roll", { name = "x_wind", step = "x", wind_speed_ms = 3.0, wind_turb_ms = 0.5 }]
[population]
n = 50
mass_scale = [0.8, 1.2]
inertia_scale = [0.8, 1.2]
rotor_tau_s = [0.01, 0.04]
motor_efficiency = [0.8, 1.0]
motor = "random"
gust_peak_n = [0.0, 1.0]
roll0_rad = { normal = [0.0, 0.05] }
"""


def test_a_batch_sweep_on_the_embedded_cluster(tmp_path: Path) -> None:
    spec = parse_spec(SWEEP, "sweep.toml")
    doc = run_sweep(spec, tmp_path / "out", workers=2, chunk_size=20, quiet=True)
    rows = pq.read_table(tmp_path / "out" / "results.parquet").to_pylist()
    assert len(rows) == 100 and doc["timing"]["runs"] == 100
    assert [r["vehicle"] for r in rows] == list(range(50)) * 2
    # a few rows against the plain engine, column by column
    plain = replace(spec, engine="plain", n=50)
    for c in make_chunks(plain, 20)[::3][:2]:
        for want in run_chunk(plain, replace(c, stop=c.start + 2)):
            got = rows[c.combo * 50 + want["vehicle"]]
            assert got.keys() == want.keys()
            for k, v in want.items():
                if isinstance(v, float) and k in ("rms_error", "ss_error", "max_tilt_rad",
                                                  "chatter_rads"):
                    assert got[k] == pytest.approx(v, rel=REL, abs=1e-15), k
                else:
                    assert got[k] == v, k


def test_seeds_make_streams_per_vehicle() -> None:
    """Turbulence and gusts come from the vehicle's own seed: two vehicles differ, the
    same vehicle twice does not."""
    env = {"SIM_WIND_SPD": 2.0, "SIM_WIND_TURB": 1.0}
    fl = [Flight("pid", "tuned", "x", s, env, None, None, Environment(seed=s, gust_peak_n=1.0))
          for s in (1, 2, 1)]
    a, b, c = run_flights(fl, **SHORT)
    assert a.metrics == c.metrics and a.metrics != b.metrics
    assert math.isfinite(a.metrics["rms_error"])


def test_batch_is_the_sweeps_default_engine() -> None:
    from mavquad.sweep import RUNNERS

    spec = parse_spec('controllers = ["pid"]\nscenarios = ["z"]\n', "s.toml")
    assert spec.engine == "batch" and RUNNERS["batch"] == "mavquad.batch.sweep:run_chunk_batch"


def test_bench_throughput_figures() -> None:
    """``mavquad bench``'s batch phase, small: its per-N figures are measured and
    consistent (the cold-compile figure is left out: a minute of compiling)."""
    from mavquad.bench_batch import throughput

    fig = throughput((1, 4), seconds=0.5, settle_s=0.5)
    for n in ("1", "4"):
        run = fig["runs"][n]
        assert run["vehicle_steps_per_s"] > 0 and run["cpu_ns_per_vehicle_step"] > 0, run
        assert run["kernel_s"] <= run["wall_s"], run
    assert fig["ticks_per_vehicle"] == 200  # the measured 0.5 s at 400 Hz
