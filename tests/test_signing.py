"""MAVLink 2 signing end to end: the emulator in its own process with ``--signing-key``,
pymavlink clients over real UDP with the right key, a wrong key and none."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.mavlink_bridge.signing import key_from_text, wall_timestamp
from mavquad.pytest_plugin import M, VehicleProcess, arm_and_takeoff, drain, wait_for

PASSPHRASE = "correct horse battery staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()


def test_key_file_text() -> None:
    """64 hex characters are the key; anything else is hashed like MAVProxy's passphrase."""
    assert key_from_text(KEY.hex() + "\n") == KEY
    assert key_from_text(f"  {PASSPHRASE}\n") == KEY
    with pytest.raises(ValueError):
        key_from_text(" \n")


def _client(v: VehicleProcess, key: bytes | None, sysid: int = 255, timeout: float = 90.0) -> Any:
    """A pymavlink udpout client on the vehicle's listen port, signing with ``key``; it
    waits for the vehicle's HEARTBEAT (which unsigned clients can parse too), and is
    returned after ``timeout`` [s] without one too (a client the vehicle ignores)."""
    return v.connect(source_system=sysid, timeout=timeout, signing_key=key, require=False)


def _param(c: Any, name: str, timeout: float = 5.0) -> float | None:
    for _ in range(3):
        c.mav.param_request_read_send(1, 1, name.encode(), -1)
        m = wait_for(c, "PARAM_VALUE", timeout / 3, lambda m: m.param_id == name)
        if m is not None:
            return float(m.param_value)
    return None


def _stop_and_summary(v: VehicleProcess) -> dict[str, Any]:
    assert v.proc is not None
    v.proc.terminate()
    out, _ = v.proc.communicate(timeout=60)
    return json.loads(out.decode().strip().splitlines()[-1])


def _signed_param_set(value: float, key: bytes, link_id: int = 7) -> bytes:
    """One signed PARAM_SET packet (to be sent and replayed as raw bytes)."""
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = wall_timestamp()
    return mav.param_set_encode(1, 1, b"WP_SPD", value,
                                M.MAV_PARAM_TYPE_REAL32).pack(mav)


def test_signed_clients_fly_others_change_nothing(tmp_path: Path) -> None:
    key_file = tmp_path / "key.txt"
    key_file.write_text(PASSPHRASE + "\n")
    params = tmp_path / "params.json"
    with VehicleProcess("--signing-key", str(key_file), "--params", str(params),
                 workdir=tmp_path) as v:
        good = _client(v, KEY)
        assert good.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
        before = _param(good, "WP_SPD")
        assert before is not None

        # no key and the wrong key: PARAM_SET and arming change nothing, no answer
        for key in (None, hashlib.sha256(b"wrong").digest()):
            bad = _client(v, key, sysid=254, timeout=3.0)
            drain(bad)
            bad.mav.param_set_send(1, 1, b"WP_SPD", before + 1.0,
                                   M.MAV_PARAM_TYPE_REAL32)
            bad.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                      0, 0, 0)
            assert wait_for(bad, "COMMAND_ACK", 2.0) is None
        assert _param(good, "WP_SPD") == pytest.approx(before)
        hb = wait_for(good, "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1)
        assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

        # an unsigned listener on the --out port still reads (signed) telemetry
        watcher = v.listen(timeout=20)
        assert wait_for(watcher, "ATTITUDE", 5.0) is not None

        # a signed packet counts once; the same bytes again are a replay
        pkt = _signed_param_set(before + 2.0, KEY)
        good.port.sendto(pkt, ("127.0.0.1", v.listen_port))
        # (read on the same socket: handled after the packet, on any machine)
        assert _param(good, "WP_SPD") == pytest.approx(before + 2.0)
        good.mav.param_set_send(1, 1, b"WP_SPD", before, M.MAV_PARAM_TYPE_REAL32)
        assert wait_for(good, "PARAM_VALUE", 5.0,
                        lambda m: m.param_id == "WP_SPD"
                        and abs(m.param_value - before) < 1e-3) is not None
        good.port.sendto(pkt, ("127.0.0.1", v.listen_port))
        assert _param(good, "WP_SPD") == pytest.approx(before)  # (after the replay)

        # a flood of unsigned packets: one STATUSTEXT about it, not one per packet
        drain(good)
        flood = mavlink.MAVLink(None, srcSystem=253, srcComponent=190)
        pkt = flood.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                     0).pack(flood)
        for _ in range(300):
            good.port.sendto(pkt, ("127.0.0.1", v.listen_port))
        notices = 0
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            m = good.recv_match(type="STATUSTEXT", blocking=True, timeout=0.3)
            if m is not None and m.text.startswith("Signing: refused"):
                notices += 1
        assert notices <= 1

        # the signed client flies
        alt = arm_and_takeoff(good, 2.0, timeout=60.0)
        assert alt is not None

        summary = _stop_and_summary(v)
    mav = summary["mavlink"]
    assert mav["signing"] is True
    assert mav["refused_unsigned"] >= 100  # of 300 sent at once (the kernel may drop some)
    assert mav["refused_bad_signature"] >= 2
    assert mav["refused_replayed"] >= 1
    assert "signing: refused" in v.log_text()


def test_key_and_timestamp_survive_a_restart(tmp_path: Path) -> None:
    """A key set over SETUP_SIGNING (from this machine, disarmed) is stored beside the
    parameter file with the timestamp; the next start uses it without --signing-key,
    and a packet recorded before the restart is refused after it."""
    params = tmp_path / "params.json"
    state = tmp_path / "params.signing.json"
    with VehicleProcess("--params", str(params), workdir=tmp_path) as v:
        c = _client(v, None)
        assert c.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
        c.mav.setup_signing_send(1, 1, list(KEY), wall_timestamp())
        end = time.monotonic() + 10
        while not state.exists() and time.monotonic() < end:
            time.sleep(0.1)
        assert state.exists()
        pkt = _signed_param_set(7.5, KEY, link_id=3)
        c.port.sendto(pkt, ("127.0.0.1", v.listen_port))
        c.setup_signing(KEY, sign_outgoing=True)  # (its read below comes after the packet)
        assert _param(c, "WP_SPD") == pytest.approx(7.5)
        ts_running = json.loads(state.read_text())["timestamp"]
        _stop_and_summary(v)
    stored = json.loads(state.read_text())
    assert stored["secret_key"] == KEY.hex()
    assert stored["timestamp"] >= ts_running

    with VehicleProcess("--params", str(params), workdir=tmp_path) as v:
        good = _client(v, KEY)
        assert _param(good, "WP_SPD") == pytest.approx(7.5)
        good.mav.param_set_send(1, 1, b"WP_SPD", 5.0, M.MAV_PARAM_TYPE_REAL32)
        assert wait_for(good, "PARAM_VALUE", 5.0,
                        lambda m: m.param_id == "WP_SPD"
                        and abs(m.param_value - 5.0) < 1e-3) is not None
        good.port.sendto(pkt, ("127.0.0.1", v.listen_port))  # the replay
        bare = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)  # unsigned
        good.port.sendto(bare.param_set_encode(1, 1, b"WP_SPD", 9.0,
                                               M.MAV_PARAM_TYPE_REAL32).pack(bare),
                         ("127.0.0.1", v.listen_port))
        # the signed read, on the same socket, is handled after both
        assert _param(good, "WP_SPD") == pytest.approx(5.0)
        summary = _stop_and_summary(v)
    assert summary["mavlink"]["refused_replayed"] >= 1
    assert summary["mavlink"]["refused_unsigned"] >= 1
