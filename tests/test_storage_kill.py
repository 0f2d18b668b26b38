"""The kill test: ``kill -9`` the emulator at random moments while a pymavlink client
storms it with PARAM_SETs and mission uploads over UDP; after every kill each stored file
parses and holds one of the states the client sent (never a mix that was never sent), no
older than what the vehicle had acknowledged (an echo or an ACK goes out only after the
write is durable), and the emulator starts again with exactly those values (and without the
orphaned temporary files). 5 kills in the default suite, 100 with ``pytest -m long``."""

from __future__ import annotations

import json
import math
import random
import struct
import threading
import time
from pathlib import Path

import pytest

from mavquad.flightcore.failsafe import SUP_TILT_MARGIN_RAD
from mavquad.flightcore.flight_controller import all_param_defs
from mavquad.pytest_plugin import M, VehicleProcess, drain, wait_for

STORM = ("WP_SPD", "LAND_SPD_MS", "PID_RLL_P", "PID_PIT_D", "SMC_X_ETA", "ATC_ANGLE_MAX")
DEFAULTS = {d.name: d.default for d in all_param_defs()}
DEFS = {d.name: d for d in all_param_defs()}


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


class _Storm:
    """What the client sent and what the vehicle acknowledged in one round."""

    def __init__(self, rng: random.Random, params0: tuple, mission0: int) -> None:
        self.rng = rng
        self.param_states = [params0]
        """The storm parameters' values after each PARAM_SET sent (index 0: before)."""
        self.set_index: dict[tuple[str, float], int] = {}
        self.echoed = 0
        """The highest PARAM_SET index the vehicle echoed."""
        self.missions = [mission0]
        """Mission ids, in the order their uploads were completed by the client."""
        self.acked = 0
        """Index (in ``missions``) of the last upload ACKed ACCEPTED."""
        self.next_mission = mission0 + 1

    def value(self, name: str) -> float:
        d = DEFS[name]
        hi = d.max
        if name == "ATC_ANGLE_MAX":  # what the default SUP_TILT_MAX lets through [deg]
            hi = math.degrees(DEFAULTS["SUP_TILT_MAX"] - SUP_TILT_MARGIN_RAD)
        while True:
            v = _f32(self.rng.uniform(d.min + 0.01 * (hi - d.min),
                                      hi - 0.01 * (hi - d.min)))
            if (name, v) not in self.set_index:
                return v

    def note(self, m) -> None:
        t = m.get_type()
        if t == "PARAM_VALUE":
            k = self.set_index.get((m.param_id, _f32(m.param_value)))
            if k is not None:
                self.echoed = max(self.echoed, k)


def _mission_items(mission_id: int, n: int) -> list[tuple]:
    """(seq, lat*1e7, lon*1e7, z) of home + n waypoints; every z is 5 + mission_id."""
    return [(s, 473977420 + 37 * s, 85455940 + 11 * s, 5.0 + mission_id)
            for s in range(n + 1)]


def _storm(c, storm: _Storm, until: float) -> None:
    """PARAM_SET bursts and mission uploads until ``until`` (wall clock)."""
    rng = storm.rng
    while time.monotonic() < until:
        for _ in range(rng.randint(1, 15)):
            name = rng.choice(STORM)
            v = storm.value(name)
            state = dict(zip(STORM, storm.param_states[-1], strict=True))
            state[name] = v
            storm.param_states.append(tuple(state[n] for n in STORM))
            storm.set_index[(name, v)] = len(storm.param_states) - 1
            c.mav.param_set_send(1, 1, name.encode(), v, M.MAV_PARAM_TYPE_REAL32)
        mid = storm.next_mission
        storm.next_mission += 1
        items = _mission_items(mid, rng.choice((1, 3, 10, 50, 200)))
        c.mav.mission_count_send(1, 1, len(items), 0)
        end = min(until, time.monotonic() + 3.0)
        while time.monotonic() < end:
            m = c.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            storm.note(m)
            t = m.get_type()
            if t == "MISSION_REQUEST" and m.seq < len(items):
                s, lat, lon, z = items[m.seq]
                c.mav.mission_item_int_send(1, 1, s, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                            M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                            lat, lon, z, 0)
                if m.seq == len(items) - 1 and mid not in storm.missions:
                    storm.missions.append(mid)
            elif t == "MISSION_ACK":
                if m.type == M.MAV_MISSION_ACCEPTED and mid in storm.missions:
                    storm.acked = storm.missions.index(mid)
                break


def _read_files(p: Path, mp: Path) -> tuple[tuple, int]:
    """The storm parameters' values and the mission id the files hold (asserting the
    rest is intact)."""
    params = json.loads(p.read_text()) if p.exists() else dict(DEFAULTS)
    for name, v in DEFAULTS.items():
        if name not in STORM:
            assert params[name] == v, (name, params[name])
    if not mp.exists():
        return tuple(params[n] for n in STORM), 0
    items = json.loads(mp.read_text())["items"]
    zs = {it["z"] for it in items}
    assert len(zs) == 1, zs  # one mission's items, never a mix
    mission = int(zs.pop() - 5.0)
    n = len(items)
    expected = [(lat, lon) for _, lat, lon, _ in _mission_items(mission, n)[1:]]
    got = [(round(it["x"] * 1e7), round(it["y"] * 1e7)) for it in items]
    assert got == expected
    return tuple(params[n] for n in STORM), mission


def _check_start(v: VehicleProcess, c, params: tuple, mission_items: int) -> None:
    for name, want in zip(STORM, params, strict=True):
        drain(c)
        c.mav.param_request_read_send(1, 1, name.encode(), -1)
        m = wait_for(c, "PARAM_VALUE", 10.0, lambda m, n=name: m.param_id == n)
        assert m is not None and _f32(m.param_value) == _f32(want), (name, m, want)
    drain(c)
    c.mav.mission_request_list_send(1, 1, 0)
    m = wait_for(c, "MISSION_COUNT", 10.0)
    assert m is not None and m.count == mission_items + 1, (m, mission_items)


def _kill_rounds(tmp: Path, kills: int, seed: int) -> None:
    rng = random.Random(seed)
    p = tmp / "p.json"
    mp = tmp / "p.mission.json"
    params, mission = _read_files(p, mp)
    n_items = 0
    total = [0, 0, 0]  # rounds, rounds whose parameter / mission file changed
    for k in range(kills):
        v = VehicleProcess("--params", str(p), speedup="1", workdir=tmp)
        v.start()
        try:
            c = v.connect(timeout=60)
            _check_start(v, c, params, n_items)
            assert not list(tmp.glob(".p*.tmp")), "orphaned temporary files left at start"
            storm = _Storm(rng, params, mission)
            kill_after = rng.uniform(0.05, 1.5)
            timer = threading.Timer(kill_after, v.proc.kill)  # SIGKILL: kill -9
            timer.start()
            _storm(c, storm, time.monotonic() + kill_after + 0.1)
            timer.join()
            v.proc.wait(timeout=30)
            assert v.proc.returncode == -9, v.proc.returncode
        finally:
            v.stop()
        params, mission = _read_files(p, mp)
        assert params in storm.param_states, f"kill {k}: parameters never sent: {params}"
        assert storm.param_states.index(params) >= storm.echoed or \
            storm.param_states[storm.echoed] == params, \
            f"kill {k}: a set was echoed before it was stored"
        assert mission in storm.missions, f"kill {k}: mission {mission} never uploaded"
        assert storm.missions.index(mission) >= storm.acked, \
            f"kill {k}: an upload was ACKed before it was stored"
        n_items = len(json.loads(mp.read_text())["items"]) if mp.exists() else 0
        print(f"kill {k} after {kill_after:.2f} s: {len(storm.param_states) - 1} sets sent, "
              f"#{storm.echoed} echoed, file holds #{storm.param_states.index(params)}; "
              f"{len(storm.missions) - 1} uploads, ACKed #{storm.acked}, file holds "
              f"#{storm.missions.index(mission)} ({n_items} items)")
        total[0] += 1
        total[1] += storm.param_states.index(params) > 0
        total[2] += storm.missions.index(mission) > 0
    # the storms did reach the files (not only the starts)
    assert total[1] > 0 and total[2] > 0, total


def test_kill_9_during_storms_leaves_old_or_new_files(tmp_path) -> None:
    _kill_rounds(tmp_path, 5, seed=5)


@pytest.mark.long
def test_a_hundred_kills_during_storms(tmp_path) -> None:
    _kill_rounds(tmp_path, 100, seed=100)
