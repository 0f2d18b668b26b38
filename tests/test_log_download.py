"""The log protocol (mavlink_bridge/logs.py) over real UDP: LOG_REQUEST_LIST → LOG_ENTRY,
LOG_REQUEST_DATA → LOG_DATA, LOG_ERASE, answered as ArduPilot answers them
(AP_Logger_MAVLinkLogTransfer.cpp): a pymavlink client against an in-process emulator,
then MAVProxy's ``log list``/``log download`` and MAVSDK's LogFiles plugin against an
emulator process (slow). Every download must equal the file on disk and read back with
DFReader."""

from __future__ import annotations

import asyncio
import contextlib
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import DFReader, mavutil

from mavquad.emulator import Emulator
from mavquad.pytest_plugin import EmulatorProcess, LineProcess, child_env, free_udp_port, which
from mavquad.simulation import SimConfig, Simulation

M = mavutil.mavlink


def make_logs(d: Path, flights: int = 2) -> list[Path]:
    """``flights`` short armed runs (lockstep) → logs 1..flights in ``d``."""
    sim = Simulation(SimConfig(log_dir=d, sensors="perfect", battery="ideal"))
    sim.run_for(0.3)
    for _ in range(flights):
        assert sim.fc.arm(force=True).ok
        sim.run_for(1.5)
        assert sim.fc.disarm(force=True).ok
        sim.run_for(0.2)
    sim.close()
    files = sorted(d.glob("*.BIN"))
    assert len(files) == flights
    return files


def dfreader_types(path: Path) -> set[str]:
    r = DFReader.DFReader_binary(str(path))
    out = set()
    while (m := r.recv_msg()) is not None:
        out.add(m.get_type())
    return out


class Client:
    """A pymavlink script on the emulator's udpin link."""

    def __init__(self, port: int) -> None:
        self.c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                            source_component=190, dialect="ardupilotmega")
        self.c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert self.c.wait_heartbeat(timeout=30), "no heartbeat"

    def recv(self, types: list[str], timeout: float) -> Any:
        return self.c.recv_match(type=types, blocking=True, timeout=timeout)

    def drain(self) -> None:
        while self.c.recv_match(blocking=False) is not None:
            pass

    def list_logs(self, timeout: float = 10.0) -> list[Any]:
        self.drain()
        self.c.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        out: list[Any] = []
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv(["LOG_ENTRY"], 1.0)
            if m is None:
                continue
            out.append(m)
            if m.id == m.last_log_num:
                return out
        raise AssertionError(f"listing incomplete: {out}")

    def download(self, log_id: int, ofs: int = 0, count: int = 0xFFFFFFFF,
                 timeout: float = 60.0) -> bytes:
        """ArduPilot's single-request download: until a chunk shorter than 90 bytes."""
        self.drain()
        self.c.mav.log_request_data_send(1, 1, log_id, ofs, count)
        data = bytearray()
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv(["LOG_DATA"], 2.0)
            if m is None:
                # a lost datagram: ask again from where we are (as MAVProxy does)
                self.c.mav.log_request_data_send(1, 1, log_id, ofs + len(data), 0xFFFFFFFF)
                continue
            assert m.id == log_id
            if m.ofs != ofs + len(data):
                continue
            data += bytes(m.data[: m.count])
            if m.count < 90:
                return bytes(data)
        raise AssertionError(f"download of log {log_id} incomplete ({len(data)} bytes)")


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    files = make_logs(d)
    port = free_udp_port()
    emu = Emulator(SimConfig(log_dir=d, sensors="perfect", battery="ideal"), speedup=1.0,
                   links=[f"udpin:127.0.0.1:{port}"])
    emu.start()
    client = Client(port)
    try:
        yield emu, client, d, files
    finally:
        client.c.close()
        emu.stop()


def test_list_and_download_equal_the_files(vehicle) -> None:
    _emu, client, _d, files = vehicle
    entries = client.list_logs()
    assert [e.id for e in entries] == [1, 2]
    assert all(e.num_logs == 2 and e.last_log_num == 2 for e in entries)
    assert [e.size for e in entries] == [f.stat().st_size for f in files]
    assert all(abs(e.time_utc - time.time()) < 3600 for e in entries)
    for e, f in zip(entries, files, strict=True):
        got = client.download(e.id)
        assert got == f.read_bytes()
        out = f.parent.parent / f"downloaded{e.id}.bin"
        out.write_bytes(got)
        assert {"ATT", "PARM", "ARM", "IMU"} <= dfreader_types(out)


def test_partial_requests_and_the_end(vehicle) -> None:
    """QGroundControl asks bin by bin: ofs/count are honoured; at or after the end of
    the file the answer is one LOG_DATA with count 0."""
    _emu, client, _d, files = vehicle
    raw = files[0].read_bytes()
    client.drain()
    client.c.mav.log_request_data_send(1, 1, 1, 1000, 450)
    got = bytearray()
    while len(got) < 450:
        m = client.recv(["LOG_DATA"], 5.0)
        assert m is not None, "no LOG_DATA"
        got += bytes(m.data[: m.count])
    assert bytes(got) == raw[1000:1450]
    assert client.download(1, ofs=len(raw) + 10) == b""


def test_bad_log_id_gets_no_answer_as_ardupilot(vehicle) -> None:
    """ArduPilot: 'request for an invalid log; cancel any current download': no reply."""
    _emu, client, _d, files = vehicle
    for bad in (0, 3, 500):
        client.drain()
        client.c.mav.log_request_data_send(1, 1, bad, 0, 0xFFFFFFFF)
        assert client.recv(["LOG_DATA"], 1.0) is None
    assert client.download(2) == files[1].read_bytes()  # still serving


def test_refused_while_armed(vehicle) -> None:
    emu, client, _d, _files = vehicle
    assert emu.call(lambda s: s.fc.arm(force=True)).ok
    try:
        client.drain()
        client.c.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        m = client.recv(["STATUSTEXT", "LOG_ENTRY"], 5.0)
        while m is not None and m.get_type() == "STATUSTEXT" and "log" not in m.text:
            m = client.recv(["STATUSTEXT", "LOG_ENTRY"], 5.0)
        assert m is not None and m.get_type() == "STATUSTEXT", m
        assert m.text == "Disarm for log download" and m.severity == M.MAV_SEVERITY_ERROR
        assert client.recv(["LOG_ENTRY"], 1.0) is None
    finally:
        assert emu.call(lambda s: s.fc.disarm(force=True)).ok
    # the armed time is log 3
    assert emu.wait_until(lambda s: s.onboard_log.log_num == 0, 10.0)
    assert [e.id for e in client.list_logs()] == [1, 2, 3]


def test_erase(vehicle) -> None:
    _emu, client, d, _files = vehicle
    client.c.mav.log_erase_send(1, 1)
    deadline = time.monotonic() + 10.0
    # the BINs go first, then LASTLOG.TXT: wait for both
    while (list(d.glob("*.BIN")) or (d / "LASTLOG.TXT").exists()) \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not list(d.glob("*.BIN")) and not (d / "LASTLOG.TXT").exists()
    (e,) = client.list_logs()
    assert (e.id, e.num_logs, e.last_log_num, e.size) == (0, 0, 0, 0)


def test_the_log_being_written_is_closed_for_download(tmp_path) -> None:
    """LOG_DISARMED 1 (a log from boot): downloading it closes it first (AP_Logger_File
    stops logging to read), so the download is the whole file; no new log starts while
    the ground station is at it (AP_Logger::in_log_download)."""
    port = free_udp_port()
    cfg = SimConfig(log_dir=tmp_path, sensors="perfect", battery="ideal",
                    param_overrides=(("LOG_DISARMED", 1),))
    with Emulator(cfg, links=[f"udpin:127.0.0.1:{port}"]) as emu:
        client = Client(port)
        try:
            assert emu.wait_until(lambda s: s.onboard_log.log_num == 1, 10.0)
            (e,) = client.list_logs()
            got = client.download(e.id)
            assert emu.call(lambda s: s.onboard_log.log_num) == 0
            assert got == (tmp_path / "00000001.BIN").read_bytes()
            assert {"ATT", "PARM"} <= dfreader_types(tmp_path / "00000001.BIN")
            assert [x.id for x in client.list_logs()] == [1]
        finally:
            client.c.close()


def test_a_vehicle_without_onboard_log_lists_none() -> None:
    port = free_udp_port()
    with Emulator(SimConfig(sensors="perfect"), links=[f"udpin:127.0.0.1:{port}"]):
        client = Client(port)
        try:
            (e,) = client.list_logs()
            assert (e.id, e.num_logs, e.last_log_num) == (0, 0, 0)
        finally:
            client.c.close()


# --------------------------------------------------------------------------- interop

MAVPROXY = which("mavproxy.py")


@pytest.mark.slow
def test_mavproxy_log_list_and_download(tmp_path) -> None:
    if MAVPROXY is None:
        pytest.skip("mavproxy.py not installed")
    logs = tmp_path / "logs"
    files = make_logs(logs)
    home = tmp_path / "mp"
    home.mkdir()
    env = child_env()
    env["HOME"] = str(home)
    with EmulatorProcess("--log-dir", str(logs), speedup=1) as emu:
        mp = LineProcess([MAVPROXY, f"--master=udpin:127.0.0.1:{emu.out_port}",
                          "--no-state"], cwd=home, env=env)
        try:
            assert mp.wait_line(r"Detected vehicle|online system 1", 60.0), mp.tail()
            mark = mp.send("log list")
            for i, f in enumerate(files, start=1):
                hit = mp.wait_line(rf"Log {i}\s+numLogs 2 lastLog 2 size (\d+)", 30.0, mark)
                assert hit is not None, mp.tail() + emu.log_tail()
                assert int(hit[0].group(1)) == f.stat().st_size
            mark = mp.send("log download 2 got2.bin")
            done = mp.wait_line(r"Finished downloading got2.bin \((\d+) bytes", 60.0, mark)
            assert done is not None, mp.tail() + emu.log_tail()
        finally:
            mp.close()
    got = home / "got2.bin"
    assert got.read_bytes() == files[1].read_bytes()
    assert {"ATT", "PARM", "GPS"} <= dfreader_types(got)


@pytest.mark.slow
def test_mavsdk_log_files(tmp_path) -> None:
    pytest.importorskip("mavsdk", minversion="4.0")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync
    from mavsdk.plugins.log_files import LogFilesResult

    logs = tmp_path / "logs"
    files = make_logs(logs)
    out = tmp_path / "mavsdk1.bin"

    async def go(port: int) -> list[Any]:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        plugin = None
        try:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=45.0)
            assert system is not None, "MAVSDK found no autopilot"
            plugin = LogFilesAsync(system)
            entries = await plugin.get_entries()
            last = None
            async for result, _progress in plugin.download_log_file(entries[0], str(out)):
                last = result
            assert last == LogFilesResult.SUCCESS
            return entries
        finally:
            if plugin is not None:
                with contextlib.suppress(Exception):
                    plugin.destroy()
            with contextlib.suppress(Exception):
                sdk.destroy()

    with EmulatorProcess("--log-dir", str(logs), speedup=1) as emu:
        loop = asyncio.new_event_loop()
        try:
            entries = loop.run_until_complete(asyncio.wait_for(go(emu.out_port), 120.0))
        except BaseException:
            print(emu.log_tail())
            raise
        finally:
            loop.close()
    assert [e.size_bytes for e in entries] == [f.stat().st_size for f in files]
    assert out.read_bytes() == files[0].read_bytes()
    assert {"ATT", "PARM", "GPS"} <= dfreader_types(out)


def test_mavftp_serves_the_same_logs_as_apm_logs(tmp_path) -> None:
    """The onboard logs a vehicle writes are what MAVFTP lists under /APM/LOGS (the
    Simulation hands its log directory to the bridge's FTP server)."""
    from mavquad.mavlink_bridge import ftp as F

    files = make_logs(tmp_path, flights=1)
    port = free_udp_port()
    emu = Emulator(SimConfig(log_dir=tmp_path, sensors="perfect", battery="ideal"),
                   speedup=1.0, links=[f"udpin:127.0.0.1:{port}"])
    emu.start()
    client = Client(port)
    try:
        _list_apm_logs(client, files, F)
    finally:
        client.c.close()
        emu.stop()


def _list_apm_logs(client: Client, files: list[Path], F: Any) -> None:
    client.drain()
    payload = F.HEADER.pack(1, 0, F.OP_LIST_DIRECTORY, len(b"/APM/LOGS"), 0, 0, 0, 0)
    payload += b"/APM/LOGS"
    payload += bytes(F.PAYLOAD_LEN - len(payload))
    client.c.mav.file_transfer_protocol_send(0, 1, 1, payload)
    reply = client.recv(["FILE_TRANSFER_PROTOCOL"], 10.0)
    assert reply is not None, "no FTP reply"
    p = bytes(bytearray(reply.payload))
    _seq, _session, opcode, size, *_ = F.HEADER.unpack_from(p)
    assert opcode != F.OP_NAK, p[12:12 + size]
    listed = {(kind, name, n) for kind, name, n in F.decode_listing(p[12:12 + size])}
    for f in files:
        assert ("F", f.name, f.stat().st_size) in listed, listed
