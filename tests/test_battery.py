"""The battery: the plant's pack model, the flight controller's monitor, telemetry and
ArduCopter's battery failsafe (in lockstep, and end to end over UDP with pymavlink)."""

from __future__ import annotations

import math

import pytest

from mavquad.flightcore.battery import CRITICAL, LOW
from mavquad.launch import AutoTakeoff
from mavquad.pytest_plugin import (
    M,
    VehicleProcess,
    arm_and_takeoff,
    command,
    drain,
    wait_armable,
    wait_for,
)
from mavquad.sim_plant.battery import LIPO_OCV_TABLE, Battery, cell_ocv_v, soc_of_cell_ocv
from mavquad.sim_plant.vehicle import load_vehicle
from mavquad.simulation import SimConfig, Simulation


def _spec(**kw):
    from dataclasses import replace

    return replace(load_vehicle().battery, **kw)


def test_ocv_curve_monotonic_and_inverse():
    assert all(b > a for a, b in zip(LIPO_OCV_TABLE, LIPO_OCV_TABLE[1:], strict=False))
    socs = [i / 200 for i in range(201)]
    volts = [cell_ocv_v(s) for s in socs]
    assert all(b >= a for a, b in zip(volts, volts[1:], strict=False))
    assert volts[0] == pytest.approx(3.27) and volts[-1] == pytest.approx(4.20)
    for s in socs:
        assert soc_of_cell_ocv(cell_ocv_v(s)) == pytest.approx(s, abs=1e-9)


def test_sag_and_constant_current_mah_integration():
    """Rotors stopped: only the avionics current flows, so the charge is I·t exactly and the
    terminal voltage is OCV − I·R."""
    spec = _spec(avionics_current_a=2.0, internal_resistance_ohm=0.02)
    bat = Battery(spec, 7.5e-7)
    for _ in range(3600):
        bat.step(1.0, (0.0, 0.0, 0.0, 0.0))
    assert bat.consumed_mah == pytest.approx(2000.0, rel=1e-9)  # 2 A for 1 h
    assert bat.soc == pytest.approx(1.0 - 2000.0 / spec.capacity_mah, rel=1e-9)
    # (the voltage is that of the step's start: the OCV moved by one second's charge since)
    assert bat.voltage_v == pytest.approx(bat.ocv_v - 2.0 * 3 * 0.02, abs=2e-3)
    # under load the terminal voltage sags by I·R and P = V·I holds for the motors
    w = 225.0
    bat.step(0.01, (w, w, w, w))
    p_motor = 4 * 7.5e-7 * w ** 3 / spec.efficiency
    i_m = bat.current_a - spec.avionics_current_a
    assert i_m * bat.voltage_v == pytest.approx(p_motor, rel=1e-9)
    assert bat.voltage_v == pytest.approx(bat.ocv_v - bat.r_ohm * bat.current_a, abs=1e-4)


def test_ideal_pack_never_runs_out_and_holds_sim_voltage():
    bat = Battery(_spec(model="ideal"), 7.5e-7)
    for _ in range(100):
        bat.step(60.0, (300.0,) * 4)
    assert bat.soc == 1.0 and bat.consumed_mah > 5000
    bat.set_voltage(10.2)
    bat.step(1.0, (0.0,) * 4)
    assert bat.ocv_v == 10.2
    with pytest.raises(ValueError, match="model"):
        Battery(_spec(model="nimh"), 7.5e-7)


def _hover(**cfg):
    sim = Simulation(SimConfig(**cfg))
    sim.hooks.append(AutoTakeoff(10.0, lambda _t: None))
    sim.run_for(20.0)
    return sim


def test_lockstep_hover_drains_plausibly():
    sim = _hover(sensors="noisy", seed=2)
    mah0, t0 = sim.fc.battery.consumed_mah, sim.t_s
    sim.run_for(60.0)
    b = sim.plant.battery
    tel = sim.fc.telemetry().battery
    assert 4.0 < b.current_a < 8.0          # 0.65 kg hover on 3S: ~5.5 A
    assert 11.8 < b.voltage_v < 12.6
    used = sim.fc.battery.consumed_mah - mah0
    assert used == pytest.approx(b.current_a * 60.0 / 3.6, rel=0.1)
    # the monitor's count tracks the truth within the sensor's noise
    assert sim.fc.battery.consumed_mah == pytest.approx(b.consumed_mah, rel=0.03)
    assert tel is not None and 90 <= tel.remaining_pct <= 99
    # time remaining ≈ what is left over the present current (about 20 minutes)
    assert 900 < tel.time_remaining_s < 1800
    assert sim.t_s - t0 == pytest.approx(60.0)


def test_lockstep_failsafe_low_then_critical():
    sim = _hover(sensors="perfect")
    sim.params.set("BATT_LOW_TIMER", 2, save=False)
    sim.params.set("SIM_BATT_VOLTAGE", 10.35, save=False)
    assert sim.run_until(lambda s: s.fc.battery.failsafe == LOW, 10.0)
    texts = [e.text for e in sim.fc.drain_events()]
    assert any(t.startswith("Battery 1 is low ") and t.endswith(" mAh") for t in texts), texts
    assert "Battery Failsafe" in texts and sim.fc.mode.name == "RTL"
    sim.params.set("SIM_BATT_VOLTAGE", 9.6, save=False)
    assert sim.run_until(lambda s: s.fc.battery.failsafe == CRITICAL, 10.0)
    texts = [e.text for e in sim.fc.drain_events()]
    assert any(t.startswith("Battery 1 is critical ") for t in texts), texts
    assert sim.fc.mode.name == "LAND"


def test_lockstep_mah_failsafe_and_arming_refused():
    sim = Simulation(SimConfig(sensors="perfect"))
    sim.run_for(1.0)
    sim.params.set("SIM_BATT_VOLTAGE", 10.3, save=False)
    sim.run_for(0.5)
    r = sim.fc.arm()
    assert not r.ok and r.reason == "Battery 1 low voltage failsafe"
    sim.params.set("SIM_BATT_VOLTAGE", 12.6, save=False)
    sim.run_for(0.5)
    sim.params.set("BATT_LOW_MAH", 2195, save=False)  # 5 mAh to go: about 3 s of hover
    sim.fc.set_mode("GUIDED")
    assert sim.fc.arm().ok and sim.fc.takeoff(5.0).ok
    assert sim.run_until(lambda s: s.fc.battery.failsafe == LOW, 30.0)
    assert sim.fc.battery.consumed_mah > 5.0


# --------------------------------------------------------------------------- over UDP


def _param_set(c, name: str, value: float) -> None:
    c.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
    m = wait_for(c, "PARAM_VALUE", 5.0, lambda m: m.param_id == name)
    assert m is not None and math.isclose(m.param_value, value, rel_tol=1e-6), m


def _texts_until(c, pattern: str, timeout: float) -> list[str]:
    seen: list[str] = []
    m = wait_for(c, "STATUSTEXT", timeout, lambda m: seen.append(m.text) or pattern in m.text)
    assert m is not None, (pattern, seen)
    return seen


def test_udp_telemetry_and_failsafe():
    with VehicleProcess(speedup="4") as v:
        c = v.connect(timeout=90.0)
        st = wait_for(c, "SYS_STATUS", 10.0, lambda m: m.voltage_battery != 65535)
        assert st is not None and 12.0 < st.voltage_battery / 1000 < 12.7
        assert 0 <= st.current_battery < 200 and st.battery_remaining >= 99
        bit = M.MAV_SYS_STATUS_SENSOR_BATTERY
        assert st.onboard_control_sensors_present & bit
        assert st.onboard_control_sensors_health & bit
        bs = wait_for(c, "BATTERY_STATUS", 10.0)
        assert bs is not None and 12000 < bs.voltages[0] < 12700 and bs.voltages[1] == 65535
        assert bs.charge_state == M.MAV_BATTERY_CHARGE_STATE_OK

        # arming refused on a low pack
        assert wait_armable(c)
        _param_set(c, "SIM_BATT_VOLTAGE", 10.2)
        wait_for(c, "SYS_STATUS", 5.0, lambda m: m.voltage_battery < 10400)
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED
        _texts_until(c, "Battery 1 low voltage failsafe", 5.0)
        _param_set(c, "SIM_BATT_VOLTAGE", 12.6)
        drain(c)  # (SYS_STATUS sent before the change are still queued)
        assert wait_for(c, "SYS_STATUS", 5.0, lambda m: m.voltage_battery > 12000) is not None

        # in flight: low (RTL), then critical (LAND)
        _param_set(c, "BATT_LOW_TIMER", 2)
        assert arm_and_takeoff(c, 5.0) is not None
        bs = wait_for(c, "BATTERY_STATUS", 5.0, lambda m: m.current_battery > 300)
        assert bs is not None and bs.current_consumed > 0
        _param_set(c, "SIM_BATT_VOLTAGE", 10.35)
        texts = _texts_until(c, "Battery 1 is low", 30.0)
        hb = wait_for(c, "HEARTBEAT", 10.0, lambda m: m.custom_mode == 6)  # RTL
        assert hb is not None and hb.system_status == M.MAV_STATE_CRITICAL, texts
        st = wait_for(c, "SYS_STATUS", 5.0)
        assert not st.onboard_control_sensors_health & bit
        _param_set(c, "SIM_BATT_VOLTAGE", 9.6)
        _texts_until(c, "Battery 1 is critical", 30.0)
        assert wait_for(c, "HEARTBEAT", 10.0, lambda m: m.custom_mode == 9) is not None  # LAND
        bs = wait_for(c, "BATTERY_STATUS", 5.0)
        assert bs.charge_state == M.MAV_BATTERY_CHARGE_STATE_CRITICAL
