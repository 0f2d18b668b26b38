"""``mavquad sweep``: the spec's checks, per-vehicle draws, results that do not depend on
the chunk size or the workers, a real Dask scheduler and workers on loopback (one killed
mid-sweep), and the command line writing Parquet, the summary and the figures.

Flights are short (0.2 s of settle, 0.6 s measured) and few: what is tested is the
machinery, not the control, with the plain engine (one vehicle at a time: slow enough for
the killed-worker test to catch a worker mid-task; the batch engine's sweep is in
tests/test_batch.py)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from mavquad.cli import main as cli_main
from mavquad.pytest_plugin import child_env, stop_process
from mavquad.simulation import SimConfig, Simulation
from mavquad.sweep import (
    SpecError,
    draw_vehicle,
    make_chunks,
    parse_spec,
    perturbed_vehicle,
    run_chunk,
    run_sweep,
)

ROOT = Path(__file__).resolve().parents[1]

SPEC = """
seed = 7
controllers = ["pid", "smc"]
engine = "plain"
duration_s = 0.6
settle_s = 0.2
scenarios = ["roll", { name = "x_wind", step = "x", wind_speed_ms = 3.0 }]
[[gains]]
name = "tuned"
[[gains]]
name = "g"
controllers = ["pid"]
grid = { PID_RLL_P = [20.0, 40.0], PID_RLL_D = [3.0, 5.0] }
[population]
n = N
mass_scale = [0.7, 1.3]
inertia_scale = [0.8, 1.2]
rotor_tau_s = [0.01, 0.04]
motor_efficiency = [0.8, 1.0]
motor = "random"
roll0_rad = { normal = [0.0, 0.05] }
"""


def small(n: int = 3, **kw: object) -> object:
    return replace(parse_spec(SPEC.replace("N", str(n)), "sweep.toml"), **kw)


def table(out: Path) -> list[dict[str, object]]:
    return pq.read_table(out / "results.parquet").to_pylist()


# --------------------------------------------------------------------------- the spec


def test_every_mistake_is_one_line() -> None:
    bad = """
    seed = -1
    controllers = ["pid", "pdi"]
    scenarios = ["roll", { name = "w", step = "x", wind_speed_ms = 99.0 }, "rol"]
    bogus = 1
    [[gains]]
    name = "g"
    grid = { PID_RLL_P = [1.0, 1e9], NOPE = [1.0] }
    [[gains]]
    name = "r"
    random = { seed = 1, PID_Z_P = [2.0, 1.0] }
    [population]
    n = 0
    mass_scale = [-0.5, 1.0]
    masss_scale = 1.0
    motor = 5
    """
    with pytest.raises(SpecError) as exc:
        parse_spec(bad, "sweep.toml")
    lines = exc.value.lines
    text = "\n".join(lines)
    assert all(line.startswith("sweep.toml: ") for line in lines)
    for needle in ("seed: must be >= 0", "unknown controller 'pdi'", "wind_speed_ms: must",
                   "unknown step scenario 'rol' (did you mean roll?)", "bogus: unknown key",
                   "PID_RLL_P must be a number in", "unknown parameter 'NOPE'",
                   "random: needs n", "lo must not exceed hi", "[population] n: must be >= 1",
                   "mass_scale: must be positive",
                   "masss_scale: unknown key (did you mean mass_scale?)", "motor: must be"):
        assert needle in text, (needle, text)
    assert len(lines) == len(set(lines)) >= 13


def test_cli_answers_a_bad_spec_with_exit_2(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "sweep.toml"
    p.write_text('controllers = ["pid"]\nscenarios = ["zz"]\n[population]\nn = "many"\n')
    rc = cli_main(["sweep", str(p), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err == [f"mavquad: error: {p}: scenarios[0] (zz): unknown step scenario 'zz' "
                   f"(did you mean z?); known: roll, pitch, yaw, z, x, y, roll_dist, "
                   f"pitch_dist, yaw_dist, z_dist, x_dist, y_dist",
                   f"mavquad: error: {p}: [population] n: must be a whole number, got 'many'"]
    p.write_text("controllers = [")
    assert cli_main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.parquet").exists()


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "examples").glob("*.toml")))
def test_the_example_specs_parse(name: str) -> None:
    """Every sweep spec in examples/ is valid, sensing and all (the README runs them)."""
    spec = parse_spec((ROOT / "examples" / name).read_text(), name)
    assert spec.combos()


def test_gain_designs_expand() -> None:
    s = parse_spec("""
    controllers = ["pid", "smc"]
    scenarios = ["z"]
    [[gains]]
    name = "g"
    grid = { PID_Z_P = [1.0, 2.0, 3.0], PID_Z_D = [1.0, 2.0] }
    [[gains]]
    name = "r"
    random = { n = 4, seed = 3, SMC_Z_ETA = [1.0, 3.0] }
    [[gains]]
    name = "l"
    list = [{ SMC_Z_ETA = 2.0 }, { SMC_Z_ETA = 2.5 }]
    [[gains]]
    name = "thesis"
    preset = "thesis"
    """)
    by = {g.name: g for g in s.gains}
    assert [by[f"g[{i}]"].overrides for i in (0, 1, 5)] == [
        {"PID_Z_P": 1.0, "PID_Z_D": 1.0}, {"PID_Z_P": 1.0, "PID_Z_D": 2.0},
        {"PID_Z_P": 3.0, "PID_Z_D": 2.0}]
    assert by["g[0]"].controllers == ("pid",) and by["r[0]"].controllers == ("smc",)
    assert by["thesis"].controllers == ("pid", "smc")
    etas = [by[f"r[{i}]"].overrides["SMC_Z_ETA"] for i in range(4)]
    assert all(1.0 <= e <= 3.0 for e in etas) and len(set(etas)) == 4
    assert etas == [parse_spec(s.text).gains[6 + i].overrides["SMC_Z_ETA"] for i in range(4)]
    # 6 grid points × pid + (4 random + 2 listed) × smc + thesis × both
    assert len(s.combos()) == 6 + 6 + 2


# --------------------------------------------------------------------------- draws


def test_draws_are_per_vehicle_and_stable() -> None:
    """Vehicle i's draw depends on (seed, i) only: not on N, not on the chunks, and a
    perturbation added to the spec leaves the others' values as they were."""
    a, b = small(3), small(40)
    assert [draw_vehicle(a, i) for i in range(3)] == [draw_vehicle(b, i) for i in range(3)]
    d = draw_vehicle(a, 1)
    assert 0.7 <= d.values["mass_scale"] <= 1.3 and 0.01 <= d.values["rotor_tau_s"] <= 0.04
    assert d.values["wind_speed_ms"] == 0.0 and d.motor in (1, 2, 3, 4)
    assert len({draw_vehicle(b, i).values["mass_scale"] for i in range(40)}) == 40
    more = replace(a, population=a.population | {"arm_scale": parse_spec(
        SPEC.replace("N", "3").replace("motor = ", "arm_scale = [0.9, 1.1]\nmotor = ")
    ).population["arm_scale"]})
    e = draw_vehicle(more, 1)
    assert e.values["arm_scale"] != 1.0
    assert {k: v for k, v in e.values.items() if k != "arm_scale"} == \
        {k: v for k, v in d.values.items() if k != "arm_scale"}
    for size in (1, 2, 4):
        chunks = make_chunks(b, size)
        assert [i for c in chunks for i in range(c.start, c.stop)] == \
            list(range(40)) * len(b.combos())


def test_the_plant_is_perturbed_and_the_controller_keeps_the_nominal_model() -> None:
    from mavquad.sim_plant.vehicle import load_vehicle

    nominal = load_vehicle()
    v = perturbed_vehicle(nominal, draw_vehicle(small(3), 0).values)
    sim = Simulation(SimConfig(sensors="perfect", vehicle=v, controller_vehicle=nominal))
    assert sim.plant.vehicle.airframe.mass_kg == v.airframe.mass_kg != nominal.airframe.mass_kg
    assert sim.fc.model.m == nominal.airframe.mass_kg
    assert sim.plant.tau_s == v.motors.time_constant_s
    alone = Simulation(SimConfig(sensors="perfect", vehicle=v))
    assert alone.fc.model.m == v.airframe.mass_kg


# --------------------------------------------------------------------------- results


def test_rows_do_not_depend_on_the_chunk_size(tmp_path: Path) -> None:
    spec = small(3, gains=small(3).gains[:2])  # tuned and one grid point
    one = run_sweep(spec, tmp_path / "c1", workers=0, chunk_size=1, quiet=True)
    four = run_sweep(spec, tmp_path / "c4", workers=0, chunk_size=4, quiet=True)
    rows = table(tmp_path / "c1")
    assert rows == table(tmp_path / "c4")
    assert one["groups"] == four["groups"]
    assert len(rows) == 3 * len(spec.combos()) == 3 * (2 * 2 + 1 * 2)
    assert [(r["controller"], r["gains"], r["scenario"], r["vehicle"]) for r in rows[:4]] == [
        ("pid", "tuned", "roll", 0), ("pid", "tuned", "roll", 1), ("pid", "tuned", "roll", 2),
        ("pid", "tuned", "x_wind", 0)]
    assert json.loads(rows[6]["overrides"]) == {"PID_RLL_P": 20.0, "PID_RLL_D": 3.0}
    # the same row from the chunk runner alone
    chunk = next(c for c in make_chunks(spec, 1) if c.combo == 1 and c.start == 2)
    assert run_chunk(spec, chunk) == [rows[5]]
    assert all(r["bound_s"] and r["bound_s"] > 0 for r in rows)
    assert all(r["diverged"] or r["max_tilt_rad"] is not None for r in rows)
    s = json.loads((tmp_path / "c1" / "summary.json").read_text())
    assert s["groups"][0]["runs"] == 3 and 0.0 <= s["groups"][0]["success_rate"] <= 1.0
    spec_back = json.loads((tmp_path / "c1" / "spec.json").read_text())
    assert spec_back["runs"] == len(rows)
    assert (tmp_path / "c1" / "spec.toml").read_text() == spec.text


@pytest.mark.slow
def test_an_embedded_local_cluster_gives_the_same_rows(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """Two worker processes of a LocalCluster against this process alone (one worker: the
    loopback test below, after its kill)."""
    spec = small(2, controllers=("pid",), scenarios=small(2).scenarios[:1])
    run_sweep(spec, tmp_path / "inline", workers=0, chunk_size=2, quiet=True)
    doc = run_sweep(spec, tmp_path / "w2", workers=2, chunk_size=1, quiet=True)
    assert doc["timing"]["workers"] == 2 and doc["timing"]["cluster_start_s"] > 0
    ref = table(tmp_path / "inline")
    assert len(ref) == 2 * 5
    assert table(tmp_path / "w2") == ref


# --------------------------------------------------------------------------- a real cluster


def _start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=child_env(),
                            stdout=log.open("wb"), stderr=subprocess.STDOUT)


@pytest.mark.slow
def test_a_scheduler_and_workers_on_loopback_survive_a_killed_worker(tmp_path: Path) -> None:
    """A scheduler and two single-threaded workers, each its own process; one worker is
    killed (SIGKILL) once the first chunk is written; the sweep completes on the other
    with the same rows as in this process; the same sweep again on the one worker left,
    in chunks of 4, gives them too."""
    from distributed import Client, default_client

    spec = small(4, controllers=("pid",))  # 4 vehicles × 10 combinations = 40 runs
    sched_file = tmp_path / "scheduler.json"
    procs = [_start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                     "--no-dashboard", "--scheduler-file", str(sched_file)],
                    tmp_path / "scheduler.log")]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert sched_file.exists(), (tmp_path / "scheduler.log").read_text()
        for i in range(2):
            procs.append(_start(["distributed.cli.dask_worker", "--scheduler-file",
                                 str(sched_file), "--nthreads", "1", "--no-nanny",
                                 "--no-dashboard", "--name", f"w{i}"],
                                tmp_path / f"worker{i}.log"))
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        victim = procs[2]
        killed: list[int] = []
        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=90)
            victim_addr = next(a for a, w in c.scheduler_info(n_workers=-1)["workers"].items()
                               if w["name"] == "w1")

        def on_chunk(done: int, total: int) -> None:
            # at the first chunk written while it holds a task (which the scheduler must
            # then move); asked through the sweep's own client (one client, one loop)
            if killed or done >= total - 2:
                return
            if default_client().processing([victim_addr])[victim_addr]:
                victim.kill()  # this worker process only
                killed.append(done)

        doc = run_sweep(spec, tmp_path / "cluster", scheduler=address, chunk_size=2,
                        quiet=True, on_chunk=on_chunk)
        assert len(killed) == 1 and victim.wait(timeout=30) != 0
        assert doc["timing"]["workers"] == 2 and doc["timing"]["runs"] == 40
        rows = table(tmp_path / "cluster")
        run_sweep(spec, tmp_path / "inline", workers=0, quiet=True)
        assert rows == table(tmp_path / "inline")
        doc = run_sweep(spec, tmp_path / "one", scheduler=address, chunk_size=4, quiet=True)
        assert doc["timing"]["workers"] == 1
        assert table(tmp_path / "one") == rows
    finally:
        for p in reversed(procs):
            stop_process(p)


# --------------------------------------------------------------------------- the command


@pytest.mark.slow
def test_the_command_writes_parquet_summary_and_figures(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "sweep.toml"
    spec.write_text(SPEC.replace("N", "2").replace('"pid", "smc"', '"pid"'))
    out = tmp_path / "out"
    rc = cli_main(["sweep", str(spec), "--out", str(out), "--workers", "0",
                   "--chunk-size", "2", "--plot"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "success" in text and "pid" in text and "g[3]" in text
    names = {p.name for p in out.iterdir()}
    assert {"results.parquet", "summary.json", "summary.csv", "spec.toml", "spec.json",
            "settling_roll.png", "settling_x_wind.png", "heatmap_g_pid_roll.png",
            "heatmap_g_pid_x_wind.png", "worst_median_roll.png",
            "worst_median_x_wind.png"} <= names
    assert len(table(out)) == 2 * 10
    csv = (out / "summary.csv").read_text().splitlines()
    assert csv[0].startswith("controller,gains,scenario,sensors,runs,success_rate")
    assert len(csv) == 1 + 10
    assert all((out / n).stat().st_size > 10_000 for n in names if n.endswith(".png"))
