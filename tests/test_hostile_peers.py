"""Hostile peers over real UDP against the emulator process: a COMMAND_LONG flood,
forged one-packet peers from many source ports, per-peer stream rates, binding."""

from __future__ import annotations

import json
import socket
import threading
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.mavlink_bridge import links
from mavquad.mavlink_bridge.links import open_link
from mavquad.pytest_plugin import M, VehicleProcess, wait_for


def _client(v: VehicleProcess, sysid: int, timeout: float = 90.0) -> Any:
    return v.connect(source_system=sysid, timeout=timeout)


def _count(c: Any, kind: str, seconds: float) -> list[int]:
    """Messages of ``kind`` received in each wall second."""
    per_s: list[int] = []
    n = 0
    t0 = time.monotonic()
    mark = t0 + 1.0
    while time.monotonic() - t0 < seconds:
        if c.recv_match(type=kind, blocking=True, timeout=0.1) is not None:
            n += 1
        if time.monotonic() >= mark:
            per_s.append(n)
            n = 0
            mark += 1.0
    return per_s


def _summary(v: VehicleProcess) -> dict[str, Any]:
    assert v.proc is not None
    v.proc.terminate()
    out, _ = v.proc.communicate(timeout=60)
    lines = out.decode().strip().splitlines()
    assert lines, f"no summary (exit {v.proc.returncode}):\n{v.log_text()[-3000:]}"
    return json.loads(lines[-1])


@pytest.mark.quiet
def test_command_long_flood_keeps_telemetry_and_clock() -> None:
    with VehicleProcess() as v:
        watcher = v.listen(timeout=90)
        mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
        pkts = [mav.command_long_encode(1, 1, 31999, 0, float(i), 0, 0, 0, 0, 0, 0).pack(mav)
                for i in range(500)]
        stop = threading.Event()

        def flood() -> None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            t0 = time.perf_counter()
            k = 0
            while not stop.is_set():
                due = int((time.perf_counter() - t0) * 3000)  # 3,000 per second
                while k < due:
                    s.sendto(pkts[k % len(pkts)], ("127.0.0.1", v.listen_port))
                    k += 1
                time.sleep(0.002)
            s.close()

        th = threading.Thread(target=flood, daemon=True)
        th.start()
        try:
            per_s = _count(watcher, "ATTITUDE", 6.0)
        finally:
            stop.set()
            th.join(timeout=5)
        summary = _summary(v)
        log = v.log_text()
    assert min(per_s) >= 2, per_s  # 10 Hz by default: never a silent second
    # the loop is not starved: simulated time keeps up with most of the wall time (how
    # closely, and the resyncs, depend on the machine: `mavquad bench` measures them)
    pacing = summary["pacing"]
    assert pacing["sim_s"] >= 0.5 * pacing["wall_s"], pacing
    # every unsupported command is not a line of its own
    assert log.count("result 3") < 20


def test_forged_peers_and_per_peer_rates() -> None:
    with VehicleProcess("--listen", "udpin:0.0.0.0:38417") as v:
        a = _client(v, 250)
        b = _client(v, 251)
        time.sleep(1.0)
        # 60 one-packet "peers" whose source ports nobody listens on
        mav = mavlink.MAVLink(None, srcSystem=252, srcComponent=190)
        hb = mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
        for _ in range(60):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(hb, ("127.0.0.1", v.listen_port))
        # a asks for ATTITUDE at 40 Hz; b keeps the default 10 Hz
        a.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                M.MAVLINK_MSG_ID_ATTITUDE, 25000, 0, 0, 0, 0, 0)
        assert wait_for(a, "COMMAND_ACK", 5.0,
                        lambda m: m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL) is not None
        time.sleep(1.0)
        rates: dict[str, list[int]] = {}

        def count(name: str, c: Any) -> None:
            rates[name] = _count(c, "ATTITUDE", 4.0)
        threads = [threading.Thread(target=count, args=(n, c)) for n, c in (("a", a), ("b", b))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        summary = _summary(v)
        log = v.log_text()
    ra, rb = sum(rates["a"]) / 4.0, sum(rates["b"]) / 4.0
    assert min(rates["a"]) > 0 and min(rates["b"]) > 0, rates  # nobody pushed off
    assert rb < 16.0, rates
    assert ra > 1.8 * rb, rates
    # the forged ones never became peers: the --out target, a, b (and nothing on the
    # second listen link)
    assert summary["mavlink"]["peers"] <= 3, summary["mavlink"]
    assert "listens on every network interface" in log


def test_udpout_binds_the_route_address_and_silent_remote_peers_time_out() -> None:
    link = open_link("udpout:127.0.0.1:38419")
    try:
        assert link.sock.getsockname()[0] == "127.0.0.1"  # type: ignore[attr-defined]
        remote = ("192.0.2.7", 14550)  # TEST-NET-1: never answers
        assert link.heard(remote) is True
        assert remote not in link.peers  # pending until it proves itself
        link.confirm(remote)
        assert remote in link.peers
        link.maintain(time.monotonic() + links.PEER_TIMEOUT_S + 1.0)
        assert remote not in link.peers
        assert ("127.0.0.1", 38419) in link.peers  # the configured target stays
    finally:
        link.close()


def test_a_remote_ground_station_that_keeps_talking_becomes_a_peer() -> None:
    """An unsigned address off this machine: one packet gets answers only; a heartbeat
    kept up for a second makes it a peer (it gets the streams); addresses elsewhere never
    push a local script off the link. (The link's bookkeeping alone: no traffic leaves
    loopback.)"""
    link = open_link("udpin:127.0.0.1:0")
    try:
        local = ("127.0.0.1", 40001)
        link.heard(local, now=0.0)
        link.confirm(local)
        remote = ("192.0.2.7", 14550)  # TEST-NET-1: never reached, only named
        link.heard(remote, now=0.0)
        assert remote not in link.peers  # a single packet: pending
        link.heard(remote, now=0.5)
        assert remote not in link.peers  # two packets in half a second: still pending
        link.heard(remote, now=1.0)
        assert remote in link.peers  # three over a second: a ground station
        for i in range(20):  # many remote talkers: the local script stays
            addr = ("192.0.2.8", 20000 + i)
            for t in (0.0, 0.6, 1.2):
                link.heard(addr, now=t)
        assert local in link.peers and len(link.peers) <= links.MAX_PEERS
    finally:
        link.close()
