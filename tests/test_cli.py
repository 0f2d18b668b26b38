"""The command line, end to end, in its own process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _mavquad(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "mavquad.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=env, cwd=ROOT)


def test_run_takeoff_in_lockstep_and_exit_cleanly() -> None:
    r = _mavquad("run", "--duration", "25", "--speedup", "max", "--takeoff", "6",
                 "--no-mavlink", "--controller", "smc")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["sim_s"] == 25.0
    assert summary["armed"] and summary["mode"] == "GUIDED"
    assert abs(summary["true"]["pos_nwu_m"][2] - 6.0) < 0.3
    assert abs(summary["estimate"]["pos_nwu_m"][2] - 6.0) < 0.3
    assert "taking off to 6 m" in r.stderr
    assert "Takeoff complete" in r.stderr  # when the vehicle, not its reference, is there
    texts = [e["text"] for e in summary["events"]["first"]]
    assert texts.index("Takeoff to 6.0 m") < texts.index("Takeoff complete")

def test_run_with_a_speedup_reports_pacing() -> None:
    r = _mavquad("run", "--duration", "4", "--speedup", "8", "--no-mavlink", "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["sim_s"] == 4.0
    assert summary["pacing"]["ticks"] == 1600
    assert summary["wall_s"] >= 4.0 / 8.0 * 0.98  # never faster than the speed-up asks


def test_thesis_gains_and_bad_options() -> None:
    r = _mavquad("run", "--duration", "1", "--speedup", "max", "--no-mavlink",
                 "--gains", "thesis", "--controller", "backstepping")
    assert r.returncode == 0, r.stderr
    assert "thesis gains" in r.stderr
    r = _mavquad("run", "--speedup", "-3")
    assert r.returncode == 2 and "speed-up" in r.stderr
    r = _mavquad("run", "--home", "95,0,0")
    assert r.returncode == 2


def test_params_file_is_loaded_and_errors_reported(tmp_path) -> None:
    p = tmp_path / "params.json"
    p.write_text(json.dumps({"CTRL_TYPE": 2, "PID_RLL_P": -5}))
    before = p.read_bytes()
    r = _mavquad("run", "--duration", "1", "--speedup", "max", "--no-mavlink",
                 "--params", str(p))
    # an out-of-range entry stops the start: one line naming the file, entry and range
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(p) in lines[0], r.stderr
    assert "PID_RLL_P" in lines[0] and "outside [0, 1000]" in lines[0]
    assert p.read_bytes() == before
    p.write_text(json.dumps({"CTRL_TYPE": 2, "PID_RLL_P": 5, "PLUGIN_GAIN": 3}))
    r = _mavquad("run", "--duration", "1", "--speedup", "max", "--no-mavlink",
                 "--params", str(p))
    assert r.returncode == 0, r.stderr
    assert "controller smc" in r.stderr
    assert r.stderr.count("PLUGIN_GAIN") == 1  # the unknown entry is named once


def test_bench_prints_its_figures() -> None:
    r = _mavquad("bench", "--lockstep-seconds", "2", "--pacing-seconds", "1",
                 "--flood-seconds", "2", "--flood-rate", "2000", "--swarm-sizes", "none",
                 "--batch-sizes", "none",
                 timeout=300)  # the swarm phase: tests/test_swarm.py; batch: test_batch.py
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["lockstep"]["no_mavlink_x"] > 1.0
    for stage in ("plant", "sensors", "estimator", "controller", "mixer"):
        assert report["stages_us"][stage] > 0.0
    assert report["pacing"]["ticks"] == 400
    mav = report["mavlink"]
    assert mav["first_heartbeat_s"] is not None and mav["params_received"] == mav["param_count"]
    assert mav["command_ack_ms"]["samples"] == 300
    assert mav["flood"]["attitude_per_s_min"] > 0  # telemetry kept flowing
