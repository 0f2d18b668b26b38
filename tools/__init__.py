"""mavquad: a quadcopter flight-controller emulator that speaks MAVLink.

The names a user imports (README, "What is stable")::

    from mavquad import Simulation, SimConfig, Emulator, attach_mavlink
    from mavquad import REGISTRY, register, load_plugin   # controllers and plug-ins
    from mavquad import Flight, run_flights                # the batch engine

Each is imported on first use, so that ``import mavquad.flightcore.types`` (or the
command line's start-up) does not load the whole emulator. Subpackages: ``flightcore``
(the flight controller), ``sim_plant`` (the simulated vehicle), ``mavlink_bridge`` (its
MAVLink face); ``batch`` (the compiled batch engine).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Simulation": "mavquad.simulation",
    "SimConfig": "mavquad.simulation",
    "Emulator": "mavquad.emulator",
    "attach_mavlink": "mavquad.emulator",
    "REGISTRY": "mavquad.flightcore.controllers.base",
    "register": "mavquad.flightcore.controllers.base",
    "Controller": "mavquad.flightcore.controllers.base",
    "load_plugin": "mavquad.flightcore.controllers.plugins",
    "Flight": "mavquad.batch.engine",
    "run_flights": "mavquad.batch.engine",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import ``name``'s module on first use and return the name (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mavquad' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
