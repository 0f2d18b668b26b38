"""Loading the batch kernel so that numba's disk cache cannot go stale.

numba's ``cache=True`` keys a cached kernel on its own file only: a law edited in another
file is not noticed and the old machine code comes back (STYLE.md, "Stale cache";
numba ``developer/caching.rst``). Here the kernel template (``tools/batch/kernel.py``) is
copied, once per law, into ``<cache>/batch-<hash>/kernel_<law>.py`` and imported from
there, where ``<hash>`` is a SHA-256 over the template and its constants
(``layout.py``), every ``flightcore/laws`` source, ``sim_plant/fast_dynamics.py``,
``sim_plant/dynamics.py`` (the plant kernel and its reference), ``sim_plant/environment.py``
(whose arithmetic the kernel's world follows), ``sim_plant/feedback_noise.py``,
``sim_plant/noise_rng.py`` and ``sim_plant/sensor_core.py`` (the sensors) and numba's
version: an edit to any of
them names a new directory, whose numba cache starts empty. ``<cache>`` is
``mavquad.flightcore.compiled.cache_dir()`` (the compiled laws' own): ``$MAVQUAD_CACHE_DIR``, else
``$XDG_CACHE_HOME/mavquad``, else ``~/.cache/mavquad``.

The threading layer is pinned to numba's ``workqueue`` (no OpenMP spin-waiting: STYLE.md,
"Threads"); the tick loop runs inside the kernel, so a launch per chunk costs nothing
that matters.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from types import ModuleType

LAW_MODULES = {"pid": "pid", "backstepping": "backstepping", "smc": "smc"}
"""Controller name → its module in ``mavquad.flightcore.laws`` (the laws the kernel compiles)."""

_TEMPLATE = Path(__file__).with_name("kernel.py")
_loaded: dict[tuple[str, str], ModuleType] = {}
LOAD_TIMES: dict[str, float] = {}
"""Seconds the last :func:`kernel` call per law took to import and load or compile
(filled by :func:`warm_up`)."""


def sources() -> list[Path]:
    """The files whose contents the kernel's machine code depends on."""
    import mavquad.flightcore.laws as laws_pkg
    import mavquad.sim_plant as plant_pkg

    laws = sorted(Path(laws_pkg.__file__).parent.glob("*.py"))
    plant = Path(plant_pkg.__file__).parent
    return [_TEMPLATE, _TEMPLATE.with_name("layout.py"), *laws,
            plant / "fast_dynamics.py", plant / "dynamics.py",
            plant / "environment.py", plant / "feedback_noise.py", plant / "noise_rng.py",
            plant / "sensor_core.py"]


def source_hash(files: list[Path] | None = None) -> str:
    """16 hex digits of ``mavquad.flightcore.jitcache.source_key`` over ``files`` (default
    :func:`sources`) and numba's version."""
    import numba

    from mavquad.flightcore.jitcache import source_key

    return source_key(files if files is not None else sources(),
                      extra=numba.__version__)[:16]


def pin_threading() -> None:
    """Use numba's workqueue threading layer (before the first parallel launch)."""
    import numba

    if os.environ.get("NUMBA_THREADING_LAYER") is None:
        numba.config.THREADING_LAYER = "workqueue"


def kernel(law: str) -> ModuleType:
    """The kernel module of controller ``law`` ("pid", "backstepping", "smc"), generated
    and imported once per process (its ``fly`` compiles on first call, or loads from
    numba's cache)."""
    if law not in LAW_MODULES:
        raise KeyError(f"no compiled law for controller {law!r}")
    digest = source_hash()
    key = (law, digest)
    mod = _loaded.get(key)
    if mod is not None:
        return mod
    pin_threading()
    from mavquad.flightcore.jitcache import load_law_template

    mod = load_law_template("batch", _TEMPLATE, LAW_MODULES[law], sources(), ("fly",),
                            f"the batch kernel for {law} (once per release and machine; "
                            "about a minute)")
    _loaded[key] = mod
    return mod


def warm_up(laws: tuple[str, ...] = tuple(LAW_MODULES)) -> dict[str, float]:
    """Load (or compile) each law's kernel by flying one vehicle for one tick; returns
    seconds per law (also in :data:`LOAD_TIMES`)."""
    from mavquad.batch.engine import tiny_flight

    for law in laws:
        t0 = time.perf_counter()
        tiny_flight(law)
        LOAD_TIMES[law] = time.perf_counter() - t0
    return dict(LOAD_TIMES)
