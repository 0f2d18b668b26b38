"""EKF_STATUS_REPORT (mavlink_bridge/ekf_status.py): the flags and "variances" ArduCopter's
EKF3 reports, computed from the in-process vehicle's estimator (lockstep, no sockets), and
its place in the stream table (EXTRA3, as ArduCopter)."""

from __future__ import annotations

import os
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from mavquad.flightcore.types import StateEstimate  # noqa: E402
from mavquad.mavlink_bridge import frames  # noqa: E402
from mavquad.mavlink_bridge.ekf_status import (  # noqa: E402
    GPS_GLITCHING,
    HEALTHY_GPS_FLAGS,
    build_ekf_status_report,
    ekf_flags,
)
from mavquad.mavlink_bridge.telemetry import (  # noqa: E402
    STREAM_BY_ID,
    STREAM_GROUPS,
    StreamSchedule,
    TelemetryContext,
)
from mavquad.simulation import SimConfig, Simulation  # noqa: E402

NO_GPS_FLAGS = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT
                | M.EKF_POS_VERT_ABS | M.EKF_CONST_POS_MODE)


def _report(sim: Simulation, ctx: TelemetryContext | None = None) -> object:
    if ctx is None:
        ctx = TelemetryContext(sim.fc, frames.GeoOrigin(47.397742, 8.545594, 488.0), 0)
    ctx.now_s = sim.fc.t_s
    return build_ekf_status_report(ctx, sim.fc.telemetry())


def _dronekit_ekf_ok(flags: int, armed: bool) -> bool:
    """DroneKit 2.9.2's Vehicle.ekf_ok (dronekit/__init__.py)."""
    if armed:
        return bool(flags & M.EKF_POS_HORIZ_ABS) and not flags & M.EKF_CONST_POS_MODE
    return bool(flags & M.EKF_POS_HORIZ_ABS or flags & M.EKF_PRED_POS_HORIZ_ABS)


def test_flag_mapping() -> None:
    assert HEALTHY_GPS_FLAGS == 831 and NO_GPS_FLAGS == 167  # ArduCopter's two usual values
    good = StateEstimate(attitude_ok=True, altitude_ok=True, position_ok=True)
    assert ekf_flags(good) == HEALTHY_GPS_FLAGS
    assert ekf_flags(good, pos_ratio=1.5) == HEALTHY_GPS_FLAGS | GPS_GLITCHING
    no_gps = StateEstimate(attitude_ok=True, altitude_ok=True, position_ok=False)
    assert ekf_flags(no_gps) == NO_GPS_FLAGS
    assert ekf_flags(StateEstimate(), initialised=False) == M.EKF_UNINITIALIZED
    assert ekf_flags(StateEstimate(), initialised=True) == 0
    assert _dronekit_ekf_ok(HEALTHY_GPS_FLAGS, armed=True)
    assert not _dronekit_ekf_ok(NO_GPS_FLAGS, armed=False)


def test_stream_is_extra3_at_1hz() -> None:
    d = STREAM_BY_ID[M.MAVLINK_MSG_ID_EKF_STATUS_REPORT]
    assert d.group == M.MAV_DATA_STREAM_EXTRA3 and d.default_hz == 1.0
    assert M.MAVLINK_MSG_ID_EKF_STATUS_REPORT in STREAM_GROUPS[M.MAV_DATA_STREAM_EXTRA3]
    assert M.MAVLINK_MSG_ID_EKF_STATUS_REPORT in STREAM_GROUPS[M.MAV_DATA_STREAM_ALL]
    assert StreamSchedule(0.0).rate_hz(M.MAVLINK_MSG_ID_EKF_STATUS_REPORT) == 1.0


def test_perfect_sensing_reports_a_healthy_ekf() -> None:
    sim = Simulation(SimConfig(sensors="perfect"))
    sim.run_for(0.1)
    m = _report(sim)
    assert m.flags == HEALTHY_GPS_FLAGS
    assert (m.velocity_variance, m.pos_horiz_variance, m.pos_vert_variance,
            m.compass_variance) == (0.0, 0.0, 0.0, 0.0)


def test_noisy_estimator_boot_health_and_gps_loss() -> None:
    """Uninitialised at boot, healthy once the estimator has converged (small ratios),
    and back to constant-position mode within seconds of SIM_GPS1_ENABLE = 0."""
    sim = Simulation(SimConfig(sensors="noisy", seed=3))
    ctx = TelemetryContext(sim.fc, frames.GeoOrigin(47.397742, 8.545594, 488.0), 0)
    assert _report(sim, ctx).flags == M.EKF_UNINITIALIZED
    assert sim.run_until(lambda s: s.fc.telemetry().estimate.position_ok, 10.0)
    sim.run_for(2.0)
    m = _report(sim, ctx)
    assert m.flags == HEALTHY_GPS_FLAGS, hex(m.flags)
    for v in (m.velocity_variance, m.pos_horiz_variance, m.pos_vert_variance,
              m.compass_variance):
        assert 0.0 <= v < 0.3, m
    assert m.velocity_variance > 0.0 and m.compass_variance > 0.0  # really computed
    assert sim.params.set("SIM_GPS1_ENABLE", 0).ok
    assert sim.run_until(lambda s: not s.fc.telemetry().estimate.position_ok, 5.0)
    m = _report(sim, ctx)
    assert m.flags == NO_GPS_FLAGS, hex(m.flags)
    assert not _dronekit_ekf_ok(m.flags, armed=False)
    assert sim.params.set("SIM_GPS1_ENABLE", 1).ok
    assert sim.run_until(lambda s: s.fc.telemetry().estimate.position_ok, 10.0)
    assert _report(sim, ctx).flags == HEALTHY_GPS_FLAGS


def test_gps_glitch_raises_the_position_variance() -> None:
    """A 50 m GPS jump (SIM_GPS1_GLTCH_X) is rejected by the innovation gate: the position
    "variance" goes above 1 (ArduCopter's EKF failsafe threshold is 0.8) while the flags
    still say GPS-aided, with EKF3's glitching bit."""
    sim = Simulation(SimConfig(sensors="noisy", seed=4))
    assert sim.run_until(lambda s: s.fc.telemetry().estimate.position_ok, 10.0)
    sim.run_for(1.0)
    ctx = TelemetryContext(sim.fc, frames.GeoOrigin(47.397742, 8.545594, 488.0), 0)
    assert sim.params.set("SIM_GPS1_GLTCH_X", 0.00045).ok  # 50 m north
    assert sim.run_until(lambda s: s.fc.estimator.pos_test_ratio > 1.0, 2.0)
    m = _report(sim, ctx)
    assert m.pos_horiz_variance > 1.0
    assert m.flags & GPS_GLITCHING and m.flags & M.EKF_POS_HORIZ_ABS


def test_requestable_on_the_wire() -> None:
    """SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM (EXTRA3) set its rate, as for any
    stream; a real UDP loopback client on an in-process vehicle in lockstep."""
    from mavquad.fuzz_mavlink import LoopbackClient, free_udp_port
    from mavquad.mavlink_bridge.bridge import Bridge

    sim = Simulation(SimConfig(sensors="perfect"))
    port = free_udp_port()
    bridge = Bridge(sim.fc, sim.clock, [f"udpin:127.0.0.1:{port}"], log=lambda s: None)
    sim.attach_bridge(bridge)
    c = LoopbackClient(port)
    rate = int(sim.cfg.loop_rate_hz)

    def count(seconds: float) -> list:
        got = []
        for _ in range(int(seconds * rate)):
            sim.tick()
            got += [m for m in c.receive() if m.get_type() == "EKF_STATUS_REPORT"]
        return got
    try:
        c.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        # a new loopback peer's streams start once its packets have not bounced for
        # links.CONFIRM_S of *wall* time, which lockstep ticks may outrun: wait for the first
        deadline = time.monotonic() + 10.0
        while not count(0.1) and time.monotonic() < deadline:
            pass
        got = count(3.0)
        assert 2 <= len(got) <= 4 and got[-1].flags == HEALTHY_GPS_FLAGS  # 1 Hz by default
        c.send(M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
            100_000, 0, 0, 0, 0, 0))
        count(0.1)
        assert 18 <= len(count(2.0)) <= 22  # 10 Hz
        c.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA3, 4, 0))
        count(0.1)
        assert count(2.0) == []  # EXTRA3 stopped
    finally:
        c.close()
        bridge.close()
