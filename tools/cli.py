"""``mavquad``: the command line.

    mavquad run    fly the emulator (a MAVLink vehicle; see --help)
    mavquad step   the step scenarios and their metrics, beside the thesis's Table 4.3
    mavquad bench  speed, per-stage cost and real-time pacing, as JSON
    mavquad plot   draw a flight from a tlog
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

DEFAULT_OUT = ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"]
DEFAULT_LISTEN = ["udpin:127.0.0.1:14560"]


def _speedup(text: str) -> float | None:
    if text in ("max", "lockstep"):
        return None
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError("speed-up must be positive or 'max'")
    return v


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError("--home takes LAT,LON,ALT") from exc
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError("--home latitude/longitude out of range")
    return lat, lon, alt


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
        dev, _, baud = _split_serial(text.removeprefix("serial:"))
        return f"serial:{dev}:{baud or 57600}"
    if kind == "tcp":
        return "tcpin:" + text.removeprefix("tcp:")
    raise ValueError(kind)


def _split_serial(text: str) -> tuple[str, str, str]:
    if ":" in text:
        dev, baud = text.rsplit(":", 1)
        if baud.isdigit():
            return dev, ":", baud
    return text, "", ""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mavquad", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--controller", choices=controller_choices(),
                       help="default: CTRL_TYPE from --params, else pid")
        add_plugin_option(p)
        p.add_argument("--gains", choices=["tuned", "thesis"],
                       help="write a gain preset (default: the stored gains, else tuned)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--sensors", default="noisy", choices=["noisy", "perfect"],
                       help="noisy: IMU/baro/mag/GPS models + estimator; perfect: true state")
        p.add_argument("--rate", type=float, default=400.0, help="flight-loop rate [Hz]")
        p.add_argument("--vehicle", type=Path, help="vehicle TOML overriding the defaults")

    r = sub.add_parser("run", help="run the emulator")
    common(r)
    r.add_argument("--duration", type=float, help="simulated seconds to run (default: forever)")
    r.add_argument("--speedup", type=_speedup, default=1.0,
                   help="1 = real time, X = X times real time, max = lockstep")
    r.add_argument("--takeoff", type=float, metavar="ALT",
                   help="arm, take off to ALT metres and hold (no ground station needed)")
    r.add_argument("--out", action="append", metavar="udp:HOST:PORT",
                   help="send to a ground station (repeatable; default 127.0.0.1:14550 and "
                        ":14540; any --out replaces both)")
    r.add_argument("--listen", action="append", metavar="udp:IP:PORT",
                   help="a port scripts connect to with udpout: (repeatable; default "
                        "127.0.0.1:14560)")
    r.add_argument("--serial", action="append", metavar="DEVICE[:BAUD]")
    r.add_argument("--tcp", action="append", metavar="HOST:PORT", help="listen for TCP clients")
    r.add_argument("--no-mavlink", action="store_true", help="no links at all")
    r.add_argument("--sysid", type=int, default=1)
    r.add_argument("--home", type=_home, default=(47.397742, 8.545594, 488.0),
                   metavar="LAT,LON,ALT")
    r.add_argument("--params", type=Path, help="parameter file (loaded, and saved on change)")
    r.add_argument("--mission-file", type=Path, help="mission store (default beside --params)")
    r.add_argument("--tlog", type=Path, help="record all MAVLink traffic to this tlog")
    r.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing: FILE holds the key as 64 hex characters or a "
                        "passphrase (as MAVProxy's 'signing setup')")
    r.add_argument("--quiet", action="store_true")

    s = sub.add_parser("step", help="step scenarios and metrics")
    s.add_argument("--controller", action="append",
                   choices=controller_choices(), help="default: all")
    add_plugin_option(s)
    s.add_argument("--gains", action="append", choices=["tuned", "thesis"], help="default: both")
    s.add_argument("--scenario", action="append", help="default: all (see --list)")
    s.add_argument("--sensors", default="perfect", choices=["noisy", "perfect"])
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", type=Path, help="write the metrics as JSON")
    s.add_argument("--plot", type=Path, metavar="DIR", help="write PNG figures")
    s.add_argument("--list", action="store_true", help="list the scenarios")

    b = sub.add_parser("bench", help="speed and pacing figures (JSON)")
    b.add_argument("--lockstep-seconds", type=float, default=60.0)
    b.add_argument("--pacing-seconds", type=float, default=20.0)
    b.add_argument("--memory-seconds", type=float, default=0.0,
                   help="also fly this long in lockstep and compare memory (e.g. 3600)")
    b.add_argument("--flood-seconds", type=float, default=30.0,
                   help="MAVLink figures and a packet flood this long (0 = skip)")
    b.add_argument("--flood-rate", type=float, default=20000.0, help="flood packets/s")
    b.add_argument("--out", type=Path, help="also write the JSON here")

    p = sub.add_parser("plot", help="draw a flight from a tlog")
    p.add_argument("tlog", type=Path)
    p.add_argument("--out", type=Path, help="PNG path (default: beside the tlog)")
    return ap


PLUGIN_COMMANDS = ("run", "step")


def add_plugin_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plugin", action="append", metavar="MODULE_OR_FILE",
                   help="load a controller of your own (a module name or a .py file; "
                        "repeatable); installed 'mavquad.controllers' entry points load "
                        "by themselves")


def controller_choices() -> list[str]:
    """The registered controllers (built-ins and loaded plug-ins), in CTRL_TYPE order."""
    from flightcore.controllers.base import REGISTRY

    return [c.name for c in sorted(REGISTRY.values(), key=lambda c: c.number)]


def load_plugins(argv: list[str]) -> None:
    """Before the real parser is built (its --controller choices come from the registry):
    installed entry points (a failing one is a warning), then every ``--plugin`` of
    ``argv`` (a failing one raises PluginError)."""
    from flightcore.controllers.plugins import load_entry_points, load_plugin

    for problem in load_entry_points():
        print(f"mavquad: warning: {problem}; skipped", file=sys.stderr)
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--plugin", action="append", default=[])
    for spec in pre.parse_known_args(argv)[0].plugin:
        load_plugin(spec)


class AutoTakeoff:
    """``--takeoff ALT``: once the estimator is ready, GUIDED → arm → take off."""

    def __init__(self, alt_m: float, log) -> None:
        self.alt_m = alt_m
        self.done = False
        self.log = log

    def __call__(self, sim) -> None:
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


def cmd_run(args: argparse.Namespace) -> int:
    from tools.simulation import Runner, SimConfig, Simulation

    def log(text: str) -> None:
        if not args.quiet:
            print(f"mavquad: {text}", file=sys.stderr, flush=True)

    sim = Simulation(SimConfig(
        loop_rate_hz=args.rate, controller=args.controller, gains=args.gains,
        sensors=args.sensors, seed=args.seed, vehicle_file=args.vehicle,
        params_file=args.params,
    ))
    for err in sim.params.load_errors:
        log(f"parameters: {err}")
    if not args.no_mavlink:
        from mavlink_bridge.bridge import Bridge

        links = [link_url("out", u) for u in (args.out or DEFAULT_OUT)]
        links += [link_url("listen", u) for u in (args.listen or DEFAULT_LISTEN)]
        links += [link_url("serial", u) for u in (args.serial or [])]
        links += [link_url("tcp", u) for u in (args.tcp or [])]
        mission_file = args.mission_file
        if mission_file is None and args.params is not None:
            mission_file = args.params.with_suffix(".mission.json")
        from mavlink_bridge.signing import Signing, default_state_file, read_key_file

        try:
            key = read_key_file(args.signing_key) if args.signing_key else None
            signing = Signing(key, default_state_file(args.params, args.signing_key), log)
        except ValueError as exc:
            print(f"mavquad: error: {exc}", file=sys.stderr)
            return 2
        sim.attach_bridge(Bridge(sim.fc, sim.clock, links, sysid=args.sysid, home=args.home,
                                 mission_file=mission_file, tlog=args.tlog, log=log,
                                 signing=signing))
        log("links: " + ", ".join(links))
    if args.takeoff is not None:
        sim.hooks.append(AutoTakeoff(args.takeoff, log))
    from tools.report import RunReport

    report = RunReport(sim, None if args.quiet else log)
    runner = Runner(sim, args.speedup)

    def stop(_sig, _frm) -> None:
        runner.stop_requested = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    gains = args.gains or ('stored' if args.params else 'tuned')
    log(f"controller {sim.fc.controller.name} ({gains} gains), "
        f"{args.sensors} sensors, "
        f"{args.rate:g} Hz, speed-up {args.speedup or 'max'}")
    wall0 = time.perf_counter()
    try:
        runner.run(args.duration)
    finally:
        if sim.bridge is not None:
            sim.bridge.close()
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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in PLUGIN_COMMANDS:
        from flightcore.controllers.base import PluginError

        try:
            load_plugins(argv)
        except PluginError as exc:
            print(f"mavquad: error: {exc}", file=sys.stderr)
            return 2
    args = build_parser().parse_args(argv)
    if args.cmd == "run":
        return cmd_run(args)
    if args.cmd == "step":
        from tools.step import main as step_main

        return step_main(args)
    if args.cmd == "bench":
        from tools.bench import main as bench_main

        return bench_main(args)
    if args.cmd == "plot":
        from tools.plot import main as plot_main

        return plot_main(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
