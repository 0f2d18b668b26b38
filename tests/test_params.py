"""Parameters: declarations, validation, crash-safe saving, live changes."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import pytest

from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.flightcore.params import ParamDef, ParamFileError, ParamStore, write_atomic


def test_every_parameter_is_declared_well() -> None:
    defs = all_param_defs()
    names = [d.name for d in defs]
    assert len(names) == len(set(names))
    for d in defs:
        assert 0 < len(d.name) <= 16, d.name
        assert d.description
        assert d.min <= d.default <= d.max


def test_validation_refuses_with_reasons_and_keeps_old_value() -> None:
    store = ParamStore([ParamDef("A_P", 1.0, 0.0, 10.0, "N", "a gain"),
                        ParamDef("A_N", 2, 0, 3, "", "a choice", is_int=True)])
    for bad, why in ((math.nan, "finite"), (math.inf, "finite"), (11.0, "outside"),
                     (-1.0, "outside"), ("x", "number")):
        r = store.set("A_P", bad)
        assert not r.ok and why in r.reason and r.value == 1.0
    r = store.set("A_N", 1.5)
    assert not r.ok and "whole" in r.reason
    assert store.set("A_N", 3.0).ok and store["A_N"] == 3.0
    assert not store.set("NOPE", 1.0).ok


def test_saved_file_round_trips(tmp_path) -> None:
    path = tmp_path / "p.json"
    a = ParamStore(all_param_defs(), path=path)
    assert a.set("PID_RLL_P", 4.5).ok
    b = ParamStore(all_param_defs(), path=path)
    assert b["PID_RLL_P"] == 4.5
    assert not list(tmp_path.glob(".*tmp"))


def test_corrupt_file_and_bad_entries_are_refused_unknown_ones_kept(tmp_path) -> None:
    path = tmp_path / "p.json"
    path.write_text('{"PID_RLL_P": 4.5, "PID_RLL_I": ')
    with pytest.raises(ParamFileError, match="not valid JSON"):
        ParamStore(all_param_defs(), path=path)
    path.write_text("[1, 2]")
    with pytest.raises(ParamFileError, match="JSON object"):
        ParamStore(all_param_defs(), path=path)
    with pytest.raises(ParamFileError, match="directory"):
        ParamStore(all_param_defs(), path=tmp_path)
    path.write_text(json.dumps({"PID_RLL_P": 1e9, "BOGUS": 1}))
    with pytest.raises(ParamFileError, match=r"PID_RLL_P: 1e\+09 outside \[0, 1000\]"):
        ParamStore(all_param_defs(), path=path)
    path.write_text(json.dumps({"PID_RLL_P": 4.5, "BOGUS": 1}))
    s = ParamStore(all_param_defs(), path=path)
    assert s["PID_RLL_P"] == 4.5
    assert len(s.load_warnings) == 1 and "BOGUS" in s.load_warnings[0]
    assert s.set("PID_RLL_I", 0.5).ok
    assert json.loads(path.read_text())["BOGUS"] == 1  # kept on save


def test_a_crash_while_saving_leaves_the_old_or_the_new_file(tmp_path) -> None:
    """Kill a writer process at random moments while it rewrites the file in a loop: the
    file on disk always parses and holds one complete version."""
    path = tmp_path / "p.json"
    write_atomic(path, json.dumps({"v": 0, "pad": "x" * 200000}))
    script = textwrap.dedent(f"""
        import json, sys
        sys.path.insert(0, {os.getcwd()!r})
        from mavquad.flightcore.params import write_atomic
        i = 0
        while True:
            i += 1
            write_atomic(__import__('pathlib').Path({str(path)!r}),
                         json.dumps({{"v": i, "pad": "x" * 200000}}))
    """)
    for delay in (0.05, 0.11, 0.23, 0.37):
        proc = subprocess.Popen([sys.executable, "-c", script])
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        data = json.loads(path.read_text())
        assert len(data["pad"]) == 200000 and data["v"] >= 0


def test_preset_switch_writes_gains() -> None:
    from mavquad.simulation import SimConfig, Simulation

    sim = Simulation(SimConfig(sensors="perfect"))
    assert sim.params["PID_RLL_P"] != 52.0
    assert sim.params.set("CTRL_PRESET", 1).ok
    assert sim.params["PID_RLL_P"] == 52.0 and sim.params["BS_X_K1"] == 11.235
    assert sim.fc.controller.g["rp"] == 52.0  # the live controller took the change
    assert sim.params.set("CTRL_PRESET", 0).ok
    from mavquad.flightcore.controllers.pid import PidController

    assert sim.params["PID_RLL_P"] == PidController.PRESETS["tuned"]["PID_RLL_P"]


def test_parameter_doc_is_generated_from_the_declarations() -> None:
    from mavquad import paramdoc

    # rendered in a fresh interpreter: a plug-in an earlier test registered in this one
    # (its CTRL_TYPE number, its gains) is not part of the project's document
    fresh = subprocess.run([sys.executable, "-c", "import sys; from mavquad import paramdoc; "
                            "sys.stdout.write(paramdoc.render())"], capture_output=True,
                           text=True, check=True, cwd=paramdoc.DOC.parent.parent)
    assert paramdoc.DOC.read_text() == fresh.stdout, "run python -m mavquad.paramdoc"


def test_overrides_are_in_force_but_not_saved_until_a_real_set(tmp_path) -> None:
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"WP_SPD": 4.0}))
    s = ParamStore(all_param_defs(), path=path)
    before = path.read_text()
    assert s.override("WP_SPD", 3.0).ok and s["WP_SPD"] == 3.0
    with s.overriding():
        assert s.set("PID_RLL_P", 2.0).ok
        s.save(path)  # a no-op while overriding
    assert not s.override("WP_SPD", 99.0).ok and s["WP_SPD"] == 3.0
    assert path.read_text() == before
    assert sorted(s.overridden()) == ["PID_RLL_P", "WP_SPD"]
    assert s.set("LAND_SPD_MS", 0.7).ok  # an ordinary set saves stored values only
    saved = json.loads(path.read_text())
    assert saved["WP_SPD"] == 4.0 and saved["LAND_SPD_MS"] == 0.7
    assert saved["PID_RLL_P"] == s.definition("PID_RLL_P").default
    assert s.set("WP_SPD", 6.0).ok  # a ground station's set: stored from now on
    assert json.loads(path.read_text())["WP_SPD"] == 6.0
    assert s.overridden() == ["PID_RLL_P"]
