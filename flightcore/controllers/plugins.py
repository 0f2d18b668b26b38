"""Loading controllers written outside this package (plug-ins).

A plug-in is a Python module that defines a :class:`~mavquad.flightcore.controllers.base.Controller`
subclass and decorates it with :func:`~mavquad.flightcore.controllers.base.register` (see
``examples/pd_controller.py``). It is found in one of three ways:

- a module name on ``sys.path``: ``load_plugin("my_pkg.my_ctrl")``;
- a file: ``load_plugin("./my_pd.py")`` (any spec ending in ``.py`` or holding a path
  separator is a file);
- an entry point of another installed package, group ``mavquad.controllers``
  (:func:`load_entry_points`; ``mavquad run`` and ``mavquad step`` call it at start)::

      [project.entry-points."mavquad.controllers"]
      pd = "my_pkg.my_ctrl"              # the module registers its controllers, or
      pd2 = "my_pkg.my_ctrl:PdController"  # a Controller class, registered if not yet

Every failure raises :class:`~mavquad.flightcore.controllers.base.PluginError` with one line that
names the plug-in (file or module) and what went wrong, and leaves :data:`REGISTRY` as it
was before the attempt.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
import os
import sys
import traceback
from pathlib import Path
from types import ModuleType

import mavquad.flightcore.flight_controller  # noqa: F401  (reserves the flight core's parameter names)
from mavquad.flightcore.controllers.base import REGISTRY, Controller, PluginError, register

ENTRY_POINT_GROUP = "mavquad.controllers"

_LOADED: dict[str, list[type[Controller]]] = {}
"""What each plug-in spec (resolved file path or module name) registered."""


def is_file_spec(spec: str) -> bool:
    """A plug-in given as a file rather than a module name."""
    return spec.endswith(".py") or "/" in spec or os.sep in spec


def load_plugin(spec: str) -> list[type[Controller]]:
    """Import the plug-in ``spec`` (module name or ``.py`` file) and return the
    controllers it registered; loading the same plug-in again returns them again."""
    key = str(Path(spec).resolve()) if is_file_spec(spec) else spec
    if key in _LOADED:
        return _LOADED[key]
    before = dict(REGISTRY)
    try:
        module = _import_file(spec) if is_file_spec(spec) else _import_module(spec)
        new = _registered_by(module, before)
        if not new:
            raise PluginError(f"plug-in {spec}: no controller registered (decorate a "
                              f"Controller subclass with @register)")
    except BaseException:
        REGISTRY.clear()
        REGISTRY.update(before)
        raise
    _LOADED[key] = new
    return new


def load_entry_points() -> list[str]:
    """Load every installed entry point of group ``mavquad.controllers``; returns one
    line for each that failed, the others loaded (a broken package must not stop the
    emulator, nor keep the other plug-ins out)."""
    problems = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        key = f"entry point {ep.name} = {ep.value}"
        if key in _LOADED:
            continue
        before = dict(REGISTRY)
        try:
            module = _import_module(ep.module)
            new = _registered_by(module, before)
            if ep.attr:
                obj = getattr(module, ep.attr, None)
                if not (isinstance(obj, type) and issubclass(obj, Controller)):
                    raise PluginError(f"plug-in {ep.value}: {ep.attr} is not a Controller "
                                      f"class of {ep.module}")
                if REGISTRY.get(obj.name) is not obj:
                    try:
                        register(obj)
                    except PluginError as exc:
                        raise PluginError(f"plug-in {ep.value}: {exc}") from None
                new = [obj]
            if not new:
                raise PluginError(f"plug-in {ep.value}: no controller registered")
        except PluginError as exc:
            REGISTRY.clear()
            REGISTRY.update(before)
            problems.append(f"{key}: {exc}")
            continue
        _LOADED[key] = new
    return problems


def _registered_by(module: ModuleType, before: dict[str, type[Controller]]
                   ) -> list[type[Controller]]:
    """The controllers registered since ``before``, or (a module imported earlier) those
    of the registry defined in ``module``."""
    new = [c for n, c in REGISTRY.items() if n not in before]
    return new or [c for c in REGISTRY.values() if c.__module__ == module.__name__]


def _import_module(name: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except PluginError as exc:
        raise PluginError(f"plug-in {name}: {exc}") from None
    except ModuleNotFoundError as exc:
        if exc.name is not None and (name == exc.name or name.startswith(exc.name + ".")):
            raise PluginError(f"plug-in module {name} not found on the Python path (give a "
                              f"file by its path, e.g. ./{name.rpartition('.')[2]}.py)"
                              ) from None
        raise PluginError(_import_failure(name, exc)) from None
    except Exception as exc:  # noqa: BLE001  (anything the plug-in raises)
        raise PluginError(_import_failure(name, exc)) from None


def _import_file(spec: str) -> ModuleType:
    path = Path(spec)
    if not path.is_file():
        raise PluginError(f"plug-in file {spec} not found")
    resolved = path.resolve()
    digest = hashlib.sha1(str(resolved).encode()).hexdigest()[:8]
    mod_name = f"mavquad_plugin_{resolved.stem}_{digest}"
    loader_spec = importlib.util.spec_from_file_location(mod_name, resolved)
    if loader_spec is None or loader_spec.loader is None:
        raise PluginError(f"plug-in file {spec} cannot be imported (not a Python file)")
    module = importlib.util.module_from_spec(loader_spec)
    sys.modules[mod_name] = module  # (dataclasses and pickling look modules up there)
    try:
        loader_spec.loader.exec_module(module)
    except PluginError as exc:
        del sys.modules[mod_name]
        raise PluginError(f"plug-in {spec}: {exc}") from None
    except BaseException as exc:
        del sys.modules[mod_name]
        if not isinstance(exc, Exception):
            raise
        raise PluginError(_import_failure(spec, exc, resolved)) from None
    return module


def _import_failure(spec: str, exc: BaseException, path: Path | None = None) -> str:
    """One line: the plug-in, where in it it failed (file:line), and the error."""
    where = ""
    if isinstance(exc, SyntaxError) and exc.lineno is not None:
        where = f" (line {exc.lineno})"
    else:
        frames = [f for f in traceback.extract_tb(exc.__traceback__)
                  if not f.filename.startswith("<frozen")]
        inside = [f for f in frames if path is not None and Path(f.filename) == path]
        if inside:  # a file plug-in: the line in it
            where = f" (line {inside[-1].lineno})"
        elif frames and path is None:  # a module: where the error arose
            where = f" ({Path(frames[-1].filename).name}:{frames[-1].lineno})"
    text = str(exc).splitlines()[0] if str(exc) else ""
    if isinstance(exc, SyntaxError):
        text = exc.msg
    return f"plug-in {spec} failed to import{where}: {type(exc).__name__}: {text}".rstrip(": ")
