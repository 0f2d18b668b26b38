"""Stored files: crash-safe writes that keep the file's mode, orphaned temporary files,
the background writer (coalescing, failures), answers only after the data is durable,
failed saves reported truthfully, float32 range ends, NUL-padded names, lossless loading,
and the bad-file start (one line, the file untouched)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.flightcore.params import ParamFileError, ParamStore
from mavquad.flightcore.storage import StoredFileError, StoreWriter, read_stored, write_atomic
from mavquad.fuzz_mavlink import LoopbackClient, M, free_udp_port
from mavquad.mavlink_bridge.bridge import Bridge
from mavquad.mavlink_bridge.missions import MissionFileError
from mavquad.simulation import SimConfig, Simulation

REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- the layer


def test_write_atomic_keeps_the_mode_and_start_removes_orphans(tmp_path) -> None:
    p = tmp_path / "p.json"
    write_atomic(p, "{}\n")
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask  # as open() would make it
    os.chmod(p, 0o640)
    write_atomic(p, '{"A": 1}\n')
    assert p.stat().st_mode & 0o777 == 0o640 and p.read_text() == '{"A": 1}\n'
    orphans = [tmp_path / f".p.json.x{i}.tmp" for i in range(3)]
    for o in orphans:
        o.write_text("half a fi")
    other = tmp_path / ".q.json.x.tmp"
    other.write_text("not ours")
    assert read_stored(p) == '{"A": 1}\n'
    assert not any(o.exists() for o in orphans) and other.exists()


def test_writer_coalesces_a_burst_and_reports_failures(tmp_path) -> None:
    w = StoreWriter()
    p = tmp_path / "p.json"
    gate = threading.Event()
    results: list[tuple[int, object]] = []

    started = threading.Event()

    def slow() -> str:
        started.set()
        gate.wait(10)
        return "first\n"
    w.submit(p, slow, lambda e: results.append((0, e)))
    assert started.wait(10)  # the first write is under way in the writer's thread
    for i in range(1, 20):  # while the first write is held up: one write, newest wins
        w.submit(p, f"v{i}\n", lambda e, i=i: results.append((i, e)))
    gate.set()
    assert w.wait(10)
    assert p.read_text() == "v19\n" and w.writes == 2
    assert sorted(i for i, _ in results) == list(range(20))
    assert all(e is None for _, e in results) and w.outstanding == 0
    d = tmp_path / "dir.json"
    d.mkdir()
    errors: list[object] = []
    w.submit(d, "x", errors.append)
    w.wait(10)
    assert len(errors) == 1 and isinstance(errors[0], OSError)
    w.close()


def test_loading_is_lossless_and_refuses_what_it_cannot_keep(tmp_path) -> None:
    p = tmp_path / "p.json"
    for text, why in (("", "empty"), ("  \n", "empty"), ('{"ATC_ANGLE_MAX": 30', "JSON"),
                      ('{"ATC_ANGLE_MAX": true}', "not true"),
                      ('{"ATC_ANGLE_MAX": 90}', "outside"),
                      ('{"CTRL_TYPE": 1.5}', "whole"), ('["ATC_ANGLE_MAX"]', "object")):
        p.write_text(text)
        with pytest.raises(ParamFileError, match=why) as e:
            ParamStore(all_param_defs(), path=p)
        assert str(p) in str(e.value) and "\n" not in str(e.value)
        assert p.read_text() == text
    p.write_bytes(b'{"ATC_ANGLE_MAX": 30, "X": "\xff"}')
    with pytest.raises(ParamFileError, match="UTF-8"):
        ParamStore(all_param_defs(), path=p)
    p.write_text(json.dumps({"ATC_ANGLE_MAX": 30, "MY_PLUGIN_K": [1, 2], "ZZ_GAIN": 3}))
    os.chmod(p, 0o644)
    s = ParamStore(all_param_defs(), path=p)
    assert s["ATC_ANGLE_MAX"] == 30 and s.unknown_entries() == {"MY_PLUGIN_K": [1, 2],
                                                                 "ZZ_GAIN": 3}
    assert len(s.load_warnings) == 1 and "MY_PLUGIN_K, ZZ_GAIN" in s.load_warnings[0]
    assert s.set("WP_SPD", 3.0).ok
    saved = json.loads(p.read_text())
    assert saved["MY_PLUGIN_K"] == [1, 2] and saved["ZZ_GAIN"] == 3
    assert saved["WP_SPD"] == 3.0 and p.stat().st_mode & 0o777 == 0o644


def test_float32_range_ends_are_the_ends() -> None:
    s = ParamStore(all_param_defs())
    import struct

    def f32(v: float) -> float:
        return struct.unpack("<f", struct.pack("<f", v))[0]
    for name in ("WP_SPD", "MOT_SPIN_ARM", "SUP_TILT_MAX", "SMC_X_ETA", "SMC_YAW_ETA"):
        d = s.definition(name)
        for end in (d.min, d.max):
            assert not s.validate(name, f32(end), as_float32=True), (name, end)
            r = s.set(name, f32(end), save=False, as_float32=True)
            assert r.ok and s[name] == end  # snapped to the exact end
        above = f32(d.max) + 1e-6 * max(1.0, abs(d.max))
        assert s.validate(name, above, as_float32=True)
    assert s.validate("WP_SPD", 20.000001)  # a float64 beyond the end stays refused


# --------------------------------------------------------------------------- over MAVLink


class _Rig:
    """An in-process vehicle (lockstep) with a parameter and a mission file, and a
    loopback MAVLink client."""

    def __init__(self, tmp: Path) -> None:
        self.params_file = tmp / "p.json"
        self.mission_file = tmp / "p.mission.json"
        self.sim = Simulation(SimConfig(sensors="perfect", params_file=self.params_file))
        self.port = free_udp_port()
        self.logs: list[str] = []
        self.bridge = Bridge(self.sim.fc, self.sim.clock, [f"udpin:127.0.0.1:{self.port}"],
                             mission_file=self.mission_file, log=self.logs.append)
        self.sim.attach_bridge(self.bridge)
        self.c = LoopbackClient(self.port)
        self.got: list = []

    def ticks(self, n: int) -> list:
        for _ in range(n):
            self.sim.tick()
        new = self.c.receive()
        self.got += new
        return new

    def param_set(self, name: str, value: float) -> None:
        self.c.send(M.MAVLink_param_set_message(1, 1, name.encode(), value,
                                                M.MAV_PARAM_TYPE_REAL32))

    def upload(self, n_items: int, alt: float) -> list:
        """A mission upload of home + ``n_items`` waypoints; every message received."""
        c = self.c
        c.send(M.MAVLink_mission_count_message(1, 1, n_items + 1, 0))
        out: list = []
        for _ in range(4000):
            for m in self.ticks(1):
                out.append(m)
                if m.get_type() == "MISSION_REQUEST":
                    s = m.seq
                    c.send(M.MAVLink_mission_item_int_message(
                        1, 1, s, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                        0, 1, 0, 0, 0, float("nan"), 473977420 + 100 * s, 85455940,
                        alt + s, 0))
                elif m.get_type() == "MISSION_ACK":
                    return out
        return out

    def close(self) -> None:
        self.c.close()
        self.bridge.close()


@pytest.fixture
def rig(tmp_path):
    r = _Rig(tmp_path)
    yield r
    r.close()


def _values(msgs: list, name: str) -> list[float]:
    return [m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"
            and m.param_id == name]


def _texts(msgs: list) -> list[str]:
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


def test_param_set_is_echoed_after_the_write_in_the_next_tick(rig) -> None:
    rig.ticks(5)
    rig.param_set("SUP_TILT_MAX", 3.2)  # a range end too
    rig.ticks(2)
    assert rig.sim.params["SUP_TILT_MAX"] == 3.2
    rig.param_set("WP_SPD", 0.1)  # the range end, as float32 (0.10000000149)
    first = rig.ticks(1)
    assert not _values(first, "WP_SPD")  # handled, being written: no echo yet
    second = rig.ticks(1)
    assert _values(second, "WP_SPD") and rig.sim.params["WP_SPD"] == 0.1
    assert json.loads(rig.params_file.read_text())["WP_SPD"] == 0.1
    for i in range(30):  # a burst: few writes, each set echoed with the newest value
        rig.param_set("WP_SPD", 1.0 + i * 0.1)
    writes = rig.bridge.store.writes
    msgs = rig.ticks(20)  # (the bridge reads input within a per-tick budget)
    assert rig.bridge.store.writes - writes < 30
    assert _values(msgs, "WP_SPD")
    assert json.loads(rig.params_file.read_text())["WP_SPD"] == pytest.approx(3.9)


def test_names_are_nul_padded_not_space_padded(rig) -> None:
    rig.ticks(5)
    before = rig.sim.params["WP_SPD"]
    rig.param_set(" WP_SPD", 7.0)
    rig.param_set("WP_SPD ", 7.0)
    msgs = rig.ticks(3)
    assert rig.sim.params["WP_SPD"] == before and not _values(msgs, "WP_SPD")
    assert any("unknown" in t for t in _texts(msgs))
    rig.param_set("WP_SPD", 7.0)  # pymavlink pads with NULs: accepted
    assert _values(rig.ticks(3), "WP_SPD") == [7.0]


def test_a_value_that_cannot_be_stored_is_refused_with_the_old_value(rig) -> None:
    rig.ticks(5)
    assert rig.sim.params.set("WP_SPD", 4.0).ok  # the file exists now
    rig.params_file.unlink()
    rig.params_file.mkdir()  # the location becomes unwritable (as root, too)
    rig.param_set("WP_SPD", 6.0)
    msgs = rig.ticks(3)
    assert _values(msgs, "WP_SPD") == [4.0]  # the old value echoed
    assert rig.sim.params["WP_SPD"] == 4.0
    assert any(t.startswith("Param WP_SPD: not saved") for t in _texts(msgs))
    assert not any("internal error" in t for t in _texts(msgs))


def test_a_mission_that_cannot_be_stored_is_an_error_and_the_old_stays(rig) -> None:
    rig.ticks(5)
    msgs = rig.upload(3, 10.0)
    assert msgs[-1].get_type() == "MISSION_ACK" and msgs[-1].type == M.MAV_MISSION_ACCEPTED
    stored = json.loads(rig.mission_file.read_text())["items"]
    assert len(stored) == 3
    rig.mission_file.unlink()
    rig.mission_file.mkdir()
    msgs = rig.upload(5, 20.0)
    ack = msgs[-1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_ERROR
    assert any(t.startswith("Mission not saved") for t in _texts(msgs))
    assert len(rig.bridge.missions.items) == 3 and len(rig.sim.fc.mission_items) == 3
    assert rig.bridge.missions.items[0].z == 11.0


def test_a_bad_mission_file_stops_the_bridge(tmp_path) -> None:
    sim = Simulation(SimConfig(sensors="perfect"))
    f = tmp_path / "m.json"
    for text, why in (('{"items": [', "JSON"), ('{"items": [{"frame": 3}]}', "mission"),
                      ("", "empty")):
        f.write_text(text)
        with pytest.raises(MissionFileError, match=why) as e:
            Bridge(sim.fc, sim.clock, [f"udpin:127.0.0.1:{free_udp_port()}"], mission_file=f)
        assert str(f) in str(e.value) and f.read_text() == text
        assert isinstance(e.value, StoredFileError)


# --------------------------------------------------------------------------- the CLI


def _run(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "mavquad.cli", "run", "--duration", "0.5",
                           "--speedup", "max", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=240)


@pytest.mark.parametrize("which,content,why", [
    ("params", b'{"ATC_ANGLE_MAX": 30, ', b"not valid JSON"),
    ("params", b"", b"empty"),
    ("params", b'{"ATC_ANGLE_MAX": "\xff"}', b"UTF-8"),
    ("params", b'{"ATC_ANGLE_MAX": 90}', b"outside [10, 80]"),
    ("mission", b'{"version": 1, "items": [{"frame": 3, "comm', b"not valid JSON"),
    ("mission", b'{"version": 1, "items": [{"frame": 3, "command": 16, "param1": 0, '
                b'"param2": 0, "param3": 0, "param4": 0, "x": 95.0, "y": 8.5, "z": 10}]}',
     b"latitude"),
])
def test_a_bad_stored_file_stops_the_start_with_one_line(tmp_path, which, content,
                                                         why) -> None:
    p = tmp_path / "p.json"
    target = p if which == "params" else tmp_path / "p.mission.json"
    target.write_bytes(content)
    stamp = target.stat().st_mtime_ns
    r = _run("--params", str(p), "--out", f"udpout:127.0.0.1:{free_udp_port()}",
             "--listen", f"udpin:127.0.0.1:{free_udp_port()}")
    assert r.returncode == 2, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("mavquad: error:"), r.stderr
    assert str(target) in lines[0] and why.decode() in lines[0]
    assert target.read_bytes() == content and target.stat().st_mtime_ns == stamp
