"""``mavquad plot FLIGHT.tlog``: attitude, position and motor outputs against their targets.

Reads any tlog through pymavlink (so it draws ArduPilot SITL logs too) and writes one PNG
with four panels: roll/pitch/yaw with ATTITUDE_TARGET, north/east/down with
POSITION_TARGET_LOCAL_NED, altitude, and SERVO_OUTPUT_RAW channels 1–4 (M1 front, M2 right,
M3 rear, M4 left). Time is the vehicle's ``time_boot_ms``.
"""

from __future__ import annotations

import math
import sys
from collections import defaultdict
from pathlib import Path


def _euler_from_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def read_tlog(path: Path) -> dict[str, dict[str, list[float]]]:
    """Series per message type: {"ATTITUDE": {"t": [...], "roll": [...], ...}, ...}."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    series: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    while True:
        m = log.recv_match(type=["ATTITUDE", "ATTITUDE_TARGET", "LOCAL_POSITION_NED",
                                 "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW",
                                 "GLOBAL_POSITION_INT"])
        if m is None:
            break
        if m.get_srcComponent() != 1:
            continue  # only what the vehicle sent
        name = m.get_type()
        s = series[name]
        if name == "SERVO_OUTPUT_RAW":
            s["t"].append(m.time_usec / 1e6)
            for i in range(1, 5):
                s[f"m{i}"].append(getattr(m, f"servo{i}_raw"))
            continue
        s["t"].append(m.time_boot_ms / 1e3)
        if name == "ATTITUDE":
            s["roll"].append(m.roll)
            s["pitch"].append(m.pitch)
            s["yaw"].append(m.yaw)
        elif name == "ATTITUDE_TARGET":
            r, p, y = _euler_from_quat(*m.q)
            s["roll"].append(r)
            s["pitch"].append(p)
            s["yaw"].append(y)
        elif name in ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED"):
            s["x"].append(m.x)
            s["y"].append(m.y)
            s["z"].append(m.z)
        elif name == "GLOBAL_POSITION_INT":
            s["alt"].append(m.relative_alt / 1e3)
    return series


def plot(series: dict[str, dict[str, list[float]]], out: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(11, 12), sharex=True)
    att, att_t = series.get("ATTITUDE", {}), series.get("ATTITUDE_TARGET", {})
    for key, color in (("roll", "C0"), ("pitch", "C1"), ("yaw", "C2")):
        if att:
            axes[0].plot(att["t"], att[key], color=color, label=f"{key}")
        if att_t:
            axes[0].plot(att_t["t"], att_t[key], color=color, ls="--", label=f"{key} target")
    axes[0].set_ylabel("angle [rad] (NED/FRD)")
    pos, pos_t = series.get("LOCAL_POSITION_NED", {}), series.get("POSITION_TARGET_LOCAL_NED", {})
    for key, color, label in (("x", "C0", "north"), ("y", "C1", "east"), ("z", "C2", "down")):
        if pos:
            axes[1].plot(pos["t"], pos[key], color=color, label=label)
        if pos_t:
            axes[1].plot(pos_t["t"], pos_t[key], color=color, ls="--", label=f"{label} target")
    axes[1].set_ylabel("local position [m] (NED)")
    glob = series.get("GLOBAL_POSITION_INT", {})
    if glob:
        axes[2].plot(glob["t"], glob["alt"], color="C3", label="height above home")
    if pos_t:
        axes[2].plot(pos_t["t"], [-z for z in pos_t["z"]], color="C3", ls="--", label="target")
    axes[2].set_ylabel("height [m]")
    servo = series.get("SERVO_OUTPUT_RAW", {})
    if servo:  # SERVO_OUTPUT_RAW.time_usec is time since boot, as ArduPilot sends it
        for i, name in enumerate(("M1 front", "M2 right", "M3 rear", "M4 left"), start=1):
            axes[3].plot(servo["t"], servo[f"m{i}"], label=name)
    axes[3].set_ylabel("motor output [µs PWM]")
    axes[3].set_xlabel("time since boot [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(loc="upper right", fontsize=8, ncol=3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main(args) -> int:
    path = Path(args.tlog)
    if not path.exists():
        print(f"mavquad: error: {path}: no such file", file=sys.stderr)
        return 2
    series = read_tlog(path)
    if not series:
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
        plot(series, Path(tmp), title=path.name)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    print(out)
    return 0
