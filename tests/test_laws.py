"""flightcore/laws: each plain law equals today's controller class bit for bit (random
states, references, gains, both presets, hold on and off, both z and x/y modes), the
mixer equals ``Mixer.mix``, ``numba.njit`` of the same function equals the plain one, and
the layouts match ``mavquad.sim_plant.dynamics``'s."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from mavquad.flightcore.controllers.base import REGISTRY, ControllerInputs
from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.flightcore.laws import backstepping, common, mixer, pid, records, smc
from mavquad.flightcore.laws.records import (
    IPHI,
    IPHID,
    IPSI,
    IPSID,
    ITH,
    ITHD,
    IX,
    IXD,
    IY,
    IYD,
    IZ,
    IZD,
    N_R,
    R_AX,
    R_AY,
    R_AZ,
    R_PITCH,
    R_PITCH_ACC,
    R_PITCH_RATE,
    R_ROLL,
    R_ROLL_ACC,
    R_ROLL_RATE,
    R_THRUST,
    R_VX,
    R_VY,
    R_VZ,
    R_X,
    R_XYPOS,
    R_Y,
    R_YAW,
    R_YAW_ACC,
    R_YAW_RATE,
    R_Z,
    R_ZPOS,
)
from mavquad.flightcore.mixer import Mixer
from mavquad.flightcore.params import ParamStore
from mavquad.flightcore.types import ControlEffort, Reference, StateEstimate, XyMode, ZMode
from mavquad.sim_plant import dynamics
from mavquad.sim_plant.vehicle import load_vehicle
from mavquad.simulation import plant_model_of

VEHICLE = load_vehicle()
MODEL = plant_model_of(VEHICLE)
LAWS = {"pid": pid, "backstepping": backstepping, "smc": smc}
TICKS = 150


def bits(v: float) -> int:
    """The float's bit pattern (NaN-safe, signed-zero-aware equality)."""
    return int(np.float64(v).view(np.int64))


def same(a: tuple, b: tuple) -> bool:
    return len(a) == len(b) and all(bits(p) == bits(q) for p, q in zip(a, b, strict=True))


def params_for(name: str, preset: str, rng: random.Random) -> ParamStore:
    """A parameter store with ``preset``'s gains, each perturbed by up to ±40 % (and, for
    backstepping, λ ≠ 0 on every axis so the integrators run)."""
    p = ParamStore(all_param_defs())
    cls = REGISTRY[name]
    for n, v in cls.preset(preset).items():
        d = p.definition(n)
        if n.endswith("_LAM"):
            v = rng.uniform(0.1, 3.0)
        elif v:
            v = v * rng.uniform(0.6, 1.4)
        assert p.set(n, min(max(v, d.min), d.max), save=False).ok
    if name == "pid":
        for n in ("PID_ATT_IMAX", "PID_Z_IMAX", "PID_XY_IMAX"):
            assert p.set(n, rng.uniform(0.05, 3.0), save=False).ok
    return p


def random_x(rng: random.Random) -> list[float]:
    x = [0.0] * 12
    for i in (IX, IY, IZ):
        x[i] = rng.uniform(-20.0, 20.0)
    for i in (IXD, IYD, IZD):
        x[i] = rng.uniform(-6.0, 6.0)
    for i in (IPHI, ITH):
        x[i] = rng.uniform(-1.0, 1.0)
    x[IPSI] = rng.uniform(-math.pi, math.pi)
    for i in (IPHID, ITHD, IPSID):
        x[i] = rng.uniform(-4.0, 4.0)
    return x


def random_r(rng: random.Random, zpos: bool, xypos: bool) -> list[float]:
    r = [0.0] * N_R
    for i in (R_X, R_Y, R_Z):
        r[i] = rng.uniform(-20.0, 20.0)
    for i in (R_VX, R_VY, R_VZ, R_AX, R_AY, R_AZ):
        r[i] = rng.choice((0.0, rng.uniform(-3.0, 3.0)))
    r[R_YAW] = rng.uniform(-4.0, 4.0)
    r[R_YAW_RATE] = rng.choice((0.0, rng.uniform(-1.0, 1.0)))
    r[R_ROLL] = rng.uniform(-1.2, 1.2)
    r[R_PITCH] = rng.uniform(-1.2, 1.2)
    r[R_THRUST] = rng.uniform(-2.0, 1.2 * MODEL.max_thrust_n)
    r[R_ZPOS] = 1.0 if zpos else 0.0
    r[R_XYPOS] = 1.0 if xypos else 0.0
    for i in (R_ROLL_RATE, R_PITCH_RATE, R_ROLL_ACC, R_PITCH_ACC, R_YAW_ACC):
        r[i] = rng.choice((0.0, rng.uniform(-5.0, 5.0)))  # a shaped setpoint's feed-forward
    return r


def as_objects(x: list[float], r: list[float]) -> tuple[StateEstimate, Reference]:
    est = StateEstimate(
        pos_nwu_m=(x[IX], x[IY], x[IZ]), vel_nwu_ms=(x[IXD], x[IYD], x[IZD]),
        euler_rad=(x[IPHI], x[ITH], x[IPSI]), euler_rate_rads=(x[IPHID], x[ITHD], x[IPSID]))
    ref = Reference(
        xy_mode=XyMode.POSITION if r[R_XYPOS] else XyMode.ATTITUDE,
        z_mode=ZMode.POSITION if r[R_ZPOS] else ZMode.THRUST,
        pos_nwu_m=(r[R_X], r[R_Y], r[R_Z]), vel_nwu_ms=(r[R_VX], r[R_VY], r[R_VZ]),
        acc_nwu_mss=(r[R_AX], r[R_AY], r[R_AZ]), roll_rad=r[R_ROLL], pitch_rad=r[R_PITCH],
        yaw_rad=r[R_YAW], yaw_rate_rads=r[R_YAW_RATE], thrust_n=r[R_THRUST],
        roll_rate_rads=r[R_ROLL_RATE], pitch_rate_rads=r[R_PITCH_RATE],
        roll_acc_rads2=r[R_ROLL_ACC], pitch_acc_rads2=r[R_PITCH_ACC],
        yaw_acc_rads2=r[R_YAW_ACC])
    return est, ref


def class_state(name: str, ctl) -> tuple[float, ...]:
    """The controller object's memory (its law-state dict), in the law-state's field order."""
    return tuple(ctl.s[f] for f in records.LAW_STATE[name].names)


def cases():
    for name in LAWS:
        for preset in ("tuned", "thesis"):
            yield name, preset


@pytest.mark.parametrize(("name", "preset"), list(cases()))
def test_plain_law_equals_the_controller_class(name: str, preset: str) -> None:
    rng = random.Random(f"{name}-{preset}")
    params = params_for(name, preset, rng)
    ctl = REGISTRY[name](MODEL, params)
    law = LAWS[name]
    g = records.gains_dict(name, params)
    s = records.state_dict(name)
    mdl = records.model_dict(MODEL)
    law.reset(s)
    modes = [(zp, xp) for zp in (True, False) for xp in (True, False)]
    for k in range(TICKS):
        zpos, xypos = modes[k % 4]
        x, r = random_x(rng), random_r(rng, zpos, xypos)
        dt = rng.choice((0.0025, 0.004, rng.uniform(0.0, 0.02)))
        wbar = rng.uniform(-300.0, 300.0)
        tilt = rng.uniform(0.2, 1.2)
        hold = rng.random() < 0.3
        est, ref = as_objects(x, r)
        e = ctl.update(est, ref, ControllerInputs(dt, wbar, tilt, hold))
        out = law.update(g, s, mdl, x, r, dt, wbar, tilt, hold)
        assert same(out, (e.u1_n, e.u2_n, e.u3_n, e.u4_nm, e.roll_sp_rad, e.pitch_sp_rad)), k
        assert same(tuple(s.values()), class_state(name, ctl)), k
    if name != "smc":
        assert any(v != 0.0 for v in s.values())  # the integrators did run


def mixer_inputs(rng: random.Random) -> tuple[float, float, float, float]:
    top = MODEL.max_thrust_n
    return (rng.uniform(-1.0, 1.3 * top), rng.uniform(-0.6, 0.6) * top,
            rng.uniform(-0.6, 0.6) * top, rng.uniform(-0.05, 0.05) * top)


def test_mix_equals_the_mixer_class() -> None:
    rng = random.Random(7)
    mot = VEHICLE.motors
    ref = Mixer(MODEL.b, MODEL.d, mot.omega_min_rads, mot.omega_max_rads)
    seen = 0
    for _ in range(3000):
        u = mixer_inputs(rng)
        o = ref.mix(ControlEffort(*u))
        w1, w2, w3, w4, flags = mixer.mix(*u, MODEL.b, MODEL.d, ref.w2_min, ref.w2_max)
        assert same((w1, w2, w3, w4), o.omega_cmd_rads)
        assert bool(flags & mixer.LIMIT_ANY) == o.saturated
        assert bool(flags & mixer.LIMIT_YAW) == o.limit_yaw
        assert bool(flags & mixer.LIMIT_UPPER) == o.limit_thrust_upper
        assert bool(flags & mixer.LIMIT_LOWER) == o.limit_thrust_lower
        assert bool(flags & mixer.LIMIT_RP) == o.limit_rp
        seen |= flags
    assert seen == 31  # every limit was exercised


# ------------------------------------------------------------------ compiled = plain

import numba  # noqa: E402  (a dependency: never skipped)


@pytest.fixture(scope="module")
def compiled():
    common.make_jitable()
    laws = {n: numba.njit(fastmath=False)(m.update) for n, m in LAWS.items()}
    resets = {n: numba.njit(fastmath=False)(m.reset) for n, m in LAWS.items()}
    mix = numba.njit(fastmath=False)(mixer.mix)
    return laws, resets, mix


@pytest.mark.parametrize(("name", "preset"), list(cases()))
def test_compiled_law_equals_the_plain_law(compiled, name: str, preset: str) -> None:
    laws, resets, _ = compiled
    rng = random.Random(f"jit-{name}-{preset}")
    params = params_for(name, preset, rng)
    g = records.gains_dict(name, params)
    s = records.state_dict(name)
    mdl = records.model_dict(MODEL)
    garr = records.to_record(g, records.LAW_GAINS[name])
    sarr = records.to_record(s, records.LAW_STATE[name])
    marr = records.to_record(mdl, records.MODEL_DTYPE)
    sarr[0]["i_z" if name == "pid" else ("z_chi" if name == "backstepping" else "unused")] = 1.0
    resets[name](sarr[0])
    assert all(v == 0.0 for v in records.to_dict(sarr[0]).values())
    for k in range(TICKS):
        x, r = random_x(rng), random_r(rng, k % 2 == 0, k % 4 < 2)
        dt, wbar, tilt = rng.uniform(0.0, 0.01), rng.uniform(-300, 300), rng.uniform(0.2, 1.2)
        hold = rng.random() < 0.3
        plain = LAWS[name].update(g, s, mdl, x, r, dt, wbar, tilt, hold)
        fast = laws[name](garr[0], sarr[0], marr[0], np.array(x), np.array(r), dt, wbar,
                          tilt, hold)
        assert same(plain, fast), k
        assert same(tuple(s.values()), tuple(records.to_dict(sarr[0]).values())), k


def test_compiled_mix_equals_the_plain_mix(compiled) -> None:
    _, _, mix = compiled
    rng = random.Random(8)
    mot = VEHICLE.motors
    lo, hi = mot.omega_min_rads ** 2, mot.omega_max_rads ** 2
    for _ in range(2000):
        u = mixer_inputs(rng)
        assert mixer.mix(*u, MODEL.b, MODEL.d, lo, hi) == mix(*u, MODEL.b, MODEL.d, lo, hi)


# ------------------------------------------------------------------ layouts


def test_layouts_equal_the_plants() -> None:
    names = ("IX", "IXD", "IY", "IYD", "IZ", "IZD", "IPHI", "IPHID", "ITH", "ITHD", "IPSI",
             "IPSID")
    for n in names:
        assert getattr(records, n) == getattr(dynamics, n), n
    assert records.N_X == dynamics.N_STATES
    assert set(records.MODEL_FIELDS) == set(type(MODEL).__dataclass_fields__)
    assert records.model_dict(MODEL)["max_thrust_n"] == MODEL.max_thrust_n


def test_wrap_pi_wraps_into_a_turn_and_leaves_small_angles_alone() -> None:
    """common.wrap_pi: into (−π, π], the same angle modulo 2π (checked with
    math.remainder, which shares no code with it), and an angle already in (−π, π)
    moved by at most the rounding of (a + π) − π."""
    rng = random.Random(3)
    values = [rng.uniform(-30.0, 30.0) for _ in range(20000)]
    edges = [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, 1e-300,
             math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, 0.0),
             math.nextafter(math.pi, 4.0), math.nextafter(-math.pi, -4.0)]
    for v in values + edges:
        r = common.wrap_pi(v)
        assert -math.pi < r <= math.pi, v
        assert abs(math.remainder(r - v, 2.0 * math.pi)) < 1e-13, v
        if -math.pi < v < math.pi:
            assert abs(r - v) <= math.ulp(2.0 * math.pi), v
