"""The layers the package is built in, checked on the sources' imports (every import
statement, those inside functions too): the flight core imports only itself; the
simulator itself and the flight core; the bridge itself and the flight core (never the
plant: it translates for the flight controller); the tools anything but the command line,
which nothing but the command line itself imports (``mavquad.launch`` holds what the
swarm, the benches and the API share with it)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"flightcore": "mavquad.flightcore", "sim_plant": "mavquad.sim_plant",
           "mavlink_bridge": "mavquad.mavlink_bridge", "tools": "mavquad"}
ALLOWED = {
    "flightcore": ("mavquad.flightcore",),
    "sim_plant": ("mavquad.sim_plant", "mavquad.flightcore"),
    "mavlink_bridge": ("mavquad.mavlink_bridge", "mavquad.flightcore"),
    "tools": None,  # (all of the package but the command line)
}
"""Per folder, the ``mavquad`` modules its files may import (a prefix covers submodules)."""


def allowed(folder: str, name: str) -> bool:
    if name == "mavquad.cli" or name.startswith("mavquad.cli."):
        return False
    prefixes = ALLOWED[folder]
    return prefixes is None or any(name == p or name.startswith(p + ".") for p in prefixes)


def imported(path: Path, package: str) -> set[str]:
    """Every ``mavquad`` module the file imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base]) if base else ".".join(parts)
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return {n for n in names if n == "mavquad" or n.startswith("mavquad.")}


def _is_top_level_tools_module(path: Path) -> bool:
    return path.parent == ROOT / "tools"


@pytest.mark.parametrize("folder", sorted(ALLOWED))
def test_no_layer_imports_a_layer_above_it(folder: str) -> None:
    bad = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        if folder == "tools" and path.name == "cli.py" and _is_top_level_tools_module(path):
            continue  # the command line itself
        rel = path.relative_to(ROOT / folder).with_suffix("")
        package = ".".join([FOLDERS[folder], *rel.parts[:-1]])
        for name in imported(path, package):
            if not allowed(folder, name):
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, "\n".join(bad)


def test_the_checker_sees_imports_inside_functions(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from mavquad.cli import main\n    import mavquad.sim_plant\n")
    assert {"mavquad.cli", "mavquad.cli.main", "mavquad.sim_plant"} <= imported(f, "mavquad")
    assert not allowed("flightcore", "mavquad.sim_plant.plant")
    assert not allowed("tools", "mavquad.cli")
    assert allowed("sim_plant", "mavquad.flightcore.laws.common")
