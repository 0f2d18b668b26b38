"""Several vehicles in one run: ``mavquad run --count N``.

Vehicles
    System ids ``sysid, sysid+1, ..., sysid+N-1`` (``--sysid``, default 1). Vehicle ``i``
    (0-based) is an independent :class:`~mavquad.simulation.Simulation` with its own
    bridge; the vehicles do not see each other (no collisions, no wake). Vehicle ``i``
    flies with seed ``--seed + i`` (its own sensor noise and gusts); every other option
    (controller, gains, ``--param``, ``--takeoff``, rate, sensors) is the same for all.

Homes
    A grid around ``--home`` (:func:`grid_homes`): ``ceil(sqrt(N))`` vehicles a row,
    ``--spacing`` metres apart (default 10 m), rows to the north, columns to the east,
    vehicle 0 at ``--home``. Or one line per vehicle from ``--homes FILE``
    (:func:`read_homes`): ``LAT,LON,ALT`` (degrees, degrees, metres above mean sea
    level, as ``--home``), blank lines and ``#`` comments ignored.

Links and the port plan (:func:`port_plan`)
    The shared links (default: out 14550 and 14540, listen 14560; ``--out``/``--listen``
    /``--tcp``/``--serial`` replace them as for one vehicle) carry every vehicle, each
    with its own system id, so one QGroundControl or MAVProxy sees them all; a
    :class:`~mavquad.mavlink_bridge.router.Router` routes what arrives there by target system.
    Each vehicle also has two ports of its own on 127.0.0.1, ``PORT_STEP`` (10, as
    ArduPilot's SITL instances) apart from the next vehicle's, from ``--port-base``
    (default 14600, above the single-vehicle defaults)::

        vehicle i (0-based), B = --port-base:
          B + 10*i      udpout: the vehicle sends there (MAVSDK "udpin://0.0.0.0:PORT",
                        QGroundControl or MAVProxy for this vehicle alone)
          B + 10*i + 1  udpin: it listens there (a pymavlink "udpout:127.0.0.1:PORT")

    A plan is refused with one error if a port is beyond 65535, or lands on another
    vehicle's port, on a shared link's port, or on a single vehicle's default (14540,
    14550, 14560).

Files (:func:`vehicle_path`)
    ``--params``, ``--mission-file``, ``--tlog`` (and any per-vehicle file) name one
    file per vehicle: ``NAME.SYSID.SUFFIX`` beside the given ``NAME.SUFFIX``
    (``params.json`` → ``params.1.json``, ``params.2.json``; ``run.tlog`` →
    ``run.1.tlog``). With ``--count 1`` the names are used as given.

Workers (``--workers K``)
    1 (the default): every vehicle in this process, ticked in turn by one loop at the
    common rate. K > 1: the vehicles are split over K worker processes (vehicle i to
    worker i mod K); the main process owns the shared links and routes (the one place
    that routes), each worker ticks its vehicles at the common rate (paced runs: each
    worker keeps the wall-clock schedule itself; lockstep: every worker advances by the
    same few ticks when the main process says so, so all vehicles advance together;
    tools/swarm_workers.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PORT_BASE = 14600
"""Default first per-vehicle port (above the single-vehicle defaults)."""
PORT_STEP = 10
"""Ports between one vehicle's and the next's (ArduPilot's SITL instances step by 10)."""
OUT_OFFSET = 0
LISTEN_OFFSET = 1
SINGLE_VEHICLE_PORTS = (14540, 14550, 14560)
"""The default ports of a single vehicle; no vehicle of a swarm takes one of them."""
DEFAULT_SPACING_M = 10.0
EARTH_RADIUS_M = 6378137.0
"""ArduPilot's sphere (mavquad.mavlink_bridge.frames' scaling)."""


class SwarmError(ValueError):
    """A swarm that cannot be built as asked (a port plan, a homes file)."""


# --------------------------------------------------------------------------- files


def vehicle_path(base: Path | None, sysid: int, count: int) -> Path | None:
    """The file of vehicle ``sysid`` for a file option given as ``base`` (the one place
    where per-vehicle names are made): ``base`` itself for a single vehicle, else
    ``NAME.SYSID.SUFFIX`` beside it (a directory, no suffix: ``DIR/SYSID``)."""
    if base is None or count <= 1:
        return base
    base = Path(base)
    if base.suffix:
        return base.with_name(f"{base.stem}.{sysid}{base.suffix}")
    return base / str(sysid)


def free_port_base(count: int, step: int = PORT_STEP, tries: int = 500) -> int:
    """A ``--port-base`` whose whole plan (``count`` vehicles ``step`` apart, each with an
    out and a listen port) is free on 127.0.0.1 now (every port is bound once to check):
    for tests and the bench, which start swarms beside other programs. The plan lies
    below the system's ephemeral range (Linux: ``ip_local_port_range``, 32768-60999 by
    default) where it fits: a port there that is free now may be taken a moment later by
    any socket's automatic source port (the bench's 50- and 88-vehicle swarms failed with
    a listen port of their plan in use, twice, with plans in that range)."""
    import random
    import socket

    lo, hi = 20000, _ephemeral_low() - step * count
    if hi <= lo:
        lo, hi = 20000, 60000 - step * count
    rng = random.Random()
    for _ in range(tries):
        base = rng.randrange(lo, hi, step)
        socks: list[socket.socket] = []
        try:
            for i in range(count):
                for off in (0, 1):
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    socks.append(s)
                    s.bind(("127.0.0.1", base + step * i + off))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free range of ports for the vehicles' own ports")


def _ephemeral_low() -> int:
    """The lowest port the system hands out as an automatic source port (32768 where it
    cannot be read)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


# --------------------------------------------------------------------------- homes


def grid_homes(count: int, home: tuple[float, float, float], spacing_m: float
               ) -> list[tuple[float, float, float]]:
    """Homes on a grid (module docstring): ``ceil(sqrt(count))`` a row, ``spacing_m``
    apart [m], north by row and east by column from ``home`` (lat [deg], lon [deg], alt
    AMSL [m])."""
    cols = max(1, math.ceil(math.sqrt(count)))
    lat0, lon0, alt = home
    m_per_deg = EARTH_RADIUS_M * math.pi / 180.0
    out = []
    for i in range(count):
        north = (i // cols) * spacing_m
        east = (i % cols) * spacing_m
        lat = lat0 + north / m_per_deg
        lon = lon0 + east / (m_per_deg * max(1e-9, math.cos(math.radians(lat0))))
        out.append((lat, lon, alt))
    return out


def read_homes(path: Path, count: int) -> list[tuple[float, float, float]]:
    """The first ``count`` homes of a homes file (module docstring); SwarmError naming
    the line if one is malformed or there are fewer lines than vehicles."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise SwarmError(f"--homes {path}: {exc.strerror or exc}") from None
    homes: list[tuple[float, float, float]] = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            lat, lon, alt = (float(v) for v in line.split(","))
        except ValueError:
            raise SwarmError(f"--homes {path}: line {n}: expected LAT,LON,ALT, got "
                             f"{line!r}") from None
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -1000 <= alt <= 10000):
            raise SwarmError(f"--homes {path}: line {n}: out of range (latitude -90..90, "
                             f"longitude -180..180, altitude -1000..10000 m)")
        homes.append((lat, lon, alt))
    if len(homes) < count:
        raise SwarmError(f"--homes {path}: {len(homes)} homes for {count} vehicles")
    return homes[:count]


# --------------------------------------------------------------------------- ports


@dataclass(frozen=True, slots=True)
class VehiclePorts:
    sysid: int
    out_port: int
    """The vehicle sends here (udpout)."""
    listen_port: int
    """The vehicle listens here (udpin)."""

    def links(self, host: str = "127.0.0.1") -> list[str]:
        return [f"udpout:{host}:{self.out_port}", f"udpin:{host}:{self.listen_port}"]


def _url_port(url: str) -> int | None:
    scheme, _, rest = url.partition(":")
    if scheme not in ("udpout", "udpin", "udp", "tcpin"):
        return None
    port = rest.rpartition(":")[2]
    return int(port) if port.isdigit() else None


def port_plan(count: int, first_sysid: int = 1, port_base: int = PORT_BASE,
              port_step: int = PORT_STEP, shared_links: Sequence[str] = ()
              ) -> list[VehiclePorts]:
    """Every vehicle's own ports (module docstring); SwarmError with one message that
    names the first clash if the plan is not usable."""
    if not 1 <= count <= 255 or not 1 <= first_sysid <= 256 - count:
        raise SwarmError(f"--count {count} from --sysid {first_sysid}: system ids must "
                         "stay within 1..255")
    plan = [VehiclePorts(first_sysid + i, port_base + port_step * i + OUT_OFFSET,
                         port_base + port_step * i + LISTEN_OFFSET) for i in range(count)]
    taken: dict[int, str] = {}
    for p in SINGLE_VEHICLE_PORTS:
        taken[p] = "a single vehicle's default port"
    for url in shared_links:
        p = _url_port(url)
        if p:
            taken[p] = f"the shared link {url}"
    for v in plan:
        for what, p in (("out", v.out_port), ("listen", v.listen_port)):
            if not 1 <= p <= 65535:
                raise SwarmError(f"port plan: vehicle {v.sysid}'s {what} port {p} is "
                                 "outside 1..65535 (lower --port-base)")
            if p in taken:
                hint = ("a --port-step of at least 2" if taken[p].startswith("vehicle")
                        else "another --port-base")
                raise SwarmError(f"port plan: vehicle {v.sysid}'s {what} port {p} overlaps "
                                 f"{taken[p]} (choose {hint})")
            taken[p] = f"vehicle {v.sysid}'s {what} port"
    return plan


# --------------------------------------------------------------------------- building


@dataclass(slots=True)
class SwarmPlan:
    """What every vehicle of a run gets: system id, home, own ports, files."""

    sysids: list[int]
    homes: list[tuple[float, float, float]]
    ports: list[VehiclePorts]
    shared_links: list[str]

    @property
    def count(self) -> int:
        return len(self.sysids)


def make_plan(args: Any, shared_links: Sequence[str]) -> SwarmPlan:
    """The plan of a ``mavquad run --count N`` from its options (SwarmError if unusable)."""
    count = int(args.count)
    ports = port_plan(count, args.sysid, args.port_base, args.port_step, shared_links)
    if args.homes is not None:
        homes = read_homes(args.homes, count)
    else:
        homes = grid_homes(count, args.home, args.spacing)
    return SwarmPlan([p.sysid for p in ports], homes, ports, list(shared_links))


class SwarmVehicle:
    """One vehicle of a swarm: its simulation, its run report, its system id."""

    __slots__ = ("sysid", "sim", "report")

    def __init__(self, sysid: int, sim: Any, report: Any) -> None:
        self.sysid = sysid
        self.sim = sim
        self.report = report

    def summary(self) -> dict[str, Any]:
        sim = self.sim
        out = {"sysid": self.sysid, "mode": sim.fc.mode.name, "armed": sim.fc.armed,
               **self.report.summary()}
        if sim.bridge is not None:
            out["mavlink"] = sim.bridge.mavlink_summary()
        return out


def build_vehicle(args: Any, plan: SwarmPlan, i: int, shared: list[Any],
                  log: Callable[[str], None]) -> SwarmVehicle:
    """Vehicle ``i`` of ``plan``: its simulation with a bridge on ``shared`` (views of the
    shared links) and its own ports, per-vehicle files (:func:`vehicle_path`)."""
    from mavquad.launch import AutoTakeoff
    from mavquad.mavlink_bridge.bridge import Bridge
    from mavquad.mavlink_bridge.signing import Signing, default_state_file, read_key_file
    from mavquad.onboard_log import onboard_log_dir
    from mavquad.report import RunReport
    from mavquad.simulation import SimConfig, Simulation

    n = plan.count
    sysid = plan.sysids[i]

    def vlog(text: str) -> None:
        log(f"[{sysid}] {text}")

    params = vehicle_path(args.params, sysid, n)
    # onboard logs: DIR/SYSID of --log-dir, else logs/SYSID beside --params
    log_dir = vehicle_path(onboard_log_dir(getattr(args, "log_dir", None), args.params),
                           sysid, n)
    sim = Simulation(SimConfig(
        loop_rate_hz=args.rate, controller=args.controller, gains=args.gains,
        sensors=args.sensors, seed=args.seed + i, vehicle_file=args.vehicle,
        params_file=params, param_overrides=tuple(args.param), log_dir=log_dir,
    ))
    if sim.onboard_log is not None:
        sim.onboard_log.log = vlog
    for err in sim.params.load_errors:
        vlog(f"parameters: {err}")
    if not args.no_mavlink:
        mission = vehicle_path(args.mission_file, sysid, n)
        if mission is None and params is not None:
            mission = params.with_suffix(".mission.json")
        try:
            key = read_key_file(args.signing_key) if args.signing_key else None
        except ValueError as exc:
            raise SwarmError(f"--signing-key: {exc}") from None
        state = vehicle_path(default_state_file(args.params, args.signing_key), sysid, n)
        links: list[Any] = [*shared, *plan.ports[i].links()]
        bridge = Bridge(sim.fc, sim.clock, links, sysid=sysid, home=plan.homes[i],
                        mission_file=mission, tlog=vehicle_path(args.tlog, sysid, n),
                        log=vlog, seed=args.seed + i, signing=Signing(key, state, vlog),
                        stream_phase=i / n)  # (telemetry spread over the period)
        sim.attach_bridge(bridge)
    if args.takeoff is not None:
        sim.hooks.append(AutoTakeoff(args.takeoff, vlog))
    report = RunReport(sim, None if args.quiet else vlog)
    return SwarmVehicle(sysid, sim, report)


class _Overruns:
    """``sim.fc`` as the Runner sees it: a missed deadline is every vehicle's."""

    __slots__ = ("_fcs",)

    def __init__(self, fcs: list[Any]) -> None:
        self._fcs = fcs

    def note_overrun(self) -> None:
        for fc in self._fcs:
            fc.note_overrun()


class SwarmSim:
    """Several vehicles as one simulation for :class:`~mavquad.simulation.Runner`: one tick
    polls the router (the shared links), then ticks every vehicle in turn, all at the
    common rate, so all share one simulated clock."""

    bridge = None

    def __init__(self, vehicles: list[SwarmVehicle], router: Any = None,
                 pre_tick: Callable[[], None] | None = None,
                 post_tick: Callable[[], None] | None = None) -> None:
        if not vehicles:
            raise ValueError("a swarm needs at least one vehicle")
        self.vehicles = vehicles
        self.sims = [v.sim for v in vehicles]
        self.router = router
        first = self.sims[0]
        self.dt_s = first.dt_s
        self._first = first
        self.fc = _Overruns([s.fc for s in self.sims])
        self._ticks = tuple(s.tick for s in self.sims)
        self._pre = pre_tick
        self._post = post_tick
        if router is not None and pre_tick is None:
            self._pre = router.poll

    @property
    def t_s(self) -> float:
        return self._first.plant.t_s

    def set_store_wait(self, wait: bool) -> None:
        for s in self.sims:
            if s.bridge is not None:
                s.bridge.store_wait = wait

    def tick(self) -> None:
        pre = self._pre
        if pre is not None:
            pre()
        for t in self._ticks:
            t()
        post = self._post
        if post is not None:
            post()

    def close(self) -> None:
        for s in self.sims:
            if s.bridge is not None:
                s.bridge.close()
            s.close()  # the onboard log's last bytes


# --------------------------------------------------------------------------- running


def shared_link_urls(args: Any) -> list[str]:
    """The shared links of a run (those ``mavquad run`` gives a single vehicle)."""
    from mavquad.launch import DEFAULT_LISTEN, DEFAULT_OUT, link_url

    urls: dict[str, None] = {}
    for kind, given, default in (("out", args.out, DEFAULT_OUT),
                                 ("listen", args.listen, DEFAULT_LISTEN),
                                 ("serial", args.serial, []), ("tcp", args.tcp, [])):
        for u in given or default:
            urls.setdefault(link_url(kind, u), None)
    return list(urls)


def run_swarm(args: Any, log: Callable[[str], None]) -> dict[str, Any]:
    """``mavquad run --count N [--workers K]``: build, fly until the duration or a stop
    signal, return the run's summary (a JSON object)."""
    shared = [] if args.no_mavlink else shared_link_urls(args)
    plan = make_plan(args, shared)
    log(f"{plan.count} vehicles, system ids {plan.sysids[0]}..{plan.sysids[-1]}, "
        f"{args.workers} worker{'s' if args.workers > 1 else ''}")
    if not args.no_mavlink:
        first, last = plan.ports[0], plan.ports[-1]
        log(f"shared links: {', '.join(shared)}; own ports: vehicle {first.sysid} out "
            f"{first.out_port} listen {first.listen_port} ... vehicle {last.sysid} out "
            f"{last.out_port} listen {last.listen_port}")
    if args.workers > 1:
        from mavquad.swarm_workers import run_workers

        return run_workers(args, plan, log)
    return _run_in_process(args, plan, log)


def _stop_on_signals(stop: Callable[[], None]) -> None:
    import signal

    def handler(_sig: int, _frm: Any) -> None:
        stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def _run_in_process(args: Any, plan: SwarmPlan, log: Callable[[str], None]
                    ) -> dict[str, Any]:
    import time

    from mavquad.mavlink_bridge.router import Router
    from mavquad.simulation import Runner

    router = Router(plan.shared_links, log) if plan.shared_links else None
    vehicles: list[SwarmVehicle] = []
    swarm: SwarmSim | None = None
    try:
        for i in range(plan.count):
            views = router.views_for(plan.sysids[i]) if router is not None else []
            vehicles.append(build_vehicle(args, plan, i, views, log))
        swarm = SwarmSim(vehicles, router)
        runner = Runner(swarm, args.speedup)  # type: ignore[arg-type]
        swarm.set_store_wait(args.speedup is None)

        def stop() -> None:
            runner.stop_requested = True

        _stop_on_signals(stop)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        runner.run(args.duration)
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
    finally:
        if swarm is not None:
            swarm.close()
        else:
            for v in vehicles:
                if v.sim.bridge is not None:
                    v.sim.bridge.close()
                v.sim.close()
        if router is not None:
            router.close()
    for v in vehicles:
        v.report.finish()
    out: dict[str, Any] = {"sim_s": round(swarm.t_s, 3), "wall_s": round(wall, 3),
                           "cpu_s": round(cpu, 3), "count": plan.count, "workers": 1,
                           "vehicles": [v.summary() for v in vehicles]}
    if router is not None:
        out["router"] = router.summary()
    if args.speedup is not None:
        out["pacing"] = runner.pacing()
    return out
