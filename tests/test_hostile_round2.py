"""Hostile peers, second round: each finding of the abuse run, sent as the same bytes over
UDP to a vehicle in its own process (SETUP_SIGNING and signed timestamps, MAVFTP session
churn and CRC floods, the log number on an I/O error, missions, fence and rally)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.mavlink_bridge import ftp as F
from mavquad.mavlink_bridge.signing import MAX_TIMESTAMP, wall_timestamp
from mavquad.pytest_plugin import (
    M,
    VehicleProcess,
    arm_and_takeoff,
    child_env,
    drain,
    free_udp_ports,
    param_value,
    set_mode,
    wait_for,
)

KEY = hashlib.sha256(b"round two").digest()


def _statustext(c: Any, start: str, timeout: float = 10.0) -> Any:
    return wait_for(c, "STATUSTEXT", timeout, lambda m: m.text.startswith(start))


def _signed(msg_encode: Any, timestamp: int, link_id: int = 5, sysid: int = 250) -> bytes:
    """One packet signed with KEY at ``timestamp`` [10 µs], from ``sysid``/190."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    mav.signing.secret_key = KEY
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    return msg_encode(mav).pack(mav)


def _summary(v: VehicleProcess) -> dict[str, Any]:
    s = v.stop()
    assert s is not None, v.log_tail()
    return s


# --------------------------------------------------------------------------- signing


def test_setup_signing_with_a_timestamp_the_protocol_cannot_carry_is_refused(
        tmp_path: Path) -> None:
    """2^64−1 (or anything over 48 bits, or far ahead of the clock) in SETUP_SIGNING:
    refused with a STATUSTEXT, signing stays as it was, the vehicle lives, and the next
    start is a normal one."""
    params = tmp_path / "params.json"
    state = tmp_path / "params.signing.json"
    with VehicleProcess("--params", str(params), workdir=tmp_path) as v:
        c = v.connect()
        for ts in (2**64 - 1, MAX_TIMESTAMP + 1, MAX_TIMESTAMP,
                   wall_timestamp() + 3600 * 100_000):
            drain(c)
            c.mav.setup_signing_send(1, 1, list(KEY), ts)
            assert _statustext(c, "Signing setup refused") is not None, v.log_tail()
        # still unsigned and alive: an unsigned read is answered
        assert param_value(c, "WP_SPD") is not None
        assert not state.exists()
        # a sane key is taken; then, signed, a far-future timestamp is refused again
        c.mav.setup_signing_send(1, 1, list(KEY), wall_timestamp())
        assert v.wait_log("signing on", 10.0), v.log_tail()
        c.setup_signing(KEY, sign_outgoing=True)
        drain(c)
        c.mav.setup_signing_send(1, 1, list(KEY), 2**64 - 1)
        assert _statustext(c, "Signing setup refused") is not None, v.log_tail()
        assert param_value(c, "WP_SPD") is not None
        summary = _summary(v)
    assert summary["mavlink"]["refused_setup_signing"] == 5
    stored = json.loads(state.read_text())
    assert 0 < stored["timestamp"] <= MAX_TIMESTAMP
    with VehicleProcess("--params", str(params), workdir=tmp_path) as v:  # starts as usual
        good = v.connect(signing_key=KEY)
        assert param_value(good, "WP_SPD") is not None


def _run_briefly(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    listen, out = free_udp_ports(2)
    return subprocess.run(
        [sys.executable, "-m", "mavquad.cli", "run", "--speedup", "max", "--duration", "0.2",
         "--listen", f"udpin:127.0.0.1:{listen}", "--out", f"udpout:127.0.0.1:{out}", *args],
        cwd=tmp_path, env=child_env(), capture_output=True, text=True, timeout=300)


def test_a_stored_timestamp_out_of_range_stops_the_start_in_one_line(tmp_path: Path) -> None:
    params = tmp_path / "params.json"
    state = tmp_path / "params.signing.json"
    state.write_text(json.dumps({"secret_key": KEY.hex(), "timestamp": 2**64}))
    r = _run_briefly(tmp_path, "--params", str(params))
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and str(state) in lines[0] and "48 bits" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_a_stored_timestamp_far_ahead_is_brought_back_to_the_clock(tmp_path: Path) -> None:
    """A file written before timestamps were checked (2^48 − 100,000): the vehicle starts,
    says so, and a client on the wall clock gets in."""
    params = tmp_path / "params.json"
    state = tmp_path / "params.signing.json"
    state.write_text(json.dumps({"secret_key": KEY.hex(), "timestamp": MAX_TIMESTAMP - 100_000}))
    with VehicleProcess("--params", str(params), workdir=tmp_path) as v:
        good = v.connect(signing_key=KEY)
        assert param_value(good, "WP_SPD") is not None, v.log_tail()
        assert v.wait_log("ahead of the clock", 5.0)
        _summary(v)
    assert json.loads(state.read_text())["timestamp"] < wall_timestamp() + 400 * 100_000


def test_a_far_future_signed_packet_locks_nobody_out(tmp_path: Path) -> None:
    key_file = tmp_path / "key.txt"
    key_file.write_text(KEY.hex())
    params = tmp_path / "params.json"
    with VehicleProcess("--signing-key", str(key_file), "--params", str(params),
                 workdir=tmp_path) as v:
        first = v.connect(signing_key=KEY)
        before = float(param_value(first, "WP_SPD").param_value)
        far = _signed(lambda m: m.param_set_encode(1, 1, b"WP_SPD", before + 3.0,
                                                   M.MAV_PARAM_TYPE_REAL32),
                      MAX_TIMESTAMP - 100_000, sysid=249)
        first.port.sendto(far, ("127.0.0.1", v.listen_port))
        # a new client on the wall clock (a new stream) is still let in, and the value
        # the far-future packet carried was never set
        late = v.connect(source_system=248, signing_key=KEY)
        got = param_value(late, "WP_SPD")
        assert got is not None and got.param_value == pytest.approx(before), v.log_tail()
        summary = _summary(v)
    assert summary["mavlink"]["refused_future"] >= 1
    stored = json.loads((tmp_path / "params.signing.json").read_text())
    assert stored["timestamp"] < wall_timestamp() + 400 * 100_000


def test_a_re_key_with_the_same_key_keeps_replays_out(tmp_path: Path) -> None:
    key_file = tmp_path / "key.txt"
    key_file.write_text(KEY.hex())
    with VehicleProcess("--signing-key", str(key_file), workdir=tmp_path) as v:
        c = v.connect(signing_key=KEY)
        pkt = _signed(lambda m: m.param_set_encode(1, 1, b"WP_SPD", 7.25,
                                                   M.MAV_PARAM_TYPE_REAL32), wall_timestamp())
        c.port.sendto(pkt, ("127.0.0.1", v.listen_port))
        assert wait_for(c, "PARAM_VALUE", 10.0, lambda m: m.param_id == "WP_SPD"
                        and abs(m.param_value - 7.25) < 1e-4) is not None
        c.mav.param_set_send(1, 1, b"WP_SPD", 5.0, M.MAV_PARAM_TYPE_REAL32)
        assert wait_for(c, "PARAM_VALUE", 10.0, lambda m: m.param_id == "WP_SPD"
                        and abs(m.param_value - 5.0) < 1e-4) is not None
        c.mav.setup_signing_send(1, 1, list(KEY), wall_timestamp())  # the same key again
        assert v.wait_log("signing on", 10.0), v.log_tail()
        c.port.sendto(pkt, ("127.0.0.1", v.listen_port))  # the captured packet, replayed
        got = param_value(c, "WP_SPD")  # read after it, on the same socket
        assert got is not None and got.param_value == pytest.approx(5.0)
        summary = _summary(v)
    assert summary["mavlink"]["refused_replayed"] >= 1


# --------------------------------------------------------------------------- MAVFTP


class FtpClient:
    """Raw MAVFTP requests from one pymavlink connection (its own address: one peer)."""

    def __init__(self, conn: Any) -> None:
        self.c = conn
        self.seq = 0

    def send(self, opcode: int, session: int = 0, data: bytes = b"", offset: int = 0,
             size: int | None = None) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        payload = F.HEADER.pack(self.seq, session, opcode, len(data) if size is None
                                else size, 0, 0, 0, offset) + data
        payload += bytes(F.PAYLOAD_LEN - len(payload))
        self.c.mav.file_transfer_protocol_send(0, self.c.target_system, 1, payload)
        return self.seq

    def reply(self, seq: int, timeout: float = 10.0) -> dict | None:
        m = wait_for(self.c, "FILE_TRANSFER_PROTOCOL", timeout,
                     lambda m: struct.unpack_from("<H", bytes(m.payload))[0]
                     == (seq + 1) & 0xFFFF)
        if m is None:
            return None
        b = bytes(m.payload)
        seq_, sess, op, size, req, burst, _pad, off = F.HEADER.unpack_from(b)
        return {"session": sess, "opcode": op, "req": req, "offset": off,
                "data": b[F.HEADER.size:F.HEADER.size + size], "burst": burst}

    def ask(self, opcode: int, session: int = 0, path: str | None = None,
            timeout: float = 10.0, **kw: Any) -> dict | None:
        data = kw.pop("data", b"") if path is None else path.encode() + b"\0"
        return self.reply(self.send(opcode, session, data, **kw), timeout)

    def download(self, path: str, session: int) -> bytes:
        """OpenFileRO, ReadFile by ReadFile (gaps filled), TerminateSession."""
        r = self.ask(F.OP_OPEN_FILE_RO, session, path)
        assert r is not None and r["opcode"] == F.OP_ACK, r
        size = struct.unpack("<I", r["data"][:4])[0]
        out = bytearray()
        while len(out) < size:
            r = self.ask(F.OP_READ_FILE, session, size=F.DATA_MAX, offset=len(out),
                         data=b"")
            assert r is not None and r["opcode"] == F.OP_ACK, r
            out += r["data"]
        self.ask(F.OP_TERMINATE_SESSION, session)
        return bytes(out)


def _fds(v: VehicleProcess) -> int:
    assert v.proc is not None
    return len(os.listdir(f"/proc/{v.proc.pid}/fd"))


@pytest.fixture
def logged_vehicle(tmp_path: Path):
    logs = tmp_path / "logs"
    logs.mkdir()
    big = bytes((i * 31 + 7) & 0xFF for i in range(1 << 16)) * 64  # 4 MiB
    (logs / "00000042.BIN").write_bytes(big)
    with VehicleProcess("--log-dir", str(logs), workdir=tmp_path) as v:
        yield v, big


def test_crc_floods_on_many_sessions_leave_other_clients_served(logged_vehicle) -> None:
    """CalcFileCRC32 of a 4 MiB log on 70 session ids at once from one peer: the ninth
    and later sessions are refused (NoSessionsAvailable), nothing is forgotten while it
    works, no descriptor leaks, and another client downloads param.pck meanwhile."""
    v, big = logged_vehicle
    hostile = FtpClient(v.connect(source_system=240))
    honest = FtpClient(v.connect(source_system=241))
    fds_before = _fds(v)
    path = b"/APM/LOGS/00000042.BIN\0"
    seqs = {s: hostile.send(F.OP_CALC_FILE_CRC32, s, path) for s in range(70)}
    pck = honest.download("@PARAM/param.pck", 3)
    assert F.unpack_params(pck)[1] > 100
    answers: dict[int, dict] = {}
    end = time.monotonic() + 120
    while len(answers) < 70 and time.monotonic() < end:
        m = wait_for(hostile.c, "FILE_TRANSFER_PROTOCOL", 5.0)
        if m is None:
            continue
        b = bytes(m.payload)
        seq, sess, op, size = struct.unpack_from("<HBBB", b)
        if seqs.get(sess) is not None and seq == (seqs[sess] + 1) & 0xFFFF:
            answers[sess] = {"op": op, "data": b[F.HEADER.size:F.HEADER.size + size]}
    assert len(answers) == 70, sorted(set(range(70)) - set(answers))
    crc = F.ap_crc32(big)
    ok = [s for s, a in answers.items() if a["op"] == F.OP_ACK]
    refused = [s for s, a in answers.items() if a["op"] == F.OP_NAK]
    assert len(ok) == F.MAX_PEER_SESSIONS and len(refused) == 70 - F.MAX_PEER_SESSIONS
    assert all(struct.unpack("<I", answers[s]["data"][:4])[0] == crc for s in ok)
    assert all(answers[s]["data"][:1] == bytes((F.ERR_NO_SESSIONS_AVAILABLE,))
               for s in refused)
    # the table was never overfilled: an open and a read on a new session work for both
    for client, sess in ((hostile, 200), (honest, 4)):
        r = client.ask(F.OP_OPEN_FILE_RO, sess, "/APM/LOGS/00000042.BIN")
        assert r is not None and r["opcode"] == F.OP_ACK, r
        r = client.ask(F.OP_READ_FILE, sess, size=F.DATA_MAX, offset=F.DATA_MAX * 1000,
                       data=b"")
        assert r is not None and r["opcode"] == F.OP_ACK, r
        assert r["data"] == big[F.DATA_MAX * 1000:F.DATA_MAX * 1001]
        client.ask(F.OP_TERMINATE_SESSION, sess)
    assert _fds(v) <= fds_before + 1, os.listdir(f"/proc/{v.proc.pid}/fd")
    r = honest.ask(F.OP_OPEN_FILE_RO, 5, "@PARAM/param.pck?start=\u0663")
    assert r is not None and r["opcode"] == F.OP_NAK
    assert r["data"][:2] == bytes((F.ERR_FAIL_ERRNO, 22)), r  # EINVAL, as ArduPilot


def _burst_download(client: FtpClient, path: str, size: int, sess: int) -> bytes:
    """OpenFileRO, then BurstReadFile from where the data ends until all ``size`` bytes
    are in (a burst that ends or shows a gap is asked for again from there)."""
    r = client.ask(F.OP_OPEN_FILE_RO, sess, path)
    assert r is not None and r["opcode"] == F.OP_ACK, r
    got = bytearray()
    t0 = time.monotonic()
    while len(got) < size:
        assert time.monotonic() - t0 < 300, f"download stuck at {len(got)} bytes"
        seq = client.send(F.OP_BURST_READ_FILE, sess, b"", offset=len(got), size=F.DATA_MAX)
        while True:
            m = wait_for(client.c, "FILE_TRANSFER_PROTOCOL", 1.0)
            if m is None:
                break
            b = bytes(m.payload)
            s_, ss, op, n, req, burst, _p, off = F.HEADER.unpack_from(b)
            if ss != sess or req != F.OP_BURST_READ_FILE or (s_ - seq) & 0xFFFF > 4000:
                continue
            if op == F.OP_ACK and off == len(got):
                got += b[F.HEADER.size:F.HEADER.size + n]
            elif op == F.OP_ACK:
                break  # a gap: ask again from where the data ends
            if op == F.OP_NAK or burst:
                break
    client.ask(F.OP_TERMINATE_SESSION, sess)
    return bytes(got)


def test_ftp_soak_one_hostile_client_beside_an_honest_download(logged_vehicle) -> None:
    """A hostile client (its own thread) churns sessions, resends CRCs at 10/s with
    bursts of 40 more, and resets, while an honest one downloads param.pck and the 4 MiB
    log by bursts: the honest downloads complete, correct, at a rate printed beside the
    same download alone; descriptors and memory stay flat."""
    import threading

    v, big = logged_vehicle
    hostile = FtpClient(v.connect(source_system=240))
    honest = FtpClient(v.connect(source_system=241))
    path = b"/APM/LOGS/00000042.BIN\0"
    fds0 = _fds(v)

    def rss_kb() -> int:
        assert v.proc is not None
        for line in Path(f"/proc/{v.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
        return 0

    assert _burst_download(honest, "/APM/LOGS/00000042.BIN", len(big), 1) == big  # (warm)
    t0 = time.monotonic()
    assert _burst_download(honest, "/APM/LOGS/00000042.BIN", len(big), 1) == big
    alone_s = time.monotonic() - t0
    rss0 = rss_kb()
    stop = threading.Event()
    rounds = [0]

    def attack() -> None:
        while not stop.is_set():
            rounds[0] += 1
            n = rounds[0]
            hostile.send(F.OP_CALC_FILE_CRC32, n % 20, path)
            if n % 10 == 0:
                for s in range(20, 60):
                    hostile.send(F.OP_OPEN_FILE_RO, s, path)
                    hostile.send(F.OP_CALC_FILE_CRC32, s, path)
            if n % 25 == 0:
                hostile.send(F.OP_RESET_SESSIONS, 0)
            while hostile.c.recv_match(blocking=False) is not None:
                pass
            stop.wait(0.1)

    th = threading.Thread(target=attack, daemon=True)
    th.start()
    try:
        t0 = time.monotonic()
        pck = honest.download("@PARAM/param.pck", 2)
        data = _burst_download(honest, "/APM/LOGS/00000042.BIN", len(big), 3)
        beside_s = time.monotonic() - t0
    finally:
        stop.set()
        th.join(timeout=10)
    assert F.unpack_params(pck)[1] > 100
    assert data == big
    hostile.send(F.OP_RESET_SESSIONS, 0)
    assert hostile.ask(F.OP_NONE, 0) is not None  # (after the reset, in order)
    assert _fds(v) <= fds0 + 1, os.listdir(f"/proc/{v.proc.pid}/fd")
    grown = rss_kb() - rss0
    print(f"honest 4 MiB burst download: alone {alone_s:.1f} s "
          f"({len(big) / alone_s / 1000:.0f} kB/s); beside the hostile client (with "
          f"param.pck first) {beside_s:.1f} s ({len(big) / beside_s / 1000:.0f} kB/s), "
          f"{rounds[0]} hostile rounds; RSS {grown:+d} kB")
    assert grown < 64 * 1024, grown


# --------------------------------------------------------------------------- onboard logs


def test_an_unreadable_lastlog_never_truncates_an_existing_log(tmp_path: Path) -> None:
    """LASTLOG.TXT cannot be read (here: it is a directory, as EMFILE or EIO would make
    it unreadable): arming starts no log, says why, and log 1 is untouched."""
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "LASTLOG.TXT").mkdir()
    keep = b"an existing log" * 100
    (logs / "00000001.BIN").write_bytes(keep)
    with VehicleProcess("--log-dir", str(logs), workdir=tmp_path, speedup="max") as v:
        c = v.connect()
        assert arm_and_takeoff(c, 2.0) is not None
        assert v.wait_log("no log started", 10.0), v.log_tail()
        _summary(v)
    assert (logs / "00000001.BIN").read_bytes() == keep


# --------------------------------------------------------------------------- missions


def _upload(c: Any, items: list[tuple], mtype: int, timeout: float = 10.0) -> Any:
    """Upload (frame, command, p1..p4, lat_e7, lon_e7, z) items; the MISSION_ACK."""
    drain(c)
    c.mav.mission_count_send(c.target_system, 1, len(items), mtype)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = wait_for(c, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], 1.0,
                     lambda m: m.mission_type == mtype)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m
        f, cmd, p1, p2, p3, p4, x, y, z = items[m.seq]
        c.mav.mission_item_int_send(c.target_system, 1, m.seq, f, cmd, 0, 1, p1, p2, p3,
                                    p4, x, y, z, mtype)
    return None


def _home(c: Any) -> tuple[int, int]:
    c.mav.command_long_send(c.target_system, 1, M.MAV_CMD_GET_HOME_POSITION, 0,
                            0, 0, 0, 0, 0, 0, 0)
    h = wait_for(c, "HOME_POSITION", 10.0)
    assert h is not None
    return h.latitude, h.longitude


def _north(lat_e7: int, metres: float) -> int:
    return lat_e7 + int(round(metres / 6_371_000.0 * 180.0 / math.pi * 1e7))


def test_mission_clear_all_during_auto_is_refused_and_the_vehicle_flies_on() -> None:
    with VehicleProcess(speedup="max") as v:
        c = v.connect()
        lat, lon = _home(c)
        rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        items = [(M.MAV_FRAME_GLOBAL_INT, 16, 0, 0, 0, 0, lat, lon, 0.0),
                 (rel, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 5.0),
                 (rel, 16, 0, 1, 0, math.nan, _north(lat, 30), lon, 5.0),
                 (rel, M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, 0, 0, 0.0)]
        ack = _upload(c, items, M.MAV_MISSION_TYPE_MISSION)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        assert arm_and_takeoff(c, 2.0) is not None
        assert set_mode(c, "AUTO").result == M.MAV_RESULT_ACCEPTED
        assert wait_for(c, "MISSION_CURRENT", 30.0, lambda m: m.seq == 2) is not None
        drain(c)
        c.mav.mission_clear_all_send(c.target_system, 1, M.MAV_MISSION_TYPE_MISSION)
        ack = wait_for(c, "MISSION_ACK", 10.0)
        assert ack is not None and ack.type == M.MAV_MISSION_ERROR
        # still in AUTO, still flying the mission: it reaches the waypoint and lands
        hb = wait_for(c, "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1)
        assert hb is not None and hb.custom_mode == 3
        assert wait_for(c, "MISSION_ITEM_REACHED", 120.0, lambda m: m.seq == 2) is not None
        c.mav.mission_request_list_send(c.target_system, 1, M.MAV_MISSION_TYPE_MISSION)
        cnt = wait_for(c, "MISSION_COUNT", 10.0)
        assert cnt is not None and cnt.count == len(items)


def _sim_ms(c: Any) -> int:
    m = wait_for(c, "SYSTEM_TIME", 10.0)
    assert m is not None
    return int(m.time_boot_ms)


def test_one_upload_lock_per_type_and_a_silent_peer_loses_it() -> None:
    """A MISSION_COUNT of 1,000 then silence holds the mission upload only: another
    client uploads a fence and rally points meanwhile; the silent one, sending its count
    again every 6 simulated seconds, still loses the lock 8 s after its first count."""
    with VehicleProcess(speedup="4") as v:
        squatter = v.connect(source_system=230)
        other = v.connect(source_system=231)
        lat, lon = _home(other)
        drain(squatter)
        t0 = _sim_ms(squatter)
        squatter.mav.mission_count_send(1, 1, 1000, M.MAV_MISSION_TYPE_MISSION)
        assert wait_for(squatter, "MISSION_REQUEST", 10.0, lambda m: m.seq == 0) is not None
        # the other client: a mission upload is denied, a fence and rally points are not
        drain(other)
        other.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
        ack = wait_for(other, "MISSION_ACK", 10.0)
        assert ack is not None and ack.type == M.MAV_MISSION_DENIED
        fence = [(M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 100, 0, 0, 0,
                  lat, lon, 0.0)]
        ack = _upload(other, fence, M.MAV_MISSION_TYPE_FENCE)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
        rally = [(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_RALLY_POINT, 0, 0, 0, 0,
                  _north(lat, 20), lon, 10.0)]
        ack = _upload(other, rally, M.MAV_MISSION_TYPE_RALLY)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
        # the squatter asks again at 6 s: the time-out still runs from its first count
        while _sim_ms(squatter) < t0 + 6000:
            pass
        squatter.mav.mission_count_send(1, 1, 1000, M.MAV_MISSION_TYPE_MISSION)
        ack = wait_for(squatter, "MISSION_ACK", 30.0)
        assert ack is not None and ack.type == M.MAV_MISSION_OPERATION_CANCELLED
        t_cancel = _sim_ms(squatter)
        assert t_cancel - t0 < 6000 + 8000 - 1000, (t0, t_cancel)
        home = (M.MAV_FRAME_GLOBAL_INT, 16, 0, 0, 0, 0, lat, lon, 0.0)
        ack = _upload(other, [home, (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                     M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 5.0)],
                      M.MAV_MISSION_TYPE_MISSION)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack


def test_a_fence_breach_rtl_ignores_a_rally_point_outside_the_fence() -> None:
    """Circle fence of 40 m, a rally point 80 m out: the upload is flagged, the breach's
    RTL goes home (AP_Rally_Copter::is_valid) and lands inside the fence."""
    with VehicleProcess(speedup="max") as v:
        c = v.connect()
        lat, lon = _home(c)
        for name, value in (("FENCE_TYPE", 2), ("FENCE_RADIUS", 40), ("FENCE_ENABLE", 1)):
            c.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
            assert wait_for(c, "PARAM_VALUE", 10.0, lambda m, n=name: m.param_id == n)
        drain(c)
        rally = [(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_RALLY_POINT, 0, 0, 0, 0,
                  _north(lat, 80), lon, 10.0)]
        c.mav.mission_count_send(1, 1, 1, M.MAV_MISSION_TYPE_RALLY)
        assert wait_for(c, ["MISSION_REQUEST", "MISSION_REQUEST_INT"], 10.0) is not None
        f, cmd, p1, p2, p3, p4, x, y, z = rally[0]
        c.mav.mission_item_int_send(1, 1, 0, f, cmd, 0, 1, p1, p2, p3, p4, x, y, z,
                                    M.MAV_MISSION_TYPE_RALLY)
        flag = _statustext(c, "Rally point 0 outside fence")
        assert flag is not None, v.log_tail()
        assert arm_and_takeoff(c, 10.0) is not None
        c.mav.set_position_target_local_ned_send(  # GUIDED: 60 m north, out of the fence
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 60.0, 0.0, -10.0,
            0, 0, 0, 0, 0, 0, 0, 0)
        assert _statustext(c, "Circle fence breached", 120.0) is not None, v.log_tail()
        landed = wait_for(c, "EXTENDED_SYS_STATE", 300.0,
                          lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
        assert landed is not None, v.log_tail()
        pos = wait_for(c, "LOCAL_POSITION_NED", 10.0)
        assert pos is not None and math.hypot(pos.x, pos.y) < 40.0, (pos, v.log_tail())
        assert "going to rally point" not in v.log_text()
