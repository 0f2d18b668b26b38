"""The geofence and rally points: the geometry alone, then end to end over UDP with
pymavlink (upload/download with the mission protocol, storage across a restart, arming
refused outside the fence, a breach that RTLs, RTL to the nearest rally point, refusals)."""

from __future__ import annotations

import math

import pytest

from mavquad.flightcore import fence as F
from mavquad.pytest_plugin import (
    M,
    VehicleProcess,
    arm_and_takeoff,
    command,
    drain,
    set_mode,
    wait_armable,
    wait_for,
)

HOME = (47.397742, 8.545594, 488.0)
M_PER_DEG_LAT = 111319.49


# --------------------------------------------------------------------------- geometry

SQUARE = ((-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0))


def test_point_in_polygon_and_distances():
    assert F.point_in_polygon((0.0, 0.0), SQUARE)
    assert F.point_in_polygon((10.0, 0.0), SQUARE)  # on an edge
    assert not F.point_in_polygon((10.5, 0.0), SQUARE)
    assert F.polygon_signed_distance((0.0, 0.0), SQUARE) == pytest.approx(-10.0)
    assert F.polygon_signed_distance((13.0, 0.0), SQUARE) == pytest.approx(3.0)
    # a concave "L"
    ell = ((0, 0), (20, 0), (20, 5), (5, 5), (5, 20), (0, 20))
    assert F.point_in_polygon((2.0, 15.0), ell) and not F.point_in_polygon((10.0, 10.0), ell)
    assert F.circle_signed_distance((3.0, 4.0), (0.0, 0.0), 10.0) == pytest.approx(-5.0)
    assert not F.polygon_is_simple_enough(((0, 0), (1, 1), (2, 2)))  # no area


def test_inclusion_and_exclusion_zones():
    geo = F.FenceGeometry(
        polygons=(F.PolygonZone(SQUARE, True),),
        circles=(F.CircleZone((5.0, 5.0), 2.0, False),))
    assert not geo.breached((0.0, 0.0))
    assert geo.breached((5.0, 5.5))            # inside the exclusion circle
    assert geo.breached((12.0, 0.0))           # outside the inclusion polygon
    assert geo.breach_distance((12.0, 0.0)) == pytest.approx(2.0)
    assert geo.breach_distance((0.0, 0.0)) < 0.0


def _cfg(**kw) -> F.FenceConfig:
    d = dict(enabled=True, types=7, radius_m=50.0, alt_max_m=30.0, margin_m=2.0, action=1)
    d.update(kw)
    return F.FenceConfig(**d)


def test_fence_breach_backup_margin_and_clear():
    f = F.Fence()
    home = (0.0, 0.0, 0.0)
    assert f.check(_cfg(), (0.0, 0.0, 10.0), home, 1.0) == 0
    assert f.check(_cfg(), (49.0, 0.0, 10.0), home, 1.1) == 0
    assert f.margin_breaches & F.TYPE_CIRCLE  # within FENCE_MARGIN of the circle
    assert f.check(_cfg(), (51.0, 0.0, 10.0), home, 1.2) == F.TYPE_CIRCLE
    assert f.breach_count == 1 and f.breach_time_s == 1.2
    assert f.check(_cfg(), (60.0, 0.0, 10.0), home, 1.3) == 0      # still the same breach
    assert f.check(_cfg(), (72.0, 0.0, 10.0), home, 1.4) == F.TYPE_CIRCLE  # backup +20 m
    assert f.check(_cfg(), (10.0, 0.0, 31.0), home, 1.5) == F.TYPE_ALT_MAX
    assert f.breaches == F.TYPE_ALT_MAX  # the circle is cleared, the altitude is not
    assert f.check(_cfg(), (10.0, 0.0, 5.0), home, 1.6) == 0 and f.breaches == 0
    assert f.breach_count == 3
    # disabled: nothing is checked, breaches are cleared
    f.check(_cfg(), (100.0, 0.0, 5.0), home, 2.0)
    assert f.breaches
    assert f.check(_cfg(enabled=False), (100.0, 0.0, 5.0), home, 2.1) == 0 and not f.breaches
    assert F.fence_names(F.TYPE_ALT_MAX | F.TYPE_CIRCLE) == "Max Alt and Circle fences"


def test_prearm_checks():
    f = F.Fence()
    home = (0.0, 0.0, 0.0)
    assert f.prearm_failure(_cfg(), (0.0, 0.0, 0.0), home) == ""
    assert f.prearm_failure(_cfg(), None, home) == "Fence requires position"
    assert "FENCE_MARGIN is greater" in f.prearm_failure(_cfg(radius_m=1.0), (0, 0, 0), home)
    f.geometry = F.FenceGeometry(polygons=(F.PolygonZone(
        tuple((x + 100.0, y) for x, y in SQUARE), True),))
    assert f.prearm_failure(_cfg(), (0.0, 0.0, 0.0), home) == \
        "Vehicle breaching Polygon fence"
    assert f.prearm_failure(_cfg(types=3), (0.0, 0.0, 0.0), home) == ""
    assert f.prearm_failure(_cfg(enabled=False), (0.0, 0.0, 0.0), home) == ""


# --------------------------------------------------------------------------- end to end


def ll(n: float, e: float) -> tuple[int, int]:
    """Latitude, longitude [degE7] of a point n, e metres from the default home."""
    lat = HOME[0] + n / M_PER_DEG_LAT
    lon = HOME[1] + e / (M_PER_DEG_LAT * math.cos(math.radians(HOME[0])))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def item(seq: int, cmd: int, n: float, e: float, p1: float = 0.0, z: float = 0.0,
         frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> dict:
    x, y = ll(n, e)
    return dict(seq=seq, frame=frame, command=cmd, current=0, autocontinue=1, param1=p1,
                param2=0.0, param3=0.0, param4=0.0, x=x, y=y, z=z)


def polygon(n0: float, e0: float, half: float, incl: bool = True, start: int = 0) -> list:
    cmd = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if incl \
        else M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    pts = [(n0 - half, e0 - half), (n0 + half, e0 - half), (n0 + half, e0 + half),
           (n0 - half, e0 + half)]
    return [item(start + i, cmd, n, e, 4) for i, (n, e) in enumerate(pts)]


def upload(c, mtype: int, items: list[dict], timeout: float = 10.0):
    drain(c)
    c.mav.mission_count_send(1, 1, len(items), mtype)
    end_seq = len(items)
    while True:
        m = wait_for(c, ["MISSION_REQUEST", "MISSION_ACK"], timeout)
        if m is None or m.get_type() == "MISSION_ACK":
            return m
        assert m.mission_type == mtype
        if m.seq < end_seq:
            it = items[m.seq]
            c.mav.mission_item_int_send(1, 1, it["seq"], it["frame"], it["command"], 0, 1,
                                        it["param1"], it["param2"], it["param3"],
                                        it["param4"], it["x"], it["y"], it["z"], mtype)


def download(c, mtype: int, timeout: float = 5.0) -> list:
    drain(c)
    c.mav.mission_request_list_send(1, 1, mtype)
    cnt = wait_for(c, "MISSION_COUNT", timeout, lambda m: m.mission_type == mtype)
    assert cnt is not None
    out = []
    for s in range(cnt.count):
        c.mav.mission_request_int_send(1, 1, s, mtype)
        it = wait_for(c, "MISSION_ITEM_INT", timeout, lambda m, s=s: m.seq == s)
        assert it is not None and it.mission_type == mtype
        out.append(it)
    c.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mtype)
    return out


def set_param(c, name: str, value: float) -> None:
    c.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    got = wait_for(c, "PARAM_VALUE", 5.0, lambda m: m.param_id == name)
    assert got is not None and got.param_value == pytest.approx(value)


FENCE = polygon(0.0, 0.0, 60.0) + [
    item(4, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 40.0, 40.0, 8.0)]
RALLY = [item(0, M.MAV_CMD_NAV_RALLY_POINT, 25.0, 0.0, z=12.0),
         item(1, M.MAV_CMD_NAV_RALLY_POINT, -50.0, 50.0, z=12.0)]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return tmp_path_factory.mktemp("fence") / "v.mission.json"


def test_upload_download_store_and_refusals(store):
    with VehicleProcess("--mission-file", str(store), speedup="4") as v:
        c = v.connect()
        ack = upload(c, M.MAV_MISSION_TYPE_FENCE, FENCE)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
        assert ack.mission_type == M.MAV_MISSION_TYPE_FENCE
        ack = upload(c, M.MAV_MISSION_TYPE_RALLY, RALLY)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
        got = download(c, M.MAV_MISSION_TYPE_FENCE)
        assert [g.command for g in got] == [f["command"] for f in FENCE]
        assert [(g.x, g.y) for g in got] == [(f["x"], f["y"]) for f in FENCE]
        assert got[4].param1 == pytest.approx(8.0)
        assert len(download(c, M.MAV_MISSION_TYPE_RALLY)) == 2
        assert len(download(c, M.MAV_MISSION_TYPE_MISSION)) == 1  # home only
        # the capabilities now claim fence and rally
        command(c, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        av = wait_for(c, "AUTOPILOT_VERSION", 5.0)
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
        # refusals, each keeping the old fence
        two = polygon(0.0, 0.0, 60.0)[:2]
        for it in two:
            it["param1"] = 2
        bad_cases = [
            (two, M.MAV_MISSION_INVALID_PARAM1),                       # < 3 vertices
            (polygon(0.0, 0.0, 60.0)[:3], M.MAV_MISSION_INVALID_PARAM1),  # count says 4
            ([item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 0, 0.0)],
             M.MAV_MISSION_INVALID_PARAM1),                            # radius 0
            ([item(0, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0.0)], M.MAV_MISSION_UNSUPPORTED),
            ([dict(item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 0, 50.0),
                   x=int(95e7))], M.MAV_MISSION_INVALID_PARAM5_X),    # latitude 95°
        ]
        for items, result in bad_cases:
            ack = upload(c, M.MAV_MISSION_TYPE_FENCE, items)
            assert ack is not None and ack.type == result, (items, ack)
        st = wait_for(c, "STATUSTEXT", 3.0, lambda m: m.text.startswith("Fence upload"))
        assert st is not None
        assert len(download(c, M.MAV_MISSION_TYPE_FENCE)) == len(FENCE)
        ack = upload(c, M.MAV_MISSION_TYPE_RALLY,
                     [item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 0, 50.0)])
        assert ack is not None and ack.type == M.MAV_MISSION_UNSUPPORTED
        assert len(download(c, M.MAV_MISSION_TYPE_RALLY)) == 2
    assert store.with_name("v.fence.json").exists() and store.with_name("v.rally.json").exists()
    # a restart loads them
    with VehicleProcess("--mission-file", str(store), speedup="4") as v2:
        c2 = v2.connect()
        assert len(download(c2, M.MAV_MISSION_TYPE_FENCE)) == len(FENCE)
        assert len(download(c2, M.MAV_MISSION_TYPE_RALLY)) == 2
        # clearing one type leaves the other
        drain(c2)
        c2.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_RALLY)
        ack = wait_for(c2, "MISSION_ACK", 5.0)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        assert download(c2, M.MAV_MISSION_TYPE_RALLY) == []
        assert len(download(c2, M.MAV_MISSION_TYPE_FENCE)) == len(FENCE)


def test_arming_refused_outside_inclusion_fence():
    with VehicleProcess(speedup="4") as v:
        c = v.connect()
        ack = upload(c, M.MAV_MISSION_TYPE_FENCE, polygon(200.0, 0.0, 50.0))
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        set_param(c, "FENCE_ENABLE", 1)
        sysst = wait_for(c, "SYS_STATUS", 5.0,
                         lambda m: m.onboard_control_sensors_present
                         & M.MAV_SYS_STATUS_GEOFENCE)
        assert sysst is not None and sysst.onboard_control_sensors_enabled \
            & M.MAV_SYS_STATUS_GEOFENCE
        assert wait_for(c, "FENCE_STATUS", 5.0) is not None
        assert wait_for(c, "SYS_STATUS", 20.0, lambda m: m.onboard_control_sensors_health
                        & M.MAV_SYS_STATUS_SENSOR_GPS) is not None
        assert set_mode(c, "GUIDED").result == M.MAV_RESULT_ACCEPTED
        drain(c)
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED
        st = wait_for(c, "STATUSTEXT", 3.0, lambda m: "breaching" in m.text)
        assert st is not None and "Vehicle breaching Polygon fence" in st.text, st
        # without the fence it arms (after the command de-duplication window)
        set_param(c, "FENCE_ENABLE", 0)
        t0 = wait_for(c, "SYSTEM_TIME", 5.0).time_boot_ms
        assert wait_for(c, "SYSTEM_TIME", 10.0, lambda m: m.time_boot_ms > t0 + 1500)
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def test_breach_rtls_to_nearest_rally_point():
    with VehicleProcess(speedup="4") as v:
        c = v.connect()
        ack = upload(c, M.MAV_MISSION_TYPE_RALLY, RALLY)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        for name, value in (("FENCE_ENABLE", 1), ("FENCE_TYPE", 2), ("FENCE_RADIUS", 30),
                            ("RTL_ALT_M", 8)):
            set_param(c, name, value)
        assert wait_armable(c)
        arm_and_takeoff(c, 6.0)
        # fly north out of the 30 m circle
        c.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 45.0, 0.0, -6.0,
            0, 0, 0, 0, 0, 0, 0, 0)
        st = wait_for(c, "STATUSTEXT", 60.0, lambda m: "breached" in m.text)
        assert st is not None and st.text == "Circle fence breached", st
        hb = wait_for(c, "HEARTBEAT", 10.0, lambda m: m.custom_mode == 6)  # RTL
        assert hb is not None
        assert wait_for(c, "HEARTBEAT", 5.0,
                        lambda m: m.system_status == M.MAV_STATE_CRITICAL) is not None
        fs = wait_for(c, "FENCE_STATUS", 5.0, lambda m: m.breach_status == 1)
        assert fs is not None and fs.breach_count >= 1
        assert fs.breach_type == M.FENCE_BREACH_BOUNDARY and fs.breach_time > 0
        sysst = wait_for(c, "SYS_STATUS", 5.0)
        assert not sysst.onboard_control_sensors_health & M.MAV_SYS_STATUS_GEOFENCE
        # back inside: cleared; it lands at the rally point 25 m north, not at home
        assert wait_for(c, "STATUSTEXT", 60.0,
                        lambda m: m.text == "Fence breach cleared") is not None
        hb = wait_for(c, "HEARTBEAT", 120.0,
                      lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None, "did not land"
        pos = wait_for(c, "LOCAL_POSITION_NED", 5.0)
        assert pos.x == pytest.approx(25.0, abs=2.0) and pos.y == pytest.approx(0.0, abs=2.0)
        fs = wait_for(c, "FENCE_STATUS", 5.0)
        assert fs.breach_status == 0
