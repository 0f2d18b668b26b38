"""The emulator with its MAVLink links, started from Python.

``mavquad run`` is this, wired from the command line. From Python::

    from mavquad.emulator import Emulator
    from mavquad.simulation import SimConfig

    with Emulator(SimConfig(controller="smc"), speedup=4.0) as emu:
        # any MAVLink client now sees vehicle 1 on the default links (udpout 127.0.0.1:14550
        # and :14540, udpin 127.0.0.1:14560), four times faster than real time
        emu.call(lambda sim: sim.fc.set_mode("GUIDED"))
        ...

The flight loop runs in a background thread, paced by the same :class:`Runner` as
``mavquad run``. The simulation is not thread-safe: while the emulator runs, change it only
through :meth:`Emulator.call`, which runs a function at the top of the next flight-loop tick
(in the loop's thread, between two ticks) and returns its result; reading snapshots
(``emu.call(lambda sim: sim.truth())``) goes the same way, and :meth:`Emulator.wait_until`
waits for a condition. Never advance the simulation from a call (``run_for``,
``run_until``): the runner owns the clock.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

from mavquad.launch import DEFAULT_LISTEN, DEFAULT_OUT
from mavquad.simulation import Runner, SimConfig, Simulation

DEFAULT_HOME = (47.397742, 8.545594, 488.0)
"""Latitude [deg], longitude [deg], altitude AMSL [m] of home (ArduPilot/PX4's default)."""

T = TypeVar("T")


def attach_mavlink(
    sim: Simulation,
    links: Sequence[str] = DEFAULT_OUT + DEFAULT_LISTEN,
    *,
    sysid: int = 1,
    home: tuple[float, float, float] = DEFAULT_HOME,
    mission_file: Path | None = None,
    tlog: Path | None = None,
    log: Callable[[str], None] | None = None,
) -> Any:
    """Build the MAVLink bridge for ``sim`` on ``links`` (the bridge's URL forms:
    ``udpout:HOST:PORT``, ``udpin:IP:PORT``, ``tcpin:IP:PORT``, ``serial:DEV:BAUD``) and
    attach it; returns the bridge. The mission store defaults to beside the parameter file,
    as in ``mavquad run``."""
    from mavquad.mavlink_bridge.bridge import Bridge

    params_file = sim.cfg.params_file
    if mission_file is None and params_file is not None:
        mission_file = Path(params_file).with_suffix(".mission.json")
    bridge = Bridge(sim.fc, sim.clock, list(links), sysid=sysid, home=home,
                    mission_file=mission_file, tlog=tlog, log=log)
    sim.attach_bridge(bridge)
    return bridge


class Emulator:
    """A :class:`Simulation` with MAVLink links, flown in a background thread.

    ``speedup``: 1.0 real time (the default), X for X times real time, None for lockstep
    (as fast as the machine goes). ``links`` and the keywords are those of
    :func:`attach_mavlink`; ``links=()`` runs with no MAVLink at all.
    """

    def __init__(
        self,
        config: SimConfig | None = None,
        *,
        speedup: float | None = 1.0,
        links: Sequence[str] = DEFAULT_OUT + DEFAULT_LISTEN,
        sysid: int = 1,
        home: tuple[float, float, float] = DEFAULT_HOME,
        mission_file: Path | None = None,
        tlog: Path | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.sim = Simulation(config)
        self.bridge: Any = None
        if links:
            self.bridge = attach_mavlink(self.sim, links, sysid=sysid, home=home,
                                         mission_file=mission_file, tlog=tlog, log=log)
        self.runner = Runner(self.sim, speedup)
        self._calls: queue.SimpleQueue[tuple[Callable[[Simulation], Any], Future]] = (
            queue.SimpleQueue())
        self.sim.hooks.append(_BetweenTicks(self._run_calls,
                                            lambda: not self._calls.empty()))
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    # ------------------------------------------------------------------ life cycle
    def start(self, duration_s: float | None = None) -> Emulator:
        """Start the flight loop in a background thread (for ``duration_s`` simulated
        seconds, or until :meth:`stop`); returns at once."""
        if self._thread is not None:
            raise RuntimeError("the emulator is already running")
        self._thread = threading.Thread(target=self._loop, args=(duration_s,),
                                        name="mavquad-flight-loop", daemon=True)
        self._thread.start()
        return self

    def _loop(self, duration_s: float | None) -> None:
        try:
            self.runner.run(duration_s)
        except BaseException as exc:  # reported by stop()/call(), never lost
            self._error = exc
        finally:
            self._fail_pending(RuntimeError("the emulator stopped"))

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for a run started with a duration to end; True if it has."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def stop(self) -> None:
        """Stop the flight loop, close the links; re-raises an error the loop died of."""
        self.runner.stop_requested = True
        if self._thread is not None:
            self._thread.join()
        if self.bridge is not None:
            self.bridge.close()
            self.bridge = None
        self.sim.close()  # the onboard log's last bytes
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ between ticks
    def call(self, fn: Callable[[Simulation], T], timeout_s: float = 10.0) -> T:
        """Run ``fn(sim)`` in the flight loop's thread at the top of the next tick and
        return what it returns (or raise what it raised). Without a running loop it runs
        at once in the caller's thread."""
        if not self.running:
            if self._error is not None:
                raise RuntimeError("the emulator's flight loop failed") from self._error
            return fn(self.sim)
        fut: Future = Future()
        self._calls.put((fn, fut))
        return fut.result(timeout_s)

    def wait_until(self, predicate: Callable[[Simulation], bool], timeout_s: float = 30.0,
                   poll_s: float = 0.02) -> bool:
        """Wait (wall-clock ``timeout_s``) until ``predicate(sim)`` holds, checking it
        between two ticks every ``poll_s``; True if it held."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.call(predicate):
                return True
            time.sleep(poll_s)
        return False

    def _run_calls(self, sim: Simulation) -> None:
        calls = self._calls
        if calls.empty():
            return
        while not calls.empty():
            fn, fut = calls.get_nowait()
            try:
                fut.set_result(fn(sim))
            except Exception as exc:  # handed to the caller
                fut.set_exception(exc)

    def _fail_pending(self, exc: BaseException) -> None:
        while not self._calls.empty():
            _fn, fut = self._calls.get_nowait()
            fut.set_exception(exc)


class _BetweenTicks:
    """A simulation hook that may run at the top of the vehicle core's calls in lockstep
    rather than every tick (``coastable``: ``mavquad.vehicle_core``), so an emulator in
    lockstep still coasts; ``Emulator.call`` is then served within ``POLL_TICKS`` ticks."""

    coastable = True

    def __init__(self, fn: Callable[[Simulation], None],
                 pending: Callable[[], bool]) -> None:
        self.fn = fn
        self.pending = pending
        """Whether a call waits (the core then ends its run of ticks at once)."""

    def __call__(self, sim: Simulation) -> None:
        self.fn(sim)
