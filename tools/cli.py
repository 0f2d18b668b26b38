"""``mavquad``: the command line.

    mavquad run    fly the emulator (a MAVLink vehicle; see --help)
    mavquad step   the step scenarios and their metrics, beside the thesis's Table 4.3
    mavquad bench  speed, per-stage cost and real-time pacing, as JSON
    mavquad plot   draw a flight from a tlog

A mistake in an option or an input file is answered with one line on stderr,
"mavquad: error: WHAT: what is wrong", and exit status 2 (as argparse's own errors);
a file that cannot be written gives exit status 1; Ctrl-C stops any command cleanly.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import os
import re
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from mavquad.flightcore.controllers.base import PluginError
from mavquad.flightcore.params import ParamFileError, ParamValueError
from mavquad.flightcore.storage import StoredFileError
from mavquad.launch import DEFAULT_LISTEN, DEFAULT_OUT, AutoTakeoff, UsageError, link_url
from mavquad.mavlink_bridge.links import LinkError, check_link_url
from mavquad.sim_plant.vehicle import SENSOR_MODELS, VehicleFileError

SENSORS_HELP = ("perfect: true state; noisy: IMU/baro/mag/GPS models + estimator; "
                "feedback-noise: true state + the estimator's measured errors")



RATE_RANGE_HZ = (10.0, 10000.0)
"""Flight-loop rates accepted by ``--rate``: the controllers and the estimator are tuned
at 400 Hz and stay stable across this range (checked down to 10 Hz)."""

TAKEOFF_MAX_M = 1000.0
"""``--takeoff`` ceiling: the same range NAV_TAKEOFF accepts over MAVLink."""


class OutputError(Exception):
    """An output file that could not be written; :func:`main` prints it and exits 1."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``mavquad: error: --rate: ...`` (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        message = re.sub(r"^argument ([^:]+): ", r"\1: ", message)
        if "arguments are required: {run" in message:
            message = "a command is required: run, step, bench or plot (see mavquad --help)"
        self.exit(2, f"mavquad: error: {message}\n")


class _HelpFormatter(argparse.RawDescriptionHelpFormatter,
                     argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the description's layout and appends "(default: X)" to every option that
    has a default worth showing (not None, not a flag's False, not one the help states)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if default is None or default is False or default == argparse.SUPPRESS \
                or "default" in text:
            return text
        return super()._get_help_string(action) or ""


def _number(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return v


def _positive(unit: str) -> Callable[[str], float]:
    """An argparse type: a finite number > 0 of ``unit``."""
    def parse(text: str) -> float:
        v = _number(text, f"a positive number of {unit}")
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be a positive number of {unit}, got {text}")
        return v
    return parse


def _non_negative(unit: str) -> Callable[[str], float]:
    """An argparse type: a finite number >= 0 of ``unit``."""
    def parse(text: str) -> float:
        v = _number(text, f"a number of {unit}, 0 or more")
        if v < 0:
            raise argparse.ArgumentTypeError(f"must be a number of {unit}, 0 or more, "
                                             f"got {text}")
        return v
    return parse


def _rate(text: str) -> float:
    v = _positive("Hz")(text)
    lo, hi = RATE_RANGE_HZ
    if not lo <= v <= hi:
        raise argparse.ArgumentTypeError(f"must be between {lo:g} and {hi:g} Hz, got {text}")
    return v


def _duration(text: str) -> float:
    what = "a positive number of seconds (leave --duration out to run until Ctrl-C)"
    v = _number(text, what)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
    return v


def _takeoff(text: str) -> float:
    what = f"a height above home in metres, above 0 and at most {TAKEOFF_MAX_M:g}"
    v = _number(text, what)
    if not 0.0 < v <= TAKEOFF_MAX_M:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
    return v


ONE_PROCESS_MAX = 30
"""``--workers auto`` flies up to this many vehicles in one process, more on one process per
core: measured with ``mavquad bench``'s swarm figures on the 2-core machine, one process
held 35 vehicles in real time at 400 Hz (≤ 0.5 % missed deadlines) and two held 65."""


def _workers(text: str) -> int | str:
    """An argparse type: ``auto`` or a number of processes 1..64."""
    return "auto" if text == "auto" else _int_in(1, 64, "a number of processes or auto")(text)


def resolve_workers(workers: int | str, count: int) -> int:
    """The number of processes for ``--workers`` (``auto``: :data:`ONE_PROCESS_MAX`)."""
    if workers != "auto":
        return int(workers)
    if count <= ONE_PROCESS_MAX:
        return 1
    return max(1, min(os.cpu_count() or 1, 64, count))


def _int_in(lo: int, hi: int | None, what: str) -> Callable[[str], int]:
    """An argparse type: a whole number in [lo, hi] (hi None: no upper bound)."""
    span = f"{lo}..{hi}" if hi is not None else f"{lo} or more"

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, a whole number {span}, "
                                             f"got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {what}, a whole number {span}, "
                                             f"got {text}")
        return v
    return parse


def _sizes(text: str) -> tuple[int, ...]:
    """``--swarm-sizes``: vehicle counts, comma-separated (or 'none')."""
    if text.strip().lower() in ("none", "0", ""):
        return ()
    parse = _int_in(1, 255, "a number of vehicles")
    return tuple(parse(t.strip()) for t in text.split(","))


def _batch_sizes(text: str) -> tuple[int, ...]:
    """``--batch-sizes``: fleet sizes of the batch engine, comma-separated (or 'none')."""
    if text.strip().lower() in ("none", "0", ""):
        return ()
    parse = _int_in(1, 1_000_000, "a number of vehicles")
    return tuple(parse(t.strip()) for t in text.split(","))


def _speedup(text: str) -> float | None:
    if text in ("max", "lockstep"):
        return None
    what = "a positive factor (1 = real time) or 'max'"
    v = _number(text, what)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"speed-up must be {what}, got {text}")
    return v


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be LAT,LON,ALT (degrees, degrees, metres "
                                         f"above mean sea level), got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"latitude/longitude out of range (-90..90, "
                                         f"-180..180), got {text!r}")
    if not -1000.0 <= alt <= 10000.0:
        raise argparse.ArgumentTypeError(f"altitude must be -1000..10000 m, got {text!r}")
    return lat, lon, alt


def _param_assignment(text: str) -> tuple[str, float]:
    """``--param NAME=VALUE``, checked against the parameter declarations."""
    from mavquad.flightcore.params import ParamStore
    from mavquad.flightcore.renames import RENAMED
    from mavquad.simulation import simulation_param_defs

    name, sep, value_s = text.partition("=")
    name = name.strip().upper()
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"must be NAME=VALUE, got {text!r}")
    store = ParamStore(simulation_param_defs())
    if name not in store:
        close = difflib.get_close_matches(name, store.names(), n=1)
        hint = f" (did you mean {close[0]}?)" if close else " (see docs/parameters.md)"
        renamed = RENAMED.get(name)
        if renamed is not None:  # an earlier release's name (flightcore/renames.py)
            hint = (f" (ArduCopter 4.7's name is {renamed.new}, in {renamed.new_unit}"
                    ")")
        raise argparse.ArgumentTypeError(f"{text}: unknown parameter {name}{hint}")
    try:
        value = float(value_s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text}: value must be a number") from None
    reason = store.validate(name, value)
    if reason:
        raise argparse.ArgumentTypeError(f"{text}: {reason.removeprefix(name + ': ')}")
    return name, value


def _link(kind: str) -> Callable[[str], str]:
    """An argparse type: a link option, normalised to the bridge's URL and its form
    checked (:func:`mavquad.mavlink_bridge.links.check_link_url`)."""
    def parse(text: str) -> str:
        url = link_url(kind, text)
        why = check_link_url(url)
        if why:
            raise argparse.ArgumentTypeError(f"{text}: {why}")
        return url
    return parse


def _check_parent(p: Path) -> None:
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise argparse.ArgumentTypeError(f"{p}: {parent} is not a directory")
            return


def _out_file(text: str) -> Path:
    """An argparse type: a file to write (not a directory; missing folders are made)."""
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{p}: is a directory, expected a file name")
    _check_parent(p)
    return p


def _out_dir(text: str) -> Path:
    """An argparse type: a directory to write into (made if missing)."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{p}: is a file, expected a directory")
    _check_parent(p)
    return p


def _in_file(text: str) -> Path:
    """An argparse type: a file that must exist."""
    p = Path(text)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{p}: no such file")
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{p}: is a directory, expected a file")
    return p


def version() -> str:
    """The installed package's version, else the one in pyproject.toml beside the code."""
    from importlib import metadata

    try:
        return metadata.version("mavquad")
    except metadata.PackageNotFoundError:
        pass
    import tomllib

    try:
        data = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml")
                            .read_text())
        return str(data["project"]["version"])
    except (OSError, ValueError, KeyError):
        return "unknown"


RUN_DESCRIPTION = """\
Fly the emulator: a MAVLink vehicle for ground stations and scripts.

Without --duration it runs until Ctrl-C (or SIGTERM), then prints a JSON summary.

--controller, --gains and --param are per-run overrides: they set parameters for this run
only and are not written to the --params file, which keeps what a ground station stored
(a parameter a ground station sets during the run is stored and saved as usual).
"""


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="mavquad", description=__doc__, formatter_class=_HelpFormatter)
    ap.add_argument("--version", action="version", version=f"mavquad {version()}")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="{run,step,bench,sweep,plot}")

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--controller", choices=controller_choices(),
                       help="controller for this run, a per-run override (default: "
                            "CTRL_TYPE from --params, else pid)")
        add_plugin_option(p)
        p.add_argument("--gains", choices=["tuned", "thesis"],
                       help="gain preset for this run, a per-run override (default: the "
                            "gains in --params, else tuned)")
        p.add_argument("--param", action="append", type=_param_assignment, default=[],
                       metavar="NAME=VALUE",
                       help="set a parameter for this run, a per-run override; repeatable; "
                            "applied after --gains (default: none)")
        p.add_argument("--seed", type=_int_in(0, None, "a seed"), default=0,
                       help="seed of the sensor noise and disturbances")
        p.add_argument("--sensors", default="noisy", choices=SENSOR_MODELS,
                       help=SENSORS_HELP)
        p.add_argument("--rate", type=_rate, default=400.0, metavar="HZ",
                       help=f"flight-loop rate [Hz], {RATE_RANGE_HZ[0]:g}..{RATE_RANGE_HZ[1]:g}")
        p.add_argument("--vehicle", type=Path, metavar="FILE",
                       help="vehicle TOML overriding any of the default vehicle's keys "
                            "(default: the thesis quadcopter)")

    r = sub.add_parser("run", help="run the emulator", description=RUN_DESCRIPTION,
                       formatter_class=_HelpFormatter)
    common(r)
    r.add_argument("--duration", type=_duration, metavar="SECONDS",
                   help="simulated seconds to run (default: until Ctrl-C)")
    r.add_argument("--speedup", type=_speedup, default=1.0, metavar="X|max",
                   help="1 = real time, X = X times real time, max = lockstep")
    r.add_argument("--takeoff", type=_takeoff, metavar="ALT",
                   help=f"arm, take off to ALT metres above home (0 < ALT <= "
                        f"{TAKEOFF_MAX_M:g}) and hold, no ground station needed "
                        "(default: stay on the ground)")
    r.add_argument("--out", action="append", type=_link("out"), metavar="udp:HOST:PORT",
                   help="send to a ground station (repeatable; default: 127.0.0.1:14550 and "
                        "127.0.0.1:14540; any --out replaces both)")
    r.add_argument("--listen", action="append", type=_link("listen"), metavar="udp:IP:PORT",
                   help="a port scripts connect to with udpout: (repeatable; default: "
                        "127.0.0.1:14560; any --listen replaces it)")
    r.add_argument("--serial", action="append", type=_link("serial"),
                   metavar="DEVICE[:BAUD]",
                   help="a serial port, e.g. a telemetry radio (repeatable; baud default: "
                        "57600; default: none)")
    r.add_argument("--tcp", action="append", type=_link("tcp"), metavar="HOST:PORT",
                   help="listen for TCP clients (repeatable; default: none)")
    r.add_argument("--no-mavlink", action="store_true",
                   help="no links at all (cannot be combined with link options)")
    r.add_argument("--sysid", type=_int_in(1, 255, "a MAVLink system id"), default=1,
                   metavar="ID",
                   help="MAVLink system id of the vehicle, 1..255")
    r.add_argument("--home", type=_home, default=(47.397742, 8.545594, 488.0),
                   metavar="LAT,LON,ALT",
                   help="home position [deg, deg, m AMSL] (default: 47.397742,8.545594,488)")
    r.add_argument("--params", type=_out_file, metavar="FILE",
                   help="parameter file (JSON): loaded, and saved when a ground station "
                        "changes a parameter (default: none, defaults not saved)")
    r.add_argument("--mission-file", type=_out_file, metavar="FILE",
                   help="mission store (default: beside --params as NAME.mission.json, "
                        "else none)")
    r.add_argument("--log-dir", type=_out_dir, metavar="DIR",
                   help="onboard DataFlash logs, NNNNNNNN.BIN + LASTLOG.TXT (default: a "
                        "logs directory beside --params; neither: no onboard log)")
    r.add_argument("--tlog", type=_out_file, metavar="FILE",
                   help="record all MAVLink traffic to this tlog (default: none)")
    r.add_argument("--signing-key", type=_in_file, metavar="FILE",
                   help="MAVLink 2 signing: FILE holds the key as 64 hex characters or a "
                        "passphrase (as MAVProxy's 'signing setup') (default: no signing)")
    r.add_argument("--quiet", action="store_true",
                   help="no progress lines on stderr (errors are still printed)")
    add_swarm_options(r)

    s = sub.add_parser("step", help="step scenarios and metrics",
                       formatter_class=_HelpFormatter)
    s.add_argument("--controller", action="append",
                   choices=controller_choices(),
                   help="controller to run (repeatable; default: all)")
    add_plugin_option(s)
    s.add_argument("--gains", action="append", choices=["tuned", "thesis"],
                   help="gain preset to run (repeatable; default: both)")
    s.add_argument("--scenario", action="append",
                   help="scenario to run (repeatable; default: all, see --list)")
    s.add_argument("--sensors", default="perfect", choices=SENSOR_MODELS, help=SENSORS_HELP)
    s.add_argument("--seed", type=_int_in(0, None, "a seed"), default=0,
                   help="seed of the sensor noise")
    s.add_argument("--json", type=_out_file, metavar="FILE",
                   help="write the metrics as JSON (default: none)")
    s.add_argument("--series", action="store_true",
                   help="with --json: add each run's time series (at most 100 Hz)")
    s.add_argument("--plot", type=_out_dir, metavar="DIR",
                   help="write PNG figures into DIR (default: none)")
    s.add_argument("--list", action="store_true", help="list the scenarios and exit")

    b = sub.add_parser("bench", help="speed and pacing figures (JSON)",
                       formatter_class=_HelpFormatter)
    b.add_argument("--lockstep-seconds", type=_positive("seconds"), default=60.0,
                   metavar="SECONDS",
                   help="simulated seconds flown in lockstep for the speed figure")
    b.add_argument("--pacing-seconds", type=_positive("seconds"), default=20.0,
                   metavar="SECONDS",
                   help="wall seconds flown in real time for the pacing figures")
    b.add_argument("--memory-seconds", type=_non_negative("seconds"), default=0.0,
                   metavar="SECONDS",
                   help="also fly this long in lockstep and compare memory, e.g. 3600 "
                        "(0 = skip)")
    b.add_argument("--flood-seconds", type=_non_negative("seconds"), default=30.0,
                   metavar="SECONDS",
                   help="MAVLink figures and a packet flood this long (0 = skip)")
    b.add_argument("--flood-rate", type=_positive("packets per second"), default=20000.0,
                   metavar="PER_S",
                   help="flood packets/s")
    b.add_argument("--swarm-sizes", type=_sizes, default=(1, 10, 50), metavar="N,N,...",
                   help="swarm figures: lockstep throughput for these vehicle counts, "
                        "'none' to skip (default: 1,10,50)")
    b.add_argument("--swarm-workers", type=_int_in(1, 64, "a number of processes"),
                   default=2, metavar="K",
                   help="swarm figures: also with K worker processes")
    b.add_argument("--swarm-lockstep-seconds", type=_positive("seconds"), default=4.0,
                   metavar="SECONDS", help="simulated seconds of each lockstep swarm run")
    b.add_argument("--swarm-max", type=_int_in(1, 255, "a number of vehicles"), default=100,
                   metavar="N", help="swarm figures: the real-time search stops at N vehicles")
    b.add_argument("--swarm-seconds", type=_positive("seconds"), default=10.0,
                   metavar="SECONDS",
                   help="wall seconds of each real-time trial of the largest swarm")
    b.add_argument("--batch-sizes", type=_batch_sizes, default=(1, 100, 1000, 10000),
                   metavar="N,N,...",
                   help="batch engine figures: vehicle-steps/s for these fleet sizes, "
                        "'none' to skip (default: 1,100,1000,10000)")
    b.add_argument("--out", type=_out_file, metavar="FILE",
                   help="also write the JSON here (default: stdout only)")

    w = sub.add_parser("sweep", help="many flights on Dask: Monte Carlo and gain sweeps",
                       description="Fly controllers x gain sets x scenarios over a "
                                   "population of perturbed vehicles (the spec file's format: "
                                   "tools/sweep.py); results to DIR as Parquet, with a "
                                   "summary (JSON, CSV) and figures.",
                       formatter_class=_HelpFormatter)
    w.add_argument("spec", type=Path, metavar="SPEC.toml", help="the sweep spec (TOML)")
    w.add_argument("--out", type=_out_dir, required=True, metavar="DIR",
                   help="output folder (results.parquet, summary.json/.csv, spec, figures)")
    w.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing Dask scheduler (default: a local cluster)")
    w.add_argument("--workers", type=_int_in(0, 1024, "a number of workers"), metavar="K",
                   help="local cluster: worker processes (default: one per core; 0: no "
                        "Dask, in this process)")
    w.add_argument("--chunk-size", type=_int_in(1, None, "a chunk size"), metavar="C",
                   help="vehicles per task (default: the spec's chunk_size, else 16)")
    w.add_argument("--plot", action="store_true",
                   help="also draw the figures (histograms, CDFs, heat maps, worst/median)")

    p = sub.add_parser("plot", help="draw a flight from a tlog",
                       formatter_class=_HelpFormatter)
    p.add_argument("tlog", type=_in_file, help="the tlog to draw")
    p.add_argument("--out", type=_out_file, metavar="FILE",
                   help="image path, PNG (or any matplotlib format by its suffix) "
                        "(default: the tlog's name with .png)")
    return ap


SWARM_OPTIONS = ("spacing", "homes", "port_base", "port_step")


def add_swarm_options(r: argparse.ArgumentParser) -> None:
    """``mavquad run``'s options for several vehicles (tools/swarm.py)."""
    from mavquad.swarm import DEFAULT_SPACING_M, PORT_BASE, PORT_STEP

    g = r.add_argument_group("several vehicles (see the README's port plan)")
    g.add_argument("--count", type=_int_in(1, 255, "a number of vehicles"), default=1,
                   metavar="N",
                   help="fly N vehicles, system ids --sysid .. --sysid+N-1, all on the shared "
                        "links and each on its own ports")
    g.add_argument("--workers", type=_workers, default="auto", metavar="K|auto",
                   help="split the vehicles over K processes (1: all in this one; auto: "
                        f"one up to {ONE_PROCESS_MAX} vehicles, else one per core)")
    g.add_argument("--spacing", type=_positive("metres"), metavar="M",
                   help=f"homes on a grid M metres apart, from --home (default: "
                        f"{DEFAULT_SPACING_M:g})")
    g.add_argument("--homes", type=_in_file, metavar="FILE",
                   help="homes from a file, one LAT,LON,ALT line per vehicle (default: a grid)")
    g.add_argument("--port-base", type=_int_in(1, 65535, "a port"), metavar="PORT",
                   help=f"first vehicle's own ports: out PORT, listen PORT+1; the next "
                        f"vehicle's PORT+STEP (default: {PORT_BASE})")
    g.add_argument("--port-step", type=_int_in(1, 1000, "a port step"), metavar="STEP",
                   help=f"ports from one vehicle's to the next's (default: {PORT_STEP})")


def cmd_run_swarm(args: argparse.Namespace, log: Callable[[str], None]) -> int:
    """``mavquad run --count N``: tools/swarm.py."""
    from mavquad.swarm import DEFAULT_SPACING_M, PORT_BASE, PORT_STEP, SwarmError, run_swarm

    if args.count == 1:
        raise UsageError(f"--workers {args.workers}: needs --count of at least 2")
    if args.homes is not None and args.spacing is not None:
        raise UsageError("--homes: cannot be combined with --spacing")
    args.spacing = DEFAULT_SPACING_M if args.spacing is None else args.spacing
    args.port_base = PORT_BASE if args.port_base is None else args.port_base
    args.port_step = PORT_STEP if args.port_step is None else args.port_step
    try:
        summary = run_swarm(args, log)
    except SwarmError as exc:
        raise UsageError(str(exc)) from None
    print(json.dumps(summary))
    return 0


PLUGIN_COMMANDS = ("run", "step")


def add_plugin_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plugin", action="append", metavar="MODULE_OR_FILE",
                   help="load a controller of your own (a module name or a .py file; "
                        "repeatable); installed 'mavquad.controllers' entry points load "
                        "by themselves")


def controller_choices() -> list[str]:
    """The registered controllers (built-ins and loaded plug-ins), in CTRL_TYPE order."""
    from mavquad.flightcore.controllers.base import REGISTRY

    return [c.name for c in sorted(REGISTRY.values(), key=lambda c: c.number)]


def load_plugins(argv: list[str]) -> None:
    """Before the real parser is built (its --controller choices come from the registry):
    installed entry points (a failing one is a warning), then every ``--plugin`` of
    ``argv`` (a failing one raises PluginError)."""
    from mavquad.flightcore.controllers.plugins import load_entry_points, load_plugin

    for problem in load_entry_points():
        print(f"mavquad: warning: {problem}; skipped", file=sys.stderr)
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--plugin", action="append", default=[])
    for spec in pre.parse_known_args(argv)[0].plugin:
        load_plugin(spec)


def cmd_run(args: argparse.Namespace) -> int:
    from mavquad.simulation import Runner, SimConfig, Simulation

    def log(text: str) -> None:
        if not args.quiet:
            print(f"mavquad: {text}", file=sys.stderr, flush=True)

    if args.no_mavlink:
        given = [f"--{o.replace('_', '-')}" for o in ("out", "listen", "serial", "tcp", "tlog",
                                                       "mission_file", "signing_key")
                 if getattr(args, o) is not None]
        if given:
            raise UsageError(f"--no-mavlink: cannot be combined with {', '.join(given)}")
    explicit_workers = args.workers != "auto"
    args.workers = resolve_workers(args.workers, args.count)
    if args.count > 1 or (explicit_workers and args.workers > 1):
        return cmd_run_swarm(args, log)
    given = [f"--{o.replace('_', '-')}" for o in SWARM_OPTIONS if getattr(args, o) is not None]
    if given:
        raise UsageError(f"{given[0]}: needs --count of at least 2")
    sim = Simulation(SimConfig(
        loop_rate_hz=args.rate, controller=args.controller, gains=args.gains,
        sensors=args.sensors, seed=args.seed, vehicle_file=args.vehicle,
        params_file=args.params, param_overrides=tuple(args.param),
        log_dir=args.log_dir,
    ))
    for err in sim.params.load_errors:
        log(f"parameters: {err}")
    if sim.onboard_log is not None:
        sim.onboard_log.log = log  # "onboard log logs/00000001.BIN", write errors
    overrides = [n for n, given in (("CTRL_PRESET", args.gains), ("CTRL_TYPE", args.controller))
                 if given is not None] + [n for n, _ in args.param]
    if overrides:
        where = f"not saved to {args.params}" if args.params else "for this run"
        log(f"per-run overrides ({where}): {', '.join(dict.fromkeys(overrides))}")
    if not args.no_mavlink:
        from mavquad.mavlink_bridge.bridge import Bridge

        option_of: dict[str, str] = {}
        for option, given, default in (("--out", args.out, DEFAULT_OUT),
                                       ("--listen", args.listen, DEFAULT_LISTEN),
                                       ("--serial", args.serial, []),
                                       ("--tcp", args.tcp, [])):
            kind = option.removeprefix("--")
            for u in given or default:
                option_of.setdefault(link_url(kind, u), option)
        links = list(option_of)
        mission_file = args.mission_file
        if mission_file is None and args.params is not None:
            mission_file = args.params.with_suffix(".mission.json")
        from mavquad.mavlink_bridge.signing import Signing, default_state_file, read_key_file

        try:
            key = read_key_file(args.signing_key) if args.signing_key else None
        except ValueError as exc:
            raise UsageError(f"--signing-key: {exc}") from None
        signing = Signing(key, default_state_file(args.params, args.signing_key), log)
        try:
            bridge = Bridge(sim.fc, sim.clock, links, sysid=args.sysid, home=args.home,
                            mission_file=mission_file, tlog=args.tlog, log=log,
                            seed=args.seed, signing=signing)
        except LinkError as exc:  # name the option the link came from
            raise LinkError(f"{option_of.get(exc.url, 'link')}: {exc.url}", exc.reason) from None
        sim.attach_bridge(bridge)
        log("links: " + ", ".join(links))
    if args.takeoff is not None:
        sim.hooks.append(AutoTakeoff(args.takeoff, log))
    from mavquad.report import RunReport

    report = RunReport(sim, None if args.quiet else log)
    runner = Runner(sim, args.speedup)

    def stop(_sig, _frm) -> None:
        runner.stop_requested = True

    from mavquad.testpoint import pause_point

    pause_point("run-start")  # (a Ctrl-C here is the interpreter's: "interrupted")
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    gains = args.gains or ('stored' if args.params else 'tuned')
    log(f"controller {sim.fc.controller.name} ({gains} gains), "
        f"{args.sensors} sensors, "
        f"{args.rate:g} Hz, speed-up {args.speedup or 'max'}")
    bar = None
    if args.speedup is None and args.duration is not None:  # a long lockstep run: a bar
        from mavquad.progress import progress_bar

        bar = progress_bar(args.duration, "simulated", "s", quiet=args.quiet)
        if not bar.disable:
            runner.on_progress = lambda done: bar.update(done - bar.n)
    wall0 = time.perf_counter()
    try:
        runner.run(args.duration)
    finally:
        if bar is not None:
            bar.close()
        if sim.bridge is not None:
            sim.bridge.close()
        sim.close()
    wall = time.perf_counter() - wall0
    report.finish()
    fc = sim.fc
    summary = {
        "sim_s": round(sim.t_s, 3), "wall_s": round(wall, 3),
        "mode": fc.mode.name, "armed": fc.armed,
        **report.summary(),
    }
    if sim.bridge is not None:
        summary["mavlink"] = sim.bridge.mavlink_summary()
    if args.speedup is not None:
        summary["pacing"] = runner.pacing()
    print(json.dumps(summary))
    return 0


def _dispatch(args: argparse.Namespace) -> int:
    if args.cmd == "run":
        return cmd_run(args)
    if args.cmd == "step":
        from mavquad.step import SCENARIOS
        from mavquad.step import main as step_main

        for name in args.scenario or []:
            if name not in SCENARIOS:
                close = difflib.get_close_matches(name, list(SCENARIOS), n=1)
                hint = f"did you mean {close[0]}? " if close else ""
                raise UsageError(f"--scenario {name}: unknown scenario ({hint}known: "
                                 f"{', '.join(SCENARIOS)})")
        return step_main(args)
    if args.cmd == "bench":
        from mavquad.bench import main as bench_main

        return bench_main(args)
    if args.cmd == "sweep":
        from mavquad.sweep import main as sweep_main

        return sweep_main(args)
    if args.cmd == "plot":
        from mavquad.plot import main as plot_main

        return plot_main(args)
    return 2


def _user_paths(args: argparse.Namespace) -> list[Path]:
    return [v for v in vars(args).values() if isinstance(v, Path)]


def _is_user_file(filename: Any, paths: list[Path]) -> bool:
    """Whether an OSError's file is one the user named (or lies inside one of them)."""
    if filename is None:
        return False
    f = Path(str(filename)).absolute()
    for p in paths:
        p = p.absolute()
        if f == p or p in f.parents or f in p.parents:
            return True  # the file, one inside it, or a folder made for it
        if f.parent == p.parent and f.name.startswith(f".{p.name}."):
            return True  # write_atomic's temporary file beside it
    return False


def main(argv: list[str] | None = None) -> int:
    """Parse, run the command, and answer every user mistake with one line on stderr:
    exit 2 for a bad option or input file, 1 for an output that cannot be written, 130
    for Ctrl-C before or outside ``run``'s own handling. Any other exception is a bug and
    keeps its traceback."""
    args = None
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        if argv and argv[0] in PLUGIN_COMMANDS:
            load_plugins(argv)  # before the parser: --controller's choices come from them
        args = build_parser().parse_args(argv)
        return _dispatch(args)
    except (UsageError, VehicleFileError, ParamFileError, ParamValueError, LinkError,
            PluginError, StoredFileError) as exc:
        print(f"mavquad: error: {exc}", file=sys.stderr)
        return 2
    except OutputError as exc:
        print(f"mavquad: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # a second Ctrl-C while the interpreter shuts down would end it by the signal
        # (exit −2) instead of 130: this one was answered
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("mavquad: interrupted; no files written", file=sys.stderr, flush=True)
        return 130
    except OSError as exc:
        # a file the user named that cannot be read or written (permissions, a full
        # disk, ...); other OSErrors are bugs and keep their traceback
        if args is None or not _is_user_file(exc.filename, _user_paths(args)):
            raise
        print(f"mavquad: error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
