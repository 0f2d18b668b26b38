"""ArduCopter 4.7 parameters: names and units, files of earlier releases, ARMING_SKIPCHK,
and the setup parameters RCMAP_* / RCn_* that remap and scale the RC channels."""

from __future__ import annotations

import json
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.flightcore.params import ParamFileError, ParamStore
from mavquad.flightcore.renames import RENAMED, skipchk_from_arming_check
from mavquad.flightcore.setup_params import stick_from_pwm
from mavquad.mavlink_bridge.frames import GeoOrigin
from mavquad.mavlink_bridge.setpoints import Setpoints
from mavquad.simulation import SimConfig, Simulation


def test_arducopter_names_and_units() -> None:
    s = ParamStore(all_param_defs())
    for old, r in RENAMED.items():
        assert old not in s and r.new in s, old
    # the non-SI units ArduCopter 4.7 keeps
    assert s.definition("ATC_ANGLE_MAX").unit == "deg"
    assert (s.definition("ATC_ANGLE_MAX").min, s.definition("ATC_ANGLE_MAX").max) == (10, 80)
    assert s.definition("PILOT_Y_RATE").unit == "deg/s"
    assert s.definition("WP_SPD").unit == "m/s" and s.definition("LAND_ALT_LOW_M").unit == "m"


def test_file_of_an_earlier_release_is_read_converted_and_saved_with_new_names(
        tmp_path) -> None:
    """Earlier releases wrote SI values under the pre-4.7 names (ANGLE_MAX in rad,
    PILOT_Y_RATE in rad/s, ARMING_CHECK 1 = all checks)."""
    p = tmp_path / "params.json"
    p.write_text(json.dumps({"ANGLE_MAX": 0.5, "WPNAV_SPEED": 4.0, "LAND_SPEED": 0.7,
                             "PILOT_Y_RATE": 1.2, "ARMING_CHECK": 1, "LOIT_SPEED": 3.0,
                             "PID_RLL_P": 3.0, "MY_PLUGIN_K": 2}))
    s = ParamStore(all_param_defs(), path=p)
    assert s["ATC_ANGLE_MAX"] == pytest.approx(math.degrees(0.5), abs=1e-5)
    assert s["WP_SPD"] == 4.0 and s["LAND_SPD_MS"] == 0.7 and s["LOIT_SPEED_MS"] == 3.0
    assert s["PILOT_Y_RATE"] == pytest.approx(math.degrees(1.2), abs=1e-5)
    assert s["ARMING_SKIPCHK"] == 0 and s["PID_RLL_P"] == 3.0
    renamed = [w for w in s.load_warnings if "ArduCopter 4.7" in w]
    assert len(renamed) == 6 and any("ANGLE_MAX is now ATC_ANGLE_MAX" in w for w in renamed)
    assert any("PILOT_Y_RATE is now in deg/s" in w for w in renamed)
    assert s.unknown_entries() == {"MY_PLUGIN_K": 2}
    saved = json.loads(p.read_text())  # rewritten once, with the new names only
    assert "WPNAV_SPEED" not in saved and "ANGLE_MAX" not in saved
    assert saved["WP_SPD"] == 4.0 and saved["ATC_ANGLE_MAX"] == pytest.approx(28.647890)
    assert saved["MY_PLUGIN_K"] == 2
    again = ParamStore(all_param_defs(), path=p)  # read back: nothing converted twice
    assert again["PILOT_Y_RATE"] == pytest.approx(math.degrees(1.2), abs=1e-5)
    assert not again.load_warnings[1:] and all("ArduCopter" not in w
                                                 for w in again.load_warnings)


def test_earlier_value_outside_the_new_range_is_clamped_and_bad_values_still_refused(
        tmp_path) -> None:
    p = tmp_path / "params.json"
    p.write_text(json.dumps({"ANGLE_MAX": 0.1}))  # 5.7 deg: below ATC_ANGLE_MAX's 10
    s = ParamStore(all_param_defs(), path=p)
    assert s["ATC_ANGLE_MAX"] == 10 and "clamped to 10" in s.load_warnings[0]
    p.write_text(json.dumps({"WPNAV_SPEED": "fast"}))
    with pytest.raises(ParamFileError, match="WP_SPD"):
        ParamStore(all_param_defs(), path=p)


def test_arming_check_to_skipchk_as_ardupilot_converts() -> None:
    assert skipchk_from_arming_check(1) == 0  # all checks → none skipped
    assert skipchk_from_arming_check(0) == -1  # none → all skipped
    # only barometer (2) and GPS (8) were checked: every other named check is skipped
    skip = int(skipchk_from_arming_check(2 | 8))
    assert not skip & (2 | 8) and skip & 16 and skip & 256


def test_skipchk_bits_skip_their_checks_and_minus_one_skips_all() -> None:
    sim = Simulation(SimConfig(sensors="noisy"))
    sim.run_for(0.01)
    r = sim.fc.arm()
    assert not r.ok and r.reason == "AHRS not healthy"
    assert sim.params.set("ARMING_SKIPCHK", 16).ok  # INS / AHRS skipped
    r = sim.fc.arm()
    assert not r.ok and r.reason != "AHRS not healthy", r
    assert sim.params.set("ARMING_SKIPCHK", -1).ok
    assert sim.fc.arm().ok


def _override(**chans: int) -> object:
    vals = [chans.get(f"chan{i}", 0) for i in range(1, 9)]
    return mavlink.MAVLink_rc_channels_override_message(1, 1, *vals)


def test_rcmap_remaps_and_rc_calibration_scales_the_sticks() -> None:
    sim = Simulation(SimConfig(sensors="perfect"))
    sp = Setpoints(sim.fc, GeoOrigin(47.0, 8.0, 400.0))
    sticks = sim.fc.sticks
    # defaults: chan1 roll, chan2 pitch (low = forward), chan3 throttle, chan4 yaw
    assert sp.rc_channels_override(_override(chan1=2000, chan2=1000, chan3=1750,
                                             chan4=1250)) == ""
    assert (sticks.roll, sticks.pitch, sticks.throttle, sticks.yaw) == \
        pytest.approx((1.0, 1.0, 0.75, -0.5))
    # roll on channel 5, reversed, calibrated 1100..1900 about 1520
    for name, value in (("RCMAP_ROLL", 5), ("RC5_MIN", 1100), ("RC5_MAX", 1900),
                        ("RC5_TRIM", 1520), ("RC5_REVERSED", 1)):
        assert sim.params.set(name, value).ok
    assert sp.rc_channels_override(_override(chan1=2000, chan5=1900)) == ""
    assert sticks.roll == pytest.approx(-1.0)  # channel 1 no longer moves roll
    assert sp.rc_channels_override(_override(chan5=1520 - 210)) == ""
    assert sticks.roll == pytest.approx(0.5)
    # a value the protocol does not allow on the mapped channel is refused, named
    assert "chan5" in sp.rc_channels_override(_override(chan5=2500))


def test_stick_from_pwm_clamps_and_handles_degenerate_calibration() -> None:
    assert stick_from_pwm(900, 1000, 1500, 2000, False, throttle=True) == 0.0
    assert stick_from_pwm(2100, 1000, 1500, 2000, False, throttle=False) == 1.0
    assert stick_from_pwm(1500, 1500, 1500, 1500, False, throttle=False) == 0.0
    assert stick_from_pwm(1500, 1500, 1500, 1500, False, throttle=True) == 0.0


@pytest.mark.parametrize("fs_thr, mode", [(3, "LAND"), (4, "RTL")])
def test_fs_thr_enable_values_mean_what_arducopter_says(fs_thr: int, mode: str) -> None:
    """FS_THR_ENABLE 3 is "always Land" and 4 "SmartRTL or RTL" (no SmartRTL: RTL), not
    FS_GCS_ENABLE's 3 and 4 (ArduCopter/Parameters.cpp, events.cpp)."""
    from mavquad.launch import AutoTakeoff

    sim = Simulation(SimConfig(sensors="perfect"))
    assert sim.params.set("FS_THR_ENABLE", fs_thr).ok
    sim.hooks.append(AutoTakeoff(5.0, lambda _t: None))
    assert sim.run_until(lambda s: s.plant.truth().pos_nwu_m[2] > 4.5, 30.0)
    assert sim.fc.set_mode("STABILIZE").ok  # no pilot has ever spoken
    assert sim.run_until(lambda s: s.fc.mode.name != "STABILIZE", 3.0)
    assert sim.fc.mode.name == mode
