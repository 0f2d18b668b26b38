"""What ``mavquad run`` tells its user: flight events on the terminal as they happen, a
flight-health monitor, and the run's one-line JSON summary.

All three hang off the :class:`~mavquad.simulation.Simulation`'s one event fan-out
(``sim.event_sinks``) and its low-rate monitors (``sim.add_monitor``); nothing here runs
on a tick where nothing happened.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from mavquad.flightcore.types import StatusEvent
from mavquad.sim_plant.dynamics import IZ

SEVERITY_NAMES = ("emergency", "alert", "critical", "error", "warning", "notice", "info",
                  "debug")
"""MAV_SEVERITY 0..7, ArduPilot's words."""

SUPERVISOR_STOP_PREFIX = "Motors stopped: "
"""How the flight controller's supervisor announces that it stopped the motors."""


def severity_name(severity: int) -> str:
    """MAV_SEVERITY number → its word ("warning"); out-of-range numbers as digits."""
    return SEVERITY_NAMES[severity] if 0 <= severity < len(SEVERITY_NAMES) else str(severity)


def format_event(t_s: float, ev: StatusEvent) -> str:
    """One terminal line for an event: ``t=12.34 s  Mode GUIDED``; warnings and worse
    carry their severity word (``t=3.10 s  WARNING: Arm: Throttle too high``)."""
    word = f"{severity_name(ev.severity).upper()}: " if ev.severity <= 4 else ""
    return f"t={t_s:.2f} s  {word}{ev.text}"


def event_printer(log: Callable[[str], None]) -> Callable[[float, StatusEvent], None]:
    """An event subscriber that writes each event through ``log`` (one line each)."""

    def print_event(t_s: float, ev: StatusEvent) -> None:
        log(format_event(t_s, ev))

    return print_event


def _event_json(t_s: float, ev: StatusEvent) -> dict[str, Any]:
    return {"t_s": round(t_s, 3), "severity": severity_name(ev.severity), "text": ev.text}


class EventLog:
    """The run's events for the summary, in bounded memory: the first ``keep_first``
    and the last ``keep_last`` of them, and how many there were in all."""

    def __init__(self, keep_first: int = 20, keep_last: int = 20) -> None:
        self.keep_first = keep_first
        self.count = 0
        self.first: list[tuple[float, StatusEvent]] = []
        self.last: deque[tuple[float, StatusEvent]] = deque(maxlen=keep_last)

    def __call__(self, t_s: float, ev: StatusEvent) -> None:
        self.count += 1
        if len(self.first) < self.keep_first:
            self.first.append((t_s, ev))
        else:
            self.last.append((t_s, ev))

    def summary(self) -> dict[str, Any]:
        """``{"count", "first", "last", "omitted"}``: ``first`` holds the earliest events,
        ``last`` the latest of the rest (empty while everything fits in ``first``), and
        ``omitted`` how many between the two are not listed. Each event is
        ``{"t_s", "severity", "text"}``, severity as a word ("info", "warning", …)."""
        return {
            "count": self.count,
            "first": [_event_json(t, ev) for t, ev in self.first],
            "last": [_event_json(t, ev) for t, ev in self.last],
            "omitted": self.count - len(self.first) - len(self.last),
        }


class FlightHealth:
    """Says whether the vehicle flew: a monitor sampled at the simulation's
    ``MONITOR_RATE_HZ`` (20 Hz) plus a subscriber to its events.

    What it watches, per sample: the TRUE height (the plant's z; the ground is z = 0),
    whether the flight controller is armed and whether its land detector says landed,
    and the mixer's limit flags of that tick (thrust upper/lower, roll-pitch, yaw). It
    counts the supervisor's "Motors stopped: …" events and the plant's crash.

    Thresholds (all measured on the samples, so on 50 ms granularity):

    - *left the ground*: the true height reached :attr:`LIFTOFF_HEIGHT_M` (0.2 m) at
      some time; a vehicle skipping a few centimetres on the ground has not.
    - *armed flight time*: samples armed and not landed (the flight controller's land
      detector), the time in which saturation counts (idling on the ground clips the
      lower limit by design and is not counted).
    - *not holding*: the mixer saturated in at least :attr:`NOT_HOLDING_FRACTION` (50 %)
      of the armed flight time, judged once there are :attr:`MIN_JUDGED_S` (2 s) of it.
    - *bang-bang*: the collective thrust went from the upper limit to the lower one or
      back at least :attr:`BANG_BANG_MIN_SWITCHES` (4) times, each limit held in at least
      :attr:`BANG_BANG_MIN_FRACTION` (10 %) of the armed flight time.
    - *never left the ground*: armed for at least :attr:`MIN_JUDGED_S` without leaving it.

    While flying it warns once per arming (severity 4, through ``warn``: the simulation's
    ``announce``, so the terminal, the summary and STATUSTEXT all see it) when, over a
    block of :attr:`WINDOW_S` (3 s) of armed flight time, the motors were saturated in
    at least :attr:`WINDOW_SATURATED_FRACTION` (80 %) of it, and once when the flight
    controller has been flying (not landed) for :attr:`WINDOW_S` while the true height
    stayed below :attr:`LIFTOFF_HEIGHT_M`.
    """

    LIFTOFF_HEIGHT_M = 0.2
    NOT_HOLDING_FRACTION = 0.5
    MIN_JUDGED_S = 2.0
    BANG_BANG_MIN_SWITCHES = 4
    BANG_BANG_MIN_FRACTION = 0.1
    WINDOW_S = 3.0
    WINDOW_SATURATED_FRACTION = 0.8
    MAX_LISTED = 5
    """Supervisor stops and crashes listed in the summary (the count has them all)."""

    def __init__(self, sample_period_s: float,
                 warn: Callable[[int, str], None] | None = None) -> None:
        self.period_s = sample_period_s
        self.warn = warn or (lambda _sev, _text: None)
        self.max_height_m = -math.inf
        self.left_ground = False
        self.armed_samples = 0
        self.flying_samples = 0
        self.airborne_samples = 0
        self.saturated = 0
        self.upper = 0
        self.lower = 0
        self.limit_rp = 0
        self.limit_yaw = 0
        self.switches = 0
        self._side = 0
        self._was_armed = False
        self._was_crashed = False
        self.stops: list[dict[str, Any]] = []
        self.stop_count = 0
        self.crashes: list[dict[str, Any]] = []
        self._window_n = self._window_sat = 0
        self._ground_flying_n = 0
        self._warned_saturation = self._warned_ground = False
        self._window_len = max(1, round(self.WINDOW_S / sample_period_s))

    # ------------------------------------------------------------------ feeding
    def sample(self, sim: Any) -> None:
        """One look at the simulation (a :meth:`Simulation.add_monitor` function)."""
        plant, fc = sim.plant, sim.fc
        z = float(plant.state[IZ])
        if z > self.max_height_m:
            self.max_height_m = z
        lifted = z >= self.LIFTOFF_HEIGHT_M
        if lifted:
            self.left_ground = True
        if plant.crashed and not self._was_crashed:
            self._note_crash(plant)
        self._was_crashed = plant.crashed
        if not fc.armed:
            self._was_armed = False
            return
        if not self._was_armed:  # a new arming: new live warnings
            self._was_armed = True
            self._warned_saturation = self._warned_ground = False
            self._window_n = self._window_sat = self._ground_flying_n = 0
            self._side = 0
        self.armed_samples += 1
        if not plant.on_ground:
            self.airborne_samples += 1
        if fc.landed:
            return
        self.flying_samples += 1
        m = fc.mix
        if m.saturated:
            self.saturated += 1
        up, lo = m.limit_thrust_upper, m.limit_thrust_lower
        self.upper += up
        self.lower += lo
        self.limit_rp += m.limit_rp
        self.limit_yaw += m.limit_yaw
        side = 1 if up and not lo else -1 if lo and not up else 0
        if side:
            if self._side and side != self._side:
                self.switches += 1
            self._side = side
        self._live_checks(m.saturated, lifted)

    def _live_checks(self, saturated: bool, lifted: bool) -> None:
        self._window_n += 1
        self._window_sat += saturated
        if self._window_n >= self._window_len:
            share = self._window_sat / self._window_n
            if share >= self.WINDOW_SATURATED_FRACTION and not self._warned_saturation:
                self._warned_saturation = True
                self.warn(4, f"Not holding: motors saturated {share:.0%} for "
                             f"{self.WINDOW_S:g} s")
            self._window_n = self._window_sat = 0
        if not self.left_ground and not lifted:
            self._ground_flying_n += 1
            if self._ground_flying_n == self._window_len and not self._warned_ground:
                self._warned_ground = True
                self.warn(4, f"Still on the ground {self.WINDOW_S:g} s into flight")

    def _note_crash(self, plant: Any) -> None:
        crash = next((e for e in reversed(plant.events) if e.kind == "crash"), None)
        if crash is None:
            return
        if len(self.crashes) < self.MAX_LISTED:
            self.crashes.append({"t_s": round(crash.t_s, 3),
                                 "speed_ms": round(crash.speed_ms, 3),
                                 "tilt_rad": round(crash.tilt_rad, 4)})

    def on_event(self, t_s: float, ev: StatusEvent) -> None:
        """Event subscriber: counts the supervisor's motor stops."""
        if ev.text.startswith(SUPERVISOR_STOP_PREFIX):
            self.stop_count += 1
            if len(self.stops) < self.MAX_LISTED:
                self.stops.append({"t_s": round(t_s, 3),
                                   "reason": ev.text[len(SUPERVISOR_STOP_PREFIX):]})

    # ------------------------------------------------------------------ judging
    def _fraction(self, n: int) -> float:
        return n / self.flying_samples if self.flying_samples else 0.0

    @property
    def bang_bang(self) -> bool:
        return (self.switches >= self.BANG_BANG_MIN_SWITCHES
                and self._fraction(self.upper) >= self.BANG_BANG_MIN_FRACTION
                and self._fraction(self.lower) >= self.BANG_BANG_MIN_FRACTION)

    def findings(self) -> list[str]:
        """What went wrong, worst first (empty: nothing did)."""
        out = []
        armed_s = self.armed_samples * self.period_s
        flying_s = self.flying_samples * self.period_s
        sat = self._fraction(self.saturated)
        if flying_s >= self.MIN_JUDGED_S and sat >= self.NOT_HOLDING_FRACTION:
            text = (f"not holding: motors saturated {sat:.0%} of the armed flight time "
                    f"({flying_s:.1f} s)")
            if self.bang_bang:
                text += f", alternating full/zero thrust ({self.switches} switches)"
            out.append(text)
        if self.crashes:
            c = self.crashes[0]
            out.append(f"crashed at t={c['t_s']:.2f} s ({c['speed_ms']:.1f} m/s)")
        if self.stop_count:
            out.append(f"supervisor stopped the motors {self.stop_count}x "
                       f"(first: {self.stops[0]['reason']})")
        if armed_s >= self.MIN_JUDGED_S and not self.left_ground:
            out.append(f"armed for {armed_s:.0f} s but never left the ground "
                       f"(max height {max(self.max_height_m, 0.0):.2f} m)")
        return out

    def verdict(self) -> str:
        """One line: the findings, or what went well."""
        found = self.findings()
        if found:
            return "; ".join(found)
        if not self.armed_samples:
            return "never armed"
        sat = self._fraction(self.saturated)
        if not self.left_ground:
            return (f"ok: armed for {self.armed_samples * self.period_s:.1f} s on the "
                    "ground")
        return (f"ok: airborne, max height {self.max_height_m:.2f} m, motors saturated "
                f"{sat:.1%} of the armed flight time")

    def summary(self) -> dict[str, Any]:
        """The ``health`` object of the run summary (times [s], heights [m], fractions of
        the armed flight time in [0, 1])."""
        return {
            "ok": not self.findings(),
            "verdict": self.verdict(),
            "armed_s": round(self.armed_samples * self.period_s, 2),
            "armed_flight_s": round(self.flying_samples * self.period_s, 2),
            "airborne_s": round(self.airborne_samples * self.period_s, 2),
            "left_ground": self.left_ground,
            "max_height_m": _round(max(self.max_height_m, 0.0), 3),
            "saturated_fraction": round(self._fraction(self.saturated), 3),
            "thrust_upper_fraction": round(self._fraction(self.upper), 3),
            "thrust_lower_fraction": round(self._fraction(self.lower), 3),
            "roll_pitch_limit_fraction": round(self._fraction(self.limit_rp), 3),
            "yaw_limit_fraction": round(self._fraction(self.limit_yaw), 3),
            "thrust_limit_switches": self.switches,
            "bang_bang": self.bang_bang,
            "motor_stops": self.stop_count,
            "motor_stop_list": self.stops,
            "crashes": self.crashes,
        }


# ---------------------------------------------------------------------- the summary


def _round(v: float, digits: int) -> float | None:
    """``v`` rounded (no "-0.0"), None if not finite (JSON has no NaN)."""
    v = float(v)
    return round(v, digits) + 0.0 if math.isfinite(v) else None


def _vec(values: Iterable[float], digits: int) -> list[float | None]:
    return [_round(v, digits) for v in values]


def state_json(pos_nwu_m: Iterable[float], vel_nwu_ms: Iterable[float],
               euler_rad: Iterable[float]) -> dict[str, Any]:
    """Position to the mm, velocity to the mm/s, attitude to 1e-4 rad."""
    return {"pos_nwu_m": _vec(pos_nwu_m, 3), "vel_nwu_ms": _vec(vel_nwu_ms, 3),
            "euler_rad": _vec(euler_rad, 4)}


class RunReport:
    """Everything ``mavquad run`` reports, wired onto one simulation: the terminal
    printer (unless ``log`` is None), the event log and the health monitor."""

    def __init__(self, sim: Any, log: Callable[[str], None] | None) -> None:
        self.sim = sim
        self.log = log
        self.events = EventLog()
        self.health = FlightHealth(sim.monitor_period_s, warn=sim.announce)
        if log is not None:
            sim.event_sinks.append(event_printer(log))
        sim.event_sinks.append(self.events)
        sim.event_sinks.append(self.health.on_event)
        sim.add_monitor(self.health.sample)

    def finish(self) -> None:
        """Publish what is still pending and say the verdict (once the run is over)."""
        self.sim.publish_events()
        if self.log is not None:
            self.log(f"flight: {self.health.verdict()}")

    def summary(self) -> dict[str, Any]:
        """``true`` (the plant's state), ``estimate`` (the flight controller's),
        ``events`` (:meth:`EventLog.summary`) and ``health`` (:meth:`FlightHealth.summary`)."""
        sim = self.sim
        t = sim.plant.truth()
        e = sim.fc.est
        true = state_json(t.pos_nwu_m, t.vel_nwu_ms, t.euler_rad)
        true["on_ground"] = bool(sim.plant.on_ground)
        return {
            "true": true,
            "estimate": state_json(e.pos_nwu_m, e.vel_nwu_ms, e.euler_rad),
            "events": self.events.summary(),
            "health": self.health.summary(),
        }
