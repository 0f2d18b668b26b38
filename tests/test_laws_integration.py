"""The single vehicle flies flightcore/laws: each built-in controller class returns what its
law returns (in a closed-loop flight, on the references the flight modes really make, and
after gain changes), the plug-in path (ModelInversionController with per-axis laws) gives the
built-in laws' numbers bit for bit, and the Mixer class is laws.mixer.mix."""

from __future__ import annotations

import random

import numpy as np
import pytest

from mavquad.flightcore.controllers.base import (
    REGISTRY,
    ControllerInputs,
    LawController,
    ModelInversionController,
    hover_thrust,
)
from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.flightcore.laws import backstepping, common, mixer, pid, records, smc
from mavquad.flightcore.params import ParamStore
from mavquad.flightcore.types import ControlEffort, Reference, StateEstimate, XyMode, ZMode
from mavquad.sim_plant.vehicle import load_vehicle
from mavquad.simulation import SimConfig, Simulation, plant_model_of

MODEL = plant_model_of(load_vehicle())
LAWS = {"pid": pid, "backstepping": backstepping, "smc": smc}


def bits(values: tuple[float, ...]) -> tuple[int, ...]:
    return tuple(int(np.float64(v).view(np.int64)) for v in values)


def effort_tuple(e: ControlEffort) -> tuple[float, ...]:
    return (e.u1_n, e.u2_n, e.u3_n, e.u4_nm, e.roll_sp_rad, e.pitch_sp_rad)


def law_inputs(est: StateEstimate, ref: Reference) -> tuple[list[float], list[float]]:
    """x and r written out independently of LawController.update (by the records' names)."""
    x = [0.0] * records.N_X
    x[records.IX], x[records.IY], x[records.IZ] = est.pos_nwu_m
    x[records.IXD], x[records.IYD], x[records.IZD] = est.vel_nwu_ms
    x[records.IPHI], x[records.ITH], x[records.IPSI] = est.euler_rad
    x[records.IPHID], x[records.ITHD], x[records.IPSID] = est.euler_rate_rads
    r = [0.0] * records.N_R
    r[records.R_X], r[records.R_Y], r[records.R_Z] = ref.pos_nwu_m
    r[records.R_VX], r[records.R_VY], r[records.R_VZ] = ref.vel_nwu_ms
    r[records.R_AX], r[records.R_AY], r[records.R_AZ] = ref.acc_nwu_mss
    r[records.R_YAW], r[records.R_YAW_RATE] = ref.yaw_rad, ref.yaw_rate_rads
    r[records.R_ROLL], r[records.R_PITCH] = ref.roll_rad, ref.pitch_rad
    r[records.R_THRUST] = ref.thrust_n
    r[records.R_ZPOS] = float(ref.z_mode == ZMode.POSITION)
    r[records.R_XYPOS] = float(ref.xy_mode == XyMode.POSITION)
    return x, r


def _random_estimate(rng: random.Random) -> StateEstimate:
    """An estimate anywhere in the flight envelope (position, velocity, attitude, rates)."""
    return StateEstimate(
        pos_nwu_m=(rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(0, 20)),
        vel_nwu_ms=(rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-4, 4)),
        euler_rad=(rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(-3, 3)),
        euler_rate_rads=(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3)))


@pytest.mark.parametrize("name", list(LAWS))
def test_built_in_controllers_are_their_laws(name: str) -> None:
    cls = REGISTRY[name]
    assert issubclass(cls, LawController) and cls.law is LAWS[name]
    ctl = cls(MODEL, ParamStore(all_param_defs()), compiled=False)
    assert not ctl.compiled and isinstance(ctl.s, dict) and isinstance(ctl.x, list)


@pytest.mark.parametrize("name", list(LAWS))
def test_closed_loop_flight_is_the_law(name: str) -> None:
    """Take off in GUIDED (ground idle in thrust mode first, then position control) and fly
    a position step, with the estimator; every tick the controller's effort equals an
    independent call of its law on its own law-state, and a gain changed in flight reaches
    the law's gains without clearing its integrators."""
    sim = Simulation(SimConfig(controller=name, gains="tuned", sensors="noisy", seed=5,
                               initial_alt_m=0.0, battery="ideal", coast=False))
    fc = sim.fc
    ctl = fc.controller
    law = LAWS[name]
    if name == "backstepping":  # the tuned λ are 0: give the integrators something to do
        for n in ("BS_Z_LAM", "BS_RLL_LAM", "BS_X_LAM"):
            assert sim.params.set(n, 0.3, save=False).ok
    g = records.gains_dict(name, sim.params)
    s = records.state_dict(name)
    mdl = records.model_dict(MODEL)
    seen = {"ticks": 0, "zpos": 0, "xypos": 0}
    inner = ctl.update
    inner_reset = ctl.reset

    def spy(est: StateEstimate, ref: Reference, inp: ControllerInputs) -> ControlEffort:
        x, r = law_inputs(est, ref)
        want = law.update(g, s, mdl, x, r, inp.dt_s, inp.omega_bar_rads, inp.max_tilt_rad,
                          inp.limited)
        got = inner(est, ref, inp)
        assert bits(effort_tuple(got)) == bits(want), (sim.t_s, fc.mode.name)
        assert bits(tuple(ctl.s[f] for f in s)) == bits(tuple(s.values()))
        seen["ticks"] += 1
        seen["zpos"] += r[records.R_ZPOS] > 0.5
        seen["xypos"] += r[records.R_XYPOS] > 0.5
        return got

    def spy_reset() -> None:
        inner_reset()
        law.reset(s)

    ctl.update = spy
    ctl.reset = spy_reset
    assert sim.run_until(lambda q: q.fc.est.position_ok and not q.fc.prearm_failure(), 20.0)
    for step in (lambda: fc.set_mode("GUIDED"), fc.arm, lambda: fc.takeoff(3.0)):
        r = step()
        assert r.ok, r.reason
    sim.run_for(4.0)
    gain = records.LAW_PARAMS[name][0][1]  # (field, parameter) of the first gain
    assert sim.params.set(gain, sim.params[gain] * 1.1, save=False).ok
    g.update(records.gains_dict(name, sim.params))
    assert ctl.g == g
    assert fc.set_guided_target(pos_nwu_m=(2.0, -1.0, 4.0)).ok
    sim.run_for(2.0)
    assert fc.armed and not fc.landed
    assert seen["ticks"] > 2000 and seen["zpos"] > 1000 and seen["xypos"] > 1000, seen
    assert seen["zpos"] < seen["ticks"]  # thrust mode (on the ground) was compared too
    if name != "smc":
        assert any(v != 0.0 for v in s.values())  # integrators ran (and were compared)


class _BsAxis:
    """Integral backstepping per axis, written as a plug-in would (AxisLaw)."""

    def __init__(self, ka: float, kb: float, lam: float) -> None:
        self.ka, self.kb, self.lam, self.chi = ka, kb, lam, 0.0

    def demand(self, e: float, e_dot: float, acc_ref: float, dt: float, hold: bool) -> float:
        if self.lam and not hold:
            self.chi = common.clamp(self.chi + e * dt, -5.0, 5.0)
        eb = e_dot + self.ka * e + self.lam * self.chi
        return -self.kb * eb - e + acc_ref - self.ka * e_dot - self.lam * e


class _SmcAxis:
    """Sliding mode per axis, written as a plug-in would (AxisLaw)."""

    def __init__(self, zsw: float, zlin: float, eta: float, phi: float) -> None:
        self.zsw, self.zlin, self.eta, self.phi = zsw, zlin, eta, phi

    def demand(self, e: float, e_dot: float, acc_ref: float, dt: float, hold: bool) -> float:
        s = e_dot + self.eta * e
        return -self.zsw * common.sat(s, self.phi) - self.zlin * s + acc_ref \
            - self.eta * e_dot


class _PluginShape(ModelInversionController):
    """Not registered: only its update() is under test."""

    name = "plugin-shape"
    number = 250

    def __init__(self, kind: str, g: dict[str, float], params: ParamStore) -> None:
        self.kind, self.gains = kind, g
        super().__init__(MODEL, params)

    @classmethod
    def param_defs(cls) -> list:
        return []

    def configure(self) -> None:
        g = self.gains
        if self.kind == "backstepping":
            axis = {a: _BsAxis(g[f"{a}_ka"], g[f"{a}_kb"], g[f"{a}_lam"]) for a, _ in records.AXES}
        else:
            axis = {a: _SmcAxis(g[f"{a}_zsw"], g[f"{a}_zlin"], g[f"{a}_eta"], g[f"{a}_phi"])
                    for a, _ in records.AXES}
        self.law_x, self.law_y, self.law_z = axis["x"], axis["y"], axis["z"]
        self.law_roll, self.law_pitch, self.law_yaw = axis["roll"], axis["pitch"], axis["yaw"]


@pytest.mark.parametrize("name", ["backstepping", "smc"])
def test_plugin_api_equals_the_built_in_law(name: str) -> None:
    """ModelInversionController (the plain-Python plug-in path) with the same per-axis laws
    gives the built-in law's effort bit for bit: one model inversion for both."""
    rng = random.Random(name)
    params = ParamStore(all_param_defs())
    g = records.gains_dict(name, params)
    for f in g:
        g[f] = g[f] * rng.uniform(0.6, 1.4) if not f.endswith("_lam") else rng.uniform(0.1, 2.0)
    plug = _PluginShape(name, g, params)
    s = records.state_dict(name)
    mdl = records.model_dict(MODEL)
    for k in range(400):
        est = _random_estimate(rng)
        ref = Reference(
            xy_mode=XyMode.POSITION if k % 2 else XyMode.ATTITUDE,
            z_mode=ZMode.POSITION if k % 4 < 2 else ZMode.THRUST,
            pos_nwu_m=(rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(0, 20)),
            vel_nwu_ms=(rng.uniform(-2, 2), 0.0, rng.uniform(-2, 2)),
            acc_nwu_mss=(0.0, rng.uniform(-2, 2), rng.uniform(-2, 2)),
            roll_rad=rng.uniform(-1, 1), pitch_rad=rng.uniform(-1, 1),
            yaw_rad=rng.uniform(-4, 4), yaw_rate_rads=rng.uniform(-1, 1),
            thrust_n=rng.uniform(0.0, MODEL.max_thrust_n))
        inp = ControllerInputs(rng.uniform(0.001, 0.01), rng.uniform(-300, 300),
                               rng.uniform(0.3, 1.0), rng.random() < 0.3)
        x, r = law_inputs(est, ref)
        want = LAWS[name].update(g, s, mdl, x, r, inp.dt_s, inp.omega_bar_rads,
                                 inp.max_tilt_rad, inp.limited)
        assert bits(effort_tuple(plug.update(est, ref, inp))) == bits(want), k
    if name == "backstepping":
        assert plug.law_z.chi == s["z_chi"] != 0.0


def test_helpers_are_defined_once() -> None:
    """base re-exports laws.common's helpers (the same objects); a PlantModel reads by field
    name as the laws' ``mdl`` does."""
    from mavquad.flightcore.controllers import base

    for n in ("clamp", "sat", "wrap_pi", "tilt_from_virtual", "virtual_from_accel",
              "hover_thrust"):
        assert getattr(base, n) is getattr(common, n), n
    assert MODEL["m"] == MODEL.m
    assert hover_thrust(MODEL, 0.1, -0.2) == common.hover_thrust(records.model_dict(MODEL),
                                                                  0.1, -0.2)


def test_mixer_class_is_the_plain_mix() -> None:
    from mavquad.flightcore.mixer import Mixer

    v = load_vehicle()
    mix = Mixer(MODEL.b, MODEL.d, v.motors.omega_min_rads, v.motors.omega_max_rads)
    rng = random.Random(3)
    top = MODEL.max_thrust_n
    for _ in range(500):
        u = (rng.uniform(0, 1.2 * top), rng.uniform(-0.5, 0.5) * top,
             rng.uniform(-0.5, 0.5) * top, rng.uniform(-0.04, 0.04) * top)
        o = mix.mix(ControlEffort(*u))
        *w, flags = mixer.mix(*u, MODEL.b, MODEL.d, mix.w2_min, mix.w2_max)
        assert o.omega_cmd_rads == tuple(w)
        assert (o.saturated, o.limit_yaw, o.limit_thrust_upper, o.limit_thrust_lower,
                o.limit_rp) == tuple(bool(flags & b) for b in (
                    mixer.LIMIT_ANY, mixer.LIMIT_YAW, mixer.LIMIT_UPPER, mixer.LIMIT_LOWER,
                    mixer.LIMIT_RP))


# ------------------------------------------------------------------ the compiled switch


@pytest.mark.parametrize("name", list(LAWS))
def test_compiled_switch_flies_the_same_numbers(name: str) -> None:
    """``compiled=True`` (mavquad.flightcore.compiled: njit of the same law, records for gains and
    state) gives the plain path's effort and law-state bit for bit, gain changes included;
    the compiled Mixer gives the plain Mixer's output."""
    from mavquad.flightcore.mixer import Mixer

    rng = random.Random(f"switch-{name}")
    params = ParamStore(all_param_defs())
    cls = REGISTRY[name]
    plain, fast = cls(MODEL, params, compiled=False), cls(MODEL, params, compiled=True)
    assert fast.compiled and not plain.compiled
    v = load_vehicle()
    mixers = [Mixer(MODEL.b, MODEL.d, v.motors.omega_min_rads, v.motors.omega_max_rads,
                    compiled=c) for c in (False, True)]
    for k in range(300):
        if k == 150:  # a gain change: both configure from the store
            n = records.LAW_PARAMS[name][-1][1] if name != "backstepping" else "BS_Z_LAM"
            assert params.set(n, min(params[n] + 0.4, params.definition(n).max),
                              save=False).ok
            plain.configure()
            fast.configure()
        est = _random_estimate(rng)
        ref = Reference(
            xy_mode=XyMode.POSITION if k % 2 else XyMode.ATTITUDE,
            z_mode=ZMode.POSITION if k % 4 < 2 else ZMode.THRUST,
            pos_nwu_m=(rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(0, 20)),
            roll_rad=rng.uniform(-1, 1), pitch_rad=rng.uniform(-1, 1),
            yaw_rad=rng.uniform(-4, 4), thrust_n=rng.uniform(0.0, MODEL.max_thrust_n))
        inp = ControllerInputs(0.0025, rng.uniform(-300, 300), 0.6, rng.random() < 0.3)
        a, b = plain.update(est, ref, inp), fast.update(est, ref, inp)
        assert bits(effort_tuple(a)) == bits(effort_tuple(b)), k
        names = records.LAW_STATE[name].names
        assert bits(tuple(plain.s[f] for f in names)) == bits(tuple(fast.s[f] for f in names))
        ma, mb = (m.mix(a) for m in mixers)
        assert ma == mb, k
    fast.reset()
    assert all(fast.s[f] == 0.0 for f in records.LAW_STATE[name].names)


def test_compiled_calls_take_any_number_type() -> None:
    """Whole numbers and numpy scalars where floats are expected reach the compiled law
    and mixer as the floats and bool of the one cached signature (no compile in flight)."""
    from mavquad.flightcore.mixer import Mixer

    ctl = REGISTRY["pid"](MODEL, ParamStore(all_param_defs()), compiled=True)
    ref = Reference(xy_mode=XyMode.POSITION, z_mode=ZMode.POSITION, pos_nwu_m=(0, 0, 10))
    est = StateEstimate(pos_nwu_m=(0, 0, 9))
    a = ctl.update(est, ref, ControllerInputs(np.float64(0.0025), 0, 1, np.bool_(False)))
    ctl.reset()
    b = ctl.update(est, ref, ControllerInputs(0.0025, 0.0, 1.0, False))
    assert a == b
    n_sigs = len(ctl._kernel.signatures)
    m = Mixer(MODEL.b, MODEL.d, 0, 900, compiled=True)
    assert m.mix(ControlEffort(20, 0, 0, 0)) == m.mix(ControlEffort(20.0, 0.0, 0.0, 0.0))
    assert len(ctl._kernel.signatures) == n_sigs == 1
