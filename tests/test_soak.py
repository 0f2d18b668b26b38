"""The soak script (tools/soak.py) in short: one minute at speed-up 10, two faults, the
signed ground stations and the unsigned flood; its JSON report is checked. It runs in
.ci/run's quiet part (its telemetry rates are real time), on two ports found free."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mavquad.pytest_plugin import free_port_base

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.quiet
@pytest.mark.slow
def test_one_minute_soak_takes_both_failsafes() -> None:
    env = dict(os.environ)
    port = free_port_base(1)  # (its --listen port and the --out port after it)
    done = subprocess.run(
        [sys.executable, "-m", "mavquad.soak", "--minutes", "1", "--speedup", "10",
         "--interval", "30", "--faults", "gps,gcs", "--flood-rate", "1000",
         "--port", str(port)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    report = json.loads(done.stdout)
    assert done.returncode == 0, (report, done.stderr[-2000:])
    assert [f["name"] for f in report["faults"]] == ["gps", "gcs"]
    for f in report["faults"]:
        assert f["taken"] and f["reaction_wall_s"] > 0 and f["reaction_sim_s"] > 0, f
    gcs = report["faults"][1]
    assert gcs["reaction_wall_s"] >= 3.0 - 0.2, gcs  # FS_GCS_TIMEOUT 3 s of wall time too
    assert report["all_failsafes_taken"] and report["gcs_failsafes_outside_the_gcs_fault"] == 0
    emu = report["emulator"]
    assert emu["exit_code"] == 0 and not emu["exited_early"]
    assert emu["mavlink"]["signing"] and emu["mavlink"]["refused_unsigned"] > 1000
    assert report["flood_unsigned_sent"] > 20_000
    assert report["memory_kib"]["max"] > 0
    for g in report["attitude_per_s"].values():
        assert g["mean"] > 5, g
    assert not report["emulator_error_lines"], report["emulator_error_lines"]
    assert "gps:" in done.stderr and "gcs:" in done.stderr
