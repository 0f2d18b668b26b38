"""The vehicle core (tools/vehicle_core.py, tools/core_kernel.py) flies the ticks it coasts
bit for bit as ``Simulation.tick`` does: two vehicles with the same seed fly the same
commands, one every tick in Python, one through the core, and every state array, the
estimate, the reference, the effort and the events agree after every call."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mavquad.flightcore.mission import MissionCmd, MissionItem
from mavquad.simulation import SimConfig, Simulation

ARRAYS = {
    "plant state": lambda s: s.plant.state,
    "rotor speeds": lambda s: s.plant.omega_rads,
    "plant outputs": lambda s: s.plant._acc,
    "sensor state": lambda s: s.sensors._st,
    "sensor streams": lambda s: s.sensors._rng,
    "GPS queue": lambda s: s.sensors._q,
    "estimator state": lambda s: s.fc.estimator._es,
    "GPS history": lambda s: s.fc.estimator._hist,
}
OBJECTS = {
    "estimate": lambda s: s.fc.est,
    "reference": lambda s: s.fc.reference,
    "effort": lambda s: s.fc.effort,
    "mixer": lambda s: s.fc.mix,
    "motor commands": lambda s: s.fc.omega_cmd,
    "moving point": lambda s: (s.fc.shaper.pos, s.fc.shaper.vel, s.fc.shaper.acc),
    "last GPS fix": lambda s: s.fc.last_gps,
    "last baro": lambda s: s.fc.last_baro,
    "last IMU": lambda s: s.fc.last_imu,
    "battery": lambda s: (s.plant.battery.consumed_mah, s.plant.battery.voltage_v),
    "battery monitor": lambda s: tuple(getattr(s.fc.battery, f)
                                       for f in type(s.fc.battery).__slots__),
    "statistics": lambda s: (s.fc.stats.ticks_airborne, s.fc.stats.ticks_saturated),
    "quiet since": lambda s: s.fc.land_detector.quiet_since_s,
    "time": lambda s: (s.t_s, s.ticks, s.fc.t_s),
}


class Pair:
    """Two vehicles of one seed: ``ref`` ticked in Python, ``sim`` through the core."""

    def __init__(self, controller: str) -> None:
        cfg = SimConfig(controller=controller, gains="tuned", seed=3)
        self.ref = Simulation(replace(cfg, coast=False))
        assert self.ref.core is None
        self.sim = Simulation(cfg)
        assert self.sim.core is not None

    def both(self, f) -> None:  # noqa: ANN001 - a command on both flight controllers
        ra, rb = f(self.ref.fc), f(self.sim.fc)
        assert ra == rb, (ra, rb)

    def fly(self, seconds: float) -> None:
        """Fly ``seconds`` on both, comparing after every call of the core."""
        n = int(round(seconds / self.sim.dt_s))
        core = self.sim.core
        while n > 0:
            k = core.advance(n)
            for _ in range(k):
                self.ref.tick()
            n -= k
            self.check()

    def check(self) -> None:
        a, b = self.ref, self.sim
        for name, get in ARRAYS.items():
            assert np.array_equal(get(a), get(b)), f"{name} differs at t = {a.t_s}"
        for name, get in OBJECTS.items():
            assert get(a) == get(b), f"{name} differs at t = {a.t_s}"
        assert [e.text for e in a.fc.drain_events()] == [e.text for e in b.fc.drain_events()]


def ready(pair: Pair) -> None:
    """Wait for the estimate, then GUIDED, arm and take off to 10 m."""
    for _ in range(100):
        pair.fly(0.1)
        if pair.sim.fc.est.position_ok:
            break
    pair.both(lambda fc: fc.set_mode("GUIDED").ok)
    pair.both(lambda fc: fc.arm().ok)
    pair.both(lambda fc: fc.takeoff(10.0).ok)
    pair.fly(8.0)


@pytest.mark.parametrize("controller", ["pid", "backstepping", "smc"])
def test_guided_and_auto_fly_bit_for_bit_through_the_core(controller: str) -> None:
    pair = Pair(controller)
    ready(pair)
    # a position target, a CONDITION_YAW turn on the way, a velocity setpoint that times out
    pair.both(lambda fc: fc.set_guided_target(pos_nwu_m=(6.0, -4.0, 12.0)).ok)
    pair.fly(2.0)
    pair.both(lambda fc: fc.condition_yaw(math.radians(60.0), math.radians(30.0), 1,
                                          False).ok)
    pair.fly(6.0)
    pair.both(lambda fc: fc.set_guided_target(vel_nwu_ms=(1.0, 0.5, 0.0)).ok)
    pair.fly(5.0)  # GUID_TIMEOUT (3 s): holds position
    # a mission: waypoints with radius and hold, a loiter, a speed change, a landing
    mission = [
        MissionItem(0, MissionCmd.NAV_WAYPOINT, (0.0, 0.0, 10.0)),
        MissionItem(1, MissionCmd.DO_CHANGE_SPEED, param2=4.0),
        MissionItem(2, MissionCmd.NAV_WAYPOINT, (8.0, 3.0, 11.0), param1=1.0, param2=0.5,
                    param4=math.radians(-45.0)),
        MissionItem(3, MissionCmd.NAV_LOITER_TIME, (8.0, 8.0, 10.0), param1=2.0),
        MissionItem(4, MissionCmd.NAV_LAND),
    ]
    pair.both(lambda fc: fc.set_mission(mission).ok)
    pair.both(lambda fc: fc.set_mode("AUTO").ok)
    pair.fly(40.0)
    assert not pair.sim.fc.armed, "the mission ends landed and disarmed"
    core = pair.sim.core
    # (the wait for the estimate, the take-off climb and the landing tick in Python)
    assert core.coasted > 0.3 * pair.sim.ticks, (core.coasted, pair.sim.ticks)


def test_rtl_and_an_auto_take_off_fly_bit_for_bit_through_the_core() -> None:
    """RTL's climb, return and descent; AUTO's take-off item flown from the ground, a
    waypoint and a landing; LAND from a hover (each phase change is a guard)."""
    pair = Pair("pid")
    ready(pair)
    pair.both(lambda fc: fc.set_guided_target(pos_nwu_m=(12.0, 9.0, 6.0)).ok)
    pair.fly(10.0)
    pair.both(lambda fc: fc.rtl().ok)
    pair.fly(40.0)
    assert not pair.sim.fc.armed, "RTL ends landed and disarmed"
    coasted = pair.sim.core.coasted
    mission = [
        MissionItem(0, MissionCmd.NAV_TAKEOFF, (math.nan, math.nan, 7.0)),
        MissionItem(1, MissionCmd.NAV_WAYPOINT, (-6.0, 4.0, 7.0)),
        MissionItem(2, MissionCmd.NAV_LAND, (-6.0, 8.0, 0.0)),
    ]
    pair.both(lambda fc: fc.set_mission(mission).ok)
    pair.both(lambda fc: fc.set_mode("GUIDED").ok)
    pair.both(lambda fc: fc.arm().ok)
    pair.both(lambda fc: fc.set_mode("AUTO").ok)
    pair.fly(40.0)
    assert not pair.sim.fc.armed, "the mission ends landed and disarmed"
    assert pair.sim.core.coasted > coasted + 4000  # (10 s of the mission at least)
    pair.both(lambda fc: fc.set_mode("GUIDED").ok)
    pair.both(lambda fc: fc.arm().ok)
    pair.both(lambda fc: fc.takeoff(4.0).ok)
    pair.fly(6.0)
    pair.both(lambda fc: fc.set_mode("LAND").ok)
    pair.fly(15.0)
    assert not pair.sim.fc.armed


def test_a_reboot_and_a_second_flight_stay_bit_for_bit() -> None:
    """The core finds the new estimator, sensors and law state after a reboot."""
    pair = Pair("pid")
    ready(pair)
    pair.both(lambda fc: fc.land().ok)
    pair.fly(15.0)
    assert not pair.sim.fc.armed
    pair.ref.reset()
    pair.sim.reset()
    pair.check()
    coasted = pair.sim.core.coasted
    ready(pair)
    pair.fly(3.0)
    assert pair.sim.core.coasted > coasted + 1000


def test_states_the_core_does_not_coast_tick_in_python() -> None:
    """Wind (a world that changes every tick) and BRAKE fly Simulation.tick: the same
    numbers, and no coasted tick."""
    from mavquad.sim_plant.environment import Environment

    pair = Pair("pid")
    for s in (pair.ref, pair.sim):
        s.plant.environment = Environment(wind_speed_ms=3.0, wind_turb_ms=0.5, seed=2)
    ready(pair)
    assert pair.sim.core.coasted == 0
    for s in (pair.ref, pair.sim):
        s.plant.environment = Environment()
    pair.fly(2.0)
    assert pair.sim.core.coasted > 0
    coasted = pair.sim.core.coasted
    pair.both(lambda fc: fc.set_mode("BRAKE").ok)
    pair.fly(2.0)
    assert pair.sim.core.coasted == coasted


def test_a_command_sent_just_after_a_poll_is_answered_within_the_poll_interval() -> None:
    """In lockstep the links are read every POLL_TICKS ticks while coasting: a
    COMMAND_LONG that arrives just after a read (sent by a hook that runs at the top of a
    core call, after its poll) gets its COMMAND_ACK at most POLL_TICKS + 1 ticks later,
    over a real UDP socket."""
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mav

    from mavquad import attach_mavlink
    from mavquad.vehicle_core import POLL_TICKS

    sim = Simulation(SimConfig(seed=4))
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.setblocking(False)
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    port = server.getsockname()[1]
    server.close()
    bridge = attach_mavlink(sim, [f"udpin:127.0.0.1:{port}"])
    link = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    link.robust_parsing = True

    def send(msg) -> None:  # noqa: ANN001
        client.sendto(msg.pack(link), ("127.0.0.1", port))

    def acks() -> list:
        got = []
        while True:
            try:
                data = client.recv(65536)
            except BlockingIOError:
                return got
            got += [m for m in link.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]

    class SendOnce:
        coastable = True
        armed_at = None

        def __call__(self, s: Simulation) -> None:
            if self.armed_at is None and s.core.coasted > 0:
                self.armed_at = s.ticks
                send(link.command_long_encode(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))

    try:
        send(link.heartbeat_encode(6, 8, 0, 0, 0))  # (the vehicle learns our address)
        sim.run_until(lambda s: s.fc.est.position_ok, 20.0)
        for f in (lambda: sim.fc.set_mode("GUIDED"), sim.fc.arm, lambda: sim.fc.takeoff(5.0)):
            assert f().ok
        sim.run_for(8.0)
        acks()
        hook = SendOnce()
        sim.hooks.append(hook)
        core = sim.core
        while hook.armed_at is None or not (got := acks()):
            assert sim.ticks < 40000, "no answer"
            core.advance(POLL_TICKS)
        assert got[0].command == 31000 and got[0].result == mav.MAV_RESULT_UNSUPPORTED
        assert sim.ticks - hook.armed_at <= POLL_TICKS + 1, sim.ticks - hook.armed_at
        assert core.coasted > 0
    finally:
        bridge.close()
        client.close()


def test_the_compiled_core_is_its_plain_function() -> None:
    """``core_kernel.coast`` run as plain Python (the template module itself, its law the
    PID) and its numba compilation give the same ticks from the same state, bit for bit."""
    from mavquad import core_kernel
    from mavquad.flightcore import coast as fcc

    sim = Simulation(SimConfig(controller="pid", gains="tuned", seed=7))
    sim.run_until(lambda s: s.fc.est.position_ok, 20.0)
    for f in (lambda: sim.fc.set_mode("GUIDED"), sim.fc.arm, lambda: sim.fc.takeoff(6.0)):
        assert f().ok
    sim.run_for(6.0)
    assert sim.fc.set_guided_target(pos_nwu_m=(3.0, -2.0, 7.0)).ok
    sim.run_for(0.5)
    core = sim.core
    assert core.coasted > 0 and core._bind() and fcc.program(sim.fc, core.p)
    core.p[fcc.P_BATT_NEXT] = math.inf
    core.p[fcc.P_SEND_AT] = core.p[fcc.P_T_AFTER] = math.inf
    core.p[fcc.P_WMIN] = sim.plant.omega_min
    core.p[fcc.P_WMAX] = sim.plant.omega_max
    core.p[fcc.P_BSTEP] = 0.02 - 1e-9
    n0 = sim.plant._n_steps

    def copies() -> list:
        return [a.copy() if isinstance(a, np.ndarray) else a for a in core._arrays]

    plain, compiled = copies(), copies()
    compiled[19] = compiled[18].view(np.float64)  # (the law state's float view, re-made)
    plain[19] = plain[18].view(np.float64)
    core._coast(n0, 40, 0, *compiled)
    core_kernel.coast(n0, 40, 0, *plain)
    assert compiled[22][fcc.IO_K] == plain[22][fcc.IO_K] == 40
    for i, (a, b) in enumerate(zip(plain, compiled, strict=True)):
        if isinstance(a, np.ndarray) and a.dtype.names is None:
            assert np.array_equal(a, b, equal_nan=True), i
    assert plain[18].tobytes() == compiled[18].tobytes()


def test_a_battery_failsafe_while_coasting_is_the_ticked_one() -> None:
    """The battery monitor's readings are taken at the top of a core call; the one that
    raises the low-battery failsafe (RTL) makes that tick Python's, bit for bit."""
    pair = Pair("pid")
    ready(pair)
    volts = pair.sim.fc.battery.voltage_v
    for s in (pair.ref, pair.sim):
        assert s.params.set("BATT_LOW_TIMER", 1.0, save=False).ok
        assert s.params.set("BATT_LOW_VOLT", volts + 0.2, save=False).ok
    pair.fly(4.0)
    assert pair.sim.fc.battery.failsafe > 0 and pair.sim.fc.mode.name == "RTL"
    pair.fly(4.0)
    assert pair.sim.core.coasted > 0
