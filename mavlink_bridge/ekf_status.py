"""EKF_STATUS_REPORT as ArduCopter sends it, from the flight core's estimator.

ArduCopter sends EKF_STATUS_REPORT in its EXTRA3 stream group (ArduCopter/GCS_Mavlink.cpp,
STREAM_EXTRA3_msgs), built by the primary EKF core
(libraries/AP_NavEKF3/AP_NavEKF3_Outputs.cpp, NavEKF3_core::send_status_report): the
flags of ``filterStatus`` (set in AP_NavEKF3_Control.cpp, updateFilterStatus) and, as
"variances", the square roots of the innovation test ratios (innovation² over gate²·
innovation variance), so 1.0 is an innovation at the gate. DroneKit's ``ekf_ok`` and
``is_armable`` read EKF_PRED_POS_HORIZ_ABS / EKF_POS_HORIZ_ABS / EKF_CONST_POS_MODE from it;
QGroundControl's and Mission Planner's EKF indicators colour the variances (≥ 0.5 warning,
≥ 0.8 bad) and read the flags.

What the emulator's estimators give, mapped onto EKF3's flags:

========================  ====================================================================
flag                      set while
========================  ====================================================================
ATTITUDE                  ``attitude_ok`` (EKF3: quaternion valid and filter healthy)
VELOCITY_HORIZ            ``attitude_ok`` (EKF3 has horizontal velocity aiding or its
                          constant-position fusion without GPS)
VELOCITY_VERT, POS_VERT   ``attitude_ok`` and ``altitude_ok`` (baro height)
POS_HORIZ_REL / _ABS      ``attitude_ok`` and ``position_ok`` (GPS aiding)
PRED_POS_HORIZ_REL / _ABS the same (EKF3 "enters the required mode before flight")
CONST_POS_MODE            ``attitude_ok`` and not ``position_ok`` (EKF3's AID_NONE)
UNINITIALIZED             the attitude has never been good since boot
GPS_GLITCHING (bit 15)    ``position_ok`` but the last fix failed the innovation gate
========================  ====================================================================

The variances are the :class:`~mavquad.flightcore.estimator.ComplementaryEstimator`'s test ratios
(``vel_test_ratio``, ``pos_test_ratio``, ``hgt_test_ratio``, ``mag_test_ratio``: the last
innovation over its gate, which is EKF3's √(test ratio) for a gate of k·σ); the
FS_EKF_THRESH check (flightcore/ekf_check.py) reads the same position ratio. Under
perfect sensing (:class:`~mavquad.flightcore.estimator.TruthEstimator`) every ratio is 0 and the
flags are those of a healthy, GPS-aided EKF (0x33F = 831, what ArduCopter reports in
flight); with the GPS off (SIM_GPS1_ENABLE 0, an injected GPS failure) the position flags
drop once the estimator declares the position lost (``gps_timeout_s``, 1 s) and
CONST_POS_MODE is set (0xA7 = 167, ArduCopter's value without GPS); DroneKit's
``ekf_ok`` and ``is_armable`` then read False.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from mavquad.flightcore.types import StateEstimate, Telemetry
    from mavquad.mavlink_bridge.telemetry import TelemetryContext

M = mavlink

GPS_GLITCHING = 1 << 15
"""EKF3 sets this bit (no EKF_STATUS_FLAGS name in common.xml) while GPS glitches."""

HEALTHY_GPS_FLAGS = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT
                     | M.EKF_POS_HORIZ_REL | M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS
                     | M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS)
"""0x33F: a healthy, GPS-aided EKF3 without terrain height."""

_INIT_KEY = "ekf_initialised"


def ekf_flags(est: StateEstimate, pos_ratio: float = 0.0, initialised: bool = True) -> int:
    """EKF_STATUS_FLAGS for an estimate (see the module docstring)."""
    if not est.attitude_ok:
        return 0 if initialised else M.EKF_UNINITIALIZED
    flags = M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ
    if est.altitude_ok:
        flags |= M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS
    if est.position_ok:
        flags |= (M.EKF_POS_HORIZ_REL | M.EKF_POS_HORIZ_ABS | M.EKF_PRED_POS_HORIZ_REL
                  | M.EKF_PRED_POS_HORIZ_ABS)
        if pos_ratio > 1.0:
            flags |= GPS_GLITCHING
    else:
        flags |= M.EKF_CONST_POS_MODE
    return flags


def _ratio(estimator: Any, name: str) -> float:
    v = getattr(estimator, name, 0.0)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return 0.0
    return v if v == v else 0.0  # NaN → 0


def build_ekf_status_report(ctx: TelemetryContext, tel: Telemetry) -> Any:
    """EKF_STATUS_REPORT from the snapshot's estimate and the estimator's test ratios."""
    est = tel.estimate
    extra = ctx.extra
    initialised = extra.get(_INIT_KEY, False) or est.attitude_ok
    if initialised:
        extra[_INIT_KEY] = True
    estimator = getattr(ctx.fc, "estimator", None)
    pos = _ratio(estimator, "pos_test_ratio")
    return M.MAVLink_ekf_status_report_message(
        ekf_flags(est, pos, initialised), _ratio(estimator, "vel_test_ratio"), pos,
        _ratio(estimator, "hgt_test_ratio"), _ratio(estimator, "mag_test_ratio"), 0.0, 0.0)
