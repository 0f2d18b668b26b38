"""Unit checks of the bridge's pure parts: the frame conversions of SPEC §2 (against
rotation matrices), flat-earth geodesy, stream scheduling and mission item conversion.
(The physical pinning of each row is in test_bridge_flight.py.)"""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from mavquad.flightcore.mission import MissionCmd
from mavquad.mavlink_bridge import frames
from mavquad.mavlink_bridge.missions import ItemError, RawItem, flight_item
from mavquad.mavlink_bridge.telemetry import StreamSchedule

T = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))


def _mat(a, b):
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3))
                 for i in range(3))


def _zyx(roll, pitch, yaw):
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = ((cy, -sy, 0.0), (sy, cy, 0.0), (0.0, 0.0, 1.0))
    ry = ((cp, 0.0, sp), (0.0, 1.0, 0.0), (-sp, 0.0, cp))
    rx = ((1.0, 0.0, 0.0), (0.0, cr, -sr), (0.0, sr, cr))
    return _mat(rz, _mat(ry, rx))


def test_euler_row_matches_rotation_matrices():
    rng = random.Random(1)
    for _ in range(200):
        th = (rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-3.1, 3.1))
        c_nwu = _zyx(*th)
        c_ned = _mat(T, _mat(c_nwu, T))
        mav = frames.mav_euler_from_thesis(th)
        expect = _zyx(*mav)
        for i in range(3):
            for j in range(3):
                assert c_ned[i][j] == pytest.approx(expect[i][j], abs=1e-12)
        back = frames.thesis_euler_from_mav(*mav)
        assert back == pytest.approx(frames.thesis_euler_from_mav(*mav))
        assert back[0] == pytest.approx(th[0]) and back[1] == pytest.approx(th[1])
        assert frames.wrap_pi(back[2] - th[2]) == pytest.approx(0.0, abs=1e-12)
        q = frames.quat_from_euler(*mav)
        assert frames.euler_from_quat(q) == pytest.approx(mav, abs=1e-9)


def test_vectors_rates_and_specific_force():
    assert frames.ned_from_nwu((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    assert frames.frd_from_flu((0.0, 0.0, 9.81)) == (0.0, -0.0, -9.81)  # at rest: (0,0,−g)
    assert frames.nwu_from_ned(frames.ned_from_nwu((4.0, -5.0, 6.0))) == (4.0, -5.0, 6.0)
    # a counter-clockwise thesis yaw of +90° is a compass heading of 270°
    assert frames.heading_deg_from_thesis(math.pi / 2) == pytest.approx(270.0)
    assert frames.heading_deg_from_thesis(-math.pi / 2) == pytest.approx(90.0)
    assert frames.wrap_pi(math.pi) == pytest.approx(math.pi)
    assert frames.wrap_pi(-math.pi) == pytest.approx(math.pi)
    n, e = frames.body_yaw_rotate_ne(1.0, 0.0, math.pi / 2)  # facing east, forward = east
    assert (n, e) == pytest.approx((0.0, 1.0), abs=1e-12)


def test_geodesy_round_trip_and_directions():
    o = frames.GeoOrigin(47.397742, 8.545594, 488.0)
    lat, lon, alt = o.global_from_nwu((100.0, 50.0, 10.0))
    assert lat > o.lat_deg and lon < o.lon_deg and alt == pytest.approx(498.0)
    assert (lat - o.lat_deg) * frames.M_PER_DEG == pytest.approx(100.0)
    back = o.nwu_from_global(lat, lon, alt)
    assert back == pytest.approx((100.0, 50.0, 10.0), abs=1e-6)
    li, lo, am = o.global_int_from_nwu((0.0, 0.0, 0.0))
    assert (li, lo, am) == (473977420, 85455940, 488000)
    with pytest.raises(ValueError):
        frames.GeoOrigin(95.0, 0.0, 0.0)


@pytest.mark.parametrize("hz", [1.0, 4.0, 10.0, 30.0, 47.0, 200.0])
def test_stream_schedule_holds_rates(hz):
    s = StreamSchedule(0.0)
    s.set_rate(30, hz, 0.0)  # ATTITUDE
    n = 0
    dt = 1.0 / 400.0
    for k in range(1, 400 * 60 + 1):
        t = k * dt
        if t >= s.next_due:
            n += s.pop_due(t).count(30)
    assert abs(n - hz * 60.0) <= 1.0  # exact to the fencepost


def test_stream_schedule_off_and_default():
    s = StreamSchedule(0.0)
    assert s.rate_hz(30) == pytest.approx(10.0)
    s.set_rate(30, 0.0, 1.0)
    assert s.rate_hz(30) == 0.0
    s.set_rate(30, None, 1.0)
    assert s.rate_hz(30) == pytest.approx(10.0)


def test_mission_item_conversion():
    o = frames.GeoOrigin(47.397742, 8.545594, 488.0)
    lat, lon, _ = o.global_from_nwu((10.0, -20.0, 0.0))  # 10 m north, 20 m east
    wp = flight_item(0, RawItem(6, 16, 2.0, 1.5, 0.0, 90.0, lat, lon, 7.0), o)
    assert wp.cmd == MissionCmd.NAV_WAYPOINT
    assert wp.pos_nwu_m == pytest.approx((10.0, -20.0, 7.0), abs=1e-6)
    assert wp.param1 == 2.0 and wp.param2 == 1.5
    assert wp.param4 == pytest.approx(-math.pi / 2)  # heading east → ψ = −90°
    amsl = flight_item(0, RawItem(0, 16, 0, 0, 0, math.nan, lat, lon, 498.0), o)
    assert amsl.pos_nwu_m[2] == pytest.approx(10.0)
    local = flight_item(0, RawItem(1, 16, 0, 0, 0, 0, 3.0, 4.0, -5.0), o)
    assert local.pos_nwu_m == pytest.approx((3.0, -4.0, 5.0))
    to = flight_item(0, RawItem(3, 22, math.nan, math.nan, math.nan, math.nan, 0, 0, 5.0), o)
    assert to.pos_nwu_m[2] == 5.0 and math.isnan(to.pos_nwu_m[0])
    jump = flight_item(3, RawItem(2, 177, 2.0, 3.0, 0, 0, 0, 0, 0), o)
    assert jump.param1 == 1.0 and jump.param2 == 3.0
    for bad, result in [
        (RawItem(6, 16, math.inf, 0, 0, 0, lat, lon, 5.0), M.MAV_MISSION_INVALID_PARAM1),
        (RawItem(6, 31000, 0, 0, 0, 0, lat, lon, 5.0), M.MAV_MISSION_UNSUPPORTED),
        (RawItem(99, 16, 0, 0, 0, 0, lat, lon, 5.0), M.MAV_MISSION_UNSUPPORTED_FRAME),
        (RawItem(6, 16, 0, 0, 0, 0, 95.0, lon, 5.0), M.MAV_MISSION_INVALID_PARAM5_X),
        (RawItem(6, 16, 0, 0, 0, 0, lat, lon, math.inf), M.MAV_MISSION_INVALID_PARAM7),
        (RawItem(6, 22, 0, 0, 0, 0, 0, 0, 0.0), M.MAV_MISSION_INVALID_PARAM7),
    ]:
        with pytest.raises(ItemError) as e:
            flight_item(0, bad, o)
        assert e.value.result == result
