"""Fault injection end to end: MAV_CMD_INJECT_FAILURE (behind SYS_FAILURE_EN) and the SIM_*
parameters, over real UDP with pymavlink against the emulator process, plus one flight
through MAVSDK's Failure plugin and one through MAVProxy setting SIM_* parameters; and, in
lockstep in this process, the estimator's detection times and the vehicle file's
``[faults]`` table.

What each fault does (the physics decides, nothing is scripted): GPS off, frozen or
disabled → the estimator loses its position 1 s after the last good fix → ArduCopter's EKF
failsafe 1 s later ("EKF variance", LAND, GUIDED refused) → GPS back → "EKF Failsafe
Cleared", GUIDED accepted. Motor 1 off → the vehicle rolls over and falls; the supervisor
stops the motors at SUP_TILT_MAX. Gyro garbage → the attitude loop chases random rates; the
supervisor stops the motors at SUP_RATE_MAX. Wind 5 m/s → ~0.2 m pushed, held.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import pytest

from mavquad.pytest_plugin import M, VehicleProcess, command, set_mode, wait_for
from mavquad.simulation import SimConfig, Simulation

SPEEDUP = "2"
INJECT = M.MAV_CMD_INJECT_FAILURE


def param_set(c: Any, name: str, value: float, timeout: float = 5.0) -> Any:
    """PARAM_SET and the vehicle's PARAM_VALUE echo."""
    c.mav.param_set_send(c.target_system, c.target_component, name.encode(), float(value),
                         M.MAV_PARAM_TYPE_REAL32)
    return wait_for(c, "PARAM_VALUE", timeout, lambda m: m.param_id == name)


def wait_text(c: Any, needle: str, timeout: float, seen: list[str]) -> bool:
    """Wait for a STATUSTEXT containing ``needle``; every text read goes into ``seen``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
        if m is not None:
            seen.append(m.text)
            if needle in m.text:
                return True
    return False


def takeoff(c: Any, alt_m: float) -> None:
    """GUIDED, arm, take off and wait until at ``alt_m`` (long time-outs: loaded machine)."""
    assert wait_for(c, "SYS_STATUS", 40.0, lambda m: m.onboard_control_sensors_health
                    & M.MAV_SYS_STATUS_SENSOR_GPS), "never got a position"
    end = time.monotonic() + 20.0
    while True:  # the position estimate settles a moment after the GPS bit
        ack = set_mode(c, "GUIDED")
        if ack is not None and ack.result == M.MAV_RESULT_ACCEPTED:
            break
        assert time.monotonic() < end, ack
        time.sleep(0.5)
    ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    ack = command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    at = wait_for(c, "LOCAL_POSITION_NED", 60.0, lambda m: m.z < -(alt_m - 0.3))
    assert at is not None, "never reached the take-off altitude"
    time.sleep(1.0)


def mode_is(c: Any, number: int, timeout: float) -> bool:
    return wait_for(c, "HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1
                    and m.custom_mode == number) is not None


# --------------------------------------------------------------------------- over UDP


def test_inject_refused_then_gps_off_failsafe_and_recovery() -> None:
    with VehicleProcess(speedup=SPEEDUP) as v:
        c = v.connect()
        seen: list[str] = []
        ack = command(c, INJECT, 4, 1, 0)  # GPS off, while SYS_FAILURE_EN is 0
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED, ack
        assert wait_text(c, "SYS_FAILURE_EN", 5.0, seen), seen
        echo = param_set(c, "SYS_FAILURE_EN", 1)
        assert echo is not None and echo.param_value == 1.0
        ack = command(c, INJECT, 100, 6, 0)  # battery delayed: not modelled
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED, ack
        ack = command(c, INJECT, 0, 6, 0)  # gyro delayed: not modelled
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED, ack
        takeoff(c, 8.0)
        ack = command(c, INJECT, 4, 1, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        t0 = time.monotonic()
        assert wait_text(c, "EKF Failsafe: changed to LAND Mode", 30.0, seen), seen
        assert "EKF variance" in seen, seen
        assert mode_is(c, 9, 10.0)
        # about 2 s of simulated time (1 s to lose the position, 1 s of checks)
        assert time.monotonic() - t0 < 15.0
        hb = wait_for(c, "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1)
        assert hb is not None and hb.system_status == M.MAV_STATE_CRITICAL
        st = wait_for(c, "SYS_STATUS", 5.0)
        assert st is not None and not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_AHRS
        ack = set_mode(c, "GUIDED")
        assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED, ack
        ack = command(c, INJECT, 4, 0, 0)  # GPS ok again
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        assert wait_text(c, "EKF Failsafe Cleared", 30.0, seen), seen
        pos = wait_for(c, "LOCAL_POSITION_NED", 5.0)
        assert pos is not None and pos.z < -1.0, "landed before the GPS came back"
        end = time.monotonic() + 10.0
        while True:
            ack = set_mode(c, "GUIDED")
            if ack is not None and ack.result == M.MAV_RESULT_ACCEPTED:
                break
            assert time.monotonic() < end, ack
        assert mode_is(c, 4, 10.0)


def test_wind_pushes_and_is_held_then_sim_gps1_enable_0_is_gps_loss() -> None:
    with VehicleProcess(speedup=SPEEDUP) as v:
        c = v.connect()
        takeoff(c, 6.0)
        start = wait_for(c, "LOCAL_POSITION_NED", 5.0)
        assert param_set(c, "SIM_WIND_DIR", 0) is not None  # from the north: pushes south
        assert param_set(c, "SIM_WIND_SPD", 5) is not None
        pushed, lean, last = 0.0, 0.0, start
        end = time.monotonic() + 8.0
        while time.monotonic() < end:
            m = c.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"], blocking=True,
                             timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                pushed = max(pushed, start.x - m.x)
                last = m
            else:
                lean = max(lean, -m.pitch)  # nose up (into the wind from the north)
        assert pushed > 0.08, f"wind moved it only {pushed:.3f} m"
        assert abs(last.x - start.x) < 1.0 and abs(last.y - start.y) < 1.0, last
        assert lean > 0.02, f"no lean into the wind ({lean:.3f} rad)"
        seen: list[str] = []
        assert param_set(c, "SIM_GPS1_ENABLE", 0) is not None
        assert wait_text(c, "EKF Failsafe: changed to LAND Mode", 30.0, seen), seen
        assert mode_is(c, 9, 10.0)


def test_motor_off_loses_altitude_and_is_reported() -> None:
    with VehicleProcess(speedup=SPEEDUP) as v:
        c = v.connect()
        assert param_set(c, "SYS_FAILURE_EN", 1) is not None
        takeoff(c, 6.0)
        seen: list[str] = []
        ack = command(c, INJECT, 101, 1, 1)  # motor 1 off
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        low = False
        end = time.monotonic() + 30.0
        while time.monotonic() < end and not (low and any("Motors stopped" in t for t in seen)):
            m = c.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT"], blocking=True,
                             timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                seen.append(m.text)
            elif m.z > -1.0:
                low = True
        assert low, "it kept its altitude on three motors"
        assert any("Motors stopped" in t for t in seen), seen


def test_gyro_garbage_makes_it_unstable_and_the_supervisor_stops_it() -> None:
    with VehicleProcess(speedup=SPEEDUP) as v:
        c = v.connect()
        assert param_set(c, "SYS_FAILURE_EN", 1) is not None
        takeoff(c, 6.0)
        seen: list[str] = []
        ack = command(c, INJECT, 0, 3, 0)  # gyro garbage
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        assert wait_text(c, "Motors stopped", 30.0, seen), seen
        hb = wait_for(c, "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1 and not
                      m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None, "still armed"


# --------------------------------------------------------------------------- clients


@pytest.mark.slow
def test_mavsdk_failure_plugin_gps_off_lands() -> None:
    pytest.importorskip("mavsdk", minversion="4.0")
    import asyncio

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.failure import FailureAsync, FailureType, FailureUnit
    from mavsdk.asyncio.plugins.param import ParamAsync

    from mavquad.pytest_plugin import EmulatorProcess, Monitor

    emu = EmulatorProcess(speedup=SPEEDUP, n_out=2)
    emu.start()
    mon = Monitor(emu.out_ports[1])
    loop = asyncio.new_event_loop()
    plugins: list[Any] = []
    sdk: Any = None
    try:
        async def go() -> None:
            nonlocal sdk
            sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            await sdk.add_any_connection(f"udpin://127.0.0.1:{emu.out_port}")
            system = await sdk.first_autopilot(timeout_s=45.0)
            assert system is not None, emu.log_tail(20)
            param, action, failure = ParamAsync(system), ActionAsync(system), FailureAsync(system)
            plugins.extend([param, action, failure])
            await param.set_param_int("SYS_FAILURE_EN", 1)
            assert mon.wait("HEARTBEAT", lambda m: True, 10.0) is not None
            assert mon.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health
                            & M.MAV_SYS_STATUS_SENSOR_GPS, 40.0) is not None
            await asyncio.sleep(2.0)
            await action.set_takeoff_altitude(6.0)
            await action.arm()
            await action.takeoff()
            at = await asyncio.to_thread(mon.wait, "GLOBAL_POSITION_INT",
                                         lambda m: m.relative_alt > 5500, 60.0)
            assert at is not None, mon.texts()
            await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
            fs = await asyncio.to_thread(mon.wait, "STATUSTEXT",
                                         lambda m: "EKF Failsafe" in m.text, 30.0)
            assert fs is not None, mon.texts()
            land = await asyncio.to_thread(mon.wait, "HEARTBEAT",
                                           lambda m: m.custom_mode == 9, 10.0)
            assert land is not None, mon.custom_modes()

        loop.run_until_complete(asyncio.wait_for(go(), 180.0))
    finally:
        for p in plugins:
            p.destroy()
        if sdk is not None:
            sdk.destroy()
        loop.close()
        mon.close()
        emu.cleanup()


@pytest.mark.slow
def test_mavproxy_sets_sim_parameters() -> None:
    import tempfile

    from mavquad.pytest_plugin import EmulatorProcess, LineProcess, Monitor, child_env, which

    mavproxy = which("mavproxy.py")
    if mavproxy is None:
        pytest.skip("mavproxy.py not installed")
    emu = EmulatorProcess(speedup=SPEEDUP, n_out=2)
    emu.start()
    mon = Monitor(emu.out_ports[1])
    tmp = tempfile.TemporaryDirectory(prefix="mavproxy-")
    env = child_env()
    env["HOME"] = tmp.name
    mp = LineProcess([mavproxy, f"--master=udpin:127.0.0.1:{emu.out_port}", "--no-state"],
                     cwd=Path(tmp.name), env=env)
    try:
        assert mp.wait_line(r"Detected vehicle 1:1", 45.0) is not None, mp.tail()
        assert mon.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health
                        & M.MAV_SYS_STATUS_SENSOR_GPS, 40.0) is not None
        time.sleep(2.0)
        for line, expect in (("mode guided", r"DO_SET_MODE: ACCEPTED"),
                             ("arm throttle", r"COMPONENT_ARM_DISARM: ACCEPTED"),
                             ("takeoff 6", r"NAV_TAKEOFF: ACCEPTED")):
            mark = mp.send(line)
            assert mp.wait_line(expect, 20.0, start=mark) is not None, mp.tail()
        assert mon.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 5500, 60.0), \
            mon.texts()
        mp.send("param set SIM_WIND_SPD 5")
        echo = mon.wait("PARAM_VALUE", lambda m: m.param_id == "SIM_WIND_SPD"
                        and m.param_value == 5.0, 15.0)
        assert echo is not None, mp.tail()
        mp.send("param set SIM_GPS1_ENABLE 0")
        fs = mon.wait("STATUSTEXT", lambda m: "EKF Failsafe: changed to LAND" in m.text, 30.0)
        assert fs is not None, mon.texts()
        assert mon.wait("HEARTBEAT", lambda m: m.custom_mode == 9, 10.0) is not None
    finally:
        mp.close()
        mon.close()
        emu.cleanup()
        tmp.cleanup()


# --------------------------------------------------------------------------- lockstep


def _hover(sim: Simulation, alt_m: float = 5.0) -> None:
    assert sim.run_until(lambda s: s.fc.est.position_ok, 10.0)
    assert sim.fc.set_mode("GUIDED").ok
    assert sim.fc.arm().ok
    assert sim.fc.takeoff(alt_m).ok
    sim.run_for(8.0)
    sim.fc.drain_events()


@pytest.mark.parametrize("fault", ["stuck", "glitch"])
def test_estimator_notices_a_frozen_or_jumping_gps_in_time(fault: str) -> None:
    sim = Simulation(SimConfig())
    _hover(sim)
    sim.params.set("SYS_FAILURE_EN", 1)
    if fault == "stuck":
        assert sim.faults.inject(4, 2, 0)[0] == 0
    else:
        sim.params.set("SIM_GPS1_GLTCH_X", 1e-4)  # 11 m north, beyond the 5 m gate
    t0 = sim.t_s
    assert sim.run_until(lambda s: not s.fc.est.position_ok, 3.0)
    lost = sim.t_s - t0
    assert 0.9 < lost < 1.3, lost  # gps_timeout_s after the last good fix
    assert sim.run_until(lambda s: s.fc.mode.name == "LAND", 3.0)
    texts = [e.text for e in sim.fc.drain_events()]
    assert "EKF Failsafe: changed to LAND Mode" in texts, texts
    assert abs(sim.truth().pos_nwu_m[0]) < 1.0  # it did not follow the glitch


def test_vehicle_file_faults_table_sets_sim_parameters(tmp_path: Path) -> None:
    f = tmp_path / "v.toml"
    f.write_text("[faults]\nSIM_WIND_SPD = 3.0\nSIM_ENGINE_FAIL = 2\nSIM_ENGINE_MUL = 0.5\n")
    sim = Simulation(SimConfig(vehicle_file=f))
    assert sim.params["SIM_WIND_SPD"] == 3.0
    assert sim.plant.environment.wind_speed_ms == 3.0
    assert sim.plant.environment.motor_mul == (1.0, 0.5, 1.0, 1.0)
    f.write_text("[faults]\nSIM_WIND_SPEED = 3.0\n")
    with pytest.raises(ValueError, match="SIM_WIND_SPEED: unknown key"):
        Simulation(SimConfig(vehicle_file=f))
    f.write_text("[faults]\nSIM_ENGINE_MUL = 2.0\n")
    with pytest.raises(ValueError, match=r"\[faults\] SIM_ENGINE_MUL: 2 outside"):
        Simulation(SimConfig(vehicle_file=f))


def test_battery_sensor_fault_reads_low_and_trips_the_failsafe() -> None:
    """INJECT_FAILURE battery wrong: the power module reads 2.5 V low (the pack is full), the
    flight controller believes it and refuses to arm; ok restores the reading."""
    from mavquad.simulation import SimConfig, Simulation

    sim = Simulation(SimConfig(sensors="noisy", seed=2))
    sim.params.set("SYS_FAILURE_EN", 1)
    sim.run_until(lambda s: s.fc.prearm_failure() in ("", "Mode STABILIZE not armable"), 10.0)
    code, text = sim.faults.inject(100, 4, 0)
    assert code == 0 and text == "Failure injected: battery wrong"
    sim.run_for(1.0)
    assert sim.plant.battery.voltage_v > 12.0
    assert sim.telemetry().battery.voltage_v < 10.7
    assert "Battery 1 low voltage" in sim.fc.prearm_failure()
    assert sim.faults.inject(100, 0, 0)[0] == 0
    sim.run_for(1.0)
    assert sim.telemetry().battery.voltage_v > 12.0 and sim.fc.prearm_failure() == ""
