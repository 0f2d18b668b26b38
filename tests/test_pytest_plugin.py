"""The pytest plugin (tools/pytest_plugin.py) as a user's project meets it: loading it has no
side effects, the README's example passes, the options reach the vehicle, several vehicles
per test, and a failing test's report carries the vehicle's log lines and its kept tlog.

The user's tests run in one inner ``python -m pytest`` process (the plugin by its entry
point when the package's installed metadata has it, else by ``-p``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import pytest

from mavquad.pytest_plugin import EXAMPLES, REPO, child_env

pytestmark = pytest.mark.slow

USER_TESTS = '''
import pytest
from pymavlink import mavutil


@pytest.mark.mavquad(controller="smc", seed=3, sysid=7, params={"PID_RLL_P": 4.25}, outs=2)
def test_options_reach_the_vehicle(mavquad_vehicle, mavquad_factory):
    v = mavquad_vehicle
    mav = v.mav
    assert mav.target_system == 7
    for name, value in (("PID_RLL_P", 4.25), ("CTRL_TYPE", 2)):
        mav.mav.param_request_read_send(7, 1, name.encode(), -1)
        pv = mav.recv_match(type="PARAM_VALUE", blocking=True, timeout=20,
                            condition=f"PARAM_VALUE.param_id == '{name}'")
        assert pv is not None and abs(pv.param_value - value) < 1e-6, (name, pv)
    assert v.urls["pymavlink"] == f"udpout:127.0.0.1:{v.listen_port}"
    assert v.urls["mavsdk"] == f"udpin://127.0.0.1:{v.out_ports[0]}"
    assert v.urls["mavsdk_udp"] == f"udp://127.0.0.1:{v.out_ports[0]}"
    assert len(v.out_ports) == 2
    gcs = mavutil.mavlink_connection(v.listen_url(1))  # a listener on the second --out
    hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
    gcs.close()
    assert hb is not None and hb.get_srcSystem() == 7
    other = mavquad_factory(sysid=3, tlog=False)  # one more, with the marker's options
    assert other.mav.target_system == 3 and other.listen_port != v.listen_port
    assert other.tlog_path is None


@pytest.mark.mavquad(count=2, sysid=4, tlog=False)
def test_two_vehicles_on_one_link(mavquad_vehicle):
    mav = mavquad_vehicle.mav  # waited for both vehicles' heartbeats
    seen = set()
    for _ in range(50):
        hb = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        if hb is not None:
            seen.add(hb.get_srcSystem())
        if seen == {4, 5}:
            break
    assert seen == {4, 5}, seen
    while mav.recv_match(blocking=False) is not None:
        pass
    mav.mav.command_long_send(5, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                              mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                              0, 0, 0, 0, 0, 0)
    ack = mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=20)
    assert ack is not None and ack.get_srcSystem() == 5, ack
    assert mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=2) is None


@pytest.mark.mavquad(connect=False)
def test_fails_on_purpose(mavquad_vehicle):
    v = mavquad_vehicle
    v.mav = v.connect()
    assert v.mav.recv_match(type="ATTITUDE", blocking=True, timeout=30) is not None
    assert False, "failed on purpose"
'''


def _autoloaded() -> bool:
    return any(ep.value == "mavquad.pytest_plugin"
               for ep in metadata.entry_points(group="pytest11"))


def test_the_entry_point_is_declared() -> None:
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert project["entry-points"]["pytest11"] == {"mavquad": "mavquad.pytest_plugin"}


def test_loading_the_plugin_changes_nothing_and_its_connections_speak_mavlink2() -> None:
    """Imported without MAVLINK20: no pymavlink, no MAVLINK20; a connection made by the
    plugin parses a MAVLink 2 packet and leaves MAVLINK20 and pymavlink's dialect alone."""
    code = textwrap.dedent("""
        import os, socket, sys
        import mavquad.pytest_plugin as p
        assert "pymavlink" not in sys.modules, "pymavlink imported at load"
        assert "MAVLINK20" not in os.environ
        from pymavlink import mavutil
        before = mavutil.mavlink
        port = p.free_udp_port()
        c = p.mavlink_connection(f"udpin:127.0.0.1:{port}")
        from pymavlink.dialects.v20 import ardupilotmega as v2
        pkt = v2.MAVLink(None, srcSystem=1, srcComponent=1).heartbeat_encode(
            2, 3, 0, 0, 0).pack(v2.MAVLink(None, srcSystem=1, srcComponent=1))
        assert pkt[0] == 0xFD
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(pkt, ("127.0.0.1", port))
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.get_srcSystem() == 1, hb
        assert "MAVLINK20" not in os.environ
        assert mavutil.mavlink is before and before.WIRE_PROTOCOL_VERSION == "1.0"
        print("ok")
    """)
    env = child_env()
    del env["MAVLINK20"]
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_a_users_project(tmp_path: Path) -> None:
    """The README's example, the options, the factory, and a failure's report."""
    (tmp_path / "test_user.py").write_text(USER_TESTS)
    example = EXAMPLES / "test_with_pytest_plugin.py"
    env = child_env()
    del env["MAVLINK20"]  # a user's environment
    args = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rA",
            "--basetemp", str(tmp_path / "bt"), "--mavquad-speedup", "2",
            str(example), str(tmp_path / "test_user.py")]
    if not _autoloaded():  # an installed package predating the entry point
        env["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] = "1"
        args[3:3] = ["-p", "mavquad.pytest_plugin"]
    r = subprocess.run(args, env=env, cwd=tmp_path, capture_output=True, text=True,
                       timeout=600)
    out = r.stdout + r.stderr
    assert re.search(r"\b1 failed, 3 passed\b", out), out
    assert "failed on purpose" in out
    # the failing test's report: a section per vehicle with its log lines and its tlog
    section = re.search(r"-+ mavquad vehicle 1 \(running; udpout:127\.0\.0\.1:\d+; log (\S+);"
                        r" tlog (\S+)\) -+\n(.*?)\n(?:=|-)", out, re.S)
    assert section is not None, out
    log, tlog, lines = section.group(1), section.group(2).rstrip(")"), section.group(3)
    assert "mavquad: links:" in lines, lines
    assert Path(log).exists() and Path(tlog).stat().st_size > 1000  # kept
    assert "test_fails_on_purpose" in tlog
    kept = sorted(p.name for p in (tmp_path / "bt").rglob("*.tlog"))
    assert len(kept) == 1, kept  # the passing tests' tlogs were deleted
    assert not list((tmp_path / "bt").rglob("*.tlog.tmp"))
    assert os.path.getsize(log) > 0


def test_a_port_taken_before_the_vehicle_binds_it_is_picked_anew() -> None:
    """The race of every "free port": another process binds the port picked for
    ``--listen`` before the vehicle does. The vehicle says so and exits; the plugin picks
    fresh ports and starts it again, and the client connects."""
    import socket

    from mavquad.pytest_plugin import VehicleProcess

    v = VehicleProcess(speedup="max")
    taken = v.listen_port
    squatter = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    squatter.bind(("127.0.0.1", taken))
    try:
        with v:
            c = v.connect(timeout=60)
            assert c is not None and v.listen_port != taken
            assert v._respawns == 1
            assert f"udpin:127.0.0.1:{taken}" not in v.args
    finally:
        squatter.close()
