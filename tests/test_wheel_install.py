"""The package as a user installs it: a wheel (not editable) in a fresh virtual environment,
used from a project that has its own ``tools/`` package, as most projects do.

The virtual environment sees this machine's packages (``--system-site-packages``) for the
dependencies only; the wheel installed into it comes first on its path, which the test
checks, so what runs is the wheel's code.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from mavquad.pytest_plugin import EXAMPLES, REPO

pytestmark = pytest.mark.slow

OWN_TEST = '''
from tools import helper


def test_the_projects_own_tools_package():
    assert helper.VALUE == 42
'''


def _env() -> dict[str, str]:
    """This environment without the outer pytest's variables (the inner run is its own)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "PYTHONPATH"))}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _run(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    r = subprocess.run(args, cwd=cwd, env=_env(), capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, f"{args}: exit {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def venv_python(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp / "dist"),
          str(REPO)], tmp)
    (wheel,) = (tmp / "dist").glob("mavquad-*.whl")
    tops = {name.split("/")[0] for name in zipfile.ZipFile(wheel).namelist()}
    assert tops == {"mavquad", wheel.name.split("-py3")[0] + ".dist-info"}, tops
    _run([sys.executable, "-m", "venv", "--system-site-packages", str(tmp / "venv")], tmp)
    py = tmp / "venv" / "bin" / "python"
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], tmp)
    where = _run([str(py), "-c", "import mavquad; print(mavquad.__file__)"], tmp).stdout
    assert str(tmp / "venv") in where, where  # the wheel, not this checkout
    return py


def test_a_project_with_its_own_tools_package_runs_its_tests_with_the_plugin(
        venv_python: Path, tmp_path: Path) -> None:
    """``pytest`` in a project with a ``tools/`` package: the project's own import and the
    README's plugin example (a vehicle from the ``mavquad_vehicle`` fixture) both pass."""
    (tmp_path / "tools").mkdir()
    (tmp_path / "tools" / "__init__.py").write_text("")
    (tmp_path / "tools" / "helper.py").write_text("VALUE = 42\n")
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_own.py").write_text(OWN_TEST)
    example = EXAMPLES / "test_with_pytest_plugin.py"
    (tmp_path / "tests" / example.name).write_text(example.read_text())
    r = _run([str(venv_python), "-m", "pytest", "-q", "-p", "no:cacheprovider"], tmp_path)
    assert "2 passed" in r.stdout, r.stdout


def test_the_readme_api_examples_run_from_the_wheel(venv_python: Path, tmp_path: Path
                                                    ) -> None:
    names = "Simulation, SimConfig, Emulator, attach_mavlink, REGISTRY, register, " \
            "Controller, load_plugin, Flight, run_flights"
    _run([str(venv_python), "-c", f"from mavquad import {names}"], tmp_path)
    script = tmp_path / "api_simulation.py"
    script.write_text((EXAMPLES / "api_simulation.py").read_text())
    r = _run([str(venv_python), str(script)], tmp_path)
    assert "true position" in r.stdout, r.stdout
    r = _run([str(venv_python), "-m", "mavquad.cli", "--version"], tmp_path)
    assert r.stdout.startswith("mavquad "), r.stdout
