"""MAVLink figures for ``mavquad bench``, measured against a real emulator process over
loopback UDP with pymavlink clients (real time, 400 Hz):

- ``first_heartbeat_s``: process start → first HEARTBEAT received;
- ``command_ack_ms``: COMMAND_LONG → COMMAND_ACK round trips (p50/p99/max);
- ``param_download_s``: PARAM_REQUEST_LIST → every PARAM_VALUE received;
- ``flood``: a second process sends valid and invalid packets at a fixed rate (default
  20,000/s for 30 s: a third each of GCS heartbeats, packets with a broken CRC, and random
  bytes); meanwhile the ATTITUDE stream is counted per second, and the emulator's resident
  memory read at the flood's start and end; its own pacing figures (lateness p50/p99/max,
  missed deadlines) come from its exit summary;
- ``command_flood``: COMMAND_LONG floods of 2,500 and 10,000/s (:func:`command_flood_figures`).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rss_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return -1


def _flood(port: int, rate_hz: float, seconds: float, go: Any) -> None:
    """Send ``rate_hz`` packets per second to 127.0.0.1:port for ``seconds`` once ``go`` is
    set (a process of its own, started before the emulator so that its own start-up
    does not land in the emulator's pacing figures)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    good = mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                0).pack(mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    rng = random.Random(1)
    packets = [good, bytes(bad_crc)] + [bytes(rng.getrandbits(8) for _ in range(24))
                                        for _ in range(16)]
    seq: list[bytes] = []
    for i in range(48):
        seq += [packets[0], packets[1], packets[2 + i % 16]]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dest = ("127.0.0.1", port)
    go.wait()
    batch = max(1, int(rate_hz / 1000))  # one batch per millisecond
    t0 = time.perf_counter()
    k = n = 0
    end = t0 + seconds
    while True:
        now = time.perf_counter()
        if now >= end:
            break
        due = int((now - t0) * rate_hz)
        while n < due:
            for _ in range(batch):
                try:
                    sock.sendto(seq[k % len(seq)], dest)
                except OSError:
                    pass
                k += 1
                n += 1
        time.sleep(0.0005)
    sock.close()


def mavlink_figures(flood_seconds: float = 30.0, flood_rate_hz: float = 20000.0,
                    ack_samples: int = 300) -> dict[str, Any]:
    from pymavlink import mavutil

    listen, out = _free_port(), _free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{out}", source_system=255,
                                     source_component=190)
    duration = flood_seconds + 8.0  # the flood is most of the run the pacing covers
    env = dict(os.environ)
    ctx = mp.get_context("spawn")
    go = ctx.Event()
    sender = ctx.Process(target=_flood, args=(listen, flood_rate_hz, flood_seconds, go))
    sender.start()
    time.sleep(1.5)  # let it import pymavlink before the emulator starts
    t_start = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "mavquad.cli", "run", "--speedup", "1", "--duration", str(duration),
         "--listen", f"udpin:127.0.0.1:{listen}", "--out", f"udpout:127.0.0.1:{out}",
         "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    out_figures: dict[str, Any] = {}
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10.0)
        out_figures["first_heartbeat_s"] = round(time.perf_counter() - t_start, 3) if hb else None

        script = mavutil.mavlink_connection(f"udpout:127.0.0.1:{listen}", source_system=255,
                                            source_component=0)
        # command round trips (an unknown command: answered UNSUPPORTED, executes nothing)
        lat = []
        for i in range(ack_samples):
            t = time.perf_counter()
            script.mav.command_long_send(1, 1, 31999, 0, float(i), 0, 0, 0, 0, 0, 0)
            while True:
                ack = script.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
                if ack is None or ack.command == 31999:
                    break
            if ack is not None:
                lat.append((time.perf_counter() - t) * 1e3)
        lat.sort()
        if lat:
            out_figures["command_ack_ms"] = {
                "samples": len(lat), "p50": round(lat[len(lat) // 2], 2),
                "p99": round(lat[min(len(lat) - 1, int(0.99 * len(lat)))], 2),
                "max": round(lat[-1], 2)}
        # full parameter download
        t = time.perf_counter()
        script.mav.param_request_list_send(1, 1)
        seen: set[int] = set()
        count = None
        while time.perf_counter() - t < 10.0:
            pv = script.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
            if pv is None:
                break
            count = pv.param_count
            seen.add(pv.param_index)
            if len(seen) == count:
                break
        out_figures["param_download_s"] = round(time.perf_counter() - t, 4)
        out_figures["param_count"] = count
        out_figures["params_received"] = len(seen)

        # flood
        rss0 = _rss_kib(proc.pid)
        go.set()
        per_second: list[int] = []
        t0 = time.perf_counter()
        n = 0
        next_mark = t0 + 1.0
        while time.perf_counter() - t0 < flood_seconds:
            m = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
            if m is not None:
                n += 1
            if time.perf_counter() >= next_mark:
                per_second.append(n)
                n = 0
                next_mark += 1.0
        sender.join(timeout=10)
        rss1 = _rss_kib(proc.pid)
        out_figures["flood"] = {
            "rate_hz": flood_rate_hz, "seconds": flood_seconds,
            "attitude_per_s_min": min(per_second) if per_second else 0,
            "attitude_per_s_mean": round(sum(per_second) / max(1, len(per_second)), 1),
            "rss_start_kib": rss0, "rss_end_kib": rss1}
        stdout, _ = proc.communicate(timeout=duration + 30)
        summary = json.loads(stdout.strip().splitlines()[-1])
        out_figures["emulator_pacing_whole_run"] = summary.get("pacing")
    finally:
        go.set()
        if sender.is_alive():
            sender.join(timeout=flood_seconds + 10)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        gcs.close()
    out_figures["command_flood"] = command_flood_figures(seconds=min(10.0, flood_seconds))
    return out_figures


def _command_flood(port: int, rate_hz: float, seconds: float, go: Any) -> None:
    """Send ``rate_hz`` COMMAND_LONGs (an unsupported command, each with other
    parameters, so none is a duplicate) per second to 127.0.0.1:port for ``seconds``."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    packets = [mav.command_long_encode(1, 1, 31999, 0, float(i), 0, 0, 0, 0, 0, 0).pack(mav)
               for i in range(1000)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dest = ("127.0.0.1", port)
    go.wait()
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < seconds:
        due = int((time.perf_counter() - t0) * rate_hz)
        while n < due:
            try:
                sock.sendto(packets[n % len(packets)], dest)
            except OSError:
                pass
            n += 1
        time.sleep(0.0005)
    sock.close()


def command_flood_figures(rates_hz: tuple[float, ...] = (2500.0, 10000.0),
                          seconds: float = 10.0) -> dict[str, Any]:
    """A COMMAND_LONG flood: for each rate, an emulator (real time, 400 Hz)
    is flooded for ``seconds`` while a ground station on its --out port counts ATTITUDE
    per wall second (10 Hz by default); the emulator's pacing (lateness, resyncs) and
    simulated vs wall time come from its exit summary."""
    from pymavlink import mavutil

    out_figures: dict[str, Any] = {}
    env = dict(os.environ)
    ctx = mp.get_context("spawn")
    for rate in rates_hz:
        listen, out = _free_port(), _free_port()
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{out}", source_system=255,
                                         source_component=190)
        go = ctx.Event()
        sender = ctx.Process(target=_command_flood, args=(listen, rate, seconds, go))
        sender.start()
        proc = subprocess.Popen(
            [sys.executable, "-m", "mavquad.cli", "run", "--speedup", "1", "--listen",
             f"udpin:127.0.0.1:{listen}", "--out", f"udpout:127.0.0.1:{out}", "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
        try:
            if gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=60.0) is None:
                out_figures[str(int(rate))] = {"error": "no heartbeat"}
                continue
            go.set()
            per_second: list[int] = []
            n = 0
            t0 = time.perf_counter()
            mark = t0 + 1.0
            while time.perf_counter() - t0 < seconds:
                if gcs.recv_match(type="ATTITUDE", blocking=True, timeout=0.2) is not None:
                    n += 1
                if time.perf_counter() >= mark:
                    per_second.append(n)
                    n = 0
                    mark += 1.0
            sender.join(timeout=10)
            proc.terminate()
            stdout, _ = proc.communicate(timeout=60)
            summary = json.loads(stdout.strip().splitlines()[-1])
            pacing = summary.get("pacing", {})
            out_figures[str(int(rate))] = {
                "seconds": seconds,
                "attitude_per_s_min": min(per_second) if per_second else 0,
                "attitude_per_s_mean": round(sum(per_second) / max(1, len(per_second)), 1),
                "sim_over_wall": round(summary["sim_s"] / max(summary["wall_s"], 1e-9), 3),
                "lateness_p99_ms": round(pacing.get("lateness_p99_us", 0.0) / 1e3, 2),
                "lateness_max_ms": round(pacing.get("lateness_max_us", 0.0) / 1e3, 2),
                "resyncs": pacing.get("resyncs"),
                "input_deferred_ticks": summary.get("mavlink", {}).get("input_deferred_ticks"),
            }
        finally:
            go.set()
            if sender.is_alive():
                sender.join(timeout=seconds + 10)
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            gcs.close()
    return out_figures


def fuzz_figures(inputs: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """The fuzz rate: ``inputs`` random and mutated packets of every message type the
    bridge handles (tools/fuzz_mavlink.py) sent over loopback UDP to an in-process
    vehicle ticked in lockstep, 50 per tick. ``inputs_per_s`` counts sending, parsing,
    handling and the flight loop's ticks (building the inputs excluded)."""
    from mavquad.fuzz_mavlink import free_udp_port, run_fuzz
    from mavquad.mavlink_bridge.bridge import Bridge
    from mavquad.simulation import SimConfig, Simulation

    sim = Simulation(SimConfig(sensors="perfect"))
    port = free_udp_port()
    sim.attach_bridge(Bridge(sim.fc, sim.clock, [f"udpin:127.0.0.1:{port}"]))
    try:
        r = run_fuzz(sim, port, inputs, seed=seed)
    finally:
        sim.bridge.close()
    return {"inputs": r.inputs, "inputs_per_s": round(r.rate_per_s),
            "parsed_messages": r.rx_messages, "slowest_tick_ms": round(r.max_tick_s * 1e3, 2),
            "handler_errors": sum(r.handler_errors.values())}


if __name__ == "__main__":
    print(json.dumps(command_flood_figures(), indent=1))
