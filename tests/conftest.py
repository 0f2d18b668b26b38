"""The project's own test set-up.

- MAVLink 2 for every pymavlink connection the tests make themselves (the emulator speaks
  MAVLink 2; signing needs it). Set here, for this test suite only: the pytest plugin
  (tools/pytest_plugin.py) never sets it, as it is loaded in users' projects too.
- The plugin (fixtures ``mavquad_vehicle``/``mavquad_factory``, the ``mavquad`` marker and
  the helpers the tests import from it) is loaded by its ``pytest11`` entry point once the
  package is installed; when it is not (a source checkout whose installed metadata predates
  the entry point, or PYTEST_DISABLE_PLUGIN_AUTOLOAD), it is loaded from here instead, never
  twice.
- The compiled control laws and estimator (flightcore/compiled.py), sensor models
  (sim_plant/sensor_core.py) and vehicle cores (tools/vehicle_core.py) are loaded, or
  compiled when one changed (10-20 s each), once before the first test, so that no
  emulator process a test starts waits for the compiler (before its first HEARTBEAT, or
  in its first lockstep second).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from importlib import metadata

import pytest

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported anywhere


def _autoloaded() -> bool:
    if os.environ.get("PYTEST_DISABLE_PLUGIN_AUTOLOAD"):
        return False
    return any(ep.value == "mavquad.pytest_plugin"
               for ep in metadata.entry_points(group="pytest11"))


pytest_plugins = [] if _autoloaded() else ["mavquad.pytest_plugin"]


def pytest_sessionstart(session: object) -> None:
    from mavquad.flightcore import compiled

    if compiled.use_compiled():
        compiled.kernels_or_none()
        from mavquad.sim_plant import sensor_core

        sensor_core.compiled_sample_or_none()
        from mavquad import vehicle_core

        vehicle_core.warm_up()


@pytest.fixture
def registry() -> Iterator[None]:
    """Whatever a test registers (a plug-in controller) is gone afterwards: other tests,
    in the same process when pytest runs without xdist, count or iterate the built-ins."""
    from mavquad.flightcore.controllers import plugins
    from mavquad.flightcore.controllers.base import REGISTRY

    saved, loaded = dict(REGISTRY), dict(plugins._LOADED)
    yield
    REGISTRY.clear()
    REGISTRY.update(saved)
    plugins._LOADED.clear()
    plugins._LOADED.update(loaded)
