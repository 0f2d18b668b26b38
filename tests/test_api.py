"""The documented Python API: the README's examples run as they stand, and the calls they
rely on behave as documented."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mavquad.emulator import Emulator
from mavquad.simulation import SimConfig, Simulation

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ("api_simulation.py", "api_emulator.py")


def _run_example(name: str) -> str:
    env = dict(os.environ)
    r = subprocess.run([sys.executable, str(ROOT / "examples" / name)], capture_output=True,
                       text=True, timeout=180, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return r.stdout


@pytest.mark.parametrize("name", [*EXAMPLES, "pd_controller.py"])
def test_readme_shows_the_example_as_it_is(name: str) -> None:
    """The README's code is the example file, line for line (so the test runs what the
    README shows)."""
    readme = (ROOT / "README.md").read_text()
    body = (ROOT / "examples" / name).read_text()
    code = body.split('"""', 2)[2].strip("\n")
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    assert any(code in b for b in blocks), f"README does not show examples/{name}"


def test_simulation_example_flies_to_the_target() -> None:
    out = _run_example("api_simulation.py")
    assert "mode GUIDED  armed True  controller backstepping" in out
    true_line = next(line for line in out.splitlines() if line.startswith("true position"))
    x, y, z = (float(v) for v in re.findall(r"-?\d+\.\d+", true_line))
    assert abs(x - 10.0) < 0.3 and abs(y + 5.0) < 0.3 and abs(z - 5.0) < 0.3


def test_emulator_example_is_armed_over_mavlink() -> None:
    out = _run_example("api_emulator.py")
    assert "vehicle 1 mode STABILIZE" in out
    assert "arm: MAV_RESULT_ACCEPTED" in out
    assert "armed (read from the simulation): True" in out


def test_truth_and_estimate_are_separate_snapshots() -> None:
    sim = Simulation(SimConfig(sensors="noisy", seed=3))
    sim.run_for(2.0)
    est = sim.estimate()
    sim.run_for(0.5)
    assert est.t_s < sim.estimate().t_s  # a copy: it does not move with the loop
    assert sim.truth().t_s == pytest.approx(sim.t_s)
    assert sim.telemetry().mode == "STABILIZE" and not sim.telemetry().armed


def test_emulator_calls_run_between_ticks_and_report_errors() -> None:
    emu = Emulator(SimConfig(sensors="perfect"), speedup=None, links=())
    with emu:
        assert emu.wait_until(lambda s: s.t_s > 1.0, timeout_s=30.0)
        assert emu.call(lambda s: s.fc.set_mode("GUIDED")).ok
        with pytest.raises(ZeroDivisionError):
            emu.call(lambda s: 1 / 0)
        assert emu.running  # an error in a call is the caller's, not the loop's
    assert not emu.running
    emu2 = Emulator(SimConfig(sensors="perfect"), speedup=None, links=()).start(2.0)
    assert emu2.wait(30.0)
    assert emu2.sim.t_s == pytest.approx(2.0)
    emu2.stop()


def test_a_refused_command_repeated_after_the_cause_is_fixed_is_judged_afresh() -> None:
    """Arming refused on a low pack, the pack restored, the same ARM (confirmation 0)
    again within the duplicate window: carried out, not answered from the cache. The
    emulator runs at a tenth of real time so both commands fall inside the 1 s window."""
    from pymavlink import mavutil

    from mavquad.pytest_plugin import free_udp_port

    port = free_udp_port()
    emu = Emulator(SimConfig(sensors="perfect"), speedup=0.1, links=[f"udpin:127.0.0.1:{port}"])
    with emu:
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=20) is not None
        assert emu.wait_until(lambda s: s.fc.prearm_failure() == "", timeout_s=60)

        def arm() -> int:
            gcs.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=20,
                                 condition="COMMAND_ACK.command == 400")
            assert ack is not None
            return ack.result

        emu.call(lambda s: s.params.set("SIM_BATT_VOLTAGE", 10.0))
        assert emu.wait_until(lambda s: s.fc.prearm_failure() != "", timeout_s=30)
        t0 = emu.call(lambda s: s.t_s)
        assert arm() != mavutil.mavlink.MAV_RESULT_ACCEPTED
        emu.call(lambda s: s.params.set("SIM_BATT_VOLTAGE", 12.6))
        assert emu.wait_until(lambda s: s.fc.prearm_failure() == "", timeout_s=30)
        assert arm() == mavutil.mavlink.MAV_RESULT_ACCEPTED
        assert emu.call(lambda s: s.t_s) - t0 < 1.0  # inside the duplicate window
