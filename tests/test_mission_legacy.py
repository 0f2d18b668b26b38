"""The older mission paths, as ArduCopter 4.7 serves them: items asked for with
MISSION_REQUEST and taken as MISSION_ITEM or MISSION_ITEM_INT; MISSION_REQUEST downloads
answered with MISSION_ITEM; the one-time deprecation STATUSTEXTs; MISSION_ITEM with
current = 2 (guided waypoint) and 3 (change altitude).

An in-process vehicle in lockstep (perfect sensing) and a real UDP loopback client
(tools/fuzz_mavlink.LoopbackClient): every answer comes within a few ticks."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest

from mavquad.fuzz_mavlink import LoopbackClient, M, free_udp_port
from mavquad.mavlink_bridge.bridge import Bridge
from mavquad.simulation import SimConfig, Simulation

HOME = (47.397742, 8.545594)
DEG_PER_M = 1.0 / 111_319.49


class Rig:
    def __init__(self) -> None:
        self.sim = Simulation(SimConfig(sensors="perfect"))
        self.port = free_udp_port()
        self.logs: list[str] = []
        self.bridge = Bridge(self.sim.fc, self.sim.clock, [f"udpin:127.0.0.1:{self.port}"],
                             log=self.logs.append)
        self.sim.attach_bridge(self.bridge)
        self.c = LoopbackClient(self.port)
        self.got: list[Any] = []
        self.c.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                0, 0, 0, 3))
        self.ticks(4)

    def ticks(self, n: int) -> list[Any]:
        new: list[Any] = []
        for _ in range(n):
            self.sim.tick()
            new += self.c.receive()
        self.got += new
        return new

    def wait(self, mtype: str | tuple[str, ...], cond: Callable[[Any], bool] | None = None,
             max_ticks: int = 400) -> Any:
        types = (mtype,) if isinstance(mtype, str) else mtype
        for _ in range(max_ticks):
            for m in self.ticks(1):
                if m.get_type() in types and (cond is None or cond(m)):
                    return m
        return None

    def texts(self) -> list[str]:
        return [m.text for m in self.got if m.get_type() == "STATUSTEXT"]

    def close(self) -> None:
        self.c.close()
        self.bridge.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def _wp(seq: int, north_m: float, alt: float, as_int: bool,
        mtype: int = M.MAV_MISSION_TYPE_MISSION, current: int = 0,
        cmd: int = M.MAV_CMD_NAV_WAYPOINT) -> Any:
    lat, lon = HOME[0] + north_m * DEG_PER_M, HOME[1]
    if as_int:
        return M.MAVLink_mission_item_int_message(
            1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, current, 1, 0, 0, 0, 0,
            round(lat * 1e7), round(lon * 1e7), alt, mtype)
    return M.MAVLink_mission_item_message(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, cmd,
                                          current, 1, 0, 0, 0, 0, lat, lon, alt, mtype)


def _upload(rig: Rig, n: int, as_int: bool) -> tuple[Any, list[str]]:
    """Home + n waypoints, answering each request as it comes; (ACK, request types)."""
    rig.c.send(M.MAVLink_mission_count_message(1, 1, n + 1, M.MAV_MISSION_TYPE_MISSION))
    kinds: list[str] = []
    while True:
        m = rig.wait(("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"))
        assert m is not None, "no request or ACK"
        if m.get_type() == "MISSION_ACK":
            return m, kinds
        kinds.append(m.get_type())
        rig.c.send(_wp(m.seq, 10.0 * m.seq, 5.0 + m.seq, as_int))


@pytest.mark.parametrize("as_int", [False, True])
def test_upload_is_requested_with_mission_request_and_takes_either_answer(rig, as_int):
    ack, kinds = _upload(rig, 3, as_int)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    assert kinds == ["MISSION_REQUEST"] * 4  # as ArduPilot's queued_request_send
    assert len(rig.bridge.missions.items) == 3
    assert rig.bridge.missions.items[2].z == pytest.approx(8.0)
    # MISSION_ITEM's float32 degrees: about 0.5 m apart at this latitude
    assert rig.bridge.missions.items[2].x == pytest.approx(HOME[0] + 30 * DEG_PER_M, abs=5e-6)
    warned = [t for t in rig.texts() if "MISSION_ITEM_INT" in t]
    assert warned == ([] if as_int else ["got MISSION_ITEM; GCS should send MISSION_ITEM_INT"])
    _upload(rig, 2, as_int)
    assert len([t for t in rig.texts() if "MISSION_ITEM_INT" in t]) == len(warned)  # once


def test_download_with_mission_request_gets_mission_items(rig):
    ack, _ = _upload(rig, 2, True)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    rig.c.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    cnt = rig.wait("MISSION_COUNT")
    assert cnt is not None and cnt.count == 3
    for seq in range(3):
        rig.c.send(M.MAVLink_mission_request_message(1, 1, seq, 0))
        item = rig.wait(("MISSION_ITEM", "MISSION_ITEM_INT"), lambda m, s=seq: m.seq == s)
        assert item is not None and item.get_type() == "MISSION_ITEM"
        if seq == 0:  # home, AMSL, in degrees
            assert item.x == pytest.approx(HOME[0], abs=5e-6) and item.z > 400.0
        else:
            assert item.x == pytest.approx(HOME[0] + 10.0 * seq * DEG_PER_M, abs=5e-6)
            assert item.z == pytest.approx(5.0 + seq)
    assert rig.texts().count("got MISSION_REQUEST; use MISSION_REQUEST_INT!") == 1
    rig.c.send(M.MAVLink_mission_request_int_message(1, 1, 1, 0))
    item = rig.wait(("MISSION_ITEM", "MISSION_ITEM_INT"))
    assert item is not None and item.get_type() == "MISSION_ITEM_INT"


def test_fence_upload_is_requested_the_same_way(rig):
    rig.c.send(M.MAVLink_mission_count_message(1, 1, 1, M.MAV_MISSION_TYPE_FENCE))
    req = rig.wait(("MISSION_REQUEST", "MISSION_REQUEST_INT"))
    assert req is not None and req.get_type() == "MISSION_REQUEST"
    assert req.mission_type == M.MAV_MISSION_TYPE_FENCE


def _ack_of(rig: Rig, msg: Any) -> Any:
    rig.c.receive()  # what queued up while the vehicle flew (a full buffer drops the rest)
    rig.c.send(msg)
    return rig.wait("MISSION_ACK")


def test_guided_waypoint_outside_guided_is_an_error(rig):
    ack = _ack_of(rig, _wp(0, 20.0, 10.0, False, current=2))
    assert ack is not None and ack.type == M.MAV_MISSION_ERROR and ack.mission_type == 0
    assert any("Guided WP refused" in t and "GUIDED" in t for t in rig.texts())
    assert rig.bridge.missions.items == []  # no mission touched


def test_guided_waypoint_flies_there(rig):
    fc = rig.sim.fc
    assert fc.set_mode("GUIDED").ok and fc.arm().ok and fc.takeoff(5.0).ok
    assert rig.sim.run_until(lambda s: s.fc.telemetry().estimate.pos_nwu_m[2] > 4.5, 30.0)
    ack = _ack_of(rig, _wp(0, 20.0, 8.0, False, current=2))  # DroneKit's simple_goto
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
    assert fc.mode.name == "GUIDED"

    def there(s: Simulation) -> bool:
        x, y, z = s.fc.telemetry().estimate.pos_nwu_m
        return math.hypot(x - 20.0, y) < 0.5 and abs(z - 8.0) < 0.3
    assert rig.sim.run_until(there, 40.0)
    # MISSION_ITEM_INT (MAVProxy's "guided" command), AMSL frame
    m = _wp(0, 0.0, 0.0, True, current=2)
    m.frame, m.z = M.MAV_FRAME_GLOBAL_INT, 488.0 + 6.0
    assert _ack_of(rig, m).type == M.MAV_MISSION_ACCEPTED
    assert rig.sim.run_until(
        lambda s: abs(s.fc.telemetry().estimate.pos_nwu_m[0]) < 0.5
        and abs(s.fc.telemetry().estimate.pos_nwu_m[2] - 6.0) < 0.3, 40.0)
    # change altitude: accepted and ignored, as ArduCopter
    here = fc.telemetry().estimate.pos_nwu_m
    assert _ack_of(rig, _wp(0, 0.0, 20.0, False, current=3)).type == M.MAV_MISSION_ACCEPTED
    rig.sim.run_for(2.0)
    assert abs(fc.telemetry().estimate.pos_nwu_m[2] - here[2]) < 0.3
    # not a waypoint: error; a bad latitude: the decoder's answer
    ack = _ack_of(rig, _wp(0, 0.0, 5.0, False, current=2, cmd=M.MAV_CMD_NAV_LAND))
    assert ack.type == M.MAV_MISSION_ERROR
    bad = _wp(0, 0.0, 5.0, False, current=2)
    bad.x = 123.0
    assert _ack_of(rig, bad).type == M.MAV_MISSION_INVALID_PARAM5_X
    assert fc.mode.name == "GUIDED" and fc.armed
