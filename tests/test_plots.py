"""Figures and progress: ``mavquad step --plot`` draws what it claims (styles, metrics,
rotor reference lines, unwrapped and off-scale yaw), ``--json --series`` has the documented
shape, the progress bars stay off when stderr is not a terminal, the emulator's banner and
50 Hz motor record reach the tlog, and ``mavquad plot`` draws them."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavquad.plot import plot, read_flight, title_of
from mavquad.pytest_plugin import REPO, VehicleProcess, set_mode, wait_armable, wait_for
from mavquad.simulation import Runner, SimConfig, Simulation
from mavquad.step import (
    DURATION_S,
    SCENARIOS,
    RunResult,
    series_of,
    step_metrics,
    write_plots,
)

DT = 1.0 / 400.0
T = np.arange(int(round(DURATION_S / DT)) + 1) * DT
PNG = b"\x89PNG\r\n\x1a\n"


def _run(controller: str, y: np.ndarray, scenario: str = "yaw") -> RunResult:
    """A synthetic run (no simulation): response ``y`` at 400 Hz, hover rotor commands
    with one spike."""
    r = RunResult(controller, "tuned", scenario, "perfect", 0)
    r.t, r.y = T, y
    r.omega_cmd = np.full((len(T), 4), 225.0)
    r.omega_cmd[401, 2] = 319.0  # between two 100 Hz samples
    r.metrics = step_metrics(T, y, SCENARIOS[scenario].step)
    return r


def test_write_plots_draws_styles_metrics_rotor_lines_and_off_scale(tmp_path: Path) -> None:
    """Three controllers on the same curve stay apart by line style and marker; each has
    its metrics in the legend; Ω_max and hover lines on the rotor panel; a yaw that turns
    past π is drawn unwrapped (in range), one that runs away is marked off scale."""
    first = 1.0 - np.exp(-T / 0.4)
    spin = 1.0 + 3.5 * np.sin(T)  # beyond π: must not be folded back
    runaway = 3.0 * T  # 30 rad at 10 s: beyond 2π past the step
    runs = [_run("pid", first), _run("backstepping", first), _run("smc", spin)]
    runs.append(_run("pid", runaway))
    runs[-1].gains = "thesis"
    figs = write_plots(runs, tmp_path)
    assert len(figs) == 2
    by_name = {f.path.name: f for f in figs}
    tuned = by_name["step_yaw_tuned_perfect.png"]
    assert tuned.path.read_bytes()[:8] == PNG
    assert tuned.labels[0] == "desired yaw"
    assert [lb.split("\n")[0] for lb in tuned.labels[1:]] == ["pid", "backstepping", "smc"]
    assert all("rise" in lb and "settle" in lb and "OS" in lb for lb in tuned.labels[1:])
    assert len(tuned.texts) == 3
    assert len(set(tuned.styles.values())) == 3  # distinct (line style, marker)
    assert len({ls for ls, _ in tuned.styles.values()}) == 3
    assert any(lb.startswith("Ω_max") for lb in tuned.rotor_lines)
    assert any(lb.startswith("hover") for lb in tuned.rotor_lines)
    assert tuned.off_scale == []  # the spin past π is inside the (unwrapped) range
    thesis = by_name["step_yaw_thesis_perfect.png"]
    assert thesis.off_scale == ["pid"]


def test_series_shape_decimation_and_peaks() -> None:
    y = 1.0 - np.exp(-T / 0.4)
    s = series_of(_run("pid", y))
    assert s is not None
    assert s["rate_hz"] == pytest.approx(100.0)
    n = len(s["t_s"])
    assert n == 1001
    assert {len(s[k]) for k in ("reference", "response", "omega_max_cmd_rads")} == {n}
    assert s["t_s"][1] == pytest.approx(0.01)
    assert s["reference"][0] == 1.0
    assert s["response"][100] == pytest.approx(y[400], rel=1e-5)
    assert max(s["omega_max_cmd_rads"]) == pytest.approx(319.0)  # the spike survives
    z = series_of(_run("smc", 10.0 * y, scenario="z"))
    assert z is not None and z["reference"][0] == 20.0  # absolute: 10 m + the step


def _no_bar(stderr: str) -> None:
    assert "\r" not in stderr and "%|" not in stderr, stderr


def test_cli_step_json_series_and_no_bar_off_a_terminal(tmp_path: Path) -> None:
    out = tmp_path / "step.json"
    proc = subprocess.run(
        [sys.executable, "-m", "mavquad.cli", "step", "--controller", "pid", "--gains", "tuned",
         "--scenario", "yaw", "--json", str(out), "--series"],
        cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    _no_bar(proc.stderr)
    (run,) = json.loads(out.read_text())["runs"]
    s = run["series"]
    assert set(s) == {"rate_hz", "t_s", "reference", "response", "omega_max_cmd_rads"}
    assert s["rate_hz"] <= 100.0 and len(s["t_s"]) == len(s["response"]) == 1001
    assert s["response"][-1] == pytest.approx(1.0, abs=0.02)
    assert max(s["omega_max_cmd_rads"]) <= 320.0
    bad = subprocess.run([sys.executable, "-m", "mavquad.cli", "step", "--series"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--json" in bad.stderr


def test_run_lockstep_has_no_bar_off_a_terminal() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mavquad.cli", "run", "--speedup", "max", "--duration", "3",
         "--no-mavlink"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    _no_bar(proc.stderr)
    assert json.loads(proc.stdout)["sim_s"] == 3.0


def test_runner_progress_hook_once_per_simulated_second() -> None:
    sim = Simulation(SimConfig(sensors="perfect"))
    runner = Runner(sim, None)
    seen: list[float] = []
    runner.on_progress = seen.append
    runner.run(3.0)
    assert seen == pytest.approx([1.0, 2.0, 3.0], abs=1e-6)
    assert sim.t_s == pytest.approx(3.0)


def test_banner_motor_record_and_flight_plot(tmp_path: Path) -> None:
    """The banner goes out at start (into the tlog) and to whoever downloads the
    parameters; the tlog holds motor outputs at ≥ 25 Hz; `mavquad plot` titles the figure
    with the banner and marks the mode change."""
    tlog = tmp_path / "flight.tlog"
    with VehicleProcess("--tlog", str(tlog), "--seed", "3", "--controller", "smc",
                 speedup="4") as v:
        c = v.connect()
        c.mav.param_request_list_send(1, 1)
        st = wait_for(c, "STATUSTEXT", 3.0, lambda m: m.text.startswith("mavquad "))
        assert st is not None and st.text.endswith("smc tuned seed 3")
        assert len(st.text) <= 50
        assert wait_armable(c)
        assert set_mode(c, "GUIDED") is not None
        wait_for(c, "HEARTBEAT", 3.0, lambda m: m.custom_mode == 4)
    flight = read_flight(tlog)
    assert flight.banner.startswith("mavquad ") and flight.banner.endswith("smc tuned seed 3")
    t = np.unique(flight.series["SERVO_OUTPUT_RAW"]["t"])
    span = t[-1] - t[0]
    assert span > 1.0
    assert (len(t) - 1) / span >= 25.0
    assert np.max(np.diff(t)) <= 1.0 / 25.0 + 1e-3
    labels = [label for _, label in flight.modes]
    assert labels[0] == "STABILIZE" and any(lb.startswith("GUIDED") for lb in labels)
    fig = plot(flight, tmp_path / "flight.png", title=title_of(flight, tlog.name))
    assert fig.path.read_bytes()[:8] == PNG
    assert fig.panels == 3  # attitude, position, motors: no separate height panel
    assert "smc tuned seed 3" in fig.title
    assert fig.motor_rate_hz >= 25.0
    assert any(lb.startswith("GUIDED") for lb in fig.mode_labels)
    assert math.isfinite(fig.motor_rate_hz)
