"""Fuzzing the MAVLink parser and every message handler of the bridge (tools/fuzz_mavlink):
random and mutated packets of every handled type over real loopback UDP to an in-process
vehicle ticked in lockstep. No handler may raise, no tick may stall, and afterwards every
parameter is still within its range and the vehicle still arms, takes off and flies a
setpoint over MAVLink. ``pytest -m long tests/test_fuzz.py`` runs 1,000,000 inputs."""

from __future__ import annotations

import math

import pytest

from mavquad.fuzz_mavlink import LoopbackClient, M, free_udp_port, run_fuzz
from mavquad.mavlink_bridge.bridge import Bridge
from mavquad.simulation import SimConfig, Simulation

MAX_TICK_S = 2.0
"""The slowest tick allowed under fuzzing [s of wall time] (one tick normally costs well
under 1 ms; the bound is generous for a loaded machine but catches a stalled loop)."""


def _vehicle() -> tuple[Simulation, int, list[str]]:
    sim = Simulation(SimConfig(sensors="perfect"))
    port = free_udp_port()
    logs: list[str] = []
    sim.attach_bridge(Bridge(sim.fc, sim.clock, [f"udpin:127.0.0.1:{port}"],
                             log=logs.append))
    return sim, port, logs


def _wait(sim: Simulation, c: LoopbackClient, cond, timeout_s: float = 5.0):
    """Tick in lockstep until a message satisfying ``cond`` arrives (None on time-out)."""
    end = sim.t_s + timeout_s
    while sim.t_s < end:
        sim.tick()
        for m in c.receive():
            if cond(m):
                return m
    return None


def _command(sim: Simulation, c: LoopbackClient, cmd: int, *params: float) -> int | None:
    p = list(params) + [0.0] * (7 - len(params))
    c.receive()
    c.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
    ack = _wait(sim, c, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
    return None if ack is None else ack.result


def _check_after_fuzz(sim: Simulation, port: int) -> None:
    """Every parameter in range; then, with the vehicle put back on the ground and the
    parameters at their defaults (the fuzz may legally have set them anywhere in range),
    it arms, takes off and flies a setpoint over MAVLink."""
    store = sim.params
    for name in store.names():
        d = store.definition(name)
        v = store[name]
        assert math.isfinite(v) and d.min <= v <= d.max, (name, v)
    # valid fuzzed commands may legitimately have armed, flown, crashed it or tripped a
    # latched failsafe: defaults and a reboot, as a ground station would after such a storm
    sim.fc.disarm(force=True)
    for name in store.names():
        store.set(name, store.definition(name).default, save=False)
    store.set("SIM_BATT_VOLTAGE", 12.6, save=False)  # a fresh pack (fuzzing may drain it)
    sim.reset()
    sim.run_for(2.0)
    assert sim.fc.prearm_failure() in ("", "Mode STABILIZE not armable"), \
        sim.fc.prearm_failure()
    c = LoopbackClient(port)
    try:
        guided = 4  # ArduCopter's GUIDED
        assert _command(sim, c, M.MAV_CMD_DO_SET_MODE, 1, guided) == M.MAV_RESULT_ACCEPTED
        assert _command(sim, c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert _command(sim, c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 3.0) \
            == M.MAV_RESULT_ACCEPTED
        assert sim.run_until(lambda s: s.truth().pos_nwu_m[2] > 2.7, 20.0)
        mask = 0b0000_1111_1111_1000  # position only
        for _ in range(3):
            c.send(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, 4.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0))
            sim.run_for(0.2)
        # NED (4, 2) is NWU (4, -2)
        assert sim.run_until(lambda s: math.dist(s.truth().pos_nwu_m, (4.0, -2.0, 3.0))
                             < 0.5, 30.0), sim.truth().pos_nwu_m
    finally:
        c.close()


def _fuzz(inputs: int, seed: int) -> None:
    sim, port, logs = _vehicle()
    try:
        r = run_fuzz(sim, port, inputs, seed=seed)
        print(f"fuzz: {r.inputs} inputs, {r.rate_per_s:.0f}/s, {r.rx_messages} messages "
              f"parsed, {r.garbage_bursts} garbage bursts, slowest tick "
              f"{r.max_tick_s * 1e3:.1f} ms, mutations {r.mutations}")
        assert r.handler_errors == {}, (r.handler_errors, [x for x in logs if "error" in x])
        assert r.max_tick_s < MAX_TICK_S, r.slow_ticks
        assert r.rx_messages > inputs // 3  # most mutated packets got past the parser
        assert all(r.mutations.get(k, 0) > 0 for k in ("valid", "bits", "length", "msgid"))
        _check_after_fuzz(sim, port)
    finally:
        sim.bridge.close()


def test_fuzz_10000_inputs_leave_the_vehicle_flyable() -> None:
    _fuzz(10_000, seed=1)


@pytest.mark.long
def test_fuzz_a_million_inputs() -> None:
    _fuzz(1_000_000, seed=2)
