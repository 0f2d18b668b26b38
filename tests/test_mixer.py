"""The mixer alone: round trip U → Ω → U, saturation priorities and reporting."""

from __future__ import annotations

import math

import pytest

from mavquad.flightcore.mixer import Mixer
from mavquad.flightcore.types import ControlEffort
from mavquad.sim_plant.vehicle import load_vehicle

A = load_vehicle().airframe
MIX = Mixer(A.thrust_coeff_b, A.drag_coeff_d, 0.0, 320.0)
HOVER = A.mass_kg * A.gravity_mss


@pytest.mark.parametrize("u", [
    (HOVER, 0.0, 0.0, 0.0),
    (HOVER, 0.3, -0.2, 0.01),
    (HOVER * 1.3, -0.5, 0.4, -0.02),
    (HOVER * 0.7, 0.1, 0.1, 0.005),
])
def test_round_trip_inside_limits(u) -> None:
    out = MIX.mix(ControlEffort(*u))
    assert not out.saturated
    back = MIX.effort_of(out.omega_cmd_rads)
    assert (back.u1_n, back.u2_n, back.u3_n, back.u4_nm) == pytest.approx(u, rel=1e-9, abs=1e-12)


def test_hover_gives_equal_rotor_speeds() -> None:
    w = MIX.mix(ControlEffort(HOVER, 0.0, 0.0, 0.0)).omega_cmd_rads
    assert w == pytest.approx((A.hover_omega_rads,) * 4)


def test_signs_of_the_table() -> None:
    w = MIX.mix(ControlEffort(HOVER, 0.2, 0.0, 0.0)).omega_cmd_rads
    assert w[3] > w[1]  # U2 > 0: left (M4) faster than right (M2)
    w = MIX.mix(ControlEffort(HOVER, 0.0, 0.2, 0.0)).omega_cmd_rads
    assert w[2] > w[0]  # U3 > 0: rear (M3) faster than front (M1)
    w = MIX.mix(ControlEffort(HOVER, 0.0, 0.0, 0.01)).omega_cmd_rads
    assert w[1] > w[0] and w[3] > w[2]  # U4 > 0: M2/M4 faster


def test_collective_gives_way_to_attitude_at_the_top() -> None:
    out = MIX.mix(ControlEffort(4 * A.thrust_coeff_b * 320.0**2, 0.0, 0.5, 0.0))
    assert out.saturated and out.limit_thrust_upper and not out.limit_rp
    back = MIX.effort_of(out.omega_cmd_rads)
    assert back.u3_n == pytest.approx(0.5, rel=1e-9)  # pitch kept whole
    assert max(out.omega_cmd_rads) == pytest.approx(320.0)


def test_yaw_gives_way_to_roll_pitch() -> None:
    out = MIX.mix(ControlEffort(HOVER, 1.0, 0.0, 0.2))
    assert out.limit_yaw and not out.limit_rp
    back = MIX.effort_of(out.omega_cmd_rads)
    assert back.u2_n == pytest.approx(1.0, rel=1e-6)
    assert 0.0 < back.u4_nm < 0.2


def test_negative_squares_never_reach_the_square_root() -> None:
    out = MIX.mix(ControlEffort(0.1, 0.0, 0.0, -0.1))
    assert out.saturated
    assert all(math.isfinite(w) and 0.0 <= w <= 320.0 for w in out.omega_cmd_rads)
    out = MIX.mix(ControlEffort(0.0, 0.0, 0.0, 0.0))
    assert out.omega_cmd_rads == (0.0, 0.0, 0.0, 0.0) and not out.limit_thrust_upper
