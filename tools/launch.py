"""What starting a vehicle needs, below the command line: the default links, the links'
URL forms, the take-off hook of ``--takeoff`` and the usage error every layer may raise.

The command line (``mavquad.cli``), the swarm (``mavquad.swarm``, its workers), the
benches and the Python API (``mavquad.emulator``) import these from here; nothing below
the command line imports ``mavquad.cli`` (``tests/test_layers.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

DEFAULT_OUT = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540")
"""Where the vehicle sends by default: QGroundControl/MAVProxy (14550) and MAVSDK (14540)."""
DEFAULT_LISTEN = ("udpin:127.0.0.1:14560",)
"""Where scripts reach it with ``udpout:127.0.0.1:14560``."""


class UsageError(Exception):
    """A bad option value found after parsing; the command line prints it and exits 2."""


def split_serial(text: str) -> tuple[str, str, str]:
    """``DEVICE[:BAUD]`` → (device, ":" or "", baud or "")."""
    if ":" in text:
        dev, baud = text.rsplit(":", 1)
        if baud.isdigit():
            return dev, ":", baud
    return text, "", ""


def link_url(kind: str, text: str) -> str:
    """Normalise a link option to the bridge's URL form (udpout:, udpin:, serial:, tcpin:)."""
    if kind == "out":
        for prefix in ("udpout:", "udp:"):
            if text.startswith(prefix):
                return "udpout:" + text[len(prefix):]
        return "udpout:" + text
    if kind == "listen":
        for prefix in ("udpin:", "udp:"):
            if text.startswith(prefix):
                return "udpin:" + text[len(prefix):]
        return "udpin:" + text
    if kind == "serial":
        dev, _, baud = split_serial(text.removeprefix("serial:"))
        return f"serial:{dev}:{baud or 57600}"
    if kind == "tcp":
        for prefix in ("tcpin:", "tcp:"):
            if text.startswith(prefix):
                return "tcpin:" + text[len(prefix):]
        return "tcpin:" + text
    raise ValueError(kind)


class AutoTakeoff:
    """``--takeoff ALT`` (a simulation hook): once the estimator is ready, GUIDED → arm →
    take off to ``alt_m`` [m]; ``log`` gets one line of what happened."""

    def __init__(self, alt_m: float, log: Callable[[str], Any]) -> None:
        self.alt_m = alt_m
        self.done = False
        self.log = log

    def __call__(self, sim: Any) -> None:
        if self.done:
            return
        fc = sim.fc
        if not fc.est.position_ok or fc.prearm_failure() not in ("", "Mode STABILIZE not armable"):
            return
        for step in (lambda: fc.set_mode("GUIDED"), fc.arm, lambda: fc.takeoff(self.alt_m)):
            r = step()
            if not r.ok:
                self.log(f"--takeoff: {r.reason}")
                self.done = True
                return
        self.log(f"taking off to {self.alt_m:g} m")
        self.done = True
