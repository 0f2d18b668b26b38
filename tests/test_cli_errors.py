"""Every user mistake on the command line gets one clear line on stderr and a non-zero
exit (2 for a bad option or input file), never a traceback; Ctrl-C stops every command
cleanly; --controller/--gains/--param are per-run overrides the parameter file never sees.

Most cases call ``mavquad.cli.main([...])`` in this process (stdout and stderr captured,
argparse's SystemExit taken as the exit status): the same code path as the console script,
without a Python start-up per case. The cases that are about the process itself run
``python -m mavquad.cli`` as a user would: exit statuses, Ctrl-C, links and busy ports, the
version, a real flight's tlog."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavquad.pytest_plugin import M, VehicleProcess, free_udp_port, wait_for

ROOT = Path(__file__).resolve().parent.parent


def _env() -> dict[str, str]:
    return dict(os.environ)


def _mavquad(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavquad.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=_env(), cwd=ROOT,
                          stdin=subprocess.DEVNULL)


def _cli(*args: str) -> subprocess.CompletedProcess:
    """``mavquad.cli.main(args)`` in this process, as a CompletedProcess (exit status,
    stdout, stderr). The signal handlers ``run`` installs are put back afterwards."""
    from mavquad.cli import main

    out, err = io.StringIO(), io.StringIO()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exc:  # argparse's errors, --help, --version
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None
                                                                    else 1)
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def _refused(r: subprocess.CompletedProcess, *fragments: str, code: int = 2) -> str:
    """Assert one ``mavquad: error:`` line holding every fragment, exit ``code``."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == code, (r.returncode, r.stderr)
    errors = [ln for ln in lines if ln.startswith("mavquad: error: ")]
    assert len(errors) == 1, r.stderr
    for f in fragments:
        assert f in errors[0], (f, errors[0])
    return errors[0]


# --------------------------------------------------------------------------- options

RUN_QUICK = ("--no-mavlink", "--duration", "1", "--speedup", "max")

BAD_OPTIONS = [
    (("run", "--rate", "0"), ["--rate: must be a positive number of Hz, got 0"]),
    (("run", "--rate", "-400", "--duration", "2"), ["--rate", "-400"]),
    (("run", "--rate", "fast"), ["--rate", "'fast'"]),
    (("run", "--rate", "5"), ["--rate", "between 10 and 10000 Hz"]),
    (("run", "--rate", "nan"), ["--rate"]),
    (("run", "--duration", "-1"), ["--duration", "until Ctrl-C", "-1"]),
    (("run", "--duration", "0"), ["--duration"]),
    (("run", "--duration", "inf"), ["--duration"]),
    (("run", "--takeoff", "-3"), ["--takeoff", "at most 1000", "-3"]),
    (("run", "--takeoff", "5000"), ["--takeoff"]),
    (("run", "--speedup", "0"), ["--speedup", "'max'"]),
    (("run", "--speedup", "inf"), ["--speedup"]),
    (("run", "--sysid", "0"), ["--sysid", "1..255", "got 0"]),
    (("run", "--sysid", "300"), ["--sysid", "1..255", "got 300"]),
    (("run", "--sysid", "one"), ["--sysid", "'one'"]),
    (("run", "--seed", "-1"), ["--seed", "0 or more"]),
    (("run", "--seed", "1.5"), ["--seed"]),
    (("run", "--home", "95,0,0"), ["--home", "latitude"]),
    (("run", "--home", "1,2"), ["--home", "LAT,LON,ALT"]),
    (("run", "--home", "1,2,inf"), ["--home", "altitude"]),
    (("run", "--controller", "lqr"), ["--controller", "'lqr'", "pid"]),
    (("run", "--gains", "best"), ["--gains", "'best'", "thesis"]),
    (("run", "--sensors", "magic"), ["--sensors", "'magic'"]),
    (("run", "--bogus"), ["unrecognized arguments: --bogus"]),
    ((), ["a command is required", "run"]),
    (("fly",), ["'fly'"]),
    # links: the form, at parse time
    (("run", "--out", "udp:127.0.0.1"), ["--out", "no port given"]),
    (("run", "--out", "udp:127.0.0.1:99999"), ["--out", "99999"]),
    (("run", "--out", "udp:127.0.0.1:0"), ["--out", "1..65535"]),
    (("run", "--listen", "udp:127.0.0.1:http"), ["--listen", "'http'"]),
    (("run", "--tcp", "127.0.0.1:abc"), ["--tcp", "'abc'"]),
    (("run", "--out", "tcp:127.0.0.1:5760"), ["--out"]),
    (("run", "--serial", "/dev/ttyS9:0"), ["--serial", "baud rate must be positive"]),
    (("run", "--serial", ":57600"), ["--serial", "DEVICE[:BAUD]"]),
    (("run", "--no-mavlink", "--out", "udp:127.0.0.1:30990"), ["--no-mavlink", "--out"]),
    # --param
    (("run", "--param", "WP_SPDD=3"), ["--param", "unknown", "did you mean WP_SPD?"]),
    (("run", "--param", "WPNAV_SPEED=3"),
     ["--param", "unknown", "ArduCopter 4.7's name is WP_SPD"]),
    (("run", "--param", "WP_SPD=99"), ["--param", "WP_SPD", "outside [0.1, 20]"]),
    (("run", "--param", "WP_SPD=fast"), ["--param", "must be a number"]),
    (("run", "--param", "WP_SPD"), ["--param", "NAME=VALUE"]),
    (("run", "--param", "CTRL_TYPE=1.5"), ["--param", "whole number"]),
    (("run", "--param", "WP_SPD=nan"), ["--param", "finite"]),
    # step
    (("step", "--scenario", "rol"), ["--scenario rol", "did you mean roll?"]),
    (("step", "--seed", "-2"), ["--seed"]),
    (("step", "--controller", "lqr"), ["--controller"]),
    # bench: every option
    (("bench", "--lockstep-seconds", "0"), ["--lockstep-seconds", "positive", "got 0"]),
    (("bench", "--pacing-seconds", "-1"), ["--pacing-seconds", "positive"]),
    (("bench", "--memory-seconds", "-5"), ["--memory-seconds", "0 or more"]),
    (("bench", "--flood-seconds", "-5"), ["--flood-seconds", "0 or more"]),
    (("bench", "--flood-rate", "0"), ["--flood-rate", "positive"]),
    (("bench", "--flood-rate", "lots"), ["--flood-rate", "'lots'"]),
]


@pytest.mark.parametrize(("args", "fragments"), BAD_OPTIONS,
                         ids=[" ".join(a) or "no-command" for a, _ in BAD_OPTIONS])
def test_a_bad_option_is_one_line_and_exit_2(args, fragments) -> None:
    _refused(_cli(*args), *fragments)


@pytest.mark.parametrize(("args", "fragment", "code"), [
    (("run", "--rate", "0"), "--rate", 2),
    ((), "a command is required", 2),
    (("run", "--no-mavlink", "--duration", "1", "--speedup", "max", "--vehicle",
      str(ROOT / "pyproject.toml")), "pyproject.toml", 2),
])
def test_the_exit_status_of_a_real_process(args, fragment, code) -> None:
    """The in-process cases above, checked once through a real ``python -m mavquad.cli``."""
    _refused(_mavquad(*args, timeout=60), fragment, code=code)


def test_a_bad_takeoff_never_arms() -> None:
    r = _cli("run", *RUN_QUICK, "--takeoff", "-3")
    _refused(r, "--takeoff")
    assert r.stdout == ""  # no summary: it never flew


# --------------------------------------------------------------------------- files


VEHICLE_FILES = [
    ("[airframe]\nmas_kg = 1\n", "[airframe] mas_kg: unknown key (did you mean mass_kg?)"),
    ("[motor]\nmodel = 'lag'\n", "[motor]: unknown section (did you mean motors?)"),
    ("[airframe\nmass_kg = 1\n", "not valid TOML"),
    ("[airframe]\nmass_kg = 'heavy'\n", "[airframe] mass_kg: must be a number, got 'heavy'"),
    ("[airframe]\nmass_kg = -0.65\n", "[airframe] mass_kg: must be positive"),
    ("[airframe]\nixx_kgm2 = 0\n", "[airframe] ixx_kgm2: must be positive"),
    ("[airframe]\nthrust_coeff_b = -1e-5\n", "[airframe] thrust_coeff_b"),
    ("[airframe]\nkx = -1\n", "[airframe] kx: must not be negative"),
    ("[airframe]\nmass_kg = true\n", "[airframe] mass_kg: must be a number"),
    ("[airframe]\nmass_kg = nan\n", "[airframe] mass_kg: must be finite"),
    ("[motors]\nmodel = 'ideel'\n", "[motors] model: must be one of 'lag', 'ideal', got 'ideel'"),
    ("[motors]\nomega_min_rads = 400\n", "[motors] omega_min_rads: must be below omega_max"),
    ("[motors]\ntime_constant_s = 0\n", "[motors] time_constant_s: must be positive for the"),
    ("[ground]\ncrash_tilt_rad = 4\n", "[ground] crash_tilt_rad: must be > 0 and <= 3.14159"),
    ("[sensors]\nimu_rate_hz = 0\n", "[sensors] imu_rate_hz: must be positive"),
    ("[sensors]\ngyro_noise_rads = -0.1\n", "[sensors] gyro_noise_rads: must not be negative"),
    ("[sensors]\ngps_num_sats = 7.5\n", "[sensors] gps_num_sats: must be a whole number"),
    ("[sensors]\nmag_field_ned_gauss = [0.2, 0.4]\n", "[sensors] mag_field_ned_gauss: must be 3"),
    ("airframe = 3\n", "airframe: must be a [airframe] table"),
]


@pytest.mark.parametrize(("text", "fragment"), VEHICLE_FILES,
                         ids=[f for _, f in VEHICLE_FILES])
def test_a_bad_vehicle_file_names_file_section_and_key(tmp_path, text, fragment) -> None:
    vf = tmp_path / "vehicle.toml"
    vf.write_text(text)
    line = _refused(_cli("run", *RUN_QUICK, "--vehicle", str(vf)), fragment)
    assert f"{vf}: " in line


def test_a_good_vehicle_file_still_flies(tmp_path) -> None:
    vf = tmp_path / "vehicle.toml"
    vf.write_text("[airframe]\nmass_kg = 0.7\n[motors]\nmodel = 'ideal'\n"
                  "time_constant_s = 0\n")
    r = _cli("run", *RUN_QUICK, "--vehicle", str(vf), "--quiet")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["sim_s"] == 1.0


def test_a_missing_or_unreadable_vehicle_file(tmp_path) -> None:
    _refused(_cli("run", *RUN_QUICK, "--vehicle", str(tmp_path / "nope.toml")),
             "nope.toml: no such file")
    _refused(_cli("run", *RUN_QUICK, "--vehicle", str(tmp_path)), "is a directory")


def test_an_unusable_parameter_file_is_refused(tmp_path) -> None:
    p = tmp_path / "p.json"
    p.write_text('{"PID_RLL_P": 4.5, ')
    _refused(_cli("run", *RUN_QUICK, "--params", str(p)), "p.json: not valid JSON")
    p.write_text("[1, 2, 3]")
    _refused(_cli("run", *RUN_QUICK, "--params", str(p)), "p.json: must be a JSON object")
    for extra in ((), ("--gains", "thesis"), ("--controller", "smc")):
        _refused(_cli("run", *RUN_QUICK, "--params", str(tmp_path), *extra),
                 "--params", "is a directory")
    blocker = tmp_path / "afile"
    blocker.write_text("")
    _refused(_cli("run", *RUN_QUICK, "--params", str(blocker / "p.json")),
             "--params", "is not a directory")


def test_bad_output_paths_are_refused_before_any_work(tmp_path) -> None:
    afile = tmp_path / "afile.png"
    afile.write_text("")
    _refused(_cli("step", "--plot", str(afile)), "--plot", "is a file")
    _refused(_cli("step", "--json", str(tmp_path)), "--json", "is a directory")
    _refused(_cli("bench", "--out", str(tmp_path)), "--out", "is a directory")
    _refused(_cli("run", "--tlog", str(tmp_path)), "--tlog", "is a directory")
    _refused(_cli("run", "--mission-file", str(tmp_path)), "--mission-file")
    _refused(_cli("plot", str(tmp_path / "none.tlog")), "none.tlog: no such file")
    _refused(_cli("plot", str(tmp_path)), "is a directory")
    _refused(_cli("plot", str(afile)), "no vehicle messages")


@pytest.fixture(scope="module")
def flight_tlog(tmp_path_factory) -> Path:
    """A tlog of a short flight (10 simulated seconds)."""
    tlog = tmp_path_factory.mktemp("tlog") / "f.tlog"
    r = _mavquad("run", "--duration", "10", "--speedup", "max", "--tlog", str(tlog),
                 "--out", f"udp:127.0.0.1:{free_udp_port()}",
                 "--listen", f"udp:127.0.0.1:{free_udp_port()}", "--quiet")
    assert r.returncode == 0, r.stderr
    return tlog


def test_plot_into_a_missing_directory_makes_it(tmp_path, flight_tlog) -> None:
    out = tmp_path / "new" / "dir" / "f.png"
    r = _cli("plot", str(flight_tlog), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 1000
    assert [p.name for p in out.parent.iterdir()] == ["f.png"]  # no temporary left


# --------------------------------------------------------------------------- links


def _own_links(*which: str) -> list[str]:
    """``--out``/``--listen`` on free loopback ports instead of the defaults (14550, 14540,
    14560), which another program on the machine may hold."""
    from mavquad.pytest_plugin import free_udp_ports

    ports = free_udp_ports(len(which))
    kind = {"out": "udpout", "listen": "udpin"}
    return [a for w, p in zip(which, ports, strict=True)
            for a in (f"--{w}", f"{kind[w]}:127.0.0.1:{p}")]


def test_links_that_cannot_be_opened() -> None:
    _refused(_cli("run", *RUN_QUICK[1:], "--out", "udp:no.such.host.invalid:31550",
                  *_own_links("listen")),
             "--out", "cannot resolve host 'no.such.host.invalid'")
    _refused(_cli("run", *RUN_QUICK[1:], "--listen", "udp:999.0.0.1:30951",
                  *_own_links("out")),
             "--listen", "cannot resolve host '999.0.0.1'")
    _refused(_cli("run", *RUN_QUICK[1:], "--serial", "/dev/nonexistent",
                  *_own_links("out", "listen")),
             "--serial", "/dev/nonexistent", "No such file or directory")


def test_a_port_in_use_is_refused() -> None:
    """(In this process; a real process refused a busy port: see the overrides test.)"""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp:
        tcp.bind(("127.0.0.1", 0))
        tcp.listen()
        port = tcp.getsockname()[1]
        _refused(_cli("run", *RUN_QUICK[1:], "--tcp", f"127.0.0.1:{port}",
                      *_own_links("out", "listen")),
                 f"--tcp: tcpin:127.0.0.1:{port}", f"port {port} is already in use")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.bind(("127.0.0.1", 0))
        port = udp.getsockname()[1]
        _refused(_cli("run", *RUN_QUICK[1:], "--listen", f"udp:127.0.0.1:{port}",
                      *_own_links("out")),
                 "--listen", f"port {port} is already in use")


# --------------------------------------------------------------------------- overrides


def test_overrides_are_not_saved_but_a_ground_station_set_is(tmp_path) -> None:
    """--gains/--controller/--param set this run only; a PARAM_SET is stored and saved.
    A second emulator on the first one's --listen port is refused."""
    p = tmp_path / "p.json"
    p.write_text(json.dumps({"CTRL_TYPE": 1, "WP_SPD": 4.0}) + "\n")
    before = p.read_text()
    with VehicleProcess("--params", str(p), "--gains", "thesis", "--controller", "smc",
                 "--param", "WP_SPD=3", "--param", "LAND_SPD_MS=0.8",
                 workdir=tmp_path) as v:
        c = v.connect()
        assert p.read_text() == before
        assert "per-run overrides" in v.log_text()
        c.mav.param_request_read_send(1, 1, b"WP_SPD", -1)
        pv = wait_for(c, "PARAM_VALUE", 5.0, lambda m: m.param_id == "WP_SPD")
        assert pv is not None and abs(pv.param_value - 3.0) < 1e-6  # the override in force
        c.mav.param_request_read_send(1, 1, b"CTRL_TYPE", -1)
        pv = wait_for(c, "PARAM_VALUE", 5.0, lambda m: m.param_id == "CTRL_TYPE")
        assert pv is not None and pv.param_value == 2.0

        other = _mavquad("run", "--duration", "1", "--listen",
                         f"udp:127.0.0.1:{v.listen_port}",
                         "--out", f"udp:127.0.0.1:{free_udp_port()}")
        _refused(other, "--listen", f"port {v.listen_port} is already in use")

        c.mav.param_set_send(1, 1, b"LAND_SPD_MS", 0.7, M.MAV_PARAM_TYPE_REAL32)
        pv = wait_for(c, "PARAM_VALUE", 5.0, lambda m: m.param_id == "LAND_SPD_MS")
        assert pv is not None and abs(pv.param_value - 0.7) < 1e-6
        end = time.monotonic() + 5.0
        while p.read_text() == before and time.monotonic() < end:
            time.sleep(0.05)
    saved = json.loads(p.read_text())
    assert abs(saved["LAND_SPD_MS"] - 0.7) < 1e-6  # the ground station's value is stored
    assert saved["CTRL_TYPE"] == 1 and saved["WP_SPD"] == 4.0  # overrides are not
    assert saved["CTRL_PRESET"] == 0  # nor the preset...
    from mavquad.flightcore.controllers.base import REGISTRY

    for cls in REGISTRY.values():  # ...nor the gains it wrote
        for name, thesis in cls.PRESETS["thesis"].items():
            if thesis != cls.PRESETS["tuned"][name]:
                assert saved[name] != thesis, name


# --------------------------------------------------------------------------- Ctrl-C




def _as_a_terminal() -> None:
    """In the child before exec: SIGINT as a user's shell leaves it (default action, not
    blocked), whatever the test runner's process inherited (an ignored or blocked SIGINT
    is passed on to children through exec)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _interrupt(args: list[str], at: str, timeout: float = 120.0
               ) -> subprocess.CompletedProcess:
    """SIGINT once the command says it is at the pause point ``at``
    (``mavquad.testpoint``): the same place on any machine, however fast."""
    from mavquad.testpoint import ENV

    proc = subprocess.Popen([sys.executable, "-m", "mavquad.cli", *args], cwd=ROOT,
                            env={**_env(), ENV: at}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                            preexec_fn=_as_a_terminal)
    assert proc.stderr is not None
    before = []
    for line in proc.stderr:  # (the lines before the point, e.g. a compile notice)
        if line == f"mavquad: paused at {at}\n":
            break
        before.append(line)
    else:
        raise AssertionError(f"never reached {at}: " + "".join(before))
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(args, proc.returncode, out, "".join(before) + err)


def test_ctrl_c_in_step_stops_cleanly_and_writes_nothing(tmp_path) -> None:
    js, figs = tmp_path / "m.json", tmp_path / "figs"
    r = _interrupt(["step", "--json", str(js), "--plot", str(figs)], at="step")
    _refused_interrupt(r)
    assert not js.exists()
    assert not figs.exists() or not list(figs.iterdir())


def test_ctrl_c_in_bench_stops_cleanly_and_writes_nothing(tmp_path) -> None:
    out = tmp_path / "bench.json"
    r = _interrupt(["bench", "--out", str(out), "--flood-seconds", "0"], at="bench")
    _refused_interrupt(r)
    assert not out.exists()


def test_ctrl_c_in_plot_and_at_run_start_stops_cleanly(tmp_path, flight_tlog) -> None:
    out = tmp_path / "f.png"
    r = _interrupt(["plot", str(flight_tlog), "--out", str(out)], at="plot")
    _refused_interrupt(r)
    assert not list(tmp_path.iterdir())  # neither the image nor a temporary
    r = _interrupt(["run", "--no-mavlink"], at="run-start")  # before its own handler
    _refused_interrupt(r)


def _refused_interrupt(r: subprocess.CompletedProcess) -> None:
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == 130, (r.returncode, r.stderr)
    assert r.stderr.strip().splitlines()[-1] == "mavquad: interrupted; no files written"


# --------------------------------------------------------------------------- help


def test_version_and_help_for_every_option() -> None:
    r = _mavquad("--version")
    assert r.returncode == 0 and r.stdout.startswith("mavquad 0."), r.stdout
    from mavquad.cli import build_parser

    ap = build_parser()
    subs = next(a for a in ap._actions if a.dest == "cmd").choices
    for name, sp in subs.items():
        text = sp.format_help()
        for action in sp._actions:
            assert action.help, (name, action.dest)
            if action.default not in (None, False) and action.dest != "help":
                assert "default" in (sp._get_formatter()._get_help_string(action) or ""), \
                    (name, action.dest)
        assert "--help" in text
    run_help = _cli("run", "--help").stdout
    assert "until Ctrl-C" in run_help
    assert "per-run overrides" in run_help and "not written to the --params" in run_help
    for option in ("--seed", "--sysid", "--serial", "--quiet", "--param"):
        assert option in run_help
