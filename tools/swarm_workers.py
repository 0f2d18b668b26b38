"""``mavquad run --count N --workers K``: the vehicles split over K processes.

The main process owns the shared links and their :class:`~mavquad.mavlink_bridge.router.Router`
(the one place that routes by target system); worker ``w`` flies vehicles ``i`` with
``i % K == w`` (each with its own ports, opened in the worker). Between the two, one
:func:`multiprocessing.Pipe` per worker carries batches of records:

- main → worker: a packet for one vehicle (from the router), a bounce for one vehicle;
- worker → main: a packet one vehicle sends on a shared link (written to its socket by
  the main process, so every vehicle's packets leave from the same address).

Each side sends at most one batch per tick (a worker) or per poll of the shared links
(the main process). Pacing: in a paced run every worker runs its own
:class:`~mavquad.simulation.Runner` (absolute deadlines, so the workers stay together on
the wall clock) and the main process only forwards; in lockstep the main process says
"tick" to every worker (:data:`LOCKSTEP_CHUNK` ticks), with the packets routed since the
last exchange, and waits for every worker's answer (the packets it sent), so every
vehicle advances by the same ticks, together.

Workers are forked (the imports and parsed options are inherited, no start-up import);
they ignore SIGINT/SIGTERM, which the main process turns into a stop for all, and stop
by themselves when the main process goes away (their pipe ends).
"""

from __future__ import annotations

import json
import multiprocessing
import pickle
import select
import signal
import struct
import time
import traceback
from collections.abc import Callable
from typing import Any

from mavquad.mavlink_bridge.links import Addr
from mavquad.swarm import SwarmError, SwarmPlan, SwarmSim, SwarmVehicle, build_vehicle

REC = struct.Struct("<BBBHH")
"""One record: kind, shared link index, system id, address length, data length."""
DELIVER, BOUNCE, SEND, JOINED, LEFT = 1, 2, 3, 4, 5

LOCKSTEP_CHUNK = 8
"""Lockstep with workers: ticks each worker runs between two exchanges with the main
process (every vehicle still advances by the same ticks; what arrives on a shared link
reaches its vehicle at the next exchange, within 8 ticks = 20 ms of simulated time at
400 Hz, and what the vehicles send leaves at the exchange). One exchange per tick would
make the run's speed that of the pipes' round trips on a loaded machine."""

READY_TIMEOUT_S = 300.0
"""How long the main process waits for the workers to build their vehicles [s, wall]."""

_addr_bytes: dict[Any, bytes] = {}
_addr_of: dict[bytes, Any] = {}


def _enc(addr: Addr) -> bytes:
    b = _addr_bytes.get(addr)
    if b is None:
        b = pickle.dumps(addr)
        if len(_addr_bytes) > 4096:
            _addr_bytes.clear()
        _addr_bytes[addr] = b
    return b


def _dec(b: bytes) -> Addr:
    a = _addr_of.get(b)
    if a is None:
        a = pickle.loads(b)  # noqa: S301  (our own pipe, from our own process tree)
        if len(_addr_of) > 4096:
            _addr_of.clear()
        _addr_of[b] = a
    return a


def _put(buf: bytearray, kind: int, link: int, sysid: int, addr: Addr, data: bytes) -> None:
    a = _enc(addr)
    buf += REC.pack(kind, link, sysid, len(a), len(data))
    buf += a
    buf += data


def _records(batch: bytes | memoryview, start: int = 1):
    """(kind, link, sysid, addr, data) of every record of a batch after its type byte."""
    mv = memoryview(batch)
    i, n, size = start, len(mv), REC.size
    while i < n:
        kind, link, sysid, alen, dlen = REC.unpack_from(mv, i)
        i += size
        addr = _dec(bytes(mv[i:i + alen]))
        i += alen
        yield kind, link, sysid, addr, bytes(mv[i:i + dlen])
        i += dlen


# --------------------------------------------------------------------------- main side


class _WorkerSink:
    """What the router sees of one vehicle in a worker (deliver / _bounced)."""

    __slots__ = ("buf", "link", "sysid")

    def __init__(self, buf: bytearray, link: int, sysid: int) -> None:
        self.buf = buf
        self.link = link
        self.sysid = sysid

    def deliver(self, data: bytes, addr: Addr) -> None:
        _put(self.buf, DELIVER, self.link, self.sysid, addr, data)

    def _bounced(self, addr: Addr) -> None:
        _put(self.buf, BOUNCE, self.link, self.sysid, addr, b"")

    def peer_joined(self, addr: Addr) -> None:
        _put(self.buf, JOINED, self.link, self.sysid, addr, b"")

    def peer_left(self, addr: Addr) -> None:
        _put(self.buf, LEFT, self.link, self.sysid, addr, b"")


class _Worker:
    def __init__(self, proc: Any, conn: Any) -> None:
        self.proc = proc
        self.conn = conn
        self.out = bytearray()
        """Records for this worker since its last batch."""
        self.summary: dict[str, Any] | None = None
        self.error: str | None = None

    def take(self) -> bytes:
        data = bytes(self.out)
        self.out.clear()
        return data


def run_workers(args: Any, plan: SwarmPlan, log: Callable[[str], None]) -> dict[str, Any]:
    """Fly ``plan`` in ``args.workers`` processes (module docstring); the run's summary."""
    from mavquad.mavlink_bridge.router import Router

    k = min(int(args.workers), plan.count)
    router = Router(plan.shared_links, log) if plan.shared_links else None
    try:
        ctx = multiprocessing.get_context("fork")
    except ValueError:  # no fork on this platform
        ctx = multiprocessing.get_context()
    workers: list[_Worker] = []
    stop = {"requested": False}

    def on_signal(_sig: int, _frm: Any) -> None:
        stop["requested"] = True

    try:
        for w in range(k):
            indices = [i for i in range(plan.count) if i % k == w]
            parent, child = ctx.Pipe(duplex=True)
            # the worker closes the main process's ends it inherits (its own and those of
            # the workers before it), so that it sees its pipe end when the main one goes
            inherited = [wk.conn for wk in workers] + [parent]
            proc = ctx.Process(target=_worker_main, name=f"mavquad-worker-{w}",
                               args=(args, plan, indices, router, child, log, inherited),
                               daemon=True)
            proc.start()
            child.close()
            wk = _Worker(proc, parent)
            workers.append(wk)
            if router is not None:
                for j in range(len(router.shared)):
                    for i in indices:
                        router.attach(j, plan.sysids[i], _WorkerSink(wk.out, j, plan.sysids[i]))
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        _wait_ready(workers)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        for wk in workers:
            wk.conn.send_bytes(b"G")
        if args.speedup is None:
            sim_s = _lockstep(args, plan, router, workers, stop)
        else:
            _paced(router, workers, stop)
            sim_s = None
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        _collect(workers)
    finally:
        for wk in workers:
            wk.conn.close()  # a worker still waiting ends at once (its pipe ended)
        for wk in workers:
            wk.proc.join(timeout=30)
            if wk.proc.is_alive():  # it ignores SIGTERM (module docstring)
                wk.proc.kill()
                wk.proc.join(timeout=5)
        if router is not None:
            router.close()
    vehicles: list[dict[str, Any]] = []
    pacing = []
    for wk in workers:
        if wk.summary is None:
            raise RuntimeError(f"worker {wk.proc.name} ended without a summary (exit "
                               f"status {wk.proc.exitcode})")
        vehicles += wk.summary["vehicles"]
        if "pacing" in wk.summary:
            pacing.append(wk.summary["pacing"])
    vehicles.sort(key=lambda v: v["sysid"])
    if sim_s is None:
        sim_s = min(w.summary["sim_s"] for w in workers if w.summary is not None)
    cpu += sum(float(w.summary.get("cpu_s", 0.0)) for w in workers if w.summary)
    out: dict[str, Any] = {"sim_s": round(sim_s, 3), "wall_s": round(wall, 3),
                           "cpu_s": round(cpu, 3), "count": plan.count, "workers": k,
                           "vehicles": vehicles}
    if router is not None:
        out["router"] = router.summary()
    if pacing:
        out["pacing"] = _merge_pacing(pacing)
        out["pacing_per_worker"] = pacing
    return out


def _merge_pacing(per: list[dict[str, float]]) -> dict[str, float]:
    ticks = sum(p["ticks"] for p in per)
    missed = sum(p["missed_deadlines"] for p in per)
    return {"ticks": ticks, "missed_deadlines": missed,
            "missed_fraction": missed / max(1, ticks),
            "lateness_p99_us": max(p["lateness_p99_us"] for p in per),
            "lateness_max_us": max(p["lateness_max_us"] for p in per),
            "resyncs": sum(p["resyncs"] for p in per)}


def _fail(wk: _Worker, what: str) -> None:
    code = wk.proc.exitcode
    raise SwarmError(wk.error or f"worker {wk.proc.name} {what} (exit status {code})")


def _wait_ready(workers: list[_Worker]) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    for wk in workers:
        while True:
            if wk.conn.poll(0.2):
                try:
                    msg = wk.conn.recv_bytes()
                except EOFError:
                    _fail(wk, "ended while building its vehicles")
                if msg[:1] == b"R":
                    break
                if msg[:1] == b"E":
                    wk.error = msg[1:].decode(errors="replace")
                    _fail(wk, "failed")
            elif not wk.proc.is_alive():
                _fail(wk, "ended while building its vehicles")
            if time.monotonic() > deadline:
                raise SwarmError(f"worker {wk.proc.name} did not start in "
                                 f"{READY_TIMEOUT_S:g} s")


def _forward(router: Any, batch: bytes) -> None:
    """A worker's packets out through the shared sockets."""
    if router is None:
        return
    shared = router.shared
    for kind, j, _sysid, addr, data in _records(batch):
        if kind == SEND:
            shared[j].link.send_raw(data, addr)


def _lockstep(args: Any, plan: SwarmPlan, router: Any, workers: list[_Worker],
              stop: dict[str, bool]) -> float:
    dt = 1.0 / args.rate
    n = None if args.duration is None else int(round(args.duration / dt))
    k = 0
    while (n is None or k < n) and not stop["requested"]:
        if router is not None:
            router.poll()
        chunk = LOCKSTEP_CHUNK if n is None else min(LOCKSTEP_CHUNK, n - k)
        for wk in workers:
            wk.conn.send_bytes(b"T" + chunk.to_bytes(2, "little") + wk.take())
        for wk in workers:
            try:
                msg = wk.conn.recv_bytes()
            except EOFError:
                _fail(wk, "ended")
            if msg[:1] == b"D":
                _forward(router, msg)
        k += chunk
    for wk in workers:
        wk.conn.send_bytes(b"Q")
    return k * dt


def _paced(router: Any, workers: list[_Worker], stop: dict[str, bool]) -> None:
    ep = select.epoll()
    by_fd: dict[int, _Worker] = {}
    router_fd = -1
    if router is not None and router._ep is not None:
        router_fd = router._ep.fileno()
        ep.register(router_fd, select.EPOLLIN)
    for wk in workers:
        by_fd[wk.conn.fileno()] = wk
        ep.register(wk.conn.fileno(), select.EPOLLIN)
    told = False
    running = set(by_fd)
    try:
        while running:
            if stop["requested"] and not told:
                for wk in workers:
                    if wk.conn.fileno() in running:
                        wk.conn.send_bytes(b"Q")
                told = True
            for fd, _ev in ep.poll(0.2):
                if fd == router_fd:
                    router.poll()
                    for wk in workers:
                        if wk.out:
                            wk.conn.send_bytes(b"B" + wk.take())
                    continue
                wk = by_fd[fd]
                try:
                    msg = wk.conn.recv_bytes()
                except EOFError:
                    running.discard(fd)
                    ep.unregister(fd)
                    continue
                if msg[:1] == b"B":
                    _forward(router, msg)
                elif msg[:1] == b"S":
                    wk.summary = json.loads(msg[1:])
                    running.discard(fd)
                    ep.unregister(fd)
    finally:
        ep.close()


def _collect(workers: list[_Worker]) -> None:
    """Every worker's summary (after Q in lockstep; already read when paced)."""
    for wk in workers:
        while wk.summary is None:
            try:
                msg = wk.conn.recv_bytes()
            except EOFError:
                _fail(wk, "ended without a summary")
            if msg[:1] == b"S":
                wk.summary = json.loads(msg[1:])


# --------------------------------------------------------------------------- worker side


def _worker_main(args: Any, plan: SwarmPlan, indices: list[int], router: Any, conn: Any,
                 log: Callable[[str], None], inherited: list[Any]) -> None:
    """A worker process: build its vehicles, then fly them until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    for c in inherited:
        c.close()
    from mavquad.mavlink_bridge.router import RoutedLink

    out = bytearray()
    views: dict[tuple[int, int], RoutedLink] = {}
    vehicles: list[SwarmVehicle] = []
    try:
        for i in indices:
            sysid = plan.sysids[i]
            mine = []
            if router is not None:
                for j, sh in enumerate(router.shared):
                    def send(data: bytes, addr: Addr, j: int = j, sysid: int = sysid) -> None:
                        _put(out, SEND, j, sysid, addr, data)
                    view = RoutedLink(sh.link, send)
                    views[(j, sysid)] = view
                    mine.append(view)
            vehicles.append(build_vehicle(args, plan, i, mine, log))
    except Exception as exc:  # noqa: BLE001  (told to the main process, which reports it)
        from mavquad.launch import UsageError

        known = (SwarmError, UsageError, OSError, ValueError)
        text = str(exc) if isinstance(exc, known) else traceback.format_exc()
        conn.send_bytes(b"E" + text.encode())
        return

    def take_in(batch: bytes, start: int = 1) -> None:
        for kind, j, sysid, addr, data in _records(batch, start):
            view = views.get((j, sysid))
            if view is None:
                continue
            if kind == DELIVER:
                view.deliver(data, addr)
            elif kind == BOUNCE:
                view._bounced(addr)
            elif kind == JOINED:
                view.peer_joined(addr)
            elif kind == LEFT:
                view.peer_left(addr)

    try:
        conn.send_bytes(b"R")
        if conn.recv_bytes()[:1] != b"G":
            return
    except (EOFError, OSError):  # the main process gave up (another worker failed)
        for v in vehicles:
            if v.sim.bridge is not None:
                v.sim.bridge.close()
        return
    cpu0 = time.process_time()
    lockstep = args.speedup is None
    if lockstep:
        swarm = SwarmSim(vehicles)
        swarm.set_store_wait(True)
        try:
            while True:
                try:
                    msg = conn.recv_bytes()
                except EOFError:
                    break
                if msg[:1] != b"T":
                    break
                take_in(msg[3:], 0)
                for _ in range(int.from_bytes(msg[1:3], "little")):
                    swarm.tick()
                conn.send_bytes(b"D" + bytes(out))
                out.clear()
        finally:
            swarm.close()
        _finish(conn, swarm, vehicles, None, time.process_time() - cpu0)
        return
    from mavquad.simulation import Runner

    holder: dict[str, Any] = {}

    def pre() -> None:
        while conn.poll():
            try:
                msg = conn.recv_bytes()
            except EOFError:
                holder["runner"].stop_requested = True
                return
            if msg[:1] == b"B":
                take_in(msg)
            elif msg[:1] == b"Q":
                holder["runner"].stop_requested = True

    def post() -> None:
        if out:
            conn.send_bytes(b"B" + bytes(out))
            out.clear()

    swarm = SwarmSim(vehicles, pre_tick=pre, post_tick=post)
    runner = Runner(swarm, args.speedup)  # type: ignore[arg-type]
    holder["runner"] = runner
    swarm.set_store_wait(False)
    try:
        runner.run(args.duration)
    finally:
        swarm.close()
    _finish(conn, swarm, vehicles, runner, time.process_time() - cpu0)


def _finish(conn: Any, swarm: SwarmSim, vehicles: list[SwarmVehicle], runner: Any,
            cpu_s: float) -> None:
    for v in vehicles:
        v.report.finish()
    summary: dict[str, Any] = {"sim_s": swarm.t_s, "cpu_s": cpu_s,
                               "vehicles": [v.summary() for v in vehicles]}
    if runner is not None:
        summary["pacing"] = runner.pacing()
    try:
        conn.send_bytes(b"S" + json.dumps(summary).encode())
    except OSError:
        pass
