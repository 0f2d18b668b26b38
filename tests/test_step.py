"""``mavquad step``: the metrics on signals with known answers, every scenario flown, the
diverged report, and the command line end to end (real closed loop, no mocks)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavquad.step import (
    DIST_T_S,
    DURATION_S,
    SCENARIOS,
    THESIS_TABLE_4_3,
    format_scenarios,
    format_table,
    run_scenario,
    step_metrics,
)

ROOT = Path(__file__).resolve().parents[1]
DT = 1.0 / 400.0
T = np.arange(int(round(DURATION_S / DT)) + 1) * DT


# --------------------------------------------------------------------------- metrics


def test_metrics_of_a_first_order_response() -> None:
    """y = A(1 − e^(−t/τ)): rise 10→90 % = τ·ln 9, settling to 2 % = τ·ln 50, no
    overshoot, RMS error = A·√(τ/2T)·√(1 − e^(−2T/τ)), steady-state error ≈ 0."""
    tau, a = 0.5, 2.0
    y = a * (1.0 - np.exp(-T / tau))
    m = step_metrics(T, y, a)
    assert m["rise_s"] == pytest.approx(tau * math.log(9.0), abs=DT)
    assert m["settling_s"] == pytest.approx(tau * math.log(50.0), abs=DT)
    assert m["overshoot_pct"] == 0.0
    rms = a * math.sqrt(tau / (2 * DURATION_S) * (1 - math.exp(-2 * DURATION_S / tau)))
    assert m["rms_error"] == pytest.approx(rms, rel=5e-3)  # sampled at 400 Hz, not integrated
    assert abs(m["ss_error"]) < 1e-6


def test_metrics_of_an_underdamped_response_and_a_negative_step() -> None:
    """Second order, ζ = 0.5, ωn = 4: overshoot e^(−πζ/√(1−ζ²)) = 16.3 %; the same for a
    step of −0.5 (signs handled)."""
    zeta, wn = 0.5, 4.0
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    unit = 1 - np.exp(-zeta * wn * T) * np.sin(wd * T + phi) / math.sqrt(1 - zeta**2)
    os_pct = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    for a in (1.0, -0.5):
        m = step_metrics(T, a * unit, a)
        assert m["overshoot_pct"] == pytest.approx(os_pct, abs=0.05)
        # the 2 % envelope e^(−ζωn t)/√(1−ζ²) = 0.02 bounds the settling time
        assert m["settling_s"] <= math.log(1 / (0.02 * math.sqrt(1 - zeta**2))) / (zeta * wn)
        assert m["ss_error"] == pytest.approx(0.0, abs=1e-6)


def test_metrics_when_the_response_never_arrives() -> None:
    y = 0.5 * (1.0 - np.exp(-T / 0.5))  # goes to half the step
    m = step_metrics(T, y, 1.0)
    assert m["rise_s"] is None and m["settling_s"] is None
    assert m["ss_error"] == pytest.approx(0.5, abs=1e-6)


def test_disturbance_metrics() -> None:
    """Settled, then a bump of 0.1 A at the pulse that decays with τ = 0.2 s: peak error
    0.1 A, back inside 2 % after τ·ln 5."""
    a, tau = 1.0, 0.2
    y = np.full_like(T, a)
    after = T >= DIST_T_S
    y[after] += 0.1 * np.exp(-(T[after] - DIST_T_S) / tau)
    m = step_metrics(T, y, a, DIST_T_S)
    assert m["dist_peak_error"] == pytest.approx(0.1, rel=1e-6)
    assert m["dist_recovery_s"] == pytest.approx(tau * math.log(5.0), abs=DT)


# --------------------------------------------------------------------------- scenarios


def test_scenario_table_is_complete() -> None:
    axes = ("roll", "pitch", "yaw", "z", "x", "y")
    assert set(SCENARIOS) == set(axes) | {f"{a}_dist" for a in axes}
    for s in SCENARIOS.values():
        assert s.disturbed == s.name.endswith("_dist")
        assert s.axis in THESIS_TABLE_4_3
    text = format_scenarios()
    assert all(name in text for name in SCENARIOS)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_each_scenario_flies_with_finite_metrics(name: str) -> None:
    r = run_scenario("backstepping", "tuned", name, "perfect")
    assert r.diverged is None
    assert r.t is not None and r.t[-1] == pytest.approx(DURATION_S)
    keys = ["rise_s", "settling_s", "overshoot_pct", "ss_error", "rms_error"]
    if SCENARIOS[name].disturbed:
        keys += ["dist_peak_error", "dist_recovery_s"]
    for k in keys:
        assert r.metrics[k] is not None and math.isfinite(r.metrics[k]), k
    assert 0.0 <= r.saturation_s < 0.5
    # the stepped axis really moved to the reference
    assert abs(r.y[-1] - SCENARIOS[name].step) < 0.02 * abs(SCENARIOS[name].step)


def test_a_diverging_run_is_reported_with_when_and_why() -> None:
    """An absurd roll gain (κp = 1000 N/rad) with the 20 ms rotor lag tumbles the vehicle
    within a fraction of a second: reported, not dropped."""
    r = run_scenario("pid", "tuned", "roll", "perfect", overrides={"PID_RLL_P": 1000.0})
    assert r.diverged is not None
    assert 0.0 < r.diverged["t_s"] < 1.0
    assert "tilt" in r.diverged["reason"] or "supervisor" in r.diverged["reason"]
    assert r.metrics == {}
    assert r.t is not None and r.t[-1] == pytest.approx(r.diverged["t_s"])
    text = format_table([r])
    assert "DIVERGED" in text
    summary = r.summary()
    json.dumps(summary, allow_nan=False)
    assert summary["diverged"]["reason"] == r.diverged["reason"]


def test_noisy_sensing_waits_for_the_estimator() -> None:
    r = run_scenario("smc", "tuned", "z", "noisy", seed=3)
    assert r.diverged is None
    assert abs(r.metrics["ss_error"]) < 0.2


# --------------------------------------------------------------------------- CLI


def test_cli_step_writes_json_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "step.json"
    plots = tmp_path / "figs"
    proc = subprocess.run(
        [sys.executable, "-m", "mavquad.cli", "step", "--controller", "pid", "--gains", "tuned",
         "--scenario", "roll", "--json", str(out), "--plot", str(plots)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "roll" in proc.stdout and "pid" in proc.stdout
    doc = json.loads(out.read_text())
    assert doc["sensors"] == "perfect"
    assert set(doc["scenarios"]) == {"roll"}
    assert doc["thesis_table_4_3"]["roll"]["pid"] == {"settling_s": 9.0, "rise_s": 8.4}
    (run,) = doc["runs"]
    assert (run["controller"], run["gains"], run["scenario"]) == ("pid", "tuned", "roll")
    assert run["diverged"] is None
    for k in ("rise_s", "settling_s", "overshoot_pct", "ss_error", "rms_error"):
        assert math.isfinite(run["metrics"][k])
    assert run["saturation_s"] >= 0.0
    assert doc["loop_margins"]["pid"]["tuned"]["roll"]["stable"] is True
    assert (plots / "step_roll_tuned_perfect.png").stat().st_size > 10_000


def test_cli_step_list_and_bad_scenario() -> None:
    ok = subprocess.run([sys.executable, "-m", "mavquad.cli", "step", "--list"], cwd=ROOT,
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "x_dist" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "mavquad.cli", "step", "--scenario", "loop"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "loop" in bad.stderr
