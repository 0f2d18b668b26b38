"""The mission protocol through the bridge: upload, download, refusals, clear, current,
AUTO flying it with MISSION_ITEM_REACHED, and the mission file across a restart."""

from __future__ import annotations

import math
import time

import pytest

from mavquad.pytest_plugin import (
    M,
    VehicleProcess,
    command,
    drain,
    set_mode,
    wait_armable,
    wait_for,
)

HOME = (47.397742, 8.545594, 488.0)
M_PER_DEG_LAT = 111319.49


def _north_east(n: float, e: float) -> tuple[int, int]:
    lat = HOME[0] + n / M_PER_DEG_LAT
    lon = HOME[1] + e / (M_PER_DEG_LAT * math.cos(math.radians(HOME[0])))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def _item(seq, cmd, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, p=(0, 0, 0, 0), x=0, y=0,
          z=0.0):
    return dict(seq=seq, frame=frame, command=cmd, current=0, autocontinue=1, param1=p[0],
                param2=p[1], param3=p[2], param4=p[3], x=x, y=y, z=z)


def mission_items() -> list[dict]:
    lat0, lon0 = _north_east(0, 0)
    n8 = _north_east(8, 0)
    ne = _north_east(8, 6)
    return [
        _item(0, M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, x=lat0, y=lon0, z=HOME[2]),
        _item(1, M.MAV_CMD_NAV_TAKEOFF, z=5.0, p=(0, 0, 0, math.nan)),
        _item(2, M.MAV_CMD_NAV_WAYPOINT, x=n8[0], y=n8[1], z=5.0, p=(0, 1.0, 0, math.nan)),
        _item(3, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_FRAME_MISSION, p=(1, 3.0, -1, 0)),
        _item(4, M.MAV_CMD_NAV_WAYPOINT, x=ne[0], y=ne[1], z=6.0, p=(0.5, 1.0, 0, math.nan)),
        _item(5, M.MAV_CMD_NAV_LAND, z=0.0),
    ]


def upload(c, items: list[dict], as_float: bool = False, timeout: float = 5.0):
    """Run an upload; returns the MISSION_ACK (or None)."""
    drain(c)
    c.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = wait_for(c, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 1.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m
        it = items[m.seq]
        if as_float:
            d = dict(it)
            if d["frame"] in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                              M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
                d["x"], d["y"] = d["x"] * 1e-7, d["y"] * 1e-7
            c.mav.mission_item_send(1, 1, d["seq"], d["frame"], d["command"], d["current"],
                                    d["autocontinue"], d["param1"], d["param2"], d["param3"],
                                    d["param4"], d["x"], d["y"], d["z"],
                                    M.MAV_MISSION_TYPE_MISSION)
        else:
            c.mav.mission_item_int_send(1, 1, it["seq"], it["frame"], it["command"],
                                        it["current"], it["autocontinue"], it["param1"],
                                        it["param2"], it["param3"], it["param4"], it["x"],
                                        it["y"], it["z"], M.MAV_MISSION_TYPE_MISSION)
    return None


def download(c, as_int: bool = True, mission_type: int = M.MAV_MISSION_TYPE_MISSION):
    drain(c)
    c.mav.mission_request_list_send(1, 1, mission_type)
    cnt = wait_for(c, "MISSION_COUNT", 2.0)
    assert cnt is not None
    out = []
    for seq in range(cnt.count):
        if as_int:
            c.mav.mission_request_int_send(1, 1, seq, mission_type)
            m = wait_for(c, "MISSION_ITEM_INT", 2.0, lambda x, s=seq: x.seq == s)
        else:
            c.mav.mission_request_send(1, 1, seq, mission_type)
            m = wait_for(c, "MISSION_ITEM", 2.0, lambda x, s=seq: x.seq == s)
        assert m is not None, f"item {seq} not sent"
        out.append(m)
    c.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    return out


def _same(sent: dict, got) -> bool:
    def eq(a, b):
        return (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, abs=1e-5)
    return (got.command == sent["command"] and got.frame == sent["frame"]
            and got.x == sent["x"] and got.y == sent["y"] and eq(got.z, sent["z"])
            and all(eq(getattr(got, f"param{i}"), sent[f"param{i}"]) for i in range(1, 5)))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return tmp_path_factory.mktemp("missions") / "mission.json"


@pytest.fixture(scope="module")
def vehicle(store):
    with VehicleProcess("--mission-file", str(store), speedup="8") as v:
        yield v


@pytest.fixture(scope="module")
def gcs(vehicle):
    return vehicle.connect()


def test_empty_mission_has_home_at_0_and_no_fence(gcs):
    items = download(gcs)
    assert len(items) == 1
    home = items[0]
    assert home.frame == M.MAV_FRAME_GLOBAL and home.command == M.MAV_CMD_NAV_WAYPOINT
    assert abs(home.x - 473977420) < 50 and abs(home.y - 85455940) < 50
    assert home.z == pytest.approx(488.0, abs=0.5)
    assert download(gcs, mission_type=M.MAV_MISSION_TYPE_FENCE) == []
    assert download(gcs, mission_type=M.MAV_MISSION_TYPE_RALLY) == []


def test_upload_download_round_trip(gcs, store):
    items = mission_items()
    ack = upload(gcs, items)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
    assert ack.target_system == 255 and ack.target_component == 190
    got = download(gcs)
    assert len(got) == len(items)
    for sent, back in zip(items[1:], got[1:], strict=True):
        assert _same(sent, back), (sent, back)
    floats = download(gcs, as_int=False)
    assert floats[2].x == pytest.approx(items[2]["x"] * 1e-7, abs=1e-5)  # float32
    assert store.exists()


def test_refusals_keep_the_old_mission(gcs):
    good = mission_items()
    bad = [dict(i) for i in good]
    bad[2]["command"] = 31000
    ack = upload(gcs, bad)
    assert ack is not None and ack.type == M.MAV_MISSION_UNSUPPORTED
    bad = [dict(i) for i in good]
    bad[2]["param1"] = math.inf
    ack = upload(gcs, bad)
    assert ack is not None and ack.type == M.MAV_MISSION_INVALID_PARAM1
    bad = [dict(i) for i in good]
    bad[2]["frame"] = 99
    ack = upload(gcs, bad)
    assert ack is not None and ack.type == M.MAV_MISSION_UNSUPPORTED_FRAME
    bad = [dict(i) for i in good]
    bad[1]["z"] = -3.0  # take-off to below home
    ack = upload(gcs, bad)
    assert ack is not None and ack.type == M.MAV_MISSION_INVALID_PARAM7
    # an item out of sequence
    drain(gcs)
    gcs.mav.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_MISSION)
    assert wait_for(gcs, "MISSION_REQUEST", 2.0, lambda m: m.seq == 0) is not None
    gcs.mav.mission_item_int_send(1, 1, 2, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, 5.0, 0)
    ack = wait_for(gcs, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    assert len(download(gcs)) == len(good)
    # a fence upload of a mission item is refused (fence uploads: tests/test_fence.py)
    drain(gcs)
    gcs.mav.mission_count_send(1, 1, 1, M.MAV_MISSION_TYPE_FENCE)
    assert wait_for(gcs, "MISSION_REQUEST", 2.0, lambda m: m.seq == 0) is not None
    gcs.mav.mission_item_int_send(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 473977420, 85455940,
                                  5.0, M.MAV_MISSION_TYPE_FENCE)
    ack = wait_for(gcs, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == M.MAV_MISSION_UNSUPPORTED
    assert ack.mission_type == M.MAV_MISSION_TYPE_FENCE


def test_float_items_upload_and_clear(gcs):
    ack = upload(gcs, mission_items()[:3], as_float=True)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    assert len(download(gcs)) == 3
    drain(gcs)
    gcs.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    ack = wait_for(gcs, "MISSION_ACK", 2.0)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    assert len(download(gcs)) == 1


def test_auto_flies_the_mission(vehicle, gcs):
    ack = upload(gcs, mission_items())
    assert ack.type == M.MAV_MISSION_ACCEPTED
    drain(gcs)
    gcs.mav.mission_set_current_send(1, 1, 2)
    cur = wait_for(gcs, "MISSION_CURRENT", 2.0, lambda m: m.seq == 2)
    assert cur is not None
    ack = command(gcs, M.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert wait_for(gcs, "MISSION_CURRENT", 2.0, lambda m: m.seq == 1) is not None
    assert wait_armable(gcs)
    assert set_mode(gcs, "GUIDED").result == M.MAV_RESULT_ACCEPTED
    assert command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    ack = command(gcs, M.MAV_CMD_MISSION_START, 0, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    reached = []
    positions = []
    end = time.monotonic() + 30.0
    while time.monotonic() < end and 5 not in reached:
        m = wait_for(gcs, ["MISSION_ITEM_REACHED", "LOCAL_POSITION_NED"], 1.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ITEM_REACHED":
            reached.append(m.seq)
        else:
            positions.append((m.x, m.y, m.z))
    assert reached[:4] == [1, 2, 3, 4], (reached, vehicle.log_text()[-2000:])
    assert 5 in reached
    assert max(p[0] for p in positions) > 7.0
    assert max(p[1] for p in positions) > 5.0  # east of home: y_E > 0
    assert min(p[2] for p in positions) < -5.0


def test_mission_survives_restart(store, vehicle):
    items = mission_items()
    with VehicleProcess("--mission-file", str(store), speedup="8") as v2:
        c = v2.connect()
        got = download(c)
        assert len(got) == len(items)
        for sent, back in zip(items[1:], got[1:], strict=True):
            assert _same(sent, back)


@pytest.mark.slow
def test_home_set_above_the_takeoff_point_is_the_zero_of_take_off_mission_and_rtl():
    """ArduCopter's home over MAVLink: DO_SET_HOME 30 m above the take-off point and 10 m
    north of it, before arming; arming keeps it; NAV_TAKEOFF 10 climbs to 10 m above
    home, a relative-altitude waypoint at 10 m is flown 10 m above home
    (GLOBAL_POSITION_INT.relative_alt 10 m, LOCAL_POSITION_NED 40 m up), and RTL flies
    back over home and lands on the ground below it."""
    with VehicleProcess(speedup="8") as v:
        c = v.connect()
        assert wait_armable(c)
        lat_h, lon_h = _north_east(10.0, 0.0)
        ack = command(c, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat_h * 1e-7, lon_h * 1e-7,
                      HOME[2] + 30.0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        lat_w, lon_w = _north_east(10.0, 15.0)
        items = [_item(0, M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, x=lat_h, y=lon_h,
                       z=HOME[2] + 30.0),  # (item 0: home)
                 _item(1, M.MAV_CMD_NAV_TAKEOFF, z=10.0),
                 _item(2, M.MAV_CMD_NAV_WAYPOINT, p=(2, 0, 0, 0), x=lat_w, y=lon_w, z=10.0),
                 _item(3, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)]
        ack = upload(c, items)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
        # (the last 35 m, below LAND_ALT_LOW_M above home, at 2 m/s rather than 0.5: shorter)
        drain(c)
        c.mav.param_set_send(1, 1, b"LAND_SPD_MS", 2.0, M.MAV_PARAM_TYPE_REAL32)
        pv = wait_for(c, "PARAM_VALUE", 5.0, lambda m: m.param_id == "LAND_SPD_MS")
        assert pv is not None and pv.param_value == pytest.approx(2.0)
        assert set_mode(c, "GUIDED").result == M.MAV_RESULT_ACCEPTED
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        ack = command(c, M.MAV_CMD_GET_HOME_POSITION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        hp = wait_for(c, "HOME_POSITION", 5.0)
        assert hp is not None and hp.altitude == pytest.approx((HOME[2] + 30.0) * 1000, abs=50)
        # (arming kept it: the vehicle stands 10 m = 900e-7 deg south of it)
        assert abs(hp.latitude - lat_h) < 20 and abs(hp.longitude - lon_h) < 20
        ack = command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 10.0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        lp = wait_for(c, "LOCAL_POSITION_NED", 60.0, lambda m: m.z < -39.7)
        assert lp is not None, v.log_text()
        assert set_mode(c, "AUTO").result == M.MAV_RESULT_ACCEPTED
        at_wp = wait_for(c, "GLOBAL_POSITION_INT", 60.0,
                         lambda m: abs(m.lat - lat_w) < 30 and abs(m.lon - lon_w) < 30)
        assert at_wp is not None, v.log_text()
        assert at_wp.relative_alt == pytest.approx(10_000, abs=500)
        lp = wait_for(c, "LOCAL_POSITION_NED", 5.0)
        assert lp is not None and lp.z == pytest.approx(-40.0, abs=0.5)
        # the waypoint's 2 s hold, then RTL: back over home, down to the ground, disarmed
        hb = wait_for(c, "HEARTBEAT", 400.0,
                      lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None, v.log_text()
        lp = _latest_local(c)
        assert math.hypot(lp.x - 10.0, lp.y) < 1.0 and lp.z == pytest.approx(0.0, abs=0.1)


def _latest_local(c):
    drain(c)
    return wait_for(c, "LOCAL_POSITION_NED", 5.0)
