"""``mavquad plot FLIGHT.tlog``: attitude, position and motor outputs against their targets.

Reads any tlog through pymavlink (so it draws ArduPilot SITL logs too) and writes one PNG
with three panels: roll/pitch/yaw with ATTITUDE_TARGET (yaw unwrapped, its target on the
same turn), north/east/down with POSITION_TARGET_LOCAL_NED, and SERVO_OUTPUT_RAW channels
1–4 (M1 front, M2 right, M3 rear, M4 left). Time is the vehicle's ``time_boot_ms``; messages
without it (HEARTBEAT, STATUSTEXT) are placed by their tlog stamp less the median offset
between stamps and ``time_boot_ms``.

- **Title**: the vehicle's banner STATUSTEXT ("mavquad 0.1.0 pid tuned seed 0", which the
  emulator sends at start and to whoever downloads the parameters; ArduPilot's
  "ArduCopter V4…" likewise), else the CTRL_TYPE / CTRL_PRESET of PARAM_VALUEs a client
  downloaded (the seed is then unknown), else the file name.
- **Mode changes**: a vertical line, labelled with the ArduCopter mode name, wherever the
  vehicle's HEARTBEAT.custom_mode or its armed flag changes (so to within the heartbeat
  period, 1 s by default).
- **Motor outputs**: SERVO_OUTPUT_RAW streams at 2 Hz to ground stations by default, too
  slow to show a rotor's response. The emulator's tlog (``mavquad run --tlog``) therefore
  also holds SERVO_OUTPUT_RAW entries at 50 Hz of simulated time that were recorded, not
  sent (``mavquad.mavlink_bridge.bridge.TLOG_MOTORS_HZ``): a tlog is the vehicle's record, and
  the entries are the same message a client asking for 50 Hz would receive. Other logs
  draw whatever rate they hold; the legend gives the rate found.
"""

from __future__ import annotations

import math
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

_TYPES = ["ATTITUDE", "ATTITUDE_TARGET", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED",
          "SERVO_OUTPUT_RAW", "HEARTBEAT", "STATUSTEXT", "PARAM_VALUE"]
_MOTORS = ("M1 front", "M2 right", "M3 rear", "M4 left")
_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_GCS = 6  # MAV_TYPE_GCS


def _euler_from_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass(slots=True)
class Flight:
    """What a tlog holds of the vehicle (its component 1): ``series`` per message type
    ({"ATTITUDE": {"t": [...] [s since boot], "roll": [...] [rad], ...}, ...}), mode
    changes as (t [s since boot], label), its banner and the controller parameters."""

    series: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    modes: list[tuple[float, str]] = field(default_factory=list)
    banner: str = ""
    params: dict[str, float] = field(default_factory=dict)


def read_flight(path: Path) -> Flight:
    """Read a tlog (module docstring)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    series: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    offsets: list[float] = []  # tlog stamp − time since boot [s]
    untimed: list[tuple[float, str, Any]] = []  # (stamp, type, message)
    flight = Flight()
    while True:
        m = log.recv_match(type=_TYPES)
        if m is None:
            break
        if m.get_srcComponent() != 1:
            continue  # only what the vehicle sent
        name = m.get_type()
        if name in ("HEARTBEAT", "STATUSTEXT", "PARAM_VALUE"):
            untimed.append((m._timestamp, name, m))
            continue
        s = series[name]
        if name == "SERVO_OUTPUT_RAW":
            # time_usec is time since boot, as ArduPilot sends it
            s["t"].append(m.time_usec / 1e6)
            for i in range(1, 5):
                s[f"m{i}"].append(getattr(m, f"servo{i}_raw"))
            continue
        t = m.time_boot_ms / 1e3
        offsets.append(m._timestamp - t)
        s["t"].append(t)
        if name == "ATTITUDE":
            s["roll"].append(m.roll)
            s["pitch"].append(m.pitch)
            s["yaw"].append(m.yaw)
        elif name == "ATTITUDE_TARGET":
            r, p, y = _euler_from_quat(*m.q)
            s["roll"].append(r)
            s["pitch"].append(p)
            s["yaw"].append(y)
        else:
            s["x"].append(m.x)
            s["y"].append(m.y)
            s["z"].append(m.z)
    flight.series = {k: dict(v) for k, v in series.items()}
    offset = float(np.median(offsets)) if offsets else (untimed[0][0] if untimed else 0.0)
    from pymavlink.mavutil import mode_mapping_acm

    last: tuple[int, bool] | None = None
    for stamp, name, m in untimed:
        if name == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
            if not flight.banner and text.startswith(("mavquad ", "ArduCopter ")):
                flight.banner = text
        elif name == "PARAM_VALUE":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            flight.params[pid.rstrip("\x00")] = float(m.param_value)
        elif m.type != _GCS:
            state = (int(m.custom_mode), bool(m.base_mode & _ARMED))
            if state != last:
                mode = mode_mapping_acm.get(state[0], f"mode {state[0]}")
                if last is None or state[0] != last[0]:
                    label = mode + (" armed" if state[1] else "")
                else:
                    label = "armed" if state[1] else "disarmed"
                flight.modes.append((stamp - offset, label))
                last = state
    return flight


def read_tlog(path: Path) -> dict[str, dict[str, list[float]]]:
    """Series per message type (``read_flight(path).series``)."""
    return read_flight(path).series


def title_of(flight: Flight, fallback: str) -> str:
    """The banner, else what the downloaded parameters say, else ``fallback``."""
    if flight.banner:
        return f"{fallback}: {flight.banner}"
    p = flight.params
    if "CTRL_TYPE" in p:
        from mavquad.flightcore.controllers.base import REGISTRY

        names = {c.number: c.name for c in REGISTRY.values()}
        text = f"{fallback}: controller {names.get(int(p['CTRL_TYPE']), int(p['CTRL_TYPE']))}"
        if "CTRL_PRESET" in p:
            from mavquad.flightcore.flight_controller import PRESETS

            i = int(p["CTRL_PRESET"])
            text += f", CTRL_PRESET {PRESETS[i] if 0 <= i < len(PRESETS) else i}"
        return text + " (from PARAM_VALUE; seed not in the log)"
    return fallback


@dataclass(slots=True)
class FlightFigure:
    """What :func:`plot` drew (for tests and callers)."""

    path: Path
    title: str
    panels: int
    mode_labels: list[str]
    motor_rate_hz: float
    """Median rate of the motor outputs drawn [Hz] (0: none)."""


def _unwrap_with_target(att: dict[str, list[float]], tgt: dict[str, list[float]]) -> None:
    """Yaw unwrapped, and its target moved by whole turns onto the same turn as the
    measured yaw at the same time (in place)."""
    if att and len(att.get("yaw", [])) > 1:
        att["yaw"] = np.unwrap(np.asarray(att["yaw"], dtype=float)).tolist()
    if tgt and len(tgt.get("yaw", [])):
        y = np.unwrap(np.asarray(tgt["yaw"], dtype=float))
        if att and len(att.get("yaw", [])):
            near = np.interp(tgt["t"], att["t"], att["yaw"])
            y = y + 2 * math.pi * np.round((near - y) / (2 * math.pi))
        tgt["yaw"] = y.tolist()


def plot(flight: Flight | dict[str, dict[str, list[float]]], out: Path,
         title: str = "") -> FlightFigure:
    """Draw the flight (module docstring) to ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not isinstance(flight, Flight):
        flight = Flight(series=flight)
    series = {k: {f: list(v) for f, v in d.items()} for k, d in flight.series.items()}
    fig, axes = plt.subplots(3, 1, figsize=(11, 10), sharex=True)
    att, att_t = series.get("ATTITUDE", {}), series.get("ATTITUDE_TARGET", {})
    _unwrap_with_target(att, att_t)
    for key, color in (("roll", "C0"), ("pitch", "C1"), ("yaw", "C2")):
        if att:
            axes[0].plot(att["t"], att[key], color=color, label=key)
        if att_t:
            axes[0].plot(att_t["t"], att_t[key], color=color, ls="--", label=f"{key} target")
    axes[0].set_ylabel("angle [rad] (NED/FRD; yaw unwrapped)")
    pos, pos_t = series.get("LOCAL_POSITION_NED", {}), series.get("POSITION_TARGET_LOCAL_NED", {})
    for key, color, label in (("x", "C0", "north"), ("y", "C1", "east"), ("z", "C2", "down")):
        if pos:
            axes[1].plot(pos["t"], pos[key], color=color, label=label)
        if pos_t:
            axes[1].plot(pos_t["t"], pos_t[key], color=color, ls="--", label=f"{label} target")
    axes[1].set_ylabel("local position [m] (NED)")
    servo = series.get("SERVO_OUTPUT_RAW", {})
    rate = 0.0
    if servo:
        # the 2 Hz stream and the tlog's own record interleave: in time order, once each
        t = np.asarray(servo["t"])
        order = np.argsort(t, kind="stable")
        keep = order[np.concatenate([[True], np.diff(t[order]) > 0])]
        t = t[keep]
        if t.size > 1:
            rate = float(1.0 / np.median(np.diff(t)))
        for i, name in enumerate(_MOTORS, start=1):
            axes[2].plot(t, np.asarray(servo[f"m{i}"])[keep], lw=0.9,
                         label=name + (f" ({rate:.0f} Hz)" if i == 1 and rate else ""))
    axes[2].set_ylabel("motor output [µs PWM]")
    axes[2].set_xlabel("time since boot [s]")
    labels = []
    for t_s, label in flight.modes:
        labels.append(label)
        for ax in axes:
            ax.axvline(t_s, color="0.35", lw=0.8, ls=":")
        axes[0].annotate(label, (t_s, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(2, -2), textcoords="offset points", rotation=90,
                         va="top", ha="left", fontsize=8, color="0.25")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(loc="upper right", fontsize=8, ncol=3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return FlightFigure(Path(out), title, len(axes), labels, rate)


def main(args) -> int:
    path = Path(args.tlog)
    if not path.exists():
        print(f"mavquad: error: {path}: no such file", file=sys.stderr)
        return 2
    try:
        flight = read_flight(path)
    except Exception as exc:  # noqa: BLE001  (pymavlink raises anything on a bad file)
        print(f"mavquad: error: {path}: not a readable tlog ({exc})", file=sys.stderr)
        return 2
    if not flight.series:
        print(f"mavquad: error: {path}: no vehicle messages to draw (not a tlog of a "
              "vehicle?)", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else path.with_suffix(".png")
    # drawn into a temporary file beside the target, then renamed over it: Ctrl-C or an
    # error while drawing leaves no half-written image
    import os
    import tempfile

    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=out.suffix or ".png",
                               dir=out.parent)
    os.close(fd)
    try:
        from mavquad.testpoint import pause_point

        pause_point("plot")
        plot(flight, Path(tmp), title=title_of(flight, path.name))
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    print(out)
    return 0
