"""Other transports and the tlog: a serial link over a pty pair, a TCP client, and a tlog
that pymavlink reads back."""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from mavquad.pytest_plugin import REPO, M, VehicleProcess, command, wait_for


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _read_messages(fd: int, parser, seconds: float) -> list:
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.1)
        if not r:
            continue
        try:
            data = os.read(fd, 4096)
        except OSError:
            break
        out += parser.parse_buffer(data) or []
    return out


def test_serial_tcp_and_tlog(tmp_path):
    master, slave = os.openpty()
    tlog = tmp_path / "flight.tlog"
    tcp_port = _free_tcp_port()
    try:
        dev = os.ttyname(slave)
        with VehicleProcess("--serial", f"{dev}:115200", "--tcp", f"127.0.0.1:{tcp_port}",
                     "--tlog", str(tlog), speedup="1") as v:
            udp = v.connect()
            # serial: telemetry arrives and a command is answered on the same line
            parser = mav2.MAVLink(None, 255, 190)
            parser.robust_parsing = True
            msgs = _read_messages(master, parser, 2.5)
            types = {m.get_type() for m in msgs}
            assert "HEARTBEAT" in types and "ATTITUDE" in types, (types, v.log_text())
            enc = mav2.MAVLink(None, 255, 190)
            os.write(master, mav2.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0,
                                                               0, 0).pack(enc))
            os.write(master, b"\x00garbage\xfe\xfd" * 20)
            msgs = _read_messages(master, parser, 1.5)
            acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
            assert acks and acks[0].result == M.MAV_RESULT_UNSUPPORTED
            assert any(m.get_type() == "ATTITUDE" for m in msgs)
            # the UDP client did not get the serial client's answer
            assert wait_for(udp, "COMMAND_ACK", 0.5) is None

            # TCP client
            tcp = mavutil.mavlink_connection(f"tcp:127.0.0.1:{tcp_port}", source_system=254,
                                             dialect="ardupilotmega")
            v.clients.append(tcp)
            assert tcp.wait_heartbeat(timeout=5) is not None
            tcp.target_system, tcp.target_component = 1, 1
            ack = command(tcp, 31999)
            assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
            assert ack.target_system == 254
            time.sleep(0.3)
    finally:
        os.close(master)
        os.close(slave)

    # the tlog: everything sent and received, readable by pymavlink, sim-time stamps
    assert tlog.exists() and tlog.stat().st_size > 1000
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    seen: dict[str, int] = {}
    stamps = []
    vehicle_heartbeats = 0
    while True:
        m = log.recv_match()
        if m is None:
            break
        seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            vehicle_heartbeats += 1
        stamps.append(m._timestamp)
    assert seen.get("HEARTBEAT", 0) >= 3
    assert seen.get("COMMAND_LONG", 0) >= 2  # received ones are recorded too
    assert seen.get("COMMAND_ACK", 0) >= 2
    assert stamps == sorted(stamps)
    assert stamps[0] > 1.6e9  # UNIX seconds
    assert 2.0 < stamps[-1] - stamps[0] < 60.0
    # each message once, whatever the number of links (here four: udp in/out, serial, tcp)
    span = stamps[-1] - stamps[0]
    assert 2 <= vehicle_heartbeats <= span + 2  # 1 Hz, not 1 Hz per link

    # and `mavquad plot` draws it
    png = tmp_path / "flight.png"
    r = subprocess.run([sys.executable, "-m", "mavquad.cli", "plot", str(tlog), "--out", str(png)],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
