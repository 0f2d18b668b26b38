"""What ``mavquad run`` tells its user: events on stderr and in the summary, the
flight-health verdict, and the true and estimated state side by side."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mavquad.flightcore.types import StatusEvent
from mavquad.launch import AutoTakeoff
from mavquad.report import EventLog, FlightHealth, RunReport, format_event
from mavquad.sim_plant.environment import Environment, MotorFault
from mavquad.simulation import SimConfig, Simulation

ROOT = Path(__file__).resolve().parent.parent


def _run(*args: str, timeout: float = 180.0) -> tuple[subprocess.CompletedProcess, dict]:
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-m", "mavquad.cli", "run", "--speedup", "max",
                        "--no-mavlink", *args], capture_output=True, text=True,
                       timeout=timeout, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return r, json.loads(r.stdout.strip().splitlines()[-1])


def _texts(summary: dict) -> list[str]:
    ev = summary["events"]
    return [e["text"] for e in ev["first"] + ev["last"]]


def test_takeoff_events_on_stderr_and_in_the_summary_with_true_and_estimate() -> None:
    r, s = _run("--takeoff", "3", "--duration", "10")
    for text in ("Mode GUIDED", "Arming motors", "Takeoff to 3.0 m"):
        assert any(line.startswith("mavquad: t=") and line.endswith(text)
                   for line in r.stderr.splitlines()), r.stderr
        assert text in _texts(s)
    ev = s["events"]
    assert ev["count"] == len(ev["first"]) + len(ev["last"]) + ev["omitted"] >= 3
    first = ev["first"][0]
    assert first["severity"] == "info" and 0.0 < first["t_s"] < s["sim_s"]
    assert [e["t_s"] for e in ev["first"]] == sorted(e["t_s"] for e in ev["first"])
    # true state (the plant) and the estimate, apart, both at the take-off height
    true, est = s["true"], s["estimate"]
    assert "pos_nwu_m" not in s and "euler_rad" not in s
    assert true["pos_nwu_m"][2] == pytest.approx(3.0, abs=0.15)
    assert not true["on_ground"]
    for a, b in zip(true["pos_nwu_m"], est["pos_nwu_m"], strict=True):
        assert abs(a - b) < 0.3
    for key, bound in (("vel_nwu_ms", 0.3), ("euler_rad", 0.05)):
        assert len(true[key]) == len(est[key]) == 3
        assert max(abs(v) for v in true[key] + est[key][:2]) < bound
    health = s["health"]
    assert health["ok"] and health["verdict"].startswith("ok: airborne")
    assert health["left_ground"] and health["max_height_m"] == pytest.approx(3.0, abs=0.2)
    assert "flight: ok: airborne" in r.stderr


def test_quiet_silences_the_terminal_but_the_summary_keeps_the_events() -> None:
    r, s = _run("--takeoff", "3", "--duration", "4", "--quiet")
    assert "mavquad:" not in r.stderr
    assert {"Mode GUIDED", "Arming motors", "Takeoff to 3.0 m"} <= set(_texts(s))


def test_thesis_pid_with_noisy_sensors_is_reported_as_not_holding() -> None:
    r, s = _run("--gains", "thesis", "--controller", "pid", "--takeoff", "5",
                "--duration", "30")
    assert s["armed"] and s["mode"] == "GUIDED"  # what the flight controller believes
    h = s["health"]
    assert not h["ok"]
    assert h["verdict"].startswith("not holding: motors saturated")
    assert "never left the ground" in h["verdict"]
    assert h["saturated_fraction"] > 0.8 and not h["left_ground"]
    assert h["max_height_m"] < 0.2 and s["true"]["pos_nwu_m"][2] < 0.2
    assert "WARNING: Not holding: motors saturated" in r.stderr
    assert any(e["severity"] == "warning" and e["text"].startswith("Not holding")
               for e in s["events"]["first"])


def test_thesis_pid_with_perfect_sensors_is_bang_bang() -> None:
    _, s = _run("--gains", "thesis", "--controller", "pid", "--sensors", "perfect",
                "--takeoff", "5", "--duration", "30", "--quiet")
    h = s["health"]
    assert not h["ok"] and h["bang_bang"] and h["left_ground"]
    assert "alternating full/zero thrust" in h["verdict"]
    assert h["thrust_upper_fraction"] > 0.1 and h["thrust_lower_fraction"] > 0.1
    assert h["thrust_limit_switches"] >= 4


def test_a_vehicle_too_heavy_for_its_motors_never_leaves_the_ground(tmp_path) -> None:
    vehicle = tmp_path / "heavy.toml"
    vehicle.write_text("[airframe]\nmass_kg = 1.5\n")  # thrust/weight 0.87
    r, s = _run("--vehicle", str(vehicle), "--takeoff", "5", "--duration", "8")
    h = s["health"]
    assert "never left the ground" in h["verdict"] and not h["left_ground"]
    assert s["true"]["on_ground"] and s["true"]["pos_nwu_m"][2] == 0.0
    assert "WARNING: Still on the ground" in r.stderr


def _armable(**cfg) -> Simulation:
    sim = Simulation(SimConfig(**cfg))
    assert sim.run_until(lambda s: s.fc.prearm_failure() == "", 10.0)
    return sim


def test_armed_in_stabilize_at_zero_throttle_never_leaves_the_ground() -> None:
    sim = _armable()
    report = RunReport(sim, None)
    assert sim.fc.set_manual(0.0, 0.0, 0.0, 0.0).ok
    assert sim.fc.arm().ok
    sim.run_for(6.0)
    report.finish()
    h = report.summary()["health"]
    assert not h["ok"]
    assert h["verdict"].startswith("armed for 6 s but never left the ground")
    assert h["armed_s"] == pytest.approx(6.0, abs=0.1)
    assert h["saturated_fraction"] == 0.0  # idling on the ground is not saturation
    assert "Arming motors" in [e["text"] for e in report.summary()["events"]["first"]]


def test_supervisor_stop_and_crash_are_in_the_verdict() -> None:
    env = Environment(motor_faults=[MotorFault(t_s=1e9, motor=1, efficiency=0.0)])
    sim = Simulation(SimConfig(sensors="perfect", environment=env))
    report = RunReport(sim, None)
    sim.hooks.append(AutoTakeoff(10.0, lambda _t: None))
    assert sim.run_until(lambda s: s.plant.truth().pos_nwu_m[2] > 9.9, 30.0)
    env.motor_faults[0] = MotorFault(t_s=sim.t_s, motor=1, efficiency=0.0)
    sim.run_for(5.0)
    report.finish()
    h = report.summary()["health"]
    assert h["motor_stops"] == 1 and "SUP_" in h["motor_stop_list"][0]["reason"]
    assert len(h["crashes"]) == 1 and h["crashes"][0]["speed_ms"] > 3.0
    assert "supervisor stopped the motors 1x" in h["verdict"]
    assert "crashed at t=" in h["verdict"]
    stop = [e for e in report.summary()["events"]["first"]
            if e["text"].startswith("Motors stopped")]
    assert stop and stop[0]["severity"] == "emergency"


def test_one_fan_out_stamps_events_and_leaves_them_queued_without_subscribers() -> None:
    sim = _armable(sensors="perfect")
    assert sim.run_until(lambda s: s.fc.est.position_ok, 10.0)
    sim.run_for(0.2)
    assert "EKF3 IMU0 is using GPS" in [e.text for e in sim.fc.drain_events()]
    sim.fc.set_mode("GUIDED")
    sim.run_for(0.1)  # nobody subscribed: the events wait in the flight core
    assert [e.text for e in sim.fc.drain_events()] == ["Mode GUIDED"]
    got_a: list[tuple[float, str]] = []
    got_b: list[tuple[float, str]] = []
    sim.event_sinks += [lambda t, e: got_a.append((t, e.text)),
                        lambda t, e: got_b.append((t, e.text))]
    t_arm = sim.t_s
    assert sim.fc.arm().ok
    sim.run_for(0.1)
    sim.announce(4, "x" * 80)
    assert got_a == got_b == [(t_arm, "Arming motors"), (sim.t_s, "x" * 50)]
    assert sim.fc.drain_events() == []


def test_event_log_keeps_the_first_and_last_and_counts_all() -> None:
    log = EventLog(keep_first=3, keep_last=2)
    for i in range(10):
        log(float(i), StatusEvent(6, f"e{i}"))
    s = log.summary()
    assert s["count"] == 10 and s["omitted"] == 5
    assert [e["text"] for e in s["first"]] == ["e0", "e1", "e2"]
    assert [e["text"] for e in s["last"]] == ["e8", "e9"]
    assert format_event(3.14159, StatusEvent(4, "Arm: Leaning")) == \
        "t=3.14 s  WARNING: Arm: Leaning"
    assert format_event(1.0, StatusEvent(6, "Mode LAND")) == "t=1.00 s  Mode LAND"


def test_health_verdict_with_nothing_armed() -> None:
    h = FlightHealth(0.05)
    assert h.verdict() == "never armed" and h.summary()["ok"]


def test_the_same_events_reach_a_ground_station_as_statustext() -> None:
    from mavquad.pytest_plugin import VehicleProcess, wait_for

    with VehicleProcess("--gains", "thesis", "--controller", "pid", "--takeoff", "5",
                 speedup="4") as vehicle:
        gcs = vehicle.listen()
        seen: list[str] = []

        def note(m) -> bool:
            seen.append(m.text)
            return m.text.startswith("Not holding")

        warning = wait_for(gcs, "STATUSTEXT", 20.0, note)
        assert warning is not None, (seen, vehicle.log_text())
        assert warning.severity == 4  # MAV_SEVERITY_WARNING
        assert "Takeoff to 5.0 m" in seen
        # (the same words reach its stderr a moment later: under load, after the text)
        assert vehicle.wait_log("WARNING: Not holding"), vehicle.log_text()
