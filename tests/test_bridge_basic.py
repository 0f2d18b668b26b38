"""The bridge's protocol services against a real emulator process and pymavlink clients:
heartbeat, identity, parameters, commands, streams, timesync, an FTP NAK, garbage, two GCSs."""

from __future__ import annotations

import math
import socket
import time

import pytest

from mavquad.pytest_plugin import M, VehicleProcess, command, drain, set_mode, wait_for


@pytest.fixture(scope="module")
def vehicle():
    with VehicleProcess(speedup="1") as v:
        yield v


@pytest.fixture(scope="module")
def gcs(vehicle):
    return vehicle.connect()


def test_heartbeat_fields_and_first_heartbeat_time(vehicle, gcs):
    # the process was started by the fixture; the first heartbeat must not be slow
    hb = wait_for(gcs, "HEARTBEAT", 3.0)
    assert hb is not None
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.mavlink_version == 3
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.get_header().mlen is not None
    assert gcs.mavlink20(), "vehicle must speak MAVLink 2"
    # 1 Hz on the simulated clock
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 3.05:
        if wait_for(gcs, "HEARTBEAT", 1.5) is not None:
            n += 1
    assert 2 <= n <= 4


def test_autopilot_version(gcs):
    ack = command(gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    av = wait_for(gcs, "AUTOPILOT_VERSION", 2.0)
    assert av is not None
    caps = av.capabilities
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
                M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT):
        assert caps & bit
    assert caps & M.MAV_PROTOCOL_CAPABILITY_FTP  # tests/test_ftp.py
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    # ArduCopter 4.7.0 as a development build (QGroundControl's latest-stable check runs
    # only for OFFICIAL); mavquad's own version in the middleware field
    assert av.flight_sw_version == (4 << 24 | 7 << 16 | M.FIRMWARE_VERSION_TYPE_DEV)
    assert av.middleware_sw_version & 0xFF == M.FIRMWARE_VERSION_TYPE_OFFICIAL
    ack = command(gcs, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert wait_for(gcs, "AUTOPILOT_VERSION", 2.0) is not None


def test_home_position_on_request(gcs):
    ack = command(gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    home = wait_for(gcs, "HOME_POSITION", 2.0)
    assert home is not None
    assert abs(home.latitude - 473977420) < 100 and abs(home.longitude - 85455940) < 100
    assert abs(home.altitude - 488000) < 500
    ack = command(gcs, M.MAV_CMD_GET_HOME_POSITION)
    assert ack.result == M.MAV_RESULT_ACCEPTED


def test_do_set_home_moves_home_position(gcs):
    lat, lon = 47.3980, 8.5460
    ack = command(gcs, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, 500.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    deadline = time.time() + 5.0
    home = None
    while time.time() < deadline:
        home = wait_for(gcs, "HOME_POSITION", 1.0)
        if home is not None and abs(home.latitude - int(lat * 1e7)) < 20:
            break
    assert home is not None and abs(home.latitude - int(lat * 1e7)) < 20
    assert abs(home.longitude - int(lon * 1e7)) < 20 and abs(home.altitude - 500000) < 50
    bad = command(gcs, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 95.0, lon, 500.0)
    assert bad.result == M.MAV_RESULT_DENIED
    ack = command(gcs, M.MAV_CMD_DO_SET_HOME, 1)  # back to here
    assert ack.result == M.MAV_RESULT_ACCEPTED


def test_command_ack_addressed_to_requester_and_unknown_unsupported(gcs):
    ack = command(gcs, 31999)  # no such command
    assert ack is not None
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert ack.target_system == 255 and ack.target_component == 190
    assert ack.get_srcComponent() == 1


def test_do_send_banner_acked_then_the_banner(gcs):
    """MAV_CMD_DO_SEND_BANNER, as ArduPilot answers it: ACCEPTED, then the version banner
    (the STATUSTEXT the vehicle sends at start)."""
    drain(gcs)
    ack = command(gcs, M.MAV_CMD_DO_SEND_BANNER)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    st = wait_for(gcs, "STATUSTEXT", 2.0, lambda m: m.text.startswith("mavquad "))
    assert st is not None and st.severity == M.MAV_SEVERITY_INFO


def test_command_to_other_system_is_ignored(gcs):
    drain(gcs)
    gcs.mav.command_long_send(42, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
    assert wait_for(gcs, "COMMAND_ACK", 1.0) is None


def test_param_list_complete(gcs):
    drain(gcs)
    t0 = time.monotonic()
    gcs.mav.param_request_list_send(1, 1)
    got: dict[int, object] = {}
    count = None
    while time.monotonic() - t0 < 5.0:
        m = wait_for(gcs, "PARAM_VALUE", 1.0)
        if m is None:
            break
        count = m.param_count
        got[m.param_index] = m
        if len(got) == count:
            break
    assert count is not None and count > 10
    assert sorted(got) == list(range(count))  # (every one, within the 5 s: no speed asserted)
    names = {m.param_id for m in got.values()}
    assert "WP_SPD" in names and "CTRL_TYPE" in names
    ctrl = next(m for m in got.values() if m.param_id == "CTRL_TYPE")
    assert ctrl.param_type == M.MAV_PARAM_TYPE_INT32
    speed = next(m for m in got.values() if m.param_id == "WP_SPD")
    assert speed.param_type == M.MAV_PARAM_TYPE_REAL32


def _param_set(gcs, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32):
    drain(gcs)
    gcs.mav.param_set_send(1, 1, name.encode(), value, ptype)
    return wait_for(gcs, "PARAM_VALUE", 2.0, lambda m: m.param_id == name)


def test_param_read_by_name_and_index(gcs):
    drain(gcs)
    gcs.mav.param_request_read_send(1, 1, b"WP_SPD", -1)
    m = wait_for(gcs, "PARAM_VALUE", 2.0, lambda m: m.param_id == "WP_SPD")
    assert m is not None
    gcs.mav.param_request_read_send(1, 1, b"", m.param_index)
    m2 = wait_for(gcs, "PARAM_VALUE", 2.0, lambda x: x.param_index == m.param_index)
    assert m2 is not None and m2.param_id == "WP_SPD"


def test_param_set_accepted_refused_nan_and_int_type(gcs):
    m = _param_set(gcs, "WP_SPD", 6.5)
    assert m is not None and m.param_value == pytest.approx(6.5)
    # out of range: echo of the old value and a reason
    drain(gcs)
    gcs.mav.param_set_send(1, 1, b"WP_SPD", 1000.0, M.MAV_PARAM_TYPE_REAL32)
    echo = wait_for(gcs, "PARAM_VALUE", 2.0, lambda x: x.param_id == "WP_SPD")
    assert echo is not None and echo.param_value == pytest.approx(6.5)
    st = wait_for(gcs, "STATUSTEXT", 2.0, lambda x: "WP_SPD" in x.text)
    assert st is not None
    # NaN
    m = _param_set(gcs, "WP_SPD", math.nan)
    assert m is not None and m.param_value == pytest.approx(6.5)
    # integer parameter sent as REAL32 keeps INT32
    m = _param_set(gcs, "CTRL_TYPE", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert m is not None and m.param_type == M.MAV_PARAM_TYPE_INT32 and m.param_value == 1.0
    m = _param_set(gcs, "CTRL_TYPE", 1.5)  # not a whole number: refused
    assert m is not None and m.param_value == 1.0
    m = _param_set(gcs, "CTRL_TYPE", 0.0, M.MAV_PARAM_TYPE_INT32)
    assert m is not None and m.param_value == 0.0
    m = _param_set(gcs, "WP_SPD", 5.0)
    assert m is not None and m.param_value == pytest.approx(5.0)


def test_arm_refused_with_reason_in_unarmable_mode(gcs):
    ack = set_mode(gcs, "LAND")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    hb = wait_for(gcs, "HEARTBEAT", 3.0, lambda m: m.custom_mode == 9)
    assert hb is not None
    drain(gcs)
    ack = command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_FAILED
    st = wait_for(gcs, "STATUSTEXT", 2.0, lambda m: "Arm" in m.text)
    assert st is not None and "LAND" in st.text
    ack = set_mode(gcs, "STABILIZE")
    assert ack.result == M.MAV_RESULT_ACCEPTED


def test_set_mode_message_answered_with_command_11(gcs):
    drain(gcs)
    gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2)  # ALT_HOLD
    ack = wait_for(gcs, "COMMAND_ACK", 2.0, lambda m: m.command == 11)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert wait_for(gcs, "HEARTBEAT", 3.0, lambda m: m.custom_mode == 2) is not None
    gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 77)  # no such mode
    ack = wait_for(gcs, "COMMAND_ACK", 2.0, lambda m: m.command == 11)
    assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED
    assert set_mode(gcs, "STABILIZE").result == M.MAV_RESULT_ACCEPTED


def _rate(gcs, mtype: str, seconds: float) -> float:
    """Messages per simulated second, from their own time_boot_ms stamps."""
    drain(gcs)
    first = wait_for(gcs, mtype, 2.0)
    assert first is not None
    t0 = first.time_boot_ms
    n = 0
    while True:
        m = wait_for(gcs, mtype, 2.0)
        assert m is not None
        if m.time_boot_ms - t0 >= seconds * 1000.0:
            break
        n += 1
    return (n + 1) / seconds


def test_set_message_interval_measured(gcs):
    ack = command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 40000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    hz = _rate(gcs, "ATTITUDE", 3.0)
    assert hz == pytest.approx(25.0, rel=0.10)
    ack = command(gcs, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    mi = wait_for(gcs, "MESSAGE_INTERVAL", 2.0)
    assert mi is not None and mi.interval_us == 40000
    # -1 disables
    command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, -1)
    time.sleep(0.3)
    drain(gcs)
    assert wait_for(gcs, "VFR_HUD", 1.5) is None
    # 0 restores the default
    command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 0)
    assert wait_for(gcs, "VFR_HUD", 1.5) is not None
    command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0)
    # a message this vehicle cannot stream
    ack = command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_DISTANCE_SENSOR, 1e5)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_request_data_stream(gcs):
    gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 10, 1)
    hz = _rate(gcs, "GLOBAL_POSITION_INT", 2.0)
    assert hz == pytest.approx(10.0, rel=0.10)
    gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 0, 0)
    time.sleep(0.3)
    drain(gcs)
    assert wait_for(gcs, "GLOBAL_POSITION_INT", 1.5) is None
    gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 4, 1)
    assert wait_for(gcs, "GLOBAL_POSITION_INT", 1.5) is not None


def test_timesync(gcs):
    drain(gcs)
    gcs.mav.timesync_send(0, 123456789)
    ts = wait_for(gcs, "TIMESYNC", 2.0, lambda m: m.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0
    st = wait_for(gcs, "SYSTEM_TIME", 2.0)
    assert st is not None and st.time_unix_usec > 1.6e15
    assert abs(ts.tc1 / 1e6 - st.time_boot_ms) < 3000


def test_duplicate_command_not_executed_twice(gcs):
    # CONDITION_YAW relative is not idempotent: a duplicate must not turn twice.
    # Outside GUIDED it is refused; the FAILED answer itself must come back twice, and the
    # second STATUSTEXT must not appear (the command was not executed again).
    drain(gcs)
    a1 = command(gcs, M.MAV_CMD_CONDITION_YAW, 30, 10, 1, 1)
    a2 = command(gcs, M.MAV_CMD_CONDITION_YAW, 30, 10, 1, 1, confirmation=1)
    assert a1 is not None and a2 is not None and a1.result == a2.result
    texts = []
    end = time.monotonic() + 0.8
    while time.monotonic() < end:
        m = wait_for(gcs, "STATUSTEXT", 0.3)
        if m is not None and "CONDITION_YAW" in m.text:
            texts.append(m.text)
    assert len(texts) <= 1


def test_ftp_nak(gcs):
    drain(gcs)
    payload = bytearray(251)
    # seq 7, session 0, opcode OpenFileRO (4), size, req_opcode, burst, pad, offset;
    # a path that does not exist (the server itself: tests/test_ftp.py)
    path = b"@PARAM/nothing.pck"
    payload[0:12] = bytes([7, 0, 0, 4, len(path), 0, 0, 0, 0, 0, 0, 0])
    payload[12:12 + len(path)] = path
    gcs.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
    m = wait_for(gcs, "FILE_TRANSFER_PROTOCOL", 2.0)
    assert m is not None
    p = bytes(bytearray(m.payload))
    seq = p[0] | p[1] << 8
    assert seq == 8 and p[3] == 129 and p[5] == 4 and p[4] == 1 and p[12] == 10
    assert m.target_system == 255 and m.target_component == 190


def test_garbage_and_malformed_packets_do_not_break_it(vehicle, gcs):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        addr = ("127.0.0.1", vehicle.listen_port)
        sock.sendto(bytes(range(256)) * 8, addr)
        sock.sendto(b"\xfd\x09\x00\x00\x00\xff\x00\x4c\x00\x00" + b"\x00" * 20, addr)  # bad CRC
        sock.sendto(b"\xfe" * 300, addr)
        # a valid COMMAND_LONG with a corrupted checksum
        from pymavlink.dialects.v20 import ardupilotmega as mav2
        enc = mav2.MAVLink(None, 255, 190)
        good = bytearray(mav2.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
                         .pack(enc))
        good[-1] ^= 0xFF
        sock.sendto(bytes(good), addr)
        # a packet truncated in the middle
        sock.sendto(bytes(good[:10]), addr)
    finally:
        sock.close()
    drain(gcs)
    assert wait_for(gcs, "ATTITUDE", 2.0) is not None
    ack = command(gcs, 31999)
    assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
    st = wait_for(gcs, "SYS_STATUS", 3.0)
    assert st is not None and st.errors_comm >= 1
    assert vehicle.proc.poll() is None


def test_two_ground_stations(vehicle, gcs):
    qgc = vehicle.listen()  # udpin on the vehicle's --out port, like QGroundControl
    assert wait_for(qgc, "ATTITUDE", 2.0) is not None
    assert wait_for(gcs, "ATTITUDE", 2.0) is not None
    drain(qgc)
    drain(gcs)
    # qgc asks: only qgc gets the answer
    qgc.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = wait_for(qgc, "COMMAND_ACK", 2.0)
    assert ack is not None and ack.target_component == 191
    assert wait_for(gcs, "COMMAND_ACK", 0.7) is None
    # a PARAM_SET echo goes to everyone
    gcs.mav.param_set_send(1, 1, b"WP_RADIUS_M", 1.5, M.MAV_PARAM_TYPE_REAL32)
    assert wait_for(gcs, "PARAM_VALUE", 2.0, lambda m: m.param_id == "WP_RADIUS_M")
    assert wait_for(qgc, "PARAM_VALUE", 2.0, lambda m: m.param_id == "WP_RADIUS_M")
