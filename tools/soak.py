"""A soak test of the emulator as a ground station sees it: ``python3 -m mavquad.soak``.

It starts ``python3 -m mavquad.cli run`` at a speed-up (10 by default) with a signing key (a
temporary key file) and, over real UDP on 127.0.0.1:

- two signed pymavlink ground stations: system 255 (``MAV_GCS_SYSID``) on the ``--listen``
  port in udpout mode, which flies the vehicle, and system 254 in udpin mode on the
  ``--out`` port, which only listens; both send HEARTBEAT at 1 Hz of wall time;
- a third peer without the key (another process) flooding the ``--listen`` port with
  unsigned packets: HEARTBEAT claiming to be system 255, COMMAND_LONG (force disarm,
  reboot), PARAM_SET (failsafes off) and random bytes; none of it may change anything;
- every ``--interval`` seconds of wall time (60) one fault from a rotation: before each,
  the vehicle is rebooted (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN), armed in GUIDED and taken
  off to 10 m with signed commands from system 255; then the fault, a check that the
  expected mode change and STATUSTEXT arrive within a bound, and the fault cleared.

Faults (``--faults``, comma-separated, in this order by default):

======= =========================================================== ==========================
gps     MAV_CMD_INJECT_FAILURE GPS off (SYS_FAILURE_EN 1)            LAND, "EKF Failsafe"
battery SIM_BATT_VOLTAGE 10.35 V (BATT_LOW_TIMER 2 s)                RTL, "Battery Failsafe"
fence   FENCE_RADIUS 30 m circle, fly to 45 m north                  RTL, "Circle fence breached"
gcs     system 255 stops its heartbeats (FS_GCS_ENABLE 5, 3 s)       LAND, "GCS Failsafe"
motor   MAV_CMD_INJECT_FAILURE motor 1 off                          disarmed, "Motors stopped"
                                                                     (or "Crash")
wind    SIM_WIND_SPD 8 m/s for 100 s of simulated time               GUIDED held within 5 m
======= =========================================================== ==========================

A reaction time is measured from the fault (the ACK or PARAM_VALUE echo that set it; for
the fence, the position target that flies out of it, so it includes the flight; for gcs,
the last heartbeat) to the expected mode change (motor: the STATUSTEXT), in wall time and
in simulated time (time_boot_ms of ATTITUDE, sent at 10 Hz of simulated time: ±0.1 s).
The emulator's resident memory (VmRSS) is sampled every 10 s and ATTITUDE per wall second
is counted at each ground station; the report gives the speed-up achieved.

stdout: one JSON report; stderr: progress lines. Exit status 1 if the emulator crashed
(exited early or non-zero) or a failsafe was not taken, 2 on bad arguments.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import multiprocessing as mp  # noqa: E402
import random  # noqa: E402
import secrets  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
REPO = Path(__file__).resolve().parents[1]
GUIDED, RTL, LAND = 4, 6, 9
TAKEOFF_M = 10.0
FAULTS = ("gps", "battery", "fence", "gcs", "motor", "wind")
# per-run settings (SYS_FAILURE_EN, unknown to --param, is set over MAVLink): failsafes
# on for the whole soak (a 1 Hz ground station must never trip
# the GCS failsafe, flood or not), fault injection allowed, a short battery timer
RUN_PARAMS = ("FS_GCS_ENABLE=5", "FS_GCS_TIMEOUT=3", "MAV_GCS_SYSID=255",
              "BATT_LOW_TIMER=2")


def log(text: str) -> None:
    """A progress line on stderr."""
    print(f"soak {time.strftime('%H:%M:%S')} {text}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- ground station


class Gcs:
    """A signed pymavlink ground station; a thread reads everything, sends HEARTBEAT at
    1 Hz of wall time while ``beating`` and keeps what the soak looks at: the vehicle's
    mode/armed changes, STATUSTEXTs, COMMAND_ACKs, PARAM_VALUEs, the latest position and
    SYSTEM_TIME, and ATTITUDE messages per wall second."""

    def __init__(self, url: str, sysid: int, key: bytes) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=190,
                                               dialect="ardupilotmega")
        self.conn.setup_signing(key, sign_outgoing=True)
        self.conn.target_system, self.conn.target_component = 1, 1
        self.sysid = sysid
        self.lock = threading.Lock()
        self.beating = True
        self.last_beat_wall = 0.0
        self.running = True
        self.mode: tuple[int, bool] | None = None      # (custom_mode, armed)
        self.modes: list[tuple[float, int, int, bool]] = []  # (wall, sim_ms, mode, armed)
        self.texts: list[tuple[float, int, str]] = []   # (wall, sim_ms, text)
        self.acks: dict[int, tuple[float, int]] = {}    # command → (wall, result)
        self.params: dict[str, tuple[float, float]] = {}  # name → (wall, value)
        self.pos: Any = None
        self.health = 0
        self.sim_ms = 0
        self.att_now = 0
        self.att_sec = int(time.monotonic())  # (a whole second of time.monotonic)
        self.att_per_s: list[tuple[float, int]] = []  # (wall second, ATTITUDE count)
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def send(self, fn: str, *args: Any) -> None:
        """``conn.mav.<fn>_send(*args)`` (signed), safely beside the reader thread."""
        with self.lock:
            getattr(self.conn.mav, fn + "_send")(*args)

    def _loop(self) -> None:
        while self.running:
            now = time.monotonic()
            if self.beating and now - self.last_beat_wall >= 1.0:
                self.send("heartbeat", M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self.last_beat_wall = now
            sec = int(now)
            if sec != self.att_sec:
                self.att_per_s.append((self.att_sec, self.att_now))
                self.att_now, self.att_sec = 0, sec
            with self.lock:
                m = self.conn.recv_match(blocking=False)
            if m is None:
                time.sleep(0.005)
                continue
            self._note(m, now)

    def _note(self, m: Any, now: float) -> None:
        t = m.get_type()
        if m.get_srcSystem() != 1:
            return
        if t == "ATTITUDE":  # (10 Hz of simulated time: its time_boot_ms is the sim clock)
            self.att_now += 1
            self.sim_ms = m.time_boot_ms
        elif t == "SYSTEM_TIME":
            self.sim_ms = m.time_boot_ms
        elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
            mode = (m.custom_mode, bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
            if mode != self.mode:
                self.mode = mode
                self.modes.append((now, self.sim_ms, *mode))
        elif t == "STATUSTEXT":
            self.texts.append((now, self.sim_ms, m.text))
        elif t == "COMMAND_ACK":
            self.acks[m.command] = (now, m.result)
        elif t == "PARAM_VALUE":
            self.params[m.param_id] = (now, m.param_value)
        elif t == "LOCAL_POSITION_NED":
            self.pos = m
        elif t == "SYS_STATUS":
            self.health = m.onboard_control_sensors_health

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=2.0)
        self.conn.close()

    # ------------------------------------------------------------------ commands
    def command(self, cmd: int, *params: float, timeout: float = 5.0) -> int | None:
        """COMMAND_LONG; its COMMAND_ACK result (None: no answer within ``timeout`` [s])."""
        p = [*params] + [0.0] * (7 - len(params))
        t0 = time.monotonic()
        self.send("command_long", 1, 1, cmd, 0, *p)
        ok = wait(lambda: self.acks.get(cmd, (0.0, 0))[0] >= t0, timeout)
        return self.acks[cmd][1] if ok else None

    def param_set(self, name: str, value: float, timeout: float = 5.0) -> bool:
        """PARAM_SET; True when the vehicle echoes ``value``."""
        t0 = time.monotonic()
        self.send("param_set", 1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
        return wait(lambda: name in self.params and self.params[name][0] >= t0
                    and math.isclose(self.params[name][1], value, abs_tol=1e-4), timeout)

    def set_mode(self, number: int) -> int | None:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)


def wait(cond: Callable[[], Any], timeout: float) -> bool:
    """Poll ``cond`` every 50 ms for up to ``timeout`` [s] of wall time."""
    end = time.monotonic() + timeout
    while True:
        if cond():
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(0.05)


# --------------------------------------------------------------------------- flooder


def flood(port: int, rate: float, count: Any, stop: Any) -> None:
    """(A child process.) Unsigned packets to 127.0.0.1:``port`` at ``rate`` per second
    until ``stop`` is set: HEARTBEAT as system 255, COMMAND_LONG (force disarm, reboot),
    PARAM_SET (failsafes off, wind 30 m/s), MANUAL_CONTROL and random bytes; the number
    sent goes to ``count``."""
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    rng = random.Random(1)
    packets = [
        mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav),
        mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196,
                                0, 0, 0, 0, 0).pack(mav),
        mav.command_long_encode(1, 1, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1,
                                0, 0, 0, 0, 0, 0).pack(mav),
        mav.param_set_encode(1, 1, b"FS_GCS_ENABLE", 0.0, M.MAV_PARAM_TYPE_REAL32).pack(mav),
        mav.param_set_encode(1, 1, b"SIM_WIND_SPD", 30.0, M.MAV_PARAM_TYPE_REAL32).pack(mav),
        mav.manual_control_encode(1, 0, 0, 0, 0, 0).pack(mav),
    ]
    packets += [rng.randbytes(rng.randint(8, 280)) for _ in range(len(packets))]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent, start, batch = 0, time.monotonic(), max(1, int(rate / 100))
    try:
        while not stop.is_set():
            for _ in range(batch):
                try:
                    sock.sendto(packets[sent % len(packets)], ("127.0.0.1", port))
                except OSError:
                    pass
                sent += 1
            count.value = sent
            ahead = sent / rate - (time.monotonic() - start)
            if ahead > 0:
                time.sleep(ahead)
    finally:
        sock.close()


# --------------------------------------------------------------------------- the soak


class Soak:
    """One soak run: the emulator, the ground stations, the flooder and the faults."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.tmp = tempfile.TemporaryDirectory(prefix="mavquad-soak-")
        key = secrets.token_bytes(32)
        key_file = Path(self.tmp.name) / "key.txt"
        key_file.write_text(key.hex() + "\n")
        self.key = key
        listen, out = args.port, args.port + 1
        self.listen_port = listen
        cmd = [sys.executable, "-m", "mavquad.cli", "run", "--speedup", str(args.speedup),
               "--signing-key", str(key_file), "--listen", f"udpin:127.0.0.1:{listen}",
               "--out", f"udpout:127.0.0.1:{out}", "--params",
               str(Path(self.tmp.name) / "params.json")]
        for p in RUN_PARAMS:
            cmd += ["--param", p]
        env = dict(os.environ)
        self.err_path = Path(self.tmp.name) / "emulator.log"
        self.err = open(self.err_path, "w")  # noqa: SIM115
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                                     stderr=self.err, stdin=subprocess.DEVNULL)
        self.gcs = Gcs(f"udpout:127.0.0.1:{listen}", 255, key)
        self.watcher = Gcs(f"udpin:127.0.0.1:{out}", 254, key)
        self.rss: list[tuple[float, int]] = []
        self.results: list[dict[str, Any]] = []
        self.t_start = time.monotonic()

    # ------------------------------------------------------------------ helpers
    def alive(self) -> bool:
        return self.proc.poll() is None

    def sample_rss(self) -> None:
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    self.rss.append((time.monotonic() - self.t_start, int(line.split()[1])))
        except OSError:
            pass

    def idle(self, until: float) -> None:
        """Sample memory every 10 s until the wall time ``until`` (monotonic)."""
        while time.monotonic() < until and self.alive():
            if not self.rss or time.monotonic() - self.t_start - self.rss[-1][0] >= 10.0:
                self.sample_rss()
            time.sleep(0.2)

    def fly(self) -> str:
        """Disarmed → reboot → GUIDED, armed, at 10 m; '' or what went wrong."""
        g = self.gcs
        if g.mode is not None and g.mode[1]:
            g.set_mode(LAND)
            if not wait(lambda: not g.mode[1], 60.0):
                g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
                wait(lambda: not g.mode[1], 5.0)
        if g.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) != M.MAV_RESULT_ACCEPTED:
            return "reboot refused"
        bits = M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_SENSOR_GPS
        time.sleep(1.0)
        if not wait(lambda: g.health & bits == bits, 60.0):
            return "never armable"
        if not wait(lambda: g.set_mode(GUIDED) == M.MAV_RESULT_ACCEPTED, 30.0):
            return "GUIDED refused"
        if g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:
            return "arming refused"
        if g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0,
                     TAKEOFF_M) != M.MAV_RESULT_ACCEPTED:
            return "take-off refused"
        if not wait(lambda: g.pos is not None and g.pos.z < -(TAKEOFF_M - 0.3), 60.0):
            return "never reached 10 m"
        return ""

    def reaction(self, t0: float, sim0: int, mode: int | None, text: str | tuple[str, ...],
                 timeout: float) -> tuple[bool, float | None, float | None, str]:
        """Wait for the vehicle to enter ``mode`` (None: to disarm) and a STATUSTEXT
        containing ``text`` (or one of them); (taken, wall [s], simulated [s], detail)
        from the mode change (mode None: from the text)."""
        g = self.gcs
        needles = (text,) if isinstance(text, str) else text

        def seen_mode() -> tuple | None:
            for w, s, m, armed in g.modes:
                if w >= t0 and (m == mode if mode is not None else not armed):
                    return w, s
            return None

        def seen_text() -> tuple | None:
            for w, s, t in g.texts:
                if w >= t0 and any(x in t for x in needles):
                    return w, s
            return None

        wait(lambda: seen_mode() and seen_text(), timeout)
        at_mode, at_text = seen_mode(), seen_text()
        at = at_text if mode is None else at_mode
        taken = at_mode is not None and at_text is not None
        detail = "" if taken else ("no mode change" if at_mode is None else f"no '{text}'")
        if at is None:
            return False, None, None, detail
        return taken, round(at[0] - t0, 3), round((at[1] - sim0) / 1000.0, 3), detail

    # ------------------------------------------------------------------ faults
    def fault(self, name: str) -> dict[str, Any]:
        g = self.gcs
        res: dict[str, Any] = {"name": name, "at_s": round(time.monotonic() - self.t_start, 1)}
        why = self.fly()
        if why:
            return {**res, "expected": "", "taken": False, "reaction_wall_s": None,
                    "reaction_sim_s": None, "detail": why}
        bound = 30.0
        t0, sim0 = time.monotonic(), g.sim_ms
        mode_at_fault = g.mode
        if name == "gps":
            res["expected"] = "LAND, EKF Failsafe"
            ok = g.command(M.MAV_CMD_INJECT_FAILURE, 4, 1, 0) == M.MAV_RESULT_ACCEPTED
            t0, sim0 = time.monotonic(), g.sim_ms
            r = self.reaction(t0, sim0, LAND, "EKF Failsafe", bound) if ok else \
                (False, None, None, "inject refused")
            g.command(M.MAV_CMD_INJECT_FAILURE, 4, 0, 0)
        elif name == "battery":
            res["expected"] = "RTL, Battery Failsafe"
            ok = g.param_set("SIM_BATT_VOLTAGE", 10.35)
            t0, sim0 = time.monotonic(), g.sim_ms
            r = self.reaction(t0, sim0, RTL, "Battery Failsafe", bound) if ok else \
                (False, None, None, "SIM_BATT_VOLTAGE not set")
            g.param_set("SIM_BATT_VOLTAGE", 12.6)
            g.param_set("SIM_BATT_VOLTAGE", 0)  # (the failsafe stays latched: the reboot)
        elif name == "fence":
            res["expected"] = "RTL, Circle fence breached"
            ok = all(g.param_set(n, v) for n, v in (("FENCE_TYPE", 2), ("FENCE_RADIUS", 30),
                                                    ("FENCE_ENABLE", 1)))
            t0, sim0 = time.monotonic(), g.sim_ms
            g.send("set_position_target_local_ned", 0, 1, 1, M.MAV_FRAME_LOCAL_NED,
                   0b110111111000, 45.0, 0.0, -TAKEOFF_M, 0, 0, 0, 0, 0, 0, 0, 0)
            r = self.reaction(t0, sim0, RTL, "Circle fence breached", 60.0) if ok else \
                (False, None, None, "fence parameters not set")
            g.param_set("FENCE_ENABLE", 0)
        elif name == "gcs":
            res["expected"] = "LAND, GCS Failsafe"
            g.beating = False
            t0, sim0 = g.last_beat_wall, g.sim_ms
            r = self.reaction(t0, sim0, LAND, "GCS Failsafe", bound)
            g.beating = True
            cleared = wait(lambda: any(w >= t0 and t == "GCS Failsafe Cleared"
                                       for w, _, t in g.texts), 10.0)
            if not cleared:
                r = (False, r[1], r[2], "no 'GCS Failsafe Cleared'")
        elif name == "motor":
            res["expected"] = "disarmed, Motors stopped or Crash"
            ok = g.command(M.MAV_CMD_INJECT_FAILURE, 101, 1, 1) == M.MAV_RESULT_ACCEPTED
            t0, sim0 = time.monotonic(), g.sim_ms
            stopped = ("Motors stopped", "Crash")
            r = self.reaction(t0, sim0, None, stopped, bound) if ok else \
                (False, None, None, "inject refused")
            g.command(M.MAV_CMD_INJECT_FAILURE, 101, 0, 1)
        elif name == "wind":
            res["expected"] = "GUIDED held within 5 m"
            x0, y0 = g.pos.x, g.pos.y
            ok = g.param_set("SIM_WIND_SPD", 8)
            t0, sim0 = time.monotonic(), g.sim_ms
            drift = 0.0
            while g.sim_ms - sim0 < 100_000 and time.monotonic() - t0 < 60.0 and self.alive():
                drift = max(drift, math.hypot(g.pos.x - x0, g.pos.y - y0))
                time.sleep(0.1)
            held = ok and g.mode == (GUIDED, True) and drift < 5.0
            res["max_drift_m"] = round(drift, 2)
            r = (held, None, None, "" if held else f"mode {g.mode}, drift {drift:.1f} m")
            g.param_set("SIM_WIND_SPD", 0)
        else:
            raise ValueError(name)
        taken, wall_s, sim_s, detail = r
        res.update(taken=bool(taken), reaction_wall_s=wall_s, reaction_sim_s=sim_s)
        if detail:  # the evidence: what the vehicle said and did from the fault on
            res["detail"] = detail
            res["texts"] = [[round(w - t0, 2), t] for w, _, t in g.texts if w >= t0][:15]
            res["modes"] = [[round(w - t0, 2), m, armed] for w, _, m, armed in g.modes
                            if w >= t0][:15]
            res["mode_at_fault"] = mode_at_fault
        return res

    # ------------------------------------------------------------------ run
    def run(self) -> dict[str, Any]:
        a = self.args
        ctx = mp.get_context("spawn")  # (no fork beside the reader threads)
        count, stop = ctx.Value("q", 0), ctx.Event()
        flooder = ctx.Process(target=flood, args=(self.listen_port, a.flood_rate, count, stop),
                             daemon=True)
        try:
            if not wait(lambda: self.gcs.mode is not None and self.watcher.mode is not None
                        or not self.alive(), 120.0):
                raise RuntimeError("no HEARTBEAT from the emulator")
            if not self.gcs.param_set("SYS_FAILURE_EN", 1):
                raise RuntimeError("SYS_FAILURE_EN not set")
            flooder.start()
            self.t_start = time.monotonic()
            log(f"emulator pid {self.proc.pid}, flooding at {a.flood_rate:g}/s, "
                f"{a.minutes:g} min, a fault every {a.interval:g} s")
            n = max(1, int(a.minutes * 60 // a.interval))
            for i in range(n):
                self.idle(self.t_start + i * a.interval)
                if not self.alive():
                    break
                name = a.faults[i % len(a.faults)]
                res = self.fault(name)
                self.results.append(res)
                log(f"{name}: {'taken' if res['taken'] else 'NOT TAKEN'} "
                    f"wall {res['reaction_wall_s']} s sim {res['reaction_sim_s']} s "
                    f"{res.get('detail', '')}")
            self.idle(self.t_start + a.minutes * 60)
            self.sample_rss()
        finally:
            stop.set()
            flooder.join(timeout=5.0) if flooder.pid else None
            self.gcs.close()
            self.watcher.close()
            early = not self.alive()
            if not early:
                self.proc.send_signal(signal.SIGTERM)
            try:
                out, _ = self.proc.communicate(timeout=30.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                out, _ = self.proc.communicate()
            self.err.close()
        return self.report(out.decode(errors="replace"), early, int(count.value))

    def report(self, out: str, early: bool, flood_sent: int) -> dict[str, Any]:
        try:
            summary = json.loads(out.strip().splitlines()[-1])
        except (ValueError, IndexError):
            summary = {}
        err_lines = self.err_path.read_text(errors="replace").splitlines()
        errors = [ln for ln in err_lines if "error" in ln.lower() or "Traceback" in ln]
        after = [kib for t, kib in self.rss if t >= 60.0] or [kib for _, kib in self.rss]
        false_gcs = sum(1 for w, _, t in self.gcs.texts if t == "GCS Failsafe") \
            - sum(1 for r in self.results if r["name"] == "gcs" and r["taken"])

        def rate(g: Gcs) -> dict[str, Any]:
            per_s = [n for t, n in g.att_per_s if t >= self.t_start + 2.0]
            if not per_s:
                return {"min": None, "mean": None}
            mean = sum(per_s) / len(per_s)
            slow = [[round(t - self.t_start), n] for t, n in g.att_per_s
                    if t >= self.t_start + 2.0 and n < mean / 2]
            return {"min": min(per_s), "mean": round(mean, 2), "seconds": len(per_s),
                    "below_half_mean": slow[:30]}

        crashed = early or self.proc.returncode != 0
        all_taken = bool(self.results) and all(r["taken"] for r in self.results)
        return {
            "duration_s": round(time.monotonic() - self.t_start, 1),
            "speedup": self.args.speedup,
            "speedup_achieved": round(summary["sim_s"] / summary["wall_s"], 2)
            if summary.get("sim_s") and summary.get("wall_s") else None,
            "faults": self.results,
            "all_failsafes_taken": all_taken,
            "gcs_failsafes_outside_the_gcs_fault": max(0, false_gcs),
            "memory_kib": {"start": after[0] if after else None,
                           "end": after[-1] if after else None,
                           "max": max(after) if after else None,
                           "samples": len(self.rss)},
            "attitude_per_s": {"gcs_255_udpout": rate(self.gcs),
                               "gcs_254_udpin": rate(self.watcher)},
            "emulator": {"exit_code": self.proc.returncode, "exited_early": early,
                         "sim_s": summary.get("sim_s"), "wall_s": summary.get("wall_s"),
                         "pacing": summary.get("pacing"),
                         "mavlink": {k: v for k, v in summary.get("mavlink", {}).items()
                                     if k.startswith("refused") or k == "signing"}},
            "flood_unsigned_sent": flood_sent,
            "emulator_error_lines": errors[:50],
            "ok": not crashed and all_taken,
        }

    def close(self) -> None:
        self.tmp.cleanup()


def _faults(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in FAULTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown fault {bad[0] if bad else text!r} "
                                         f"(known: {', '.join(FAULTS)})")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m mavquad.soak", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0, help="wall-clock length (10)")
    ap.add_argument("--speedup", type=float, default=10.0, help="emulator speed-up (10)")
    ap.add_argument("--interval", type=float, default=60.0,
                    help="wall seconds between faults (60)")
    ap.add_argument("--faults", type=_faults, default=list(FAULTS),
                    help=f"rotation, comma-separated (default {','.join(FAULTS)})")
    ap.add_argument("--flood-rate", type=float, default=1500.0,
                    help="unsigned packets per second from the third peer (1500)")
    ap.add_argument("--port", type=int, default=40100,
                    help="UDP port of --listen; --out is the next one (40100)")
    args = ap.parse_args(argv)
    if not (args.minutes > 0 and args.speedup > 0 and args.interval >= 20
            and args.flood_rate > 0 and 1024 <= args.port < 65535):
        ap.error("--minutes, --speedup, --flood-rate must be > 0, --interval >= 20, "
                 "--port 1024..65534")
    soak = Soak(args)
    try:
        report = soak.run()
    finally:
        soak.close()
    print(json.dumps(report, indent=1))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
