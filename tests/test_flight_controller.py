"""The flight controller flying the plant: arming, modes, supervisor, determinism."""

from __future__ import annotations

import math

import pytest

from mavquad.flightcore.mission import MissionCmd, MissionItem
from mavquad.flightcore.types import Reference, XyMode, ZMode
from mavquad.launch import AutoTakeoff
from mavquad.sim_plant.environment import Environment, MotorFault
from mavquad.simulation import Runner, SimConfig, Simulation


def _airborne(alt: float = 10.0, **cfg) -> Simulation:
    sim = Simulation(SimConfig(**cfg))
    sim.hooks.append(AutoTakeoff(alt, lambda _t: None))
    ok = sim.run_until(lambda s: abs(s.plant.truth().pos_nwu_m[2] - alt) < 0.1
                       and not s.fc.landed, 30.0)
    assert ok, sim.fc.drain_events()
    sim.run_for(3.0)
    return sim


def test_disarmed_motors_are_stopped_and_arming_waits_for_the_estimator() -> None:
    sim = Simulation(SimConfig(sensors="noisy"))
    sim.run_for(0.01)
    assert sim.fc.omega_cmd == (0.0, 0.0, 0.0, 0.0)
    r = sim.fc.arm()
    assert not r.ok and r.reason  # estimator not ready at power-up
    assert any("Arm:" in e.text for e in sim.fc.drain_events())
    sim.run_for(5.0)
    assert sim.fc.arm().ok
    sim.run_for(0.1)
    spin = sim.fc.p("MOT_SPIN_ARM") * 320.0
    assert sim.fc.omega_cmd == pytest.approx((spin,) * 4)  # spin-arm speed on the ground
    assert sim.plant.on_ground


def test_guided_needs_a_position_estimate() -> None:
    sim = Simulation(SimConfig(sensors="noisy"))
    sim.run_for(0.1)
    r = sim.fc.set_mode("GUIDED")
    assert not r.ok and "position" in r.reason


def test_takeoff_hold_land_disarm() -> None:
    sim = _airborne(5.0, sensors="perfect")
    t = sim.plant.truth()
    assert t.pos_nwu_m[2] == pytest.approx(5.0, abs=0.05)
    assert sim.fc.land().ok
    assert sim.run_until(lambda s: not s.fc.armed, 30.0)
    assert sim.plant.on_ground and not sim.plant.crashed
    assert [e.kind for e in sim.plant.events] == ["takeoff", "touchdown"]


def test_disarm_in_flight_refused_unless_forced() -> None:
    sim = _airborne(5.0, sensors="perfect")
    r = sim.fc.disarm()
    assert not r.ok and sim.fc.armed
    assert sim.fc.disarm(force=True).ok
    sim.run_for(0.01)
    assert sim.fc.omega_cmd == (0.0, 0.0, 0.0, 0.0)


def test_rtl_returns_home_and_lands() -> None:
    sim = _airborne(5.0, sensors="perfect")
    sim.fc.set_guided_target(pos_nwu_m=(15.0, -10.0, 8.0))
    sim.run_for(12.0)
    assert math.dist(sim.plant.truth().pos_nwu_m, (15.0, -10.0, 8.0)) < 0.3
    assert sim.fc.rtl().ok
    assert sim.run_until(lambda s: not s.fc.armed, 60.0)
    x, y, z = sim.plant.truth().pos_nwu_m
    assert math.hypot(x, y) < 0.5 and z == 0.0
    # RTL climbs to RTL_ALT_M first
    assert sim.fc.p("RTL_ALT_M") == 15.0


def test_auto_flies_a_mission() -> None:
    sim = _airborne(5.0, sensors="perfect")
    items = [
        MissionItem(0, MissionCmd.NAV_WAYPOINT, (0.0, 0.0, 5.0)),
        MissionItem(1, MissionCmd.DO_CHANGE_SPEED, param2=8.0),
        MissionItem(2, MissionCmd.NAV_WAYPOINT, (20.0, 0.0, 10.0), param1=1.0, param2=0.5),
        MissionItem(3, MissionCmd.NAV_LOITER_TIME, (20.0, 20.0, 10.0), param1=2.0),
        MissionItem(4, MissionCmd.NAV_LAND),
    ]
    assert sim.fc.set_mission(items).ok
    assert sim.fc.set_mode("AUTO").ok
    assert sim.run_until(lambda s: not s.fc.armed, 90.0), sim.fc.drain_events()
    assert sim.fc.drain_mission_reached() == [0, 1, 2, 3, 4]
    x, y, _ = sim.plant.truth().pos_nwu_m
    assert math.hypot(x - 20.0, y - 20.0) < 0.5
    assert sim.fc.speed_xy == 8.0


def test_nonsense_missions_are_refused() -> None:
    sim = Simulation(SimConfig(sensors="perfect"))
    bad = [MissionItem(0, MissionCmd.NAV_WAYPOINT, (math.nan, 0.0, 5.0))]
    assert not sim.fc.set_mission(bad).ok
    bad = [MissionItem(0, MissionCmd.DO_JUMP, param1=7, param2=1)]
    assert not sim.fc.set_mission(bad).ok
    bad = [MissionItem(1, MissionCmd.NAV_LAND)]
    assert not sim.fc.set_mission(bad).ok
    assert not sim.fc.set_mode("AUTO").ok  # no mission stored


def test_nan_setpoints_are_refused_and_the_vehicle_keeps_flying() -> None:
    sim = _airborne(5.0, sensors="perfect")
    assert not sim.fc.set_guided_target(pos_nwu_m=(math.nan, 0.0, 5.0)).ok
    assert not sim.fc.set_guided_target(vel_nwu_ms=(math.inf, 0.0, 0.0)).ok
    assert not sim.fc.set_attitude_target(math.nan, 0.0, 0.0).ok
    assert not sim.fc.set_attitude_target(2.0, 0.0, 0.0).ok  # beyond ATC_ANGLE_MAX
    assert not sim.fc.set_manual(0.0, math.nan, 0.0, 0.5).ok
    sim.run_for(2.0)
    assert sim.plant.truth().pos_nwu_m[2] == pytest.approx(5.0, abs=0.05)


def test_supervisor_stops_motors_on_non_finite_output_instead_of_raising() -> None:
    sim = _airborne(5.0, sensors="perfect")
    bad = Reference(xy_mode=XyMode.POSITION, z_mode=ZMode.POSITION,
                    pos_nwu_m=(0.0, 0.0, math.nan))
    sim.fc.fly_reference(lambda _t: bad)
    sim.run_for(0.05)
    tel = sim.fc.telemetry()
    assert not tel.armed and "non-finite" in tel.failsafe_reason
    assert sim.fc.omega_cmd == (0.0, 0.0, 0.0, 0.0)


def test_supervisor_stops_a_tumbling_vehicle() -> None:
    env = Environment(motor_faults=[MotorFault(t_s=1e9, motor=1, efficiency=0.0)])
    sim = _airborne(10.0, sensors="perfect", environment=env)
    env.motor_faults[0] = MotorFault(t_s=sim.t_s, motor=1, efficiency=0.0)
    sim.run_for(3.0)
    tel = sim.fc.telemetry()
    assert not tel.armed
    assert "SUP_" in tel.failsafe_reason


def test_controller_switch_in_flight_keeps_flying() -> None:
    sim = _airborne(8.0, sensors="perfect")
    for number in (1, 2, 0):
        assert sim.params.set("CTRL_TYPE", number).ok
        sim.run_for(3.0)
        t = sim.plant.truth()
        assert t.pos_nwu_m[2] == pytest.approx(8.0, abs=0.1)
        assert max(abs(a) for a in t.euler_rad[:2]) < 0.02
    names = [e.text for e in sim.fc.drain_events() if e.text.startswith("Controller")]
    assert names == ["Controller: backstepping", "Controller: smc", "Controller: pid"]


def _trajectory(sim: Simulation, seconds: float) -> list[tuple[float, ...]]:
    out = []
    for _ in range(int(seconds / 0.25)):
        sim.run_for(0.25)
        out.append(tuple(sim.plant.state.tolist()))
    return out


def _flight(seed: int) -> list[tuple[float, ...]]:
    sim = Simulation(SimConfig(seed=seed))
    sim.hooks.append(AutoTakeoff(5.0, lambda _t: None))
    return _trajectory(sim, 12.0)


def test_same_seed_same_flight_bit_for_bit() -> None:
    a, b, c = _flight(7), _flight(7), _flight(8)
    assert a == b
    assert a != c


def test_speedup_mode_flies_the_same_as_lockstep() -> None:
    lock = Simulation(SimConfig(seed=3))
    lock.hooks.append(AutoTakeoff(5.0, lambda _t: None))
    Runner(lock, None).run(6.0)
    paced = Simulation(SimConfig(seed=3))
    paced.hooks.append(AutoTakeoff(5.0, lambda _t: None))
    Runner(paced, 40.0).run(6.0)
    assert lock.ticks == paced.ticks
    assert lock.plant.state.tolist() == paced.plant.state.tolist()


@pytest.mark.quiet
def test_real_time_runner_keeps_absolute_deadlines() -> None:
    sim = Simulation(SimConfig(sensors="perfect"))
    runner = Runner(sim, 1.0)
    runner.run(1.0)
    p = runner.pacing()
    assert p["ticks"] == 400
    assert sim.t_s == pytest.approx(1.0)
    assert p["wall_s"] == pytest.approx(1.0, abs=0.05)
    assert p["resyncs"] == 0


def test_arming_skipchk_all_skips_the_sensor_checks_but_not_the_mode() -> None:
    sim = Simulation(SimConfig(sensors="noisy"))
    sim.run_for(0.01)
    assert not sim.fc.arm().ok  # estimator not ready yet
    assert sim.params.set("ARMING_SKIPCHK", -1).ok
    assert sim.fc.set_mode("LAND").ok
    r = sim.fc.arm()
    assert not r.ok and "not armable" in r.reason
    assert sim.fc.set_mode("STABILIZE").ok
    assert sim.fc.arm().ok


def test_yaw_stick_right_turns_clockwise() -> None:
    """Sticks are pilot-convention (yaw right = clockwise); ψ is counter-clockwise."""
    sim = _airborne(5.0, sensors="perfect")
    sim.fc.set_manual(0.0, 0.0, 0.0, 0.5)  # a pilot, or the radio failsafe takes over
    assert sim.fc.set_mode("ALT_HOLD").ok
    psi0 = sim.plant.truth().euler_rad[2]
    for _ in range(int(1.0 / sim.dt_s)):
        sim.fc.set_manual(0.0, 0.0, 1.0, 0.5)
        sim.tick()
    assert sim.plant.truth().euler_rad[2] < psi0 - 0.5
    assert sim.plant.truth().pos_nwu_m[2] == pytest.approx(5.0, abs=0.2)


def test_a_stick_flown_stabilize_flight_is_watched() -> None:
    """Throttle up in STABILIZE from the ground: the vehicle counts as flying (as in ACRO),
    so the land detector disarms it after it is brought down again (DISARM_DELAY)."""
    sim = Simulation(SimConfig(sensors="perfect"))
    sim.run_for(0.2)
    sim.fc.set_manual(0.0, 0.0, 0.0, 0.0)
    assert sim.fc.set_mode("STABILIZE").ok
    assert sim.fc.arm().ok
    for _ in range(int(2.0 / sim.dt_s)):  # full throttle: it climbs
        sim.fc.set_manual(0.0, 0.0, 0.0, 0.8)
        sim.tick()
    assert not sim.fc.landed
    assert sim.plant.truth().pos_nwu_m[2] > 1.0
    for _ in range(int(30.0 / sim.dt_s)):  # a little under hover: it sinks and lands
        sim.fc.set_manual(0.0, 0.0, 0.0, 0.42)
        sim.tick()
        if not sim.fc.armed:
            break
    assert sim.plant.truth().pos_nwu_m[2] < 0.2
    assert not sim.fc.armed  # the land detector ran


def test_condition_yaw_in_auto_turns_at_its_rate_from_autos_own_yaw() -> None:
    """MAV_CMD_CONDITION_YAW in AUTO (ArduCopter's auto_yaw.set_fixed_yaw): relative to
    AUTO's own yaw target, turned at the requested rate, not snapped."""
    sim = _airborne(5.0, sensors="perfect")
    fc = sim.fc
    items = [MissionItem(0, MissionCmd.NAV_WAYPOINT, (0.0, 0.0, 5.0), param1=60.0)]
    assert fc.set_mission(items).ok and fc.set_mode("AUTO").ok
    sim.run_for(1.0)
    yaw0 = fc.mode.yaw
    rate = math.radians(30.0)
    assert fc.condition_yaw(math.radians(90.0), rate, +1, True).ok
    sim.run_for(1.0)
    turned = math.atan2(math.sin(fc.mode.yaw - yaw0), math.cos(fc.mode.yaw - yaw0))
    assert turned == pytest.approx(rate * 1.0, abs=math.radians(1.0))
    assert sim.run_until(lambda s: s.fc.guided.yaw_target_rad is None, 5.0)
    turned = math.atan2(math.sin(fc.mode.yaw - yaw0), math.cos(fc.mode.yaw - yaw0))
    assert turned == pytest.approx(math.radians(90.0), abs=1e-9)
    sim.run_for(2.0)  # the vehicle itself follows
    psi = sim.plant.truth().euler_rad[2]
    assert math.atan2(math.sin(psi - fc.mode.yaw), math.cos(psi - fc.mode.yaw)) == \
        pytest.approx(0.0, abs=math.radians(2.0))


def test_one_attitude_target_with_a_yaw_rate_turns_until_the_timeout() -> None:
    """One SET_ATTITUDE_TARGET with a yaw rate (ArduCopter's ModeGuided::
    angle_control_run): the yaw target turns at that rate until GUID_TIMEOUT, then the
    vehicle holds its heading and position; not a bounded offset."""
    sim = _airborne(5.0, sensors="perfect")
    fc = sim.fc
    assert fc.set_mode("GUIDED").ok
    psi0 = sim.plant.truth().euler_rad[2]
    rate = 0.5
    assert fc.set_attitude_target(0.0, 0.0, None, yaw_rate_rads=rate).ok
    sim.run_for(2.0)  # GUID_TIMEOUT is 3 s
    psi = sim.plant.truth().euler_rad[2]
    turned = math.atan2(math.sin(psi - psi0), math.cos(psi - psi0))
    assert turned == pytest.approx(rate * 2.0, abs=0.15)
    assert sim.run_until(lambda s: s.fc.guided.kind == "position", 2.0)
    sim.run_for(3.0)
    assert abs(sim.plant.truth().euler_rate_rads[2]) < 0.02


def test_a_ground_station_home_above_the_takeoff_point_is_kept_and_is_the_zero() -> None:
    """Home set by a ground station 50 m above the ground and 20 m off (DO_SET_HOME before
    arming) stays home when arming, as ArduCopter's locked home; every relative altitude
    counts from it: the take-off climbs to home + 10 m, RTL to home + RTL_ALT_M before it
    flies back, and the landing slows at LAND_ALT_LOW_M above home and ends on the
    ground."""
    sim = Simulation(SimConfig(sensors="perfect"))
    fc = sim.fc
    assert sim.run_until(lambda s: s.fc.est.position_ok, 10.0)
    home = (20.0, -10.0, 50.0)
    assert fc.set_home(home).ok
    assert fc.set_mode("GUIDED").ok and fc.arm().ok
    assert fc.home_nwu_m == home
    assert fc.takeoff(10.0).ok
    assert sim.run_until(lambda s: s.plant.truth().pos_nwu_m[2] > 59.9, 60.0)
    sim.run_for(5.0)
    assert sim.plant.truth().pos_nwu_m[2] == pytest.approx(60.0, abs=0.05)
    assert fc.rtl().ok
    top = [0.0]

    def back_over_home(s: Simulation) -> bool:
        x, y, z = s.plant.truth().pos_nwu_m
        top[0] = max(top[0], z)
        return math.hypot(x - home[0], y - home[1]) < 0.5

    assert sim.run_until(back_over_home, 60.0)
    assert top[0] == pytest.approx(50.0 + fc.p("RTL_ALT_M"), abs=0.3)
    assert sim.run_until(lambda s: not s.fc.armed, 300.0), fc.drain_events()
    assert sim.plant.truth().pos_nwu_m[2] == 0.0 and sim.plant.crashed is False
