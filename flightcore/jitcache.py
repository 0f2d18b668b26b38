"""Compile plain-Python functions with numba, unchanged, with a disk cache keyed on source.

The plain function stays the reference; :func:`njit_functions` returns ``numba.njit`` of
the very same code (``dispatcher.py_func.__code__ is f.__code__``). Calls between the
functions it is given are compiled too: each gets a copy of its module's globals in which
the other functions are replaced by their dispatchers (numba cannot call a plain Python
function from compiled code). Module constants are read at compile time, as numba always
does.

Why not plain ``njit(cache=True)``: numba keys a cached function's index on the
modification time and size of the file that *defines* it, and on its own bytecode only.
Measured with numba 0.68.1: (1) a kernel cached in one file that calls a function of
another file keeps the old callee after that file is edited (a stale result); (2) a
function defined in ``a.py`` and jitted in ``b.py`` is cached beside ``a.py`` and keyed on
``a.py`` alone: changing the jit options in ``b.py`` (``fastmath=True``) still loads the
old machine code. So here the cache index is stamped with :func:`source_key`: a SHA-256 of
the *contents* of every source file the functions come from, of the caller's extra
dependencies (``deps``: the file that does the jitting, files of laws it calls) and of the
jit options. Any edit there recompiles on the next start; ``touch`` or a checkout that
changes only mtimes does not. The stamp is set through numba's cache internals
(``Dispatcher._cache._cache_file._source_stamp``, numba 0.5x-0.68); if they move, a
warning says so and the dispatcher falls back to numba's own mtime stamp.
``tests/test_jit_cache.py`` checks that edits are picked up.

The cache files live where numba puts them for the defining file (``__pycache__`` beside
it, ``<module>.<function>-<line>.py3X.nbi/.nbc``); jitting the same function elsewhere
with plain ``cache=True`` would share (and keep invalidating) that index.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import shutil
import sys
import types
import warnings
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

try:  # pragma: no cover - exercised by whichever is installed
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None  # type: ignore[assignment]
    HAVE_NUMBA = False

Source = str | Path | types.ModuleType | Callable[..., Any]


def _source_file(item: Source) -> Path:
    if isinstance(item, Path | str):
        return Path(item)
    return Path(inspect.getfile(item))


def source_key(sources: Iterable[Source], extra: str = "") -> str:
    """SHA-256 (hex) of the contents of the files ``sources`` name (paths, modules or
    functions, deduplicated, order-independent) and of ``extra``."""
    h = hashlib.sha256()
    for path in sorted({_source_file(s).resolve() for s in sources}):
        h.update(str(path.name).encode())
        h.update(path.read_bytes())
    h.update(extra.encode())
    return h.hexdigest()


KEEP_VERSIONS = 4
"""Versions of each generated cache entry kept (the most recently used): enough for a
release and the one before it run side by side, without the cache growing with every
upgrade."""


def load_generated(path: Path, text: str, name: str) -> types.ModuleType:
    """The module ``text`` written to ``path`` and imported as ``name``: the one way the
    project loads code it generates for numba (the laws' entry points, the batch kernels).

    The file's name carries a hash of the sources ``text`` comes from, so numba's cache
    beside it (``__pycache__``, ``cache=True``) can never hand back code compiled from
    other sources. The file is written only when missing or different (atomically:
    another process sees the old file or the new one, never a half-written one), because
    rewriting it would change its mtime, part of older numba versions' cache stamp. The
    module is registered in ``sys.modules`` under ``name``, as numba's cache re-imports it
    by name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        current = path.read_text()
    except OSError:
        current = None
    if current != text:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load the generated module {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def cache_dir() -> Path:
    """Where generated modules (and numba's cache beside them) live:
    ``$MAVQUAD_CACHE_DIR``, else ``$XDG_CACHE_HOME/mavquad``, else ``~/.cache/mavquad``."""
    env = os.environ.get("MAVQUAD_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mavquad"


def load_entry_points(prefix: str, template: str, sources: Iterable[Source],
                      entries: Sequence[str], what: str,
                      warm_up: Callable[[types.ModuleType], None],
                      prepare: Callable[[], None]) -> types.ModuleType:
    """The generated module of compiled entry points ``template`` (with ``{key}``, the
    hash of ``sources``, numba's version and the template itself), as
    ``<cache_dir>/<prefix>_<key>.py``: written and imported by :func:`load_generated`;
    where numba's cache lacks one of ``entries``, :func:`say_compiling` ``what`` and
    ``prepare()`` (registering the jitable helpers) first; ``warm_up(module)`` calls
    each entry once (compiling it, or loading it from the cache); then the entry is
    marked used and older versions pruned. The one scheme of the compiled laws and
    estimator (``flightcore/compiled.py``) and of the sensor models
    (``sim_plant/sensor_core.py``)."""
    assert numba is not None, "numba is not installed"
    key = source_key(sources, extra=numba.__version__ + template)[:16]
    d = cache_dir()
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{prefix}_{key}.py"
    module = load_generated(path, template.format(key=key), f"_mavquad_{prefix}_{key}")
    if not on_disk(path, entries):
        say_compiling(what)
        prepare()
    try:
        warm_up(module)
    except Exception:  # noqa: BLE001 - cached, but not for these types: compile afresh
        prepare()
        warm_up(module)
    mark_used(path)
    prune_versions(d, f"{prefix}_")
    return module


LAW_LINE = "from mavquad.flightcore.laws import pid as law\n"
"""The line of a per-law template that names its law (``tools/batch/kernel.py``,
``tools/core_kernel.py``)."""


def load_law_template(prefix: str, template: Path, law: str, sources: Iterable[Source],
                      functions: Sequence[str], what: str, suffix: str = ""
                      ) -> types.ModuleType:
    """A per-law copy of ``template`` (its :data:`LAW_LINE` naming ``law``'s module, then
    ``suffix``), as ``<cache_dir>/<prefix>-<key>/<template stem>_<law>.py``, ``key`` the
    hash of ``sources`` and numba's version: written and imported by
    :func:`load_generated`, :func:`say_compiling` ``what`` where numba's cache lacks one
    of ``functions``, the directory marked used and older versions pruned. The one scheme
    of the batch kernels and the vehicle cores."""
    assert numba is not None, "numba is not installed"
    text = template.read_text()
    if LAW_LINE not in text:
        raise RuntimeError(f"{template} lost its law import line")
    text = text.replace(LAW_LINE, f"from mavquad.flightcore.laws import {law} as law\n")
    key = source_key(sources, extra=numba.__version__)[:16]
    d = cache_dir() / f"{prefix}-{key}"
    path = d / f"{template.stem}_{law}.py"
    if not on_disk(path, functions):
        say_compiling(what)
    module = load_generated(path, text + suffix, f"_mavquad_{prefix}_{law}_{key}")
    mark_used(d)
    prune_versions(cache_dir(), f"{prefix}-")
    return module


def on_disk(path: Path, functions: Iterable[str]) -> bool:
    """numba's cache holds an index for each of ``functions`` of the generated module
    ``path`` (``__pycache__`` beside it). False where ``NUMBA_CACHE_DIR`` puts the cache
    elsewhere: then it cannot be told."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    pyc = path.parent / "__pycache__"
    return all(any(pyc.glob(f"{path.stem}.{fn}-*.nbi")) for fn in functions)


def say_compiling(what: str) -> None:
    """One line on stderr before a cold compile (where it can be told:
    :func:`on_disk`), so that the wait is explained."""
    if not os.environ.get("NUMBA_CACHE_DIR"):
        print(f"mavquad: compiling {what}", file=sys.stderr, flush=True)


def _used_marker(path: Path) -> Path:
    return path.with_name(path.name + ".used")


def mark_used(path: Path) -> None:
    """Note that the cache entry ``path`` (a file or folder) was used now: the mtime of a
    marker beside it (``NAME.used``), not of the entry itself, whose mtime older numba
    versions take as part of their cache stamp."""
    try:
        _used_marker(path).touch()
    except OSError:
        pass


def _last_used(path: Path) -> float:
    try:
        return _used_marker(path).stat().st_mtime
    except OSError:
        return path.stat().st_mtime


def prune_versions(cache: Path, prefix: str, keep: int = KEEP_VERSIONS) -> list[Path]:
    """Remove all but the ``keep`` most recently used entries ``cache/prefix*`` (files or
    folders, by :func:`mark_used`, else their mtime), with their markers and numba's files
    for each in ``cache/__pycache__`` (named after its stem). Returns what was removed;
    failures are ignored (another process may be pruning too)."""
    try:
        entries = [p for p in cache.iterdir() if p.name.startswith(prefix)
                   and not p.name.endswith((".tmp", ".used"))]
        entries.sort(key=_last_used, reverse=True)
    except OSError:
        return []
    removed = []
    for old in entries[keep:]:
        numba_files = list((cache / "__pycache__").glob(f"{old.stem}.*"))
        for p in [old, _used_marker(old), *numba_files]:
            if not p.exists():
                continue
            try:
                if p.is_dir():
                    shutil.rmtree(p)
                else:
                    p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed


def _clone(f: types.FunctionType, g: dict[str, Any]) -> types.FunctionType:
    """The same code object with globals ``g``."""
    fn = types.FunctionType(f.__code__, g, f.__name__, f.__defaults__, f.__closure__)
    fn.__kwdefaults__ = f.__kwdefaults__
    fn.__qualname__ = f.__qualname__
    fn.__module__ = f.__module__
    fn.__doc__ = f.__doc__
    return fn


def _stamp_cache(dispatcher: Any, key: str) -> bool:
    """Turn on ``dispatcher``'s disk cache with its index stamped by ``key``."""
    dispatcher.enable_caching()
    try:
        cache_file = dispatcher._cache._cache_file
        if not hasattr(cache_file, "_source_stamp"):
            raise AttributeError("_source_stamp")
        cache_file._source_stamp = ("mavquad-source-sha256", key)
    except AttributeError as e:  # pragma: no cover - another numba's internals
        warnings.warn(f"numba cache internals changed ({e}); the cache of "
                      f"{dispatcher.py_func.__qualname__} is keyed on its file's mtime only",
                      RuntimeWarning, stacklevel=3)
        return False
    return True


def functions_key(funcs: Iterable[Callable[..., Any]], deps: Iterable[Source] = (),
                  options: dict[str, Any] | None = None, inline: Iterable[str] = ()) -> str:
    """The cache key :func:`njit_functions` stamps on ``funcs`` compiled with ``options``
    and ``inline``."""
    return source_key([*funcs, *deps], extra=repr(sorted((options or {}).items()))
                      + repr(sorted(inline)))


def njit_functions(funcs: Sequence[Callable[..., Any]], *, deps: Iterable[Source] = (),
                   cache: bool = True, inline: Iterable[str] = (),
                   **options: Any) -> dict[str, Any]:
    """``numba.njit(**options)`` of each plain function in ``funcs``, by name.

    Calls among ``funcs`` (by a global name bound to one of them) call the compiled
    versions. The functions named in ``inline`` are compiled with ``inline="always"``:
    numba pastes their code into each compiled caller (numba ``developer/inlining.rst``).
    With ``cache``, each is cached on disk under :func:`source_key` of the files
    defining ``funcs``, of ``deps``, of ``options`` and of ``inline``. Without numba, the
    plain functions are returned unchanged.
    """
    if not HAVE_NUMBA:
        return {f.__name__: f for f in funcs}
    originals = {id(f): f for f in funcs}
    for f in funcs:
        if not isinstance(f, types.FunctionType):
            raise TypeError(f"{f!r} is not a plain Python function")
    inline = sorted(inline)
    key = functions_key(funcs, deps, options, inline)
    module_globals: dict[int, dict[str, Any]] = {}
    dispatchers: dict[int, Any] = {}
    for f in funcs:
        g = module_globals.setdefault(id(f.__globals__), dict(f.__globals__))
        opts = dict(options, inline="always") if f.__name__ in inline else options
        dispatchers[id(f)] = numba.njit(**opts)(_clone(f, g))  # type: ignore[union-attr]
    # compiled code calls compiled code: bind the names to the dispatchers (compilation is
    # lazy, so this happens before numba reads these globals)
    for g in module_globals.values():
        for name, value in g.items():
            if id(value) in originals and originals[id(value)] is value:
                g[name] = dispatchers[id(value)]
    if cache:
        for d in dispatchers.values():
            _stamp_cache(d, key)
    return {f.__name__: dispatchers[id(f)] for f in funcs}
