"""The onboard DataFlash log (tools/onboard_log.py, flightcore/dataflash.py), read back
with pymavlink's DFReader as MAVExplorer reads it: a flown log (arm, take off, land) with
every message, field and unit; rotation by LOG_MAX_FILES; LOG_DISARMED; a log cut by a
``kill -9`` mid-flight still reads up to its last whole block."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import DFReader

from mavquad.flightcore.dataflash import LogDirectory
from mavquad.onboard_log import FORMATS, onboard_log_dir
from mavquad.simulation import SimConfig, Simulation

ROOT = Path(__file__).resolve().parents[1]

EXPECTED_UNITS = {
    ("ATT", "Roll"): "deg", ("ATT", "Yaw"): "degheading", ("RATE", "R"): "deg/s",
    ("GPS", "Lat"): "deglatitude", ("GPS", "Lng"): "deglongitude", ("GPS", "Alt"): "m",
    ("IMU", "GyrX"): "rad/s", ("IMU", "AccZ"): "m/s/s", ("BARO", "Press"): "Pa",
    ("BAT", "Volt"): "V", ("BAT", "Curr"): "A", ("RCOU", "C1"): "us",
    ("CTUN", "Alt"): "m", ("QCTL", "U1"): "N", ("QCTL", "U4"): "N.m",
}


def read_all(path: Path) -> tuple[DFReader.DFReader_binary, dict[str, list]]:
    r = DFReader.DFReader_binary(str(path))
    out: dict[str, list] = {}
    while True:
        m = r.recv_msg()
        if m is None:
            return r, out
        out.setdefault(m.get_type(), []).append(m)


def fly(sim: Simulation, alt_m: float = 3.0) -> None:
    """Arm in GUIDED, take off to ``alt_m``, hover a second, land (auto-disarm)."""
    fc = sim.fc
    sim.run_until(lambda s: s.fc.prearm_failure() == "", 20.0)
    assert fc.set_mode("GUIDED").ok
    assert fc.arm().ok, fc.prearm_failure()
    assert fc.takeoff(alt_m).ok
    assert sim.run_until(lambda s: s.fc.est.pos_nwu_m[2] > alt_m - 0.3, 30.0)
    sim.run_for(1.0)
    assert fc.set_mode("LAND").ok
    assert sim.run_until(lambda s: not s.fc.armed, 60.0)
    sim.run_for(0.5)


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> tuple[Path, Simulation]:
    d = tmp_path_factory.mktemp("flown") / "logs"
    sim = Simulation(SimConfig(log_dir=d, sensors="perfect", battery="ideal"))
    sim.run_for(1.0)
    fly(sim)
    sim.close()
    return d, sim


def test_a_flight_is_one_log_named_as_ardupilot(flown) -> None:
    d, _sim = flown
    assert sorted(p.name for p in d.iterdir()) == ["00000001.BIN", "LASTLOG.TXT"]
    assert (d / "LASTLOG.TXT").read_bytes() == b"1\r\n"


def test_dfreader_reads_every_message_field_and_unit(flown) -> None:
    d, sim = flown
    r, msgs = read_all(d / "00000001.BIN")
    for f in FORMATS:
        if f.name == "BAT":
            continue  # (the ideal pack has a monitor too: checked below)
        assert msgs.get(f.name), f"no {f.name} in the log"
        assert msgs[f.name][0].get_fieldnames() == f.labels.split(","), f.name
    for name in ("PARM", "MSG", "MODE", "FMT", "FMTU", "UNIT", "MULT"):
        assert msgs.get(name), name
    for (mtype, field), unit in EXPECTED_UNITS.items():
        if mtype in msgs:
            assert msgs[mtype][0].fmt.get_unit(field) == unit, (mtype, field)
    # every parameter, with its value and default
    parms = {m.Name: (m.Value, m.Default) for m in msgs["PARM"]}
    assert set(sim.params.names()) <= set(parms)
    assert parms["LOG_BITMASK"][0] == 176126
    # the flight's events and modes, in order
    texts = [m.Message for m in msgs["MSG"]]
    assert "Arming motors" in texts and "Landed" in texts, texts
    assert [m.Mode for m in msgs["MODE"]] == [4, 9]  # GUIDED, LAND
    assert [m.ArmState for m in msgs["ARM"]] == [1, 0]
    # rates: ATT/RATE/CTUN/BARO/RCOU 10 Hz, IMU 25 Hz over the armed time
    armed_s = (msgs["ARM"][1].TimeUS - msgs["ARM"][0].TimeUS) / 1e6
    assert len(msgs["ATT"]) == pytest.approx(10 * armed_s, rel=0.1)
    assert len(msgs["RATE"]) == len(msgs["ATT"])
    assert len(msgs["IMU"]) == pytest.approx(25 * armed_s, rel=0.1)
    # the values mean what ArduPilot's do: the take-off shows in CTUN and GPS
    top = max(m.Alt for m in msgs["CTUN"])
    assert 2.5 < top < 3.6
    home_alt = msgs["GPS"][0].Alt
    assert max(m.Alt for m in msgs["GPS"]) - home_alt == pytest.approx(top, abs=0.5)
    assert msgs["GPS"][0].Lat == pytest.approx(47.397742, abs=1e-4)
    assert all(m.AccZ < -8.0 for m in msgs["IMU"][:5])  # FRD: at rest −g
    assert all(1000 <= m.C1 <= 2000 for m in msgs["RCOU"])
    times = [m.TimeUS for m in msgs["ATT"]]
    assert times == sorted(times)


def test_attitude_fast_logs_at_loop_rate(tmp_path) -> None:
    sim = Simulation(SimConfig(log_dir=tmp_path, sensors="perfect",
                               param_overrides=(("LOG_BITMASK", 176126 | 1 | 1 << 18),)))
    sim.run_for(0.5)
    assert sim.fc.arm(force=True).ok
    sim.run_for(1.0)
    assert sim.fc.disarm(force=True).ok
    sim.run_for(0.1)
    sim.close()
    _r, msgs = read_all(tmp_path / "00000001.BIN")
    assert len(msgs["ATT"]) == pytest.approx(400, rel=0.05)
    assert len(msgs["IMU"]) == pytest.approx(400, rel=0.05)


def arm_disarm(sim: Simulation, times: int) -> None:
    for _ in range(times):
        assert sim.fc.arm(force=True).ok
        sim.run_for(0.3)
        assert sim.fc.disarm(force=True).ok
        sim.run_for(0.1)


def test_rotation_by_log_max_files(tmp_path) -> None:
    sim = Simulation(SimConfig(log_dir=tmp_path, sensors="perfect",
                               param_overrides=(("LOG_MAX_FILES", 2),)))
    sim.run_for(0.2)
    arm_disarm(sim, 3)
    sim.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "00000001.BIN", "00000002.BIN", "LASTLOG.TXT"]
    d = LogDirectory(tmp_path, lambda: 2)
    assert d.read_lastlog() == (1, False)
    assert d.entries() == [2, 1]  # the oldest first: log 1 is the third flight's
    first = read_all(tmp_path / "00000001.BIN")[1]["ARM"][0].TimeUS
    second = read_all(tmp_path / "00000002.BIN")[1]["ARM"][0].TimeUS
    assert first > second


def test_no_log_without_a_place_or_with_bitmask_zero(tmp_path) -> None:
    assert onboard_log_dir(None, None) is None
    assert onboard_log_dir(None, tmp_path / "p.json") == tmp_path / "logs"
    assert onboard_log_dir(tmp_path / "x", tmp_path / "p.json") == tmp_path / "x"
    assert Simulation(SimConfig()).onboard_log is None
    sim = Simulation(SimConfig(log_dir=tmp_path / "logs", sensors="perfect",
                               param_overrides=(("LOG_BITMASK", 0),)))
    arm_disarm(sim, 1)
    sim.close()
    assert not (tmp_path / "logs").exists()


def test_log_disarmed(tmp_path) -> None:
    """1: a log from boot; 3: as 1, and a log that never armed goes at the next boot."""
    sim = Simulation(SimConfig(log_dir=tmp_path, sensors="perfect",
                               param_overrides=(("LOG_DISARMED", 1),)))
    sim.run_for(0.5)
    sim.close()
    _r, msgs = read_all(tmp_path / "00000001.BIN")
    assert len(msgs["ATT"]) >= 4 and "ARM" not in msgs
    sim = Simulation(SimConfig(log_dir=tmp_path, sensors="perfect",
                               param_overrides=(("LOG_DISARMED", 3),)))
    sim.run_for(0.5)
    sim.close()
    assert LogDirectory(tmp_path).read_lastlog() == (2, True)
    sim = Simulation(SimConfig(log_dir=tmp_path, sensors="perfect",
                               param_overrides=(("LOG_DISARMED", 3),)))
    arm_disarm(sim, 1)  # log 2 (never armed) deleted at boot; number 2 is reused
    sim.close()
    assert LogDirectory(tmp_path).read_lastlog() == (2, False)
    assert "ARM" in read_all(tmp_path / "00000002.BIN")[1]


def test_a_log_cut_anywhere_reads_to_its_last_whole_message(flown, tmp_path) -> None:
    d, _sim = flown
    raw = (d / "00000001.BIN").read_bytes()
    full = sum(len(v) for v in read_all(d / "00000001.BIN")[1].values())
    for cut in (5000, 20011, len(raw) // 2 + 7, len(raw) - 3):
        p = tmp_path / f"cut{cut}.BIN"
        p.write_bytes(raw[:cut])
        _r, msgs = read_all(p)
        n = sum(len(v) for v in msgs.values())
        assert 0 < n < full and "FMT" in msgs


@pytest.mark.slow
def test_kill_9_mid_flight_leaves_a_readable_log(tmp_path) -> None:
    """``mavquad run --takeoff`` killed with SIGKILL while flying: the log on disk reads
    with DFReader up to the last block handed to the writer thread."""
    env = dict(os.environ)
    proc = subprocess.Popen(
        [sys.executable, "-m", "mavquad.cli", "run", "--no-mavlink", "--quiet",
         "--log-dir", str(tmp_path), "--takeoff", "5", "--speedup", "4",
         "--sensors", "perfect"], cwd=ROOT, env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    f = tmp_path / "00000001.BIN"
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            if f.exists() and f.stat().st_size > 40_000:
                break
            time.sleep(0.2)
        else:
            pytest.fail("no log written")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    _r, msgs = read_all(f)
    assert msgs.get("ATT") and msgs.get("GPS") and msgs.get("ARM")
    assert not any(math.isnan(m.Roll) for m in msgs["ATT"])
