"""Several vehicles in one run (``mavquad run --count N``, tools/swarm.py): the port plan,
homes and per-vehicle files; routing by target system on a shared link (one pymavlink
client flies three vehicles, the ground-station way); each vehicle alone on its own
ports (three MAVSDK clients); lockstep with worker processes.

What "no message reaches the wrong vehicle" means here: a command to system 2 is
ACKed by 2 only (the client records the source of every COMMAND_ACK), and 1 and 3 do not
act on it (they stay disarmed and on the ground while 2 climbs)."""

from __future__ import annotations

import contextlib
import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from mavquad.pytest_plugin import REPO, EmulatorProcess, M, child_env, free_port_base, wait_for
from mavquad.swarm import (
    PORT_STEP,
    SwarmError,
    grid_homes,
    port_plan,
    read_homes,
    vehicle_path,
)

COUNT = 3


def shared_port_base(base: int) -> int:
    """A free pair of ports (out, listen) for the link the swarm shares, outside the plan
    that starts at ``base`` (two random picks may otherwise meet)."""
    while True:
        shared = free_port_base(1)
        if not base - 2 < shared <= base + COUNT * PORT_STEP:
            return shared


# --------------------------------------------------------------------------- the plan


def test_port_plan_steps_by_ten_and_avoids_the_defaults() -> None:
    plan = port_plan(50, 1, 14600, 10, ["udpout:127.0.0.1:14550", "udpin:127.0.0.1:14560"])
    ports = [p for v in plan for p in (v.out_port, v.listen_port)]
    assert len(set(ports)) == len(ports) == 100
    assert not {14540, 14550, 14560} & set(ports)
    assert (plan[1].sysid, plan[1].out_port, plan[1].listen_port) == (2, 14610, 14611)


@pytest.mark.parametrize(("base", "step", "shared", "clash"), [
    (14540, 10, [], "14540 overlaps a single vehicle's default port"),
    (14520, 10, [], "vehicle 3's out port 14540 overlaps a single vehicle's default"),
    (30000, 1, [], "overlaps vehicle 1's listen port"),
    (30000, 10, ["udpin:127.0.0.1:30011"], "overlaps the shared link udpin:127.0.0.1:30011"),
    (65530, 10, [], "outside 1..65535"),
])
def test_overlapping_port_plans_are_refused(base: int, step: int, shared: list[str],
                                            clash: str) -> None:
    with pytest.raises(SwarmError, match=clash):
        port_plan(3, 1, base, step, shared)


def test_an_overlapping_plan_is_one_clear_error_on_the_command_line() -> None:
    r = subprocess.run([sys.executable, "-m", "mavquad.cli", "run", "--count", "3",
                        "--port-base", "14530", "--port-step", "5", "--duration", "1",
                        "--speedup", "max"],
                       cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert lines == ["mavquad: error: port plan: vehicle 3's out port 14540 overlaps the "
                     "shared link udpout:127.0.0.1:14540 (choose another --port-base)"], \
        r.stderr


def test_sysids_beyond_255_are_refused() -> None:
    with pytest.raises(SwarmError, match="within 1..255"):
        port_plan(10, 250)


def test_grid_homes_are_spacing_apart() -> None:
    homes = grid_homes(4, (47.0, 8.0, 500.0), 10.0)
    m_per_deg = 6378137.0 * math.pi / 180
    assert homes[0] == (47.0, 8.0, 500.0)
    east = (homes[1][1] - 8.0) * m_per_deg * math.cos(math.radians(47.0))
    north = (homes[2][0] - 47.0) * m_per_deg
    assert east == pytest.approx(10.0, abs=1e-6) and north == pytest.approx(10.0, abs=1e-6)
    assert homes[3][:2] == (homes[2][0], homes[1][1])


def test_homes_file(tmp_path: Path) -> None:
    f = tmp_path / "homes.txt"
    f.write_text("# lat,lon,alt\n47.1,8.1,400\n\n47.2,8.2,410  # two\n")
    assert read_homes(f, 2) == [(47.1, 8.1, 400.0), (47.2, 8.2, 410.0)]
    with pytest.raises(SwarmError, match="2 homes for 3 vehicles"):
        read_homes(f, 3)
    f.write_text("47.1,8.1\n")
    with pytest.raises(SwarmError, match="line 1: expected LAT,LON,ALT"):
        read_homes(f, 1)


def test_per_vehicle_file_names() -> None:
    assert vehicle_path(Path("a/params.json"), 2, 3) == Path("a/params.2.json")
    assert vehicle_path(Path("run.tlog"), 12, 20) == Path("run.12.tlog")
    assert vehicle_path(Path("logs"), 3, 3) == Path("logs/3")
    assert vehicle_path(Path("params.json"), 1, 1) == Path("params.json")
    assert vehicle_path(None, 1, 3) is None


@pytest.mark.slow
def test_swarm_lockstep_with_files(tmp_path: Path) -> None:
    """Three vehicles, two worker processes, lockstep, --takeoff: every vehicle climbs,
    and each has its own parameter file and tlog."""
    base = free_port_base(COUNT)
    shared = shared_port_base(base)
    r = subprocess.run(
        [sys.executable, "-m", "mavquad.cli", "run", "--count", str(COUNT), "--workers", "2",
         "--speedup", "max", "--duration", "8", "--takeoff", "5", "--quiet",
         "--port-base", str(base), "--out", f"udp:127.0.0.1:{shared}",
         "--listen", f"udp:127.0.0.1:{shared + 1}",
         "--params", str(tmp_path / "p.json"), "--tlog", str(tmp_path / "run.tlog"),
         ],
        cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["count"] == COUNT and out["workers"] == 2
    assert [v["sysid"] for v in out["vehicles"]] == [1, 2, 3]
    for v in out["vehicles"]:
        assert v["armed"] and v["true"]["pos_nwu_m"][2] > 4.0, v
    assert out["sim_s"] == pytest.approx(8.0, abs=0.01)
    for sysid in (1, 2, 3):
        assert (tmp_path / f"run.{sysid}.tlog").stat().st_size > 1000


# --------------------------------------------------------------------------- one link


def _armed(hb: Any) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


class SharedLinkClient:
    """One pymavlink client on the shared link, the way QGroundControl listens: keeps
    the latest HEARTBEAT and GLOBAL_POSITION_INT of every system, and the source of every
    COMMAND_ACK it receives."""

    def __init__(self, port: int) -> None:
        self.c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                            source_component=190, dialect="ardupilotmega")
        self.hb: dict[int, Any] = {}
        self.pos: dict[int, Any] = {}
        self.health: dict[int, int] = {}
        self.acks: list[tuple[int, int, int]] = []
        """(source system, command, result) of every COMMAND_ACK."""

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = self.c.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            self._note(m)

    def _note(self, m: Any) -> None:
        t, s = m.get_type(), m.get_srcSystem()
        if m.get_srcComponent() != 1:
            return
        if t == "HEARTBEAT":
            self.hb[s] = m
        elif t == "GLOBAL_POSITION_INT":
            self.pos[s] = m
        elif t == "SYS_STATUS":
            self.health[s] = m.onboard_control_sensors_health
        elif t == "COMMAND_ACK":
            self.acks.append((s, m.command, m.result))

    def until(self, cond: Any, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.pump(0.2)
        return bool(cond())

    def command(self, target: int, cmd: int, *params: float, timeout: float = 10.0) -> Any:
        """COMMAND_LONG to ``target``; its ACK's result (None on time-out)."""
        n0 = len(self.acks)
        p = list(params) + [0.0] * (7 - len(params))
        self.c.mav.command_long_send(target, 1, cmd, 0, *p)
        ok = self.until(lambda: any(c == cmd for _s, c, _r in self.acks[n0:]), timeout)
        if not ok:
            return None
        return next(r for _s, c, r in self.acks[n0:] if c == cmd)


@pytest.mark.slow
def test_one_client_flies_three_vehicles_on_one_link() -> None:
    base = free_port_base(COUNT)
    with EmulatorProcess("--count", str(COUNT), "--port-base", str(base), speedup=2) as emu:
        gcs = SharedLinkClient(emu.out_port)
        try:
            assert gcs.until(lambda: set(gcs.hb) >= {1, 2, 3}, 90), \
                f"heartbeats from {sorted(gcs.hb)}:\n{emu.log_tail()}"
            assert set(gcs.hb) == {1, 2, 3}
            bits = M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_SENSOR_GPS
            assert gcs.until(lambda: all(gcs.health.get(s, 0) & bits == bits
                                         for s in (1, 2, 3)), 90), emu.log_tail()
            # the homes: a grid 10 m apart (2 a row): 2 is east of 1, 3 north of 1
            assert gcs.until(lambda: len(gcs.pos) == 3, 30)
            lat1, lon1 = gcs.pos[1].lat, gcs.pos[1].lon
            # (each vehicle's own noisy estimate: a few cm apart; 45e-7° is 0.5 m, the
            # tolerance of the 10 m spacing below)
            assert gcs.pos[2].lat == pytest.approx(lat1, abs=45)
            assert (gcs.pos[2].lon - lon1) * 1e-7 * 111319.5 * math.cos(
                math.radians(lat1 * 1e-7)) == pytest.approx(10.0, abs=0.5)
            assert (gcs.pos[3].lat - lat1) * 1e-7 * 111319.5 == pytest.approx(10.0, abs=0.5)

            # a broadcast (target 0) reaches every vehicle: three ACKs
            n0 = len(gcs.acks)
            gcs.c.mav.command_long_send(0, 0, M.MAV_CMD_REQUEST_MESSAGE,
                                        0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0,
                                        0, 0)
            assert gcs.until(lambda: {s for s, c, _ in gcs.acks[n0:]
                                      if c == M.MAV_CMD_REQUEST_MESSAGE} == {1, 2, 3}, 20)

            flown: list[int] = []
            for target in (2, 1, 3):
                n0 = len(gcs.acks)
                assert gcs.command(target, M.MAV_CMD_DO_SET_MODE,
                                   M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == 0  # GUIDED
                assert gcs.command(target, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
                assert gcs.command(target, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0,
                                   5.0) == 0
                assert gcs.until(lambda t=target: gcs.pos[t].relative_alt > 3000, 60), \
                    emu.log_tail()
                flown.append(target)
                # ACKs came from the addressed vehicle only
                assert {s for s, _c, _r in gcs.acks[n0:]} == {target}, gcs.acks[n0:]
                gcs.pump(1.0)
                for other in {1, 2, 3} - set(flown):  # not yet commanded: untouched
                    assert not _armed(gcs.hb[other]), other
                    assert gcs.hb[other].custom_mode == 0  # STABILIZE
                    assert abs(gcs.pos[other].relative_alt) < 500, other
                for done in flown:
                    assert _armed(gcs.hb[done]) and gcs.pos[done].relative_alt > 3000
            # a command to a system id nobody has: no answer at all
            assert gcs.command(7, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, timeout=3.0) is None
        finally:
            gcs.c.close()


# --------------------------------------------------------------------------- own ports


@pytest.mark.slow
def test_each_vehicle_alone_on_its_own_ports() -> None:
    """A pymavlink script on vehicle 2's own listen port hears only system 2."""
    base = free_port_base(COUNT)
    with EmulatorProcess("--count", str(COUNT), "--port-base", str(base), speedup=2) as emu:
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{base + PORT_STEP + 1}",
                                       source_system=250, dialect="ardupilotmega")
        try:
            seen: set[int] = set()
            end = time.monotonic() + 60
            while time.monotonic() < end and len(seen) < 1:
                c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                hb = wait_for(c, "HEARTBEAT", 1.0, alive=emu.alive)
                if hb is not None:
                    seen.add(hb.get_srcSystem())
            assert seen == {2}, emu.log_tail()
            c.mav.command_long_send(2, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            ack = wait_for(c, "COMMAND_ACK", 20, alive=emu.alive)
            assert ack is not None and ack.get_srcSystem() == 2
            end = time.monotonic() + 3
            while time.monotonic() < end:
                m = c.recv_match(blocking=True, timeout=0.2)
                if m is not None and m.get_type() != "BAD_DATA":
                    assert m.get_srcSystem() == 2, m
        finally:
            c.close()


@pytest.mark.slow
def test_three_mavsdk_clients_each_on_its_own_ports() -> None:
    """Three MAVSDK instances, each listening on one vehicle's own out port, find that
    vehicle alone; vehicle 2 taken off by its client leaves 1 and 3 on the ground (seen
    by a pymavlink client on the shared link), then 1 and 3 take off too."""
    pytest.importorskip("mavsdk", minversion="4.0")
    import asyncio

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    base = free_port_base(COUNT)
    with EmulatorProcess("--count", str(COUNT), "--port-base", str(base), speedup=2) as emu:
        gcs = SharedLinkClient(emu.out_port)
        loop = asyncio.new_event_loop()
        sdks: list[Any] = []
        plugins: list[Any] = []

        async def connect(sysid: int) -> tuple[Any, Any, Any]:
            cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            sdk = Mavsdk(cfg)
            sdks.append(sdk)
            port = base + PORT_STEP * (sysid - 1)
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=60.0)
            assert system is not None, f"MAVSDK found no autopilot on {port}"
            assert await system.get_system_id() == sysid
            tel, action = TelemetryAsync(system), ActionAsync(system)
            plugins.extend((tel, action))
            return sdk, tel, action

        async def armable(tel: Any) -> None:
            async for h in tel.subscribe_health():
                if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
                    return

        async def take_off(tel: Any, action: Any) -> None:
            await asyncio.wait_for(armable(tel), 90)
            await action.set_takeoff_altitude(5.0)
            await action.arm()
            await action.takeoff()

        try:
            async def connect_all() -> list[Any]:
                return list(await asyncio.gather(*(connect(s) for s in (1, 2, 3))))

            clients = loop.run_until_complete(asyncio.wait_for(connect_all(), 120))
            time.sleep(2.0)
            for sdk, _tel, _action in clients:  # each sees its own vehicle only
                n = sdk.system_count()
                n = loop.run_until_complete(n) if asyncio.iscoroutine(n) else n
                assert n == 1
            assert gcs.until(lambda: set(gcs.pos) == {1, 2, 3}, 60)
            _sdk, tel2, action2 = clients[1]
            loop.run_until_complete(asyncio.wait_for(take_off(tel2, action2), 120))
            assert gcs.until(lambda: gcs.pos[2].relative_alt > 3000, 60), emu.log_tail()
            gcs.pump(1.0)
            for other in (1, 3):
                assert not _armed(gcs.hb[other]) and abs(gcs.pos[other].relative_alt) < 500
            assert {s for s, _c, _r in gcs.acks} <= {2}  # ACKs went to MAVSDK 2 only
            async def both() -> None:
                await asyncio.gather(take_off(*clients[0][1:]), take_off(*clients[2][1:]))

            loop.run_until_complete(asyncio.wait_for(both(), 120))
            assert gcs.until(lambda: all(gcs.pos[s].relative_alt > 3000 for s in (1, 2, 3)),
                             60), emu.log_tail()
        finally:
            for p in plugins:
                with contextlib.suppress(Exception):
                    p.destroy()
            for sdk in sdks:
                with contextlib.suppress(Exception):
                    sdk.destroy()
            with contextlib.suppress(Exception):
                loop.run_until_complete(loop.shutdown_default_executor())
            loop.close()
            gcs.c.close()


def test_router_routes_by_target_system() -> None:
    """The router alone (real UDP on loopback): a packet with a target reaches that
    system only, one without (HEARTBEAT) or with target 0 reaches all, an unknown target
    and garbage are dropped and counted."""
    from mavquad.mavlink_bridge.router import Router

    class Sink:
        def __init__(self) -> None:
            self.got: list[int] = []

        def deliver(self, data: bytes, addr: Any) -> None:
            self.got.append(data[7] if data[0] == 0xFD else data[5])  # message id (low)

        def _bounced(self, addr: Any) -> None:
            pass

    router = Router(["udpin:127.0.0.1:0"])
    port = router.shared[0].link.local_port
    sinks = {s: Sink() for s in (1, 2, 3)}
    for s, sink in sinks.items():
        router.attach(0, s, sink)
    mav = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        def send(msg: Any) -> None:
            tx.sendto(msg.pack(mav), ("127.0.0.1", port))

        send(M.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        send(M.MAVLink_param_request_list_message(0, 0))
        send(M.MAVLink_command_long_message(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        tx.sendto(b"\xfd\x09garbage!!", ("127.0.0.1", port))
        end = time.monotonic() + 10
        while time.monotonic() < end and router.summary()["dropped_unknown_target"] < 1:
            router.poll(0.1)
        cmd, hb, prl = (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_HEARTBEAT,
                        M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST)
        assert sinks[2].got == [cmd, hb, prl]
        assert sinks[1].got == sinks[3].got == [hb, prl]
        assert router.summary()["routed"] == 1 and router.summary()["broadcast"] == 2
        assert router.summary()["dropped_unknown_target"] == 1
    finally:
        tx.close()
        router.close()


@pytest.mark.slow
def test_bench_swarm_figures() -> None:
    """The bench's swarm phase, small: a lockstep run with two workers and a real-time
    trial, each a real ``mavquad run --count 2``."""
    from mavquad.bench_swarm import holds_realtime, lockstep

    row = lockstep(2, 2, 1.0)
    assert row["n"] == 2 and row["workers"] == 2 and row["sim_s"] == pytest.approx(1.0)
    assert row["vehicle_steps_per_s"] > 0 and row["x_realtime_per_vehicle"] > 0
    trial = holds_realtime(2, 1, 1.0)
    assert 0.0 <= trial["missed_fraction"] <= 1.0
    assert trial["ok"] == (trial["missed_fraction"] <= 0.005)


@pytest.mark.slow
def test_a_worker_that_cannot_open_its_port_stops_the_run_with_one_error() -> None:
    """Vehicle 2's own listen port is taken: the run ends (no worker left behind) with
    the one-line error of a link that cannot be opened."""
    base = free_port_base(COUNT)
    shared = shared_port_base(base)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", base + PORT_STEP + 1))
    try:
        r = subprocess.run(
            [sys.executable, "-m", "mavquad.cli", "run", "--count", str(COUNT), "--workers",
             "2", "--port-base", str(base), "--out", f"udp:127.0.0.1:{shared}",
             "--listen", f"udp:127.0.0.1:{shared + 1}", "--duration", "2",
             "--speedup", "max", "--quiet"],
            cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=180)
    finally:
        taken.close()
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"mavquad: error: udpin:127.0.0.1:{base + PORT_STEP + 1}: port {base + PORT_STEP + 1}"
        " is already in use (another emulator or program listens there); choose another "
        "port"], r.stderr


def test_swarm_vehicles_send_their_streams_at_spread_phases() -> None:
    """Each vehicle of a swarm shifts its streams by its own fraction of each interval
    (Bridge's ``stream_phase``), so N vehicles do not build and send their telemetry on
    the same ticks: received over UDP from two vehicles in lockstep, ATTITUDE (10 Hz)
    arrives a half-interval apart, at the same rate."""
    from mavquad.mavlink_bridge.bridge import Bridge
    from mavquad.simulation import SimConfig, Simulation

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    port = rx.getsockname()[1]
    sims = []
    for sysid, phase in ((1, 0.0), (2, 0.5)):
        sim = Simulation(SimConfig(sensors="perfect"))
        sim.attach_bridge(Bridge(sim.fc, sim.clock, [f"udpout:127.0.0.1:{port}"],
                                 sysid=sysid, stream_phase=phase))
        sims.append(sim)
    parser = M.MAVLink(None)
    times: dict[int, list[float]] = {1: [], 2: []}
    try:
        for _ in range(int(2.0 / sims[0].dt_s)):
            for sim in sims:
                sim.tick()
            with contextlib.suppress(BlockingIOError):
                while True:
                    for m in parser.parse_buffer(rx.recv(65536)) or []:
                        if m.get_type() == "ATTITUDE":
                            times[m.get_srcSystem()].append(sims[0].t_s)
    finally:
        for sim in sims:
            sim.bridge.close()
        rx.close()
    a, b = times[1][-10:], times[2][-10:]
    assert len(times[1]) >= 15 and abs(len(times[1]) - len(times[2])) <= 1
    offsets = [((y - x) % 0.1) / 0.1 for x, y in zip(a, b, strict=True)]
    assert all(abs(o - 0.5) <= 0.05 for o in offsets), offsets  # (within two 2.5 ms ticks)
