"""Flight-controller parameters: declared once, validated, saved crash-safely.

Every tunable is a :class:`ParamDef` with type, default, range, unit and a one-line
description; the MAVLink parameter list, the README table and validation all come from
the declarations. Names are at most 16 characters (MAVLink's ``param_id``) and built in
levels (``PID_RLL_P``, ``SMC_Z_ZETA1``), as ArduPilot names them.

Saving writes a temporary file beside the target, flushes and fsyncs it, then renames it
over the target (``os.replace`` is atomic on POSIX and Windows), so a crash at any moment
leaves either the old file or the new one, never a torn one.

Per-run overrides (``mavquad run --controller/--gains/--param``) are set inside
:meth:`ParamStore.overriding`: they are in force for this run, but the file keeps what a
ground station stored (:meth:`ParamStore.save` writes the stored value of an overridden
parameter). A later ordinary :meth:`ParamStore.set` (a ground station's PARAM_SET) makes
that parameter's value stored again, and it is saved.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

MAX_NAME_LEN = 16


@dataclass(frozen=True, slots=True)
class ParamDef:
    name: str
    default: float
    min: float
    max: float
    unit: str
    description: str
    is_int: bool = False

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= MAX_NAME_LEN):
            raise ValueError(f"parameter name {self.name!r} must have 1..16 characters")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"default of {self.name} outside its range")


class ParamFileError(ValueError):
    """A parameter file that cannot be used (unreadable, not JSON, not a table)."""


class ParamValueError(ValueError):
    """A parameter value refused (unknown name, not a number, out of range)."""


@dataclass(frozen=True, slots=True)
class SetResult:
    ok: bool
    value: float
    """The value now in force (the old one when refused)."""
    reason: str = ""


class ParamStore:
    """An ordered set of parameters (index order = declaration order, never reused)."""

    def __init__(self, defs: Iterable[ParamDef], path: Path | None = None) -> None:
        self._defs: dict[str, ParamDef] = {}
        for d in defs:
            if d.name in self._defs:
                raise ValueError(f"parameter {d.name} declared twice")
            self._defs[d.name] = d
        self._names = list(self._defs)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values: dict[str, float] = {n: d.default for n, d in self._defs.items()}
        self._listeners: list[Callable[[str, float], None]] = []
        self._stored: dict[str, float] = {}
        """Overridden parameters and the value the file keeps for them."""
        self._overriding = 0
        self._validators: list[Callable[[str, float], str]] = []
        self.path = path
        self.load_errors: list[str] = []
        if path is not None and path.exists():
            self.load(path)

    # -- reading
    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: str) -> bool:
        return name in self._defs

    def names(self) -> list[str]:
        return list(self._names)

    def index_of(self, name: str) -> int:
        return self._index[name]

    def name_at(self, index: int) -> str:
        return self._names[index]

    def definition(self, name: str) -> ParamDef:
        return self._defs[name]

    def get(self, name: str) -> float:
        return self._values[name]

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def values(self) -> dict[str, float]:
        return dict(self._values)

    def stored_values(self) -> dict[str, float]:
        """What :meth:`save` writes: the values in force, less the per-run overrides."""
        return {**self._values, **self._stored}

    def overridden(self) -> list[str]:
        """Names whose value in force is a per-run override."""
        return list(self._stored)

    # -- writing
    def subscribe(self, listener: Callable[[str, float], None]) -> None:
        """Call ``listener(name, value)`` after every accepted change (once, however
        often the same listener subscribes)."""
        if listener not in self._listeners:
            self._listeners.append(listener)

    def add_validator(self, validator: Callable[[str, float], str]) -> None:
        """Ask ``validator(name, value)`` before each notified change that passed the
        range checks: "" lets it through, anything else is the refusal's reason (checks
        across parameters: SUP_TILT_MAX against ANGLE_MAX, …). Loading a file is not
        cross-checked (its values arrive one by one, in any order)."""
        if validator not in self._validators:
            self._validators.append(validator)

    def validate(self, name: str, value: float) -> str:
        """Return "" if ``value`` may be set, else the reason it may not."""
        d = self._defs.get(name)
        if d is None:
            return f"unknown parameter {name}"
        try:
            v = float(value)
        except (TypeError, ValueError):
            return f"{name}: not a number"
        if not math.isfinite(v):
            return f"{name}: value must be finite"
        if d.is_int and v != round(v):
            return f"{name}: must be a whole number"
        if not (d.min <= v <= d.max):
            return f"{name}: {v:g} outside [{d.min:g}, {d.max:g}] {d.unit}".rstrip()
        return ""

    def set(
        self, name: str, value: float, save: bool = True, notify: bool = True
    ) -> SetResult:
        """Validate and set; refused values leave the old one in force. Listeners hear
        of accepted changes unless ``notify`` is False (loading a file)."""
        reason = self.validate(name, value)
        if not reason and notify and self._validators:
            for check in self._validators:
                reason = check(name, float(value))
                if reason:
                    break
        if reason:
            old = self._values.get(name, math.nan)
            return SetResult(False, old, reason)
        d = self._defs[name]
        v = float(round(float(value))) if d.is_int else float(value)
        if self._overriding:
            self._stored.setdefault(name, self._values[name])
            save = False  # nothing stored changes while overriding
        else:
            self._stored.pop(name, None)
        self._values[name] = v
        if notify:
            for listener in self._listeners:
                listener(name, v)
        if save and self.path is not None:
            self.save(self.path)
        return SetResult(True, v)

    @contextmanager
    def overriding(self) -> Iterator[ParamStore]:
        """Within this block every accepted :meth:`set` (and every set a listener makes
        in turn, e.g. a gain preset) is a per-run override: in force now, not saved, and
        :meth:`save` is a no-op (nothing stored has changed)."""
        self._overriding += 1
        try:
            yield self
        finally:
            self._overriding -= 1

    def override(self, name: str, value: float) -> SetResult:
        """Set ``name`` for this run only (see :meth:`overriding`)."""
        with self.overriding():
            return self.set(name, value)

    def reset_defaults(self) -> None:
        for n, d in self._defs.items():
            self.set(n, d.default, save=False, notify=False)

    # -- persistence
    def save(self, path: Path) -> None:
        """Write the stored values atomically (temp file + fsync + rename); overridden
        parameters are written with their stored value. Nothing is written while
        overriding."""
        if self._overriding:
            return
        write_atomic(path, json.dumps(self.stored_values(), indent=1, sort_keys=True) + "\n")

    def load(self, path: Path) -> None:
        """Load values from ``path``; bad entries are skipped and listed in load_errors.

        Raises :class:`ParamFileError` if the file cannot be read, is not JSON or is not a
        table of parameters (running on with the defaults would then overwrite it)."""
        path = Path(path)
        try:
            text = path.read_text()
        except IsADirectoryError:
            raise ParamFileError(f"{path}: is a directory, not a parameter file") from None
        except (OSError, UnicodeDecodeError) as exc:
            why = getattr(exc, "strerror", None) or exc
            raise ParamFileError(f"{path}: cannot read ({why})") from None
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise ParamFileError(f"{path}: not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ParamFileError(f"{path}: must be a JSON object of NAME: value, "
                                 f"got {type(data).__name__}")
        for name, value in data.items():
            if name not in self._defs:
                self.load_errors.append(f"{name}: unknown, ignored")
                continue
            r = self.set(name, value, save=False, notify=False)
            if not r.ok:
                self.load_errors.append(r.reason)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash leaves the old or the new file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
