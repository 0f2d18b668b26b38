"""The supervisor: the last word before the motors (the flight loop's stage 5).

A pure check of what the stages before it computed, in ArduCopter's spirit of motors that
stop rather than spin up a vehicle that cannot be saved: disarmed means stopped; a
non-finite value anywhere upstream never reaches an ESC; a vehicle in the air tilted
beyond ``SUP_TILT_MAX`` or turning faster than ``SUP_RATE_MAX`` is stopped (the reason
is the flight controller's ``failsafe_reason``). The batch kernel applies the same three
checks (``tools/batch/kernel.py``, its stage 4).
"""

from __future__ import annotations

import math

from mavquad.flightcore.types import ControlEffort, MixerOutput, StateEstimate, Vec4

STOPPED: Vec4 = (0.0, 0.0, 0.0, 0.0)


def supervise(armed: bool, landed: bool, est: StateEstimate, effort: ControlEffort,
              mix: MixerOutput, cos_tilt_max: float, rate_max_rads: float
              ) -> tuple[Vec4, str]:
    """The rotor commands M1..M4 [rad/s] that may reach the motors, and why they were
    stopped ("" when they were not). ``cos_tilt_max`` is cos(SUP_TILT_MAX), the tilt
    being acos(cos φ·cos ϑ) of the estimate; ``rate_max_rads`` SUP_RATE_MAX, compared
    with the largest estimated body rate [rad/s]."""
    if not armed:
        return STOPPED, ""
    w = mix.omega_cmd_rads
    # (one isfinite on the sum: any inf or NaN term makes the sum non-finite)
    if not math.isfinite(w[0] + w[1] + w[2] + w[3] + effort.u1_n + effort.u2_n
                         + effort.u3_n + effort.u4_nm):
        return STOPPED, "non-finite controller output"
    if not landed:
        phi, th, _ = est.euler_rad
        cos_tilt = math.cos(phi) * math.cos(th)
        if not cos_tilt >= cos_tilt_max:  # (NaN too)
            tilt = math.acos(max(-1.0, min(1.0, cos_tilt)))
            return STOPPED, f"tilt {tilt:.2f} rad beyond SUP_TILT_MAX"
        p, q, r = est.body_rate_flu_rads
        rate = max(abs(p), abs(q), abs(r))
        if not rate <= rate_max_rads:  # (NaN too)
            return STOPPED, f"body rate {rate:.1f} rad/s beyond SUP_RATE_MAX"
    return w, ""
