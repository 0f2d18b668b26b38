"""Controllers of one's own (plug-ins): examples/pd_controller.py flown in closed loop, from
the command line and over MAVLink; loading by module, file and entry point; the one-line
errors of a plug-in that cannot be loaded."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mavquad import step
from mavquad.flightcore.controllers import plugins
from mavquad.flightcore.controllers.base import REGISTRY, PluginError
from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.simulation import SimConfig, Simulation

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "pd_controller.py"


@pytest.fixture
def pd(registry: None) -> type:
    (cls,) = plugins.load_plugin(str(EXAMPLE))
    return cls


def _env(*extra_path: Path) -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(str(p) for p in extra_path))


def _mavquad(*args: str, env: dict[str, str] | None = None,
             timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavquad.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=env or _env(), cwd=ROOT)


def _fly_to(sim: Simulation, alt_m: float) -> None:
    fc = sim.fc
    while not fc.est.position_ok:
        sim.tick()
    for r in (fc.set_mode("GUIDED"), fc.arm(), fc.takeoff(alt_m)):
        assert r.ok, r.reason


def _hold_errors(sim: Simulation, seconds: float, target: tuple[float, float, float]
                 ) -> tuple[float, float]:
    """Largest position error [m] and tilt [rad] of the true state over ``seconds``."""
    pos_err = tilt = 0.0
    for _ in range(int(seconds / sim.dt_s)):
        sim.tick()
        s = sim.plant.state
        pos_err = max(pos_err, math.dist((s[0], s[2], s[4]), target))
        tilt = max(tilt, abs(s[6]), abs(s[8]))
    return pos_err, tilt


# --------------------------------------------------------------------------- flying it


def test_example_is_short_and_registers_pd(pd: type) -> None:
    lines = [ln for ln in EXAMPLE.read_text().splitlines() if ln.strip()]
    assert len(lines) <= 22
    assert REGISTRY["pd"] is pd and pd.number == 10
    defs = {d.name: d for d in all_param_defs()}
    assert defs["PD_ATT_P"].unit == "1/s^2" and defs["PD_ATT_D"].unit == "1/s"
    assert {"PD_YAW_P", "PD_Z_D", "PD_POS_P"} <= set(defs)
    ctrl = defs["CTRL_TYPE"]
    assert (ctrl.min, ctrl.max) == (0, 10) and "10 pd" in ctrl.description
    assert step.controller_names()[-1] == "pd" and not step.has_thesis_figures("pd")


def test_example_takes_off_hovers_and_steps(pd: type) -> None:
    sim = Simulation(SimConfig(controller="pd", sensors="noisy", seed=3))
    assert sim.fc.controller.name == "pd"
    _fly_to(sim, 5.0)
    sim.run_for(12.0)
    err, tilt = _hold_errors(sim, 10.0, (0.0, 0.0, 5.0))
    assert err < 0.15 and tilt < 0.05, (err, tilt)
    assert sim.fc.set_guided_target(pos_nwu_m=(6.0, -4.0, 8.0)).ok
    sim.run_for(12.0)
    err, tilt = _hold_errors(sim, 3.0, (6.0, -4.0, 8.0))
    assert err < 0.15 and tilt < 0.05, (err, tilt)


def test_switched_to_in_flight_and_presets_it_lacks(pd: type) -> None:
    sim = Simulation(SimConfig(controller="pid", sensors="perfect"))
    fc, params = sim.fc, sim.params
    _fly_to(sim, 5.0)
    sim.run_for(10.0)
    assert params.set("CTRL_TYPE", 10).ok and fc.controller.name == "pd"
    assert any("Controller: pd" in e.text for e in fc.drain_events())
    err, _ = _hold_errors(sim, 5.0, (0.0, 0.0, 5.0))
    assert err < 0.05
    # a number inside CTRL_TYPE's range that no controller has: refused (PARAM_SET's old
    # value echoed), so no listener (the onboard log's PARM, say) ever sees it
    heard: list[tuple[str, float]] = []
    params.subscribe(lambda n, v: heard.append((n, v)))
    r = params.set("CTRL_TYPE", 5)
    assert not r.ok and "no such controller" in r.reason
    assert params["CTRL_TYPE"] == 10 and fc.controller.name == "pd"
    assert ("CTRL_TYPE", 5.0) not in heard
    # CTRL_PRESET=thesis: built-ins get the thesis's gains, the plug-in keeps its own
    params.set("PD_ATT_P", 80.0)
    assert fc.controller.law_roll.kp == 80.0  # a gain change reaches the law at once
    assert not params.set("CTRL_PRESET", 1).ok  # the thesis gains: refused in flight...
    fc.apply_preset("thesis")  # ...what CTRL_PRESET 1 does on the ground
    assert params["PID_RLL_P"] == REGISTRY["pid"].PRESETS["thesis"]["PID_RLL_P"]
    assert params["PD_ATT_P"] == 80.0
    assert params.set("CTRL_PRESET", 0).ok  # tuned: the plug-in's declared defaults
    assert params["PD_ATT_P"] == 100.0
    err, tilt = _hold_errors(sim, 5.0, (0.0, 0.0, 5.0))
    assert err < 0.05 and tilt < 0.02


def test_analysis_is_said_to_be_unavailable(pd: type) -> None:
    assert not step.has_linear_model("pd") and step.presets_of("pd") == ["tuned"]
    with pytest.raises(ValueError, match="no linear model of controller 'pd'"):
        step.loop_margins("pd")
    r = step.run_scenario("pd", "tuned", "yaw")
    assert r.diverged is None and r.metrics["settling_s"] < 3.0
    table = step.format_table([r])
    assert "thesis" not in table
    both = step.format_table([r, step.run_scenario("smc", "tuned", "yaw")])
    assert "thesis settle/rise" in both and "2.8 / 0.82" in both


# --------------------------------------------------------------------------- the CLI


def test_cli_run_with_the_plugin_lands_at_the_takeoff_altitude() -> None:
    r = _mavquad("run", "--plugin", "examples/pd_controller.py", "--controller", "pd",
                 "--takeoff", "5", "--duration", "20", "--speedup", "max", "--no-mavlink")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["armed"] and abs(summary["true"]["pos_nwu_m"][2] - 5.0) < 0.2
    assert "controller pd" in r.stderr


def test_cli_step_with_the_plugin_has_no_thesis_column() -> None:
    r = _mavquad("step", "--plugin", "examples/pd_controller.py", "--controller", "pd",
                 "--scenario", "z")
    assert r.returncode == 0, r.stderr
    rows = [ln for ln in r.stdout.splitlines() if ln.startswith("z ")]
    assert len(rows) == 1 and "pd" in rows[0] and "tuned" in rows[0]
    assert "thesis" not in r.stdout.split("linearised")[0]
    assert "linearised loops: not available for pd" in r.stdout
    assert "pd has no thesis preset" in r.stderr


def test_cli_controller_choices_come_from_the_registry() -> None:
    r = _mavquad("run", "--controller", "pd", "--no-mavlink")
    assert r.returncode == 2 and "'pd'" in r.stderr and "'smc'" in r.stderr
    r = _mavquad("step", "--help")
    assert "--plugin" in r.stdout and r.returncode == 0


@pytest.mark.parametrize("args, needle", [
    (("--plugin", "no_such_dir/none.py"), "plug-in file no_such_dir/none.py not found"),
    (("--plugin", "no_such_module_xyz"), "plug-in module no_such_module_xyz not found"),
    (("--plugin", "{tmp}/empty.py"), "no controller registered"),
    (("--plugin", "examples/pd_controller.py", "--plugin", "{tmp}/dup.py"),
     "CTRL_TYPE number 10 is already taken by 'pd'"),
    (("--plugin", "{tmp}/boom.py"), "boom.py failed to import (line 2): RuntimeError: no"),
])
def test_cli_plugin_errors_are_one_line(tmp_path: Path, args: tuple[str, ...],
                                        needle: str) -> None:
    (tmp_path / "dup.py").write_text(EXAMPLE.read_text().replace('"pd", 10', '"pd2", 10'))
    (tmp_path / "boom.py").write_text("import math\nraise RuntimeError('no')\n")
    (tmp_path / "empty.py").write_text("x = 1\n")
    args = tuple(a.format(tmp=tmp_path) for a in args)
    r = _mavquad("run", *args, "--duration", "0.1", "--no-mavlink")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("mavquad: error: plug-in ")
    assert needle in r.stderr, r.stderr


# --------------------------------------------------------------------------- loading errors

_HEAD = '''
from mavquad.flightcore.controllers import ModelInversionController, PDLaw, pd_param_defs, register
from mavquad.flightcore.params import ParamDef


class Pd(ModelInversionController):
    name, number, prefix = "qq", 11, "QQ"

    @classmethod
    def param_defs(cls):
        return pd_param_defs(cls.prefix, {"A": (1.0, 1.0)})

    def configure(self):
        self.law_x = self.law_y = self.law_z = PDLaw(1.0, 1.0)
        self.law_roll = self.law_pitch = self.law_yaw = PDLaw(1.0, 1.0)
'''

_CASES = {
    "import": ("x = undefined_name", "failed to import (line 17): NameError: name "
               "'undefined_name' is not defined"),
    "syntax": ("def (:", "failed to import (line 17): SyntaxError: invalid syntax"),
    "dependency": ("import numpyy", "ModuleNotFoundError: No module named 'numpyy'"),
    "none": ("", "no controller registered"),
    "name": ("Pd.name = 'smc'\nregister(Pd)", "controller 'smc': the name is already taken"),
    "number": ("Pd.number = 1\nregister(Pd)",
               "CTRL_TYPE number 1 is already taken by 'backstepping'"),
    "bad number": ("Pd.number = -1\nregister(Pd)", "must be a whole number in 0..255"),
    "clash": ("Pd.prefix = 'PID'\nPd.param_defs = classmethod(lambda c: "
              "[ParamDef('PID_RLL_P', 1, 0, 2, '', 'x')])\nregister(Pd)",
              "parameter PID_RLL_P is already declared by 'pid'"),
    "flight clash": ("Pd.param_defs = classmethod(lambda c: [ParamDef('ATC_ANGLE_MAX', 1, 0, 2,"
                     " 'rad', 'x')])\nregister(Pd)", "ATC_ANGLE_MAX is a flight-core parameter"),
    "too long": ("Pd.prefix = 'MUCH_TOO_LONG'\nregister(Pd)",
                 "parameter name 'MUCH_TOO_LONG_A_P' must have 1..16 characters"),
    "preset": ("Pd.PRESETS = {'thesis': {'QQ_B_P': 1.0}}\nregister(Pd)",
               "preset 'thesis' sets QQ_B_P, not one of its parameters"),
}


@pytest.mark.parametrize("case", sorted(_CASES))
def test_plugin_that_cannot_load_says_why_in_one_line(registry: None, tmp_path: Path,
                                                      case: str) -> None:
    body, needle = _CASES[case]
    path = tmp_path / "mine.py"
    path.write_text(_HEAD + "\n" + body + "\n")
    before = dict(REGISTRY)
    with pytest.raises(PluginError) as info:
        plugins.load_plugin(str(path))
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"plug-in {path}")
    assert needle in text, text
    assert REGISTRY == before  # nothing half-registered


def test_plugin_by_module_name(registry: None, tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch) -> None:
    pkg = tmp_path / "my_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "my_ctrl.py").write_text(_HEAD + "\nregister(Pd)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    (cls,) = plugins.load_plugin("my_pkg.my_ctrl")
    assert REGISTRY["qq"] is cls and plugins.load_plugin("my_pkg.my_ctrl") == [cls]
    sim = Simulation(SimConfig(controller="qq"))
    assert sim.fc.controller.name == "qq" and "QQ_A_P" in sim.params
    assert sim.params.set("CTRL_PRESET", 1).ok  # no presets at all: thesis leaves it alone


# --------------------------------------------------------------------------- entry points


def _dist(site: Path, entry_points: str) -> None:
    info = site / "fakepkg-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fakepkg\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))


def test_entry_point_plugins_load_at_start(tmp_path: Path) -> None:
    site = tmp_path / "site"
    (site / "fakepkg").mkdir(parents=True)
    (site / "fakepkg" / "__init__.py").write_text("")
    (site / "fakepkg" / "ctrl.py").write_text(_HEAD.replace('"qq", 11', '"epd", 12'))
    (site / "fakepkg" / "broken.py").write_text("raise ImportError('half installed')\n")
    _dist(site, """
        [mavquad.controllers]
        epd = fakepkg.ctrl:Pd
        broken = fakepkg.broken
    """)
    t0 = time.monotonic()
    r = _mavquad("run", "--controller", "epd", "--duration", "0.5", "--speedup", "max",
                 "--no-mavlink", env=_env(site))
    assert r.returncode == 0, r.stderr
    assert "controller epd" in r.stderr
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "entry point broken = fakepkg.broken" in warn[0]
    assert "ImportError: half installed" in warn[0] and time.monotonic() - t0 < 60


# --------------------------------------------------------------------------- MAVLink


def test_plugin_parameters_over_mavlink() -> None:
    from mavquad.pytest_plugin import M, VehicleProcess, drain, wait_for

    with VehicleProcess("--plugin", "examples/pd_controller.py", "--controller", "pd") as v:
        gcs = v.connect()
        drain(gcs)
        gcs.mav.param_request_list_send(1, 1)
        got: dict[str, object] = {}
        count = None
        end = time.monotonic() + 10.0
        while time.monotonic() < end and (count is None or len(got) < count):
            m = wait_for(gcs, "PARAM_VALUE", 1.0)
            if m is not None:
                count = m.param_count
                got[m.param_id] = m
        assert count is not None and len(got) == count
        assert {"PD_ATT_P", "PD_ATT_D", "PD_YAW_P", "PD_Z_P", "PD_POS_D"} <= set(got)
        assert got["CTRL_TYPE"].param_value == 10.0
        assert got["PD_ATT_P"].param_value == 100.0
        # set a gain and switch controllers through the parameter protocol
        gcs.mav.param_set_send(1, 1, b"PD_ATT_P", 90.0, M.MAV_PARAM_TYPE_REAL32)
        m = wait_for(gcs, "PARAM_VALUE", 3.0, lambda m: m.param_id == "PD_ATT_P")
        assert m is not None and m.param_value == 90.0
        gcs.mav.param_set_send(1, 1, b"CTRL_TYPE", 7.0, M.MAV_PARAM_TYPE_INT32)
        m = wait_for(gcs, "PARAM_VALUE", 3.0, lambda m: m.param_id == "CTRL_TYPE")
        assert m is not None and m.param_value == 10.0  # no controller 7: pd stays
        gcs.mav.param_set_send(1, 1, b"CTRL_TYPE", 0.0, M.MAV_PARAM_TYPE_INT32)
        m = wait_for(gcs, "PARAM_VALUE", 3.0, lambda m: m.param_id == "CTRL_TYPE")
        assert m is not None and m.param_value == 0.0
