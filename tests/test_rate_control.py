"""The body-rate loop (flightcore/controllers/rate.py), GUIDED body-rate targets and ACRO.

Fast tests fly the flight core on the plant in-process (no MAVLink): the pure law on
floats and on numpy arrays, its step response on the full plant, the GUIDED rate target's
refusals, thrust/climb-rate option and time-out, and ACRO with the sticks. The ``slow``
ones go over real UDP: a pymavlink SET_ATTITUDE_TARGET rate stream and RC-override sticks
in ACRO, and MAVSDK's offboard ``set_attitude_rate``.

Tolerances, stated once: a commanded body rate is reached within 10 % of the step (or
0.05 rad/s, whichever is larger) within 0.25 s for roll and pitch and 0.6 s for yaw, and
stays there. Over MAVLink the same, judged on ATTITUDE's rollspeed/pitchspeed/yawspeed by
their time_boot_ms (simulated time, so the load of the machine does not matter) with
0.1 rad/s for the telemetry's sampling and the noisy sensors.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from mavquad.flightcore.controllers.rate import RATE_TUNED, RateGains, RateState, rate_law
from mavquad.flightcore.modes import MODE_BY_NUMBER, MODES, input_expo
from mavquad.launch import AutoTakeoff
from mavquad.simulation import SimConfig, Simulation

RP_TIME_S = 0.25
YAW_TIME_S = 0.6
TOL = 0.10
TOL_ABS = 0.05


def _gains() -> RateGains:
    k = RATE_TUNED
    return RateGains(tuple(k[f"RATE_{a}_P"] for a in ("RLL", "PIT", "YAW")),
                     tuple(k[f"RATE_{a}_I"] for a in ("RLL", "PIT", "YAW")),
                     tuple(k[f"RATE_{a}_IMAX"] for a in ("RLL", "PIT", "YAW")))


# --------------------------------------------------------------------------- the law


def test_rate_law_is_the_same_on_floats_and_on_arrays() -> None:
    """One law for one vehicle and for N: the array run equals the float runs, element by
    element, bit for bit, over many ticks with saturation flags mixed in."""
    rng = np.random.default_rng(1)
    n, ticks, dt = 7, 50, 1 / 400
    g = _gains()
    ga = RateGains(*(tuple(np.full(n, v) for v in part) for part in g))
    sa = RateState(np.zeros(n), np.zeros(n), np.zeros(n))
    sf = [RateState() for _ in range(n)]
    for _ in range(ticks):
        rate = rng.normal(0, 1, (3, n))
        sp = rng.normal(0, 1, (3, n))
        hold = rng.random(n) < 0.3
        out = rate_law(tuple(rate), tuple(sp), ga, sa, dt, hold)
        sa = out.state
        for i in range(n):
            o = rate_law(tuple(float(v) for v in rate[:, i]), tuple(float(v) for v in sp[:, i]),
                         g, sf[i], dt, bool(hold[i]))
            sf[i] = o.state
            assert (o.tau_x, o.tau_y, o.tau_z) == (out.tau_x[i], out.tau_y[i], out.tau_z[i])
            assert tuple(o.state) == tuple(float(s[i]) for s in sa)


def test_rate_law_signs_integrator_hold_and_limit() -> None:
    g = _gains()
    out = rate_law((0.0, 0.0, 0.0), (1.0, -1.0, 0.5), g, RateState(), 0.01, False)
    # a desired rate above the measured one gives torque of its sign, kp·e + ki·e·dt
    assert out.tau_x == pytest.approx(g.kp[0] + g.ki[0] * 0.01)
    assert out.tau_y < 0.0 < out.tau_z
    held = rate_law((0.0, 0.0, 0.0), (1.0, -1.0, 0.5), g, out.state, 0.01, True)
    assert held.state == out.state  # the mixer saturated: the integrators hold
    s = RateState()
    for _ in range(10000):  # a long error: the I term stops at IMAX [N m]
        s = rate_law((0.0, 0.0, 0.0), (5.0, -5.0, 5.0), g, s, 0.01, False).state
    assert s == (g.imax[0], -g.imax[1], g.imax[2])


def test_linearised_rate_loop_step_response() -> None:
    """The tuned loop linearised (mavquad.step.rate_open_loops): closed-loop step response
    rise, overshoot and settling as rate.py's docstring states."""
    from mavquad.step import rate_open_loops

    loops = rate_open_loops()
    t = np.linspace(0.0, 3.0, 3001)
    for axis, rise, band_s in (("roll", 0.06, RP_TIME_S), ("pitch", 0.06, RP_TIME_S),
                               ("yaw", 0.25, YAW_TIME_S)):
        info = control.step_info(control.feedback(loops[axis], 1), t,
                                 SettlingTimeThreshold=TOL)
        assert info["RiseTime"] < rise, (axis, info)
        assert info["Overshoot"] < 12.0, (axis, info)
        assert info["SettlingTime"] < band_s, (axis, info)


# --------------------------------------------------------------------------- in-process flight


def _hovering(sensors: str = "perfect", alt_m: float = 10.0) -> Simulation:
    sim = Simulation(SimConfig(sensors=sensors))
    sim.hooks.append(AutoTakeoff(alt_m, lambda _t: None))
    ok = sim.run_until(lambda s: abs(s.plant.truth().pos_nwu_m[2] - alt_m) < 0.1
                       and not s.fc.landed, 40.0)
    assert ok, sim.fc.drain_events()
    sim.run_for(2.0)
    return sim


def _fly_rates(sim: Simulation, rates: tuple[float, float, float], seconds: float,
               thrust: float | None = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Stream a rate target every tick for ``seconds``; (t since start, body rates)."""
    fc = sim.fc
    t0 = sim.t_s
    ts, ys = [], []
    while sim.t_s < t0 + seconds - 1e-9:
        assert fc.set_rate_target(rates, thrust).ok
        sim.tick()
        ts.append(sim.t_s - t0)
        ys.append(fc.est.body_rate_flu_rads)
    return np.array(ts), np.array(ys)


def _check_reached(t: np.ndarray, y: np.ndarray, target: float, within_s: float) -> None:
    tol = max(TOL * abs(target), TOL_ABS)
    after = y[t >= within_s]
    assert after.size and np.all(np.abs(after - target) <= tol), \
        (target, within_s, float(np.max(np.abs(after - target))))


def test_rate_steps_on_the_full_plant_reach_the_target() -> None:
    """GUIDED, perfect sensing: steps of p, q (out and back, 0.6 s each) and r on the full
    plant (rotor lag, limits, mixer) reach the rate within the stated tolerance and time,
    the other axes stay near zero, the altitude is held (thrust 0.5 = climb rate 0)."""
    sim = _hovering()
    z0 = sim.truth().pos_nwu_m[2]
    for axis, step, within in ((0, 0.8, RP_TIME_S), (0, -0.8, RP_TIME_S),
                               (1, 0.8, RP_TIME_S), (1, -0.8, RP_TIME_S),
                               (2, 1.0, YAW_TIME_S)):
        rates = [0.0, 0.0, 0.0]
        rates[axis] = step
        t, y = _fly_rates(sim, tuple(rates), 0.6 if axis < 2 else 1.5)
        _check_reached(t, y[:, axis], step, within)
        others = np.delete(y, axis, axis=1)[t >= within]  # (the last step's rate gone)
        assert np.max(np.abs(others)) < 0.1, np.max(np.abs(others))
        info = control.step_info(y[:, axis] / step, t, SettlingTimeThreshold=TOL)
        assert info["Overshoot"] < 15.0, (axis, info)  # (measured 7 %, yaw 2 %)
    t, y = _fly_rates(sim, (0.0, 0.0, 0.0), 1.5)
    _check_reached(t, y[:, 2], 0.0, YAW_TIME_S)
    tr = sim.truth()
    assert abs(tr.pos_nwu_m[2] - z0) < 0.3
    assert max(abs(tr.euler_rad[0]), abs(tr.euler_rad[1])) < 0.05  # out and back: level


def test_rate_target_refusals_and_mode() -> None:
    sim = _hovering()
    fc = sim.fc
    for rates, thrust, words in (((math.nan, 0.0, 0.0), 0.5, "non-finite"),
                                 ((0.0, 0.0, 0.0), 1.5, "thrust"),
                                 ((0.0, 0.0, 0.0), math.inf, "non-finite"),
                                 ((50.0, 0.0, 0.0), 0.5, "SUP_RATE_MAX")):
        r = fc.set_rate_target(rates, thrust)
        assert not r.ok and words in r.reason, (rates, thrust, r)
    assert fc.guided.kind == "position"  # nothing changed
    assert fc.set_mode("BRAKE").ok
    r = fc.set_rate_target((0.0, 0.0, 0.1), 0.5)
    assert not r.ok and "BRAKE" in r.reason


def test_rate_stream_that_stops_levels_then_holds_position() -> None:
    """ArduCopter's guided angle time-out: level, heading kept, climb rate zero; then (the
    emulator's attitude time-out) a position hold."""
    sim = _hovering()
    fc = sim.fc
    _fly_rates(sim, (0.3, 0.0, 0.0), 0.5)
    assert fc.reference.xy_mode == 2  # XyMode.RATE
    timeout = fc.p("GUID_TIMEOUT")
    sim.run_for(timeout + 1.5)
    assert fc.guided.kind == "attitude"
    assert any("levelling" in e.text for e in fc.drain_events())
    assert abs(sim.truth().euler_rad[0]) < 0.05
    sim.run_for(timeout)
    assert fc.guided.kind == "position"


def test_thrust_is_a_climb_rate_unless_guid_options_says_thrust() -> None:
    """GCS_MAVLink_Copter.cpp: thrust 0.5 holds, above climbs at up to WP_SPD_UP; with
    GUID_OPTIONS bit 3 (8) the field is thrust (here 0.5 = hover thrust)."""
    sim = _hovering()
    fc = sim.fc
    names = [n for n in ("WP_SPD_UP", "WPNAV_SPEED_UP") if n in fc.params.values()]
    up = fc.p(names[0])
    _fly_rates(sim, (0.0, 0.0, 0.0), 0.1, thrust=0.75)
    assert fc.guided.thrust_frac is None
    assert fc.guided.climb_rate_ms == pytest.approx(0.5 * up)
    _, _ = _fly_rates(sim, (0.0, 0.0, 0.0), 2.0, thrust=0.75)
    assert sim.truth().vel_nwu_ms[2] == pytest.approx(0.5 * up, abs=0.15)
    assert fc.params.set("GUID_OPTIONS", 8).ok
    _fly_rates(sim, (0.0, 0.0, 0.0), 0.1, thrust=0.5)
    assert fc.guided.thrust_frac == 0.5
    assert fc.reference.thrust_n == pytest.approx(fc.model.hover_thrust_n)


def test_acro_is_mode_1_and_listed() -> None:
    assert MODES["ACRO"] is MODE_BY_NUMBER[1]
    assert MODES["ACRO"].needs_pilot and MODES["ACRO"].manual_throttle


def test_acro_sticks_fly_body_rates() -> None:
    """ACRO (mode_acro.cpp): arming wants the throttle low; the throttle stick is the
    thrust (mid stick hovers); stick deflection s gives ACRO_RP_RATE·expo(s) [deg/s] about
    roll and pitch and ACRO_Y_RATE·expo(s) about yaw (yaw stick right = clockwise)."""
    sim = Simulation(SimConfig(sensors="perfect"))
    fc = sim.fc
    sim.run_for(0.5)
    assert fc.set_manual(0.0, 0.0, 0.0, 0.6).ok
    assert fc.set_mode("ACRO").ok and fc.mode.number == 1
    r = fc.arm()
    assert not r.ok and "Throttle" in r.reason
    assert fc.set_manual(0.0, 0.0, 0.0, 0.0).ok
    assert fc.arm().ok
    sim.run_for(1.0)
    assert fc.landed and sim.plant.on_ground

    def sticks(roll: float, pitch: float, yaw: float, thr: float, seconds: float
               ) -> tuple[np.ndarray, np.ndarray]:
        t0, ts, ys = sim.t_s, [], []
        while sim.t_s < t0 + seconds - 1e-9:
            assert fc.set_manual(roll, pitch, yaw, thr).ok
            sim.tick()
            ts.append(sim.t_s - t0)
            ys.append(fc.est.body_rate_flu_rads)
        return np.array(ts), np.array(ys)

    sticks(0.0, 0.0, 0.0, 0.62, 2.0)  # climb off the ground
    assert not fc.landed and sim.truth().pos_nwu_m[2] > 0.5
    sticks(0.0, 0.0, 0.0, 0.5, 1.0)
    rp = math.radians(fc.p("ACRO_RP_RATE"))
    expo = fc.p("ACRO_RP_EXPO")
    for axis, stick in ((0, 0.2), (0, -0.2), (1, 0.2), (1, -0.2)):
        s = [0.0, 0.0]
        s[axis] = stick
        t, y = sticks(s[0], s[1], 0.0, 0.5, 0.5)
        _check_reached(t, y[:, axis], rp * input_expo(stick, expo), RP_TIME_S)
    t, y = sticks(0.0, 0.0, 0.5, 0.5, 1.5)
    want = -math.radians(fc.p("ACRO_Y_RATE")) * input_expo(0.5, fc.p("ACRO_Y_EXPO"))
    _check_reached(t, y[:, 2], want, YAW_TIME_S)
    assert fc.telemetry().mode == "ACRO" and fc.armed


# --------------------------------------------------------------------------- over MAVLink

SPEEDUP = 2
RATE_MASK = 128  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE: body rates + thrust given


def _rates_between(monitor, t0_ms: int, t1_ms: int) -> np.ndarray:
    """(rollspeed, pitchspeed, yawspeed) FRD [rad/s] of every ATTITUDE (10 Hz of simulated
    time) the monitor kept with t0_ms <= time_boot_ms < t1_ms."""
    with monitor._cv:
        rows = [(m.rollspeed, m.pitchspeed, m.yawspeed) for _, m in monitor.history
                if m.get_type() == "ATTITUDE" and t0_ms <= m.time_boot_ms < t1_ms]
    return np.array(rows).reshape(-1, 3)


def _phase(emu, monitor, send, sim_s: float, hz: float = 25.0) -> int:
    """Call ``send`` at ``hz`` wall until ``sim_s`` simulated seconds have passed (by
    ATTITUDE.time_boot_ms); returns the phase's start [ms of simulated time]."""
    import time as _time

    first = monitor.wait("ATTITUDE", None, 10.0)
    assert first is not None, "no ATTITUDE:\n" + emu.log_tail()
    t0 = first.time_boot_ms
    while True:
        send()
        _time.sleep(1.0 / hz)
        last = monitor.latest["ATTITUDE"]
        if last.time_boot_ms >= t0 + sim_s * 1000.0:
            return t0
        assert emu.alive(), emu.log_tail()


def _reached(monitor, t0_ms: int, sim_s: float, within_s: float, axis: int,
             target_frd: float) -> np.ndarray:
    got = _rates_between(monitor, int(t0_ms + within_s * 1000), int(t0_ms + sim_s * 1000))
    assert len(got) >= 3, got
    tol = max(TOL * abs(target_frd), 0.1)
    err = np.abs(got[:, axis] - target_frd)
    assert np.all(err <= tol), (axis, target_frd, got[:, axis])
    return got


@pytest.mark.slow
def test_pymavlink_rate_stream_and_acro_rc_override() -> None:
    """A pymavlink script in GUIDED streams SET_ATTITUDE_TARGET with the attitude ignored
    (body rates FRD + thrust 0.5 = hold altitude): roll out and back, pitch out and back,
    a yaw turn; ATTITUDE shows each rate within the tolerance (the MAVLink sampling adds
    0.1 s to the times). Bad rates are refused with a STATUSTEXT and it keeps flying.
    Then ACRO (custom_mode 1) with RC_CHANNELS_OVERRIDE sticks: mid throttle hovers, roll
    stick 0.2 gives ACRO_RP_RATE·expo(0.2)."""
    from mavquad.pytest_plugin import EmulatorProcess, M, Monitor, command, guided_takeoff, wait_for

    with EmulatorProcess(speedup=SPEEDUP, n_out=1) as emu:
        c = emu.script_client()
        mon = Monitor(emu.out_port, keep=("ATTITUDE", "ATTITUDE_TARGET"))
        try:
            assert guided_takeoff(c, 5.0) is not None, emu.log_tail()

            def rates(p: float, q: float, r: float, thrust: float = 0.5):
                return lambda: c.mav.set_attitude_target_send(
                    0, c.target_system, c.target_component, RATE_MASK, (1.0, 0.0, 0.0, 0.0),
                    p, q, r, thrust)

            within = RP_TIME_S + 0.1
            for axis, v in ((0, 0.6), (0, -0.6), (1, 0.6), (1, -0.6)):
                cmd = [0.0, 0.0, 0.0]
                cmd[axis] = v
                t0 = _phase(emu, mon, rates(*cmd), 0.7)
                _reached(mon, t0, 0.7, within, axis, v)
            tgt = mon.wait("ATTITUDE_TARGET", lambda m: m.type_mask == RATE_MASK, 5.0)
            assert tgt is not None and tgt.body_pitch_rate == pytest.approx(-0.6)
            t0 = _phase(emu, mon, rates(0.0, 0.0, 0.8), 1.5)
            _reached(mon, t0, 1.5, YAW_TIME_S + 0.1, 2, 0.8)
            t0 = _phase(emu, mon, rates(0.0, 0.0, 0.0), 1.0)
            _reached(mon, t0, 1.0, YAW_TIME_S + 0.1, 2, 0.0)
            lp = wait_for(c, "LOCAL_POSITION_NED", 5.0)
            assert lp is not None and lp.z == pytest.approx(-5.0, abs=0.6), lp

            c.mav.set_attitude_target_send(0, c.target_system, c.target_component, RATE_MASK,
                                           (1.0, 0.0, 0.0, 0.0), math.nan, 0.0, 0.0, 0.5)
            st = mon.wait("STATUSTEXT", lambda m: "body rates" in m.text, 5.0)
            assert st is not None, mon.texts()[-5:]
            _phase(emu, mon, rates(0.0, 0.0, 0.0), 0.5)

            # ACRO with RC override (chan1 roll, chan2 pitch, chan3 throttle, chan4 yaw)
            def sticks(roll_pwm: int):
                return lambda: c.mav.rc_channels_override_send(
                    c.target_system, c.target_component, roll_pwm, 1500, 1500, 1500,
                    0, 0, 0, 0)
            _phase(emu, mon, sticks(1500), 0.3)
            ack = command(c, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
            hb = mon.wait("HEARTBEAT", lambda m: m.custom_mode == 1, 5.0)
            assert hb is not None, mon.custom_modes()
            want = math.radians(360.0) * input_expo(0.2, 0.3)  # ACRO_RP_RATE, _EXPO defaults
            t0 = _phase(emu, mon, sticks(1600), 0.7)
            _reached(mon, t0, 0.7, within, 0, want)
            t0 = _phase(emu, mon, sticks(1400), 0.7)
            _reached(mon, t0, 0.7, within, 0, -want)
            _phase(emu, mon, sticks(1500), 0.5)
            hb = mon.wait("HEARTBEAT", None, 5.0)
            assert hb.custom_mode == 1 and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        finally:
            mon.close()


@pytest.mark.slow
def test_mavsdk_offboard_attitude_rate() -> None:
    """MAVSDK 4.x offboard ``set_attitude_rate`` (SET_ATTITUDE_TARGET, type_mask 128,
    rates in deg/s converted to rad/s, thrust 0.5): after take-off a yaw turn at 30 deg/s
    and a roll out and back at ±30 deg/s, seen in ATTITUDE (passive monitor) and in
    MAVSDK's own angular-velocity telemetry; then offboard stop and hold."""
    import asyncio
    import contextlib

    pytest.importorskip("mavsdk", minversion="4.0")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import AttitudeRate, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from mavquad.pytest_plugin import EmulatorProcess, Monitor

    emu = EmulatorProcess(speedup=SPEEDUP, n_out=2)
    emu.start()
    mon = Monitor(emu.out_ports[1], keep=("ATTITUDE",))
    loop = asyncio.new_event_loop()
    plugins: list = []
    sdk = None

    async def wait_sim(seconds: float) -> int:
        """Sleep until ``seconds`` of simulated time passed; the start [ms]."""
        t0 = mon.wait("ATTITUDE", None, 10.0).time_boot_ms
        while mon.latest["ATTITUDE"].time_boot_ms < t0 + seconds * 1000.0:
            await asyncio.sleep(0.05)
        return t0

    async def go() -> None:
        nonlocal sdk
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await sdk.add_any_connection(f"udpin://127.0.0.1:{emu.out_port}")
        system = await sdk.first_autopilot(timeout_s=45.0)
        assert system is not None, emu.log_tail()
        tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        plugins.extend((off, action, tel))

        async def first(agen, cond, timeout: float):
            async def scan():
                async with contextlib.aclosing(agen):
                    async for item in agen:
                        if cond(item):
                            return item
            return await asyncio.wait_for(scan(), timeout)

        await first(tel.subscribe_health_all_ok(), bool, 90.0)
        await action.arm()
        await action.set_takeoff_altitude(5.0)
        await action.takeoff()
        await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.7, 60.0)
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.5))
        await off.start()
        assert await off.is_active()
        yaw = math.radians(30.0)
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, 0.5))
        t0 = await wait_sim(2.0)
        _reached(mon, t0, 2.0, YAW_TIME_S + 0.1, 2, yaw)
        av = await first(tel.subscribe_attitude_angular_velocity_body(),
                         lambda a: abs(a.yaw_rad_s - yaw) < 0.1, 10.0)
        assert av.yaw_rad_s == pytest.approx(yaw, abs=0.1)
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.5))
        await wait_sim(1.0)
        for v in (30.0, -30.0):
            await off.set_attitude_rate(AttitudeRate(v, 0.0, 0.0, 0.5))
            t0 = await wait_sim(0.7)
            _reached(mon, t0, 0.7, RP_TIME_S + 0.1, 0, math.radians(v))
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.5))
        await wait_sim(0.5)
        await off.stop()
        assert not await off.is_active()
        pos = await first(tel.subscribe_position(), lambda p: True, 10.0)
        assert pos.relative_altitude_m == pytest.approx(5.0, abs=0.7)
        await action.hold()
        hb = mon.wait("HEARTBEAT", lambda m: m.custom_mode in (5, 17), 10.0)
        assert hb is not None, mon.custom_modes()

    try:
        loop.run_until_complete(asyncio.wait_for(go(), 240.0))
    finally:
        for p in plugins:
            with contextlib.suppress(Exception):
                p.destroy()
        if sdk is not None:
            with contextlib.suppress(Exception):
                sdk.destroy()
        with contextlib.suppress(Exception):
            loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()
        mon.close()
        emu.cleanup()
