"""MAVFTP (mavlink_bridge/ftp.py): the protocol over real UDP with pymavlink's encoder and
parser against an in-process vehicle in lockstep, the param.pck format, and (marked slow)
MAVProxy's ``ftp`` and ``param ftp`` and MAVSDK's Ftp plugin against a running vehicle."""

from __future__ import annotations

import errno
import math
import os
import struct
import time
import zlib
from pathlib import Path
from typing import Any

import pytest

from mavquad.fuzz_mavlink import LoopbackClient, M, free_udp_port
from mavquad.mavlink_bridge import ftp as F
from mavquad.mavlink_bridge.bridge import Bridge
from mavquad.simulation import SimConfig, Simulation

LOG1 = bytes((i * 7 + 3) & 0xFF for i in range(5000))
LOG2 = bytes(range(256)) * 2 + bytes(F.DATA_MAX * 3 - 512)  # exactly three packets


def _table_crc32(data: bytes, crc: int = 0) -> int:
    """ArduPilot's crc_crc32 written out (reflected 0xEDB88320, no inversions)."""
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


class _Rig:
    """A lockstep vehicle with a log directory and a loopback pymavlink client."""

    def __init__(self, tmp: Path) -> None:
        self.log_dir = tmp / "logs"
        self.log_dir.mkdir()
        (self.log_dir / "00000001.BIN").write_bytes(LOG1)
        (self.log_dir / "00000002.BIN").write_bytes(LOG2)
        (self.log_dir / "LASTLOG.TXT").write_text("2\r\n")
        (tmp / "secret.txt").write_text("outside the tree")
        os.symlink(tmp / "secret.txt", self.log_dir / "escape.BIN")
        self.sim = Simulation(SimConfig(sensors="perfect"))
        self.port = free_udp_port()
        self.logs: list[str] = []
        self.bridge = Bridge(self.sim.fc, self.sim.clock, [f"udpin:127.0.0.1:{self.port}"],
                             log=self.logs.append, log_dir=self.log_dir)
        self.sim.attach_bridge(self.bridge)
        self.c = LoopbackClient(self.port)
        self.seq = 0
        self.other: list[Any] = []

    def send(self, opcode: int, *, session: int = 0, data: bytes = b"", size: int | None = None,
             offset: int = 0, seq: int | None = None) -> int:
        """One request; returns its sequence number."""
        if seq is None:
            seq = self.seq
            self.seq = (self.seq + 1) & 0xFFFF
        size = len(data) if size is None else size
        payload = F.HEADER.pack(seq, session, opcode, size, 0, 0, 0, offset) + data
        payload += bytes(F.PAYLOAD_LEN - len(payload))
        self.c.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, payload))
        return seq

    def replies(self, ticks: int = 3, until_nak: bool = False,
                until: Any = None, timeout_s: float = 20.0) -> list[dict]:
        """FTP replies over ``ticks`` ticks, or until a NAK / ``until(replies)`` (bursts
        are paced in wall time: within ``timeout_s`` wall seconds)."""
        if until_nak:
            until = lambda got: bool(got) and got[-1]["opcode"] == F.OP_NAK  # noqa: E731
        out: list[dict] = []
        n = 0
        end = time.monotonic() + timeout_s
        while n < ticks or (until is not None and not until(out)
                            and time.monotonic() < end):
            self.sim.tick()
            n += 1
            for m in self.c.receive():
                if m.get_type() != "FILE_TRANSFER_PROTOCOL":
                    self.other.append(m)
                    continue
                out.append(decode(m))
        return out

    def ask(self, opcode: int, **kw: Any) -> dict:
        seq = self.send(opcode, **kw)
        got = self.replies(4)
        assert len(got) == 1, got
        assert got[0]["seq"] == (seq + 1) & 0xFFFF and got[0]["req_opcode"] == opcode
        return got[0]

    def path(self, op: int, path: str, **kw: Any) -> dict:
        return self.ask(op, data=path.encode(), **kw)

    def close(self) -> None:
        self.c.close()
        self.bridge.close()


def decode(m: Any) -> dict:
    p = bytes(bytearray(m.payload))
    seq, session, opcode, size, req, burst, _pad, offset = F.HEADER.unpack_from(p)
    return {"seq": seq, "session": session, "opcode": opcode, "size": size,
            "req_opcode": req, "burst_complete": burst, "offset": offset,
            "data": p[12:12 + size], "target": (m.target_system, m.target_component)}


def nak(reply: dict) -> tuple[int, ...]:
    assert reply["opcode"] == F.OP_NAK, reply
    return tuple(reply["data"])


@pytest.fixture
def rig(tmp_path):
    r = _Rig(tmp_path)
    yield r
    r.close()


def listing(rig: _Rig, path: str) -> list[tuple[str, str, int]]:
    """A whole directory listing, paged by entry offset as the clients do."""
    entries: list[tuple[str, str, int]] = []
    while True:
        r = rig.path(F.OP_LIST_DIRECTORY, path, offset=len(entries))
        if r["opcode"] == F.OP_NAK:
            assert nak(r) == (F.ERR_EOF,)
            return entries
        assert r["data"].endswith(b"\0")  # MAVSDK cuts the last byte as the terminator
        entries += list(F.decode_listing(r["data"]))


def download(rig: _Rig, session: int, size: int = 0) -> tuple[bytes, list[dict]]:
    """A burst download on an open session, bursts continued after burst_complete."""
    data = bytearray()
    packets: list[dict] = []
    while True:
        seq = rig.send(F.OP_BURST_READ_FILE, session=session, size=size, offset=len(data))
        got = rig.replies(until_nak=True) if size != 1 else rig.replies(until_nak=True)
        assert got, "no burst reply"
        assert [g["seq"] for g in got] == [(seq + 1 + i) & 0xFFFF for i in range(len(got))]
        packets += got
        for g in got:
            if g["opcode"] == F.OP_ACK:
                assert g["offset"] == len(data)
                data += g["data"]
        if got[-1]["opcode"] == F.OP_NAK:
            assert nak(got[-1]) == (F.ERR_EOF,)
            return bytes(data), packets


# --------------------------------------------------------------------------- protocol


def test_lists_the_tree(rig: _Rig) -> None:
    root = listing(rig, "/")
    assert ("D", "APM", 0) in root and ("D", "@PARAM", 0) in root
    assert listing(rig, "/APM") == [("D", "LOGS", 0)]
    logs = listing(rig, "/APM/LOGS/")
    assert logs == [("F", "00000001.BIN", len(LOG1)), ("F", "00000002.BIN", len(LOG2)),
                    ("F", "LASTLOG.TXT", 3)]  # the link out of the directory is not shown
    (pck,) = listing(rig, "@PARAM")
    assert pck[:2] == ("F", "param.pck") and pck[2] > 100
    r = rig.path(F.OP_LIST_DIRECTORY, "/APM/LOGS", offset=3)
    assert nak(r) == (F.ERR_EOF,)


def test_log_directory_not_there_yet_or_none(rig: _Rig, tmp_path: Path) -> None:
    rig.bridge.ftp.log_dir = tmp_path / "not-yet"
    assert listing(rig, "/APM/LOGS") == []  # an empty directory until the first log
    assert nak(rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/00000001.BIN")) == \
        (F.ERR_FILE_NOT_FOUND,)
    rig.bridge.ftp.log_dir = None  # a vehicle without logs: no APM directory
    assert listing(rig, "/") == [("D", "@PARAM", 0)]
    assert nak(rig.path(F.OP_LIST_DIRECTORY, "/APM/LOGS")) == (F.ERR_FILE_NOT_FOUND,)


def test_listing_pages_a_long_directory(rig: _Rig) -> None:
    names = [f"{i:08d}.BIN" for i in range(3, 40)]
    for n in names:
        (rig.log_dir / n).write_bytes(b"x" * 10)
    got = listing(rig, "/APM/LOGS")
    assert [e[1] for e in got] == sorted(["00000001.BIN", "00000002.BIN", "LASTLOG.TXT",
                                          *names])


def test_open_read_and_burst_read(rig: _Rig) -> None:
    r = rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/00000001.BIN", session=3)
    assert r["opcode"] == F.OP_ACK and r["session"] == 3 and r["size"] == 4
    assert struct.unpack("<I", r["data"])[0] == len(LOG1)
    assert r["target"] == (255, 190)
    r = rig.ask(F.OP_READ_FILE, session=3, size=100, offset=1000)
    assert r["opcode"] == F.OP_ACK and r["offset"] == 1000 and r["data"] == LOG1[1000:1100]
    data, packets = download(rig, 3)
    assert data == LOG1
    acks = [p for p in packets if p["opcode"] == F.OP_ACK]
    assert all(p["size"] == F.DATA_MAX for p in acks[:-1])
    assert acks[-1]["burst_complete"] == 1 and not any(p["burst_complete"] for p in acks[:-1])
    assert packets[-1]["offset"] == len(LOG1)  # the EndOfFile NAK at the end
    assert rig.ask(F.OP_TERMINATE_SESSION, session=3)["opcode"] == F.OP_ACK
    assert nak(rig.ask(F.OP_READ_FILE, session=3, size=10)) == (F.ERR_INVALID_SESSION,)


def test_burst_of_a_file_of_whole_packets_and_a_chosen_size(rig: _Rig) -> None:
    rig.path(F.OP_OPEN_FILE_RO, "APM/LOGS/00000002.BIN", session=1)
    data, packets = download(rig, 1)
    assert data == LOG2 and [p["opcode"] for p in packets] == [F.OP_ACK] * 3 + [F.OP_NAK]
    data, packets = download(rig, 1, size=110)  # SiK radios' size (AP_Filesystem README)
    assert data == LOG2 and all(p["size"] <= 110 for p in packets)


def test_crc32_is_ardupilots(rig: _Rig) -> None:
    assert F.ap_crc32(LOG1) == _table_crc32(LOG1)
    # MAVProxy's local_file_crc: zlib seeded with 0xffffffff, result inverted
    assert F.ap_crc32(LOG1) == zlib.crc32(LOG1, 0xFFFFFFFF) ^ 0xFFFFFFFF
    r = rig.path(F.OP_CALC_FILE_CRC32, "/APM/LOGS/00000001.BIN")
    assert r["opcode"] == F.OP_ACK and struct.unpack("<I", r["data"])[0] == F.ap_crc32(LOG1)
    big = os.urandom(3_000_000)  # spread over ticks
    (rig.log_dir / "big.BIN").write_bytes(big)
    seq = rig.send(F.OP_CALC_FILE_CRC32, data=b"/APM/LOGS/big.BIN")
    got = rig.replies(200, until_nak=False)
    crc = [g for g in got if g["seq"] == seq + 1]
    assert crc and struct.unpack("<I", crc[0]["data"])[0] == F.ap_crc32(big)
    assert nak(rig.path(F.OP_CALC_FILE_CRC32, "/APM/LOGS/none.BIN")) == (F.ERR_FILE_NOT_FOUND,)


def test_bad_session_and_offsets(rig: _Rig) -> None:
    assert nak(rig.ask(F.OP_READ_FILE, session=9, size=10)) == (F.ERR_INVALID_SESSION,)
    assert nak(rig.ask(F.OP_BURST_READ_FILE, session=9)) == (F.ERR_INVALID_SESSION,)
    assert rig.ask(F.OP_TERMINATE_SESSION, session=9)["opcode"] == F.OP_ACK  # as ArduPilot
    rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/00000001.BIN", session=2)
    # the same session opening again while the first is in use: Fail (GCS_FTP.cpp)
    assert nak(rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/LASTLOG.TXT", session=2)) == (F.ERR_FAIL,)
    assert nak(rig.ask(F.OP_READ_FILE, session=2, size=10, offset=len(LOG1))) == (F.ERR_EOF,)
    assert nak(rig.ask(F.OP_READ_FILE, session=2, size=10, offset=2**31)) == (F.ERR_EOF,)
    got = (rig.send(F.OP_BURST_READ_FILE, session=2, offset=len(LOG1) + 5),
           rig.replies(until_nak=True))[1]
    assert len(got) == 1 and nak(got[0]) == (F.ERR_EOF,)
    assert nak(rig.ask(F.OP_READ_FILE, session=2, size=240)) == (F.ERR_INVALID_DATA_SIZE,)


def test_bad_paths_never_leave_the_tree(rig: _Rig) -> None:
    for path in ("/APM/LOGS/../../secret.txt", "/APM/LOGS/../LOGS/../../secret.txt",
                 "/etc/passwd", "../secret.txt", "/APM/LOGS/escape.BIN", "@PARAM/other",
                 "/APM/LOGS/none.BIN", "@SYS/threads.txt", "APM/logs/00000001.BIN"):
        assert nak(rig.path(F.OP_OPEN_FILE_RO, path)) == (F.ERR_FILE_NOT_FOUND,), path
        assert nak(rig.path(F.OP_LIST_DIRECTORY, path)) == (F.ERR_FILE_NOT_FOUND,), path
    assert nak(rig.path(F.OP_LIST_DIRECTORY, "/APM/LOGS/LASTLOG.TXT")) == \
        (F.ERR_FAIL_ERRNO, errno.ENOTDIR)
    assert nak(rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS")) == (F.ERR_FAIL_ERRNO, errno.EISDIR)
    assert nak(rig.path(F.OP_OPEN_FILE_RO, "@PARAM/param.pck?start=9999")) == \
        (F.ERR_FAIL_ERRNO, errno.EINVAL)
    # a size that disagrees with the path's length
    assert nak(rig.ask(F.OP_OPEN_FILE_RO, data=b"/APM/LOGS/LASTLOG.TXT", size=5)) == \
        (F.ERR_INVALID_DATA_SIZE,)
    assert nak(rig.ask(F.OP_LIST_DIRECTORY, data=b"", size=0)) == (F.ERR_INVALID_DATA_SIZE,)
    # with its NUL counted (MAVSDK sends length + 1) it is fine
    assert rig.ask(F.OP_LIST_DIRECTORY, data=b"/\0")["opcode"] == F.OP_ACK
    assert any("refused" in line for line in rig.logs)


def test_writes_are_refused_as_on_a_read_only_filesystem(rig: _Rig) -> None:
    before = {p.name: p.read_bytes() for p in rig.log_dir.iterdir()}
    erofs = (F.ERR_FAIL_ERRNO, errno.EROFS)
    for op, path in ((F.OP_CREATE_FILE, "/APM/LOGS/new.BIN"),
                     (F.OP_OPEN_FILE_WO, "/APM/LOGS/00000001.BIN"),
                     (F.OP_CREATE_DIRECTORY, "/APM/LOGS/sub"),
                     (F.OP_TRUNCATE_FILE, "/APM/LOGS/00000001.BIN"),
                     (F.OP_REMOVE_FILE, "/APM/LOGS/00000001.BIN"),
                     (F.OP_REMOVE_DIRECTORY, "/APM/LOGS"),
                     (F.OP_CREATE_FILE, "@PARAM/param.pck"),
                     (F.OP_REMOVE_FILE, "@PARAM/param.pck")):
        assert nak(rig.path(op, path)) == erofs, (op, path)
    assert nak(rig.path(F.OP_REMOVE_FILE, "/APM/LOGS/none.BIN")) == (F.ERR_FILE_NOT_FOUND,)
    assert nak(rig.ask(F.OP_RENAME, data=b"/APM/LOGS/00000001.BIN\0/APM/LOGS/x.BIN")) == erofs
    rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/00000001.BIN", session=4)
    assert nak(rig.ask(F.OP_WRITE_FILE, session=4, data=b"abc")) == (F.ERR_FAIL,)
    assert nak(rig.ask(F.OP_WRITE_FILE, session=5, data=b"abc")) == (F.ERR_INVALID_SESSION,)
    assert nak(rig.ask(16, data=b"/")) == (F.ERR_UNKNOWN_COMMAND,)  # PX4's list with times
    assert rig.ask(F.OP_NONE)["opcode"] == F.OP_ACK
    assert {p.name: p.read_bytes() for p in rig.log_dir.iterdir()} == before


def test_a_repeated_request_gets_the_same_reply(rig: _Rig) -> None:
    seq = rig.send(F.OP_OPEN_FILE_RO, session=6, data=b"/APM/LOGS/00000001.BIN")
    first = rig.replies(3)
    again = (rig.send(F.OP_OPEN_FILE_RO, session=6, data=b"/APM/LOGS/00000001.BIN",
                      seq=seq), rig.replies(3))[1]
    assert len(first) == 1 and first == again and first[0]["opcode"] == F.OP_ACK
    seq = rig.send(F.OP_READ_FILE, session=6, size=50, offset=100)
    one = rig.replies(3)
    two = (rig.send(F.OP_READ_FILE, session=6, size=50, offset=100, seq=seq),
           rig.replies(3))[1]
    assert one == two and one[0]["data"] == LOG1[100:150]
    # the same sequence number with another request is a new request (MAVSDK starts
    # every operation at 0): the CRC of another file is that file's
    (rig.log_dir / "other.BIN").write_bytes(b"other")
    crcs = []
    for name in (b"00000001.BIN", b"other.BIN"):
        rig.send(F.OP_CALC_FILE_CRC32, session=6, data=b"/APM/LOGS/" + name, seq=40)
        crcs += [struct.unpack("<I", g["data"])[0] for g in rig.replies(4)]
    assert crcs == [F.ap_crc32(LOG1), F.ap_crc32(b"other")]
    # a new sequence number is a new request: the open now fails (already open)
    assert nak(rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/00000001.BIN", session=6)) == \
        (F.ERR_FAIL,)


def test_sessions_are_limited_and_reset(rig: _Rig) -> None:
    for s in range(F.MAX_SESSIONS):
        assert rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/LASTLOG.TXT", session=s)["opcode"] \
            == F.OP_ACK
    assert nak(rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/LASTLOG.TXT", session=50)) == \
        (F.ERR_NO_SESSIONS_AVAILABLE,)
    rig.ask(F.OP_TERMINATE_SESSION, session=0)
    assert rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/LASTLOG.TXT", session=50)["opcode"] \
        == F.OP_ACK
    r = rig.ask(F.OP_RESET_SESSIONS)
    assert r["opcode"] == F.OP_ACK
    assert nak(rig.ask(F.OP_READ_FILE, session=50, size=3)) == (F.ERR_INVALID_SESSION,)
    assert rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/LASTLOG.TXT", session=1)["opcode"] \
        == F.OP_ACK


def test_burst_is_paced_per_tick(rig: _Rig) -> None:
    big = os.urandom(F.DATA_MAX * 300)
    (rig.log_dir / "big.BIN").write_bytes(big)
    rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/big.BIN", session=1)
    rig.send(F.OP_BURST_READ_FILE, session=1)
    per_tick = []
    data = bytearray()
    worst = 0.0
    start = time.monotonic()
    while time.monotonic() < start + 30.0:
        t0 = time.perf_counter()
        rig.sim.tick()
        worst = max(worst, time.perf_counter() - t0)
        got = [decode(m) for m in rig.c.receive() if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
        per_tick.append(len(got))
        data += b"".join(g["data"] for g in got if g["opcode"] == F.OP_ACK)
        if got and got[-1]["opcode"] == F.OP_NAK:
            break
    elapsed = time.monotonic() - start
    assert bytes(data) == big
    assert max(per_tick) <= F.PACKETS_PER_PUMP
    # UDP: NETWORK_BURST_BPS to a new client (plus what may go at once)
    wire = len(per_tick) and sum(per_tick) * F.PACKET_BYTES
    assert wire <= F.NETWORK_BURST_BPS * elapsed + F.NETWORK_BURST_BYTES + 2 * F.PACKET_BYTES
    assert worst < 0.25, f"a tick took {worst * 1e3:.1f} ms"  # generous: a loaded machine


def test_a_long_file_takes_several_bursts(rig: _Rig, monkeypatch) -> None:
    monkeypatch.setattr(F, "BURST_PACKETS", 20)  # ArduPilot's 2000, smaller to be quick
    big = os.urandom(F.DATA_MAX * 45 + 17)
    (rig.log_dir / "big.BIN").write_bytes(big)
    rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/big.BIN", session=1)
    data = bytearray()
    bursts = 0
    while True:
        rig.send(F.OP_BURST_READ_FILE, session=1, offset=len(data))
        bursts += 1
        got = rig.replies(until=lambda g: bool(g) and (g[-1]["burst_complete"]
                                                       or g[-1]["opcode"] == F.OP_NAK))
        assert got and (got[-1]["burst_complete"] or got[-1]["opcode"] == F.OP_NAK)
        acks = [g for g in got if g["opcode"] == F.OP_ACK]
        assert len(acks) <= 20
        data += b"".join(g["data"] for g in acks)
        if len(acks) < 20:
            break
    assert bytes(data) == big and bursts == 3


def test_burst_rate_follows_the_clients_losses(rig: _Rig) -> None:
    ftp = rig.bridge.ftp
    rig.path(F.OP_OPEN_FILE_RO, "/APM/LOGS/00000001.BIN", session=1)
    download(rig, 1)
    (client,) = {k for k in ftp._rates}
    assert ftp.burst_rate_bps(client) == F.NETWORK_BURST_BPS  # the first burst: as set
    rig.ask(F.OP_READ_FILE, session=1, size=F.DATA_MAX, offset=239)  # a gap filled
    rig.ask(F.OP_READ_FILE, session=1, size=F.DATA_MAX, offset=478)  # the same loss
    assert ftp.burst_rate_bps(client) == F.NETWORK_BURST_BPS / 2
    download(rig, 1)  # a burst asked for after a loss: no raise
    assert ftp.burst_rate_bps(client) == F.NETWORK_BURST_BPS / 2
    download(rig, 1)  # and one without: a quarter more
    assert ftp.burst_rate_bps(client) == F.NETWORK_BURST_BPS / 2 * 1.25


def test_burst_on_a_serial_link_uses_a_third_of_its_bandwidth(tmp_path: Path) -> None:
    """57600 baud: 5760 bytes/s, a burst may take 1920 of them (GCS_FTP.cpp's delay)."""
    import fcntl

    data = os.urandom(F.DATA_MAX * 9)
    (tmp_path / "a.BIN").write_bytes(data)
    master, slave = os.openpty()
    fcntl.fcntl(master, fcntl.F_SETFL, fcntl.fcntl(master, fcntl.F_GETFL) | os.O_NONBLOCK)
    sim = Simulation(SimConfig(sensors="perfect"))
    bridge = Bridge(sim.fc, sim.clock, [f"serial:{os.ttyname(slave)}:57600"],
                    log_dir=tmp_path)
    sim.attach_bridge(bridge)
    enc = M.MAVLink(None, srcSystem=255, srcComponent=190)
    enc.robust_parsing = True
    got: list[dict] = []

    def pump(until: Any, wall_s: float) -> None:
        end = time.monotonic() + wall_s
        while time.monotonic() < end and not until():
            sim.tick()
            try:
                chunk = os.read(master, 65536)
            except BlockingIOError:
                time.sleep(0.001)
                continue
            got.extend(decode(m) for m in enc.parse_buffer(chunk) or ()
                       if m.get_type() == "FILE_TRANSFER_PROTOCOL")

    def ask(opcode: int, seq: int, data: bytes = b"") -> None:
        p = F.HEADER.pack(seq, 0, opcode, len(data), 0, 0, 0, 0) + data
        os.write(master, M.MAVLink_file_transfer_protocol_message(
            0, 1, 1, p + bytes(F.PAYLOAD_LEN - len(p))).pack(enc))

    try:
        ask(F.OP_OPEN_FILE_RO, 0, b"/APM/LOGS/a.BIN")
        pump(lambda: bool(got), 10.0)
        assert got and got[0]["opcode"] == F.OP_ACK
        got.clear()
        ask(F.OP_BURST_READ_FILE, 1)
        t0 = time.monotonic()
        pump(lambda: bool(got) and got[-1]["opcode"] == F.OP_NAK, 20.0)
        elapsed = time.monotonic() - t0
        assert b"".join(g["data"] for g in got if g["opcode"] == F.OP_ACK) == data
        wire = sum(12 + 10 + 3 + g["size"] + 2 for g in got)  # MAVLink 2 framing
        print(f"serial burst: {wire} bytes in {elapsed:.2f} s, {wire / elapsed:.0f} bytes/s")
        assert wire / elapsed < 5760 / 2, f"{wire / elapsed:.0f} bytes/s"
    finally:
        bridge.close()
        os.close(master)
        os.close(slave)


# --------------------------------------------------------------------------- param.pck


def test_param_pck_matches_the_parameter_protocol(rig: _Rig) -> None:
    store = rig.sim.fc.params
    name = ""
    for n in store.names():  # a float parameter that takes a value off its default
        d = store.definition(n)
        if not d.is_int and store.set(n, (d.default + d.max) / 2, save=False).ok \
                and store.get(n) != d.default:
            name = n
            break
    assert name
    r = rig.path(F.OP_OPEN_FILE_RO, "@PARAM/param.pck?withdefaults=1", session=0)
    size = struct.unpack("<I", r["data"])[0]
    assert any(m.get_type() == "STATUSTEXT" and "mavquad" in m.text for m in rig.other)
    data, _ = download(rig, 0)
    assert len(data) == size
    magic, num, total, entries = F.unpack_params(data)
    assert magic == F.PARAM_PCK_MAGIC_DEFAULTS and num == total == len(store)
    # the same parameters, order, types and values as PARAM_REQUEST_LIST gives
    rig.c.send(M.MAVLink_param_request_list_message(1, 1))
    values: dict[int, Any] = {}
    for _ in range(200):
        rig.sim.tick()
        for m in rig.c.receive():
            if m.get_type() == "PARAM_VALUE":
                values[m.param_index] = m
        if len(values) == len(store):
            break
    assert len(values) == len(store)
    for i, e in enumerate(entries):
        pv = values[i]
        assert e.name == pv.param_id
        assert e.ptype == (F.AP_PARAM_INT32 if pv.param_type == M.MAV_PARAM_TYPE_INT32
                           else F.AP_PARAM_FLOAT)
        assert struct.pack("<f", e.value) == struct.pack("<f", pv.param_value), e.name
        default = store.definition(e.name).default
        if e.name == name:
            assert e.default is not None and math.isclose(e.default, default, rel_tol=1e-6)
        elif e.default is not None:
            assert struct.pack("<f", e.default) != struct.pack("<f", e.value)
    # the CRC of the file is the CRC of what was downloaded
    r = rig.path(F.OP_CALC_FILE_CRC32, "@PARAM/param.pck?withdefaults=1")
    assert struct.unpack("<I", r["data"])[0] == F.ap_crc32(data)


def test_pack_format_details() -> None:
    sim = Simulation(SimConfig(sensors="perfect"))
    store = sim.fc.params
    data = F.pack_params(store)
    magic, num, total, entries = F.unpack_params(data)
    assert (magic, num, total) == (F.PARAM_PCK_MAGIC, len(store), len(store))
    assert [e.name for e in entries] == store.names()
    assert all(e.default is None for e in entries)
    # a slice: num counts it, total stays, the first name is not compressed
    part = F.pack_params(store, start=5, count=7)
    _m, num, total, entries = F.unpack_params(part)
    assert (num, total) == (7, len(store)) and [e.name for e in entries] == store.names()[5:12]
    assert part[7] & 0x0F == 0  # common_len of the first entry
    # no value crosses a 239-byte block of the file (ArduPilot's padding)
    i, last = 6, b""
    while i < len(data):
        if data[i] == 0:
            i += 1
            continue
        common, name_len = data[i + 1] & 0x0F, (data[i + 1] >> 4) + 1
        start = i + 2 + name_len
        assert start // F.DATA_MAX == (start + 3) // F.DATA_MAX, start
        last = last[:common] + data[i + 2:start]
        i = start + 4
    assert last.decode() == store.names()[-1]
    # MAVProxy's own decoder reads it the same way
    param_ftp = pytest.importorskip("MAVProxy.modules.lib.param_ftp")
    pdata = param_ftp.ftp_param_decode(data)
    assert [n.decode() for n, _v, _t in pdata.params] == store.names()


def test_pack_compresses_shared_prefixes() -> None:
    from mavquad.flightcore.params import ParamDef, ParamStore

    store = ParamStore([ParamDef("PID_Z_IMAX", 1.0, 0, 5, "", "a"),
                        ParamDef("PID_Z", 2.0, 0, 5, "", "b"),  # a prefix of the last
                        ParamDef("PID_Z_P", 3, 0, 5, "", "c", is_int=True),
                        ParamDef("ABCDEFGHIJKLMNOP", 4.0, 0, 5, "", "d"),
                        ParamDef("ABCDEFGHIJKLMNOQ", 5.0, 0, 5, "", "e")])
    store.set("PID_Z_P", 4, save=False)
    data = F.pack_params(store, with_defaults=True)
    _m, _n, _t, entries = F.unpack_params(data)
    assert [(e.name, e.value, e.ptype, e.default) for e in entries] == [
        ("PID_Z_IMAX", 1.0, 4, None), ("PID_Z", 2.0, 4, None), ("PID_Z_P", 4.0, 3, 3.0),
        ("ABCDEFGHIJKLMNOP", 4.0, 4, None), ("ABCDEFGHIJKLMNOQ", 5.0, 4, None)]
    assert len(data) < 6 + sum(2 + len(n) + 4 for n in store.names())


# --------------------------------------------------------------------------- clients


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A vehicle flown in real time in a thread of this process (mavquad.emulator), its log
    directory served, sending to three ground-station ports (MAVProxy's, MAVSDK's and
    pymavlink's)."""
    from mavquad.emulator import Emulator
    from mavquad.pytest_plugin import free_udp_ports

    tmp = tmp_path_factory.mktemp("ftp-live")
    logs = tmp / "logs"
    logs.mkdir()
    (logs / "00000001.BIN").write_bytes(LOG1)
    (logs / "00000002.BIN").write_bytes(LOG2)
    ports = free_udp_ports(3)
    emu = Emulator(SimConfig(sensors="perfect"), speedup=1.0,
                   links=[f"udpout:127.0.0.1:{p}" for p in ports])
    emu.bridge.ftp.log_dir = logs
    emu.start()
    try:
        yield emu, tmp, ports
    finally:
        emu.stop()


@pytest.mark.slow
def test_mavproxy_ftp_list_get_crc_and_param_ftp(live) -> None:
    from mavquad.pytest_plugin import LineProcess, child_env, which

    mavproxy = which("mavproxy.py")
    if mavproxy is None:
        pytest.skip("mavproxy.py not installed")
    emu, tmp, ports = live
    home = tmp / "mavproxy"
    home.mkdir()
    env = child_env()
    env["HOME"] = str(home)
    n = len(emu.sim.fc.params)
    mp = LineProcess([mavproxy, f"--master=udpin:127.0.0.1:{ports[0]}", "--no-state"],
                     cwd=home, env=env)

    def expect(line: str | None, pattern: str, timeout: float = 30.0) -> Any:
        mark = mp.send(line) if line is not None else 0
        hit = mp.wait_line(pattern, timeout, start=mark)
        assert hit is not None, f"{line!r}: no {pattern!r}\n{mp.tail(30)}"
        return hit

    def written(path: Path, data: bytes) -> bool:
        """MAVProxy prints "Wrote" before it closes the file: wait for the bytes."""
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            if path.exists() and path.read_bytes() == data:
                return True
            time.sleep(0.1)
        return False

    try:
        expect(None, r"Detected vehicle 1:1", 45.0)
        # at connect, by FTP (not the PARAM_REQUEST_LIST fallback)
        expect(None, rf"Received {n} parameters \(ftp\)", 60.0)
        expect("ftp list /APM/LOGS", rf"00000001\.BIN\t{len(LOG1)}")
        expect(None, r"Total size")
        expect("ftp get /APM/LOGS/00000001.BIN got1.bin", rf"Wrote {len(LOG1)} bytes")
        assert written(home / "got1.bin", LOG1)
        expect("ftp get /APM/LOGS/00000002.BIN got2.bin", rf"Wrote {len(LOG2)} bytes")
        assert written(home / "got2.bin", LOG2)
        expect("ftp crc /APM/LOGS/00000001.BIN", rf"crc: .*0x{F.ap_crc32(LOG1):08x}")
        expect("param ftp", rf"Received {n} parameters \(ftp\)")
        expect("ftp rm /APM/LOGS/00000001.BIN", r"Remove failed")
        assert (emu.bridge.ftp.log_dir / "00000001.BIN").read_bytes() == LOG1
    finally:
        mp.close()


@pytest.mark.slow
def test_mavsdk_ftp_list_download_and_compare(live) -> None:
    pytest.importorskip("mavsdk", minversion="4.0")
    import asyncio

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.ftp import FtpAsync
    from mavsdk.plugins.ftp import FtpError

    emu, tmp, ports = live
    local = tmp / "mavsdk"
    local.mkdir()
    (local / "same.BIN").write_bytes(LOG1)
    (local / "other.BIN").write_bytes(LOG1[:-1] + b"\0")

    async def go() -> None:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await sdk.add_any_connection(f"udpin://127.0.0.1:{ports[1]}")
        system = await sdk.first_autopilot(timeout_s=45.0)
        assert system is not None
        ftp = FtpAsync(system)
        listed = await ftp.list_directory("/APM/LOGS")
        names = {e.name: e.size_bytes for e in listed.entries}
        assert names.get("00000001.BIN") in (len(LOG1), 0), names
        assert "00000002.BIN" in names
        for burst in (True, False):
            out = local / ("burst" if burst else "plain")
            out.mkdir()  # MAVSDK's burst download does not create it
            async for _result, _progress in ftp.download("/APM/LOGS/00000001.BIN", str(out),
                                                        burst):
                pass
            assert (out / "00000001.BIN").read_bytes() == LOG1
        assert await ftp.are_files_identical(str(local / "same.BIN"), "/APM/LOGS/00000001.BIN")
        assert not await ftp.are_files_identical(str(local / "other.BIN"),
                                                 "/APM/LOGS/00000001.BIN")
        pck = local / "pck"
        pck.mkdir()
        async for _r, _p in ftp.download("@PARAM/param.pck", str(pck), True):
            pass
        _m, num, total, _e = F.unpack_params((pck / "param.pck").read_bytes())
        assert num == total == len(emu.sim.fc.params)
        with pytest.raises(FtpError):
            await ftp.remove_file("/APM/LOGS/00000001.BIN")
        with pytest.raises(FtpError):
            await ftp.list_directory("/APM/LOGS/../..")

    asyncio.run(asyncio.wait_for(go(), 120.0))


@pytest.mark.slow
def test_pymavlink_mavftp_list_get_crc_and_getparams(live) -> None:
    from pymavlink import mavutil
    from pymavlink.mavftp import MAVFTP, MAVFTPSettings

    emu, tmp, ports = live
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports[2]}", source_system=255,
                                   source_component=191, dialect="ardupilotmega")
    try:
        assert c.wait_heartbeat(timeout=30) is not None
        # its defaults, but 1.2 s instead of 3.7 s of silence to end a reply-less operation
        settings = MAVFTPSettings([
            ("debug", int, 0), ("pkt_loss_tx", int, 0), ("pkt_loss_rx", int, 0),
            ("max_backlog", int, 5), ("burst_read_size", int, 80), ("write_size", int, 80),
            ("write_qsize", int, 5), ("idle_detection_time", float, 1.2),
            ("read_retry_time", float, 1.0), ("retry_time", float, 0.5)])
        ftp = MAVFTP(c, 1, 1, settings)
        r = ftp.cmd_list(["/APM/LOGS"])
        assert r.error_code == 0
        assert [(e.name, e.size_b) for e in r.directory_listing] == [
            ("00000001.BIN", len(LOG1)), ("00000002.BIN", len(LOG2))]
        ftp.cmd_get(["/APM/LOGS/00000002.BIN", str(tmp / "pm2.bin")])
        assert ftp.process_ftp_reply("OpenFileRO", timeout=20).error_code == 0
        assert (tmp / "pm2.bin").read_bytes() == LOG2
        assert ftp.read("/APM/LOGS/00000001.BIN", len(LOG1)) == LOG1
        assert ftp.cmd_crc(["/APM/LOGS/00000001.BIN"]).error_code == 0
        ftp.cmd_getparams([str(tmp / "pm.parm"), str(tmp / "pm_defaults.parm")])
        assert ftp.process_ftp_reply("OpenFileRO", timeout=20).error_code == 0
        store = emu.sim.fc.params
        got = dict(line.split(",") for line in (tmp / "pm.parm").read_text().splitlines()
                   if line and not line.startswith("#"))
        assert set(got) == set(store.names())
        r = ftp.cmd_rm(["/APM/LOGS/00000001.BIN"])
        assert (r.error_code, r.system_error) == (F.ERR_FAIL_ERRNO, errno.EROFS)
    finally:
        c.close()
