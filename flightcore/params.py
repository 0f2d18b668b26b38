"""Flight-controller parameters: declared once, validated, saved crash-safely.

Every tunable is a :class:`ParamDef` with type, default, range, unit and a one-line
description; the MAVLink parameter list, the README table and validation all come from
the declarations. Names are at most 16 characters (MAVLink's ``param_id``) and built in
levels (``PID_RLL_P``, ``SMC_Z_ZETA1``), as ArduPilot names them.

Saving goes through :mod:`mavquad.flightcore.storage` (temporary file + fsync + rename: a crash at
any moment leaves the old file or the new one; the file keeps its mode). Loading is
lossless: a file that cannot be read, is empty, is not a JSON object or holds an entry
outside its range (or ``true``/``false`` for a number) raises :class:`ParamFileError` (one
line naming the file and the entry) and nothing is written over it; entries this build does
not declare (a plug-in controller's parameters, not loaded this time) are kept as they are
on every save and named once in :attr:`ParamStore.load_warnings`.

Values that travelled as float32 (MAVLink's PARAM_SET) are checked with ``as_float32``: a
value whose float32 rounding equals a range end's is that end (0.1 arrives as
0.10000000149, and is WP_SPD's minimum 0.1).

Per-run overrides (``mavquad run --controller/--gains/--param``) are set inside
:meth:`ParamStore.overriding`: they are in force for this run, but the file keeps what a
ground station stored (:meth:`ParamStore.save` writes the stored value of an overridden
parameter). A later ordinary :meth:`ParamStore.set` (a ground station's PARAM_SET) makes
that parameter's value stored again, and it is saved.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavquad.flightcore.renames import RENAMED, UNIT_CHANGED
from mavquad.flightcore.storage import StoredFileError, read_stored, write_atomic

__all__ = ["ParamDef", "ParamFileError", "ParamStore", "ParamValueError", "SetResult",
           "write_atomic"]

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


class ParamFileError(StoredFileError):
    """A parameter file that cannot be used (unreadable, empty, not JSON, not a table,
    an entry out of range)."""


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
        self._unknown: dict[str, Any] = {}
        """Entries of the file this build does not declare: kept on every save."""
        self._defer = 0
        self._dirty = False
        self.path = path
        self.load_warnings: list[str] = []
        if path is not None:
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
        across parameters: SUP_TILT_MAX against ATC_ANGLE_MAX, …). Loading a file is not
        cross-checked (its values arrive one by one, in any order)."""
        if validator not in self._validators:
            self._validators.append(validator)

    @property
    def load_errors(self) -> list[str]:
        """Former name of :attr:`load_warnings` (bad entries now stop the load)."""
        return self.load_warnings

    def unknown_entries(self) -> dict[str, Any]:
        """Entries of the loaded file that no declared parameter takes (kept on save)."""
        return dict(self._unknown)

    def _check(self, name: str, value: Any, as_float32: bool) -> tuple[float, str]:
        """(the value to set, "") or (nan, the reason it may not be set)."""
        d = self._defs.get(name)
        if d is None:
            return math.nan, f"unknown parameter {name}"
        if isinstance(value, bool):
            return math.nan, f"{name}: must be a number, not {str(value).lower()}"
        try:
            v = float(value)
        except (TypeError, ValueError):
            return math.nan, f"{name}: not a number"
        if not math.isfinite(v):
            return math.nan, f"{name}: value must be finite"
        if as_float32:
            f32 = _float32(v)
            if f32 == _float32(d.min):
                v = d.min
            elif f32 == _float32(d.max):
                v = d.max
        if d.is_int and v != round(v):
            return math.nan, f"{name}: must be a whole number"
        if not (d.min <= v <= d.max):
            return math.nan, f"{name}: {v:g} outside [{d.min:g}, {d.max:g}] {d.unit}".rstrip()
        return (float(round(v)) if d.is_int else v), ""

    def validate(self, name: str, value: float, as_float32: bool = False) -> str:
        """Return "" if ``value`` may be set, else the reason it may not. With
        ``as_float32`` (the value travelled as a float32, as in MAVLink's PARAM_SET) a
        value whose float32 rounding equals a range end's counts as that end."""
        return self._check(name, value, as_float32)[1]

    def set(
        self, name: str, value: float, save: bool = True, notify: bool = True,
        as_float32: bool = False,
    ) -> SetResult:
        """Validate and set; refused values leave the old one in force. Listeners hear
        of accepted changes unless ``notify`` is False (loading a file). ``as_float32``:
        see :meth:`validate` (a range end given as float32 is set to the exact end)."""
        v, reason = self._check(name, value, as_float32)
        if not reason and notify and self._validators:
            for check in self._validators:
                reason = check(name, v)
                if reason:
                    break
        if reason:
            old = self._values.get(name, math.nan)
            return SetResult(False, old, reason)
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

    @contextmanager
    def deferring_saves(self) -> Iterator[ParamStore]:
        """Within this block :meth:`save` writes nothing but notes that the file is out
        of date (:meth:`take_dirty`): the bridge then has :meth:`file_text` written off
        the flight loop and answers once it is durable."""
        self._defer += 1
        try:
            yield self
        finally:
            self._defer -= 1

    def take_dirty(self) -> bool:
        """Whether a save was asked for inside :meth:`deferring_saves` (and forget it)."""
        dirty, self._dirty = self._dirty, False
        return dirty

    # -- persistence
    def file_entries(self) -> dict[str, Any]:
        """A snapshot of what the file holds: the stored values (overridden parameters
        with their stored value) and the file's unknown entries."""
        return {**self._unknown, **self.stored_values()}

    @staticmethod
    def render(entries: dict[str, Any]) -> str:
        """The file's JSON for ``entries``: one entry a line, sorted, as ``indent=1``
        would write it but with json's C encoder (``indent`` selects the pure-Python one:
        ~1 ms for this file, all of it holding the GIL against the flight loop)."""
        lines = [f" {json.dumps(k)}: {json.dumps(entries[k])}" for k in sorted(entries)]
        return "{\n" + ",\n".join(lines) + "\n}\n" if lines else "{}\n"

    def file_text(self) -> str:
        """What :meth:`save` writes (:meth:`render` of :meth:`file_entries`)."""
        return self.render(self.file_entries())

    def save(self, path: Path) -> None:
        """Write :meth:`file_text` atomically (temp file + fsync + rename, mode kept).
        Nothing is written while overriding; inside :meth:`deferring_saves` the save is
        only noted."""
        if self._overriding:
            return
        if self._defer:
            self._dirty = True
            return
        write_atomic(path, self.file_text())

    def load(self, path: Path) -> None:
        """Load values from ``path`` (a missing file leaves the defaults).

        Raises :class:`ParamFileError`, one line naming the file and the problem, if the
        file cannot be read, is empty, is not JSON, is not a table of parameters or holds
        an entry its parameter cannot take (running on would write over the user's
        values). Undeclared entries are kept for saving and named in load_warnings."""
        path = Path(path)
        try:
            text = read_stored(path, "parameter file")
        except StoredFileError as exc:
            raise ParamFileError(str(exc)) from None
        if text is None:
            return
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise ParamFileError(f"parameter file {path}: not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ParamFileError(f"parameter file {path}: must be a JSON object of "
                                 f"NAME: value, got {type(data).__name__}")
        migrated = self._migrate(path, data)
        converted = migrated is not data
        data = migrated
        bad: list[str] = []
        accepted: dict[str, float] = {}
        unknown: dict[str, Any] = {}
        for name, value in data.items():
            if name not in self._defs:
                unknown[name] = value
                continue
            v, reason = self._check(name, value, False)
            if reason:
                bad.append(f"entry {reason}" if reason.startswith(name) else
                           f"entry {name}: {reason}")
            else:
                accepted[name] = v
        if bad:
            more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
            raise ParamFileError(f"parameter file {path}: {bad[0]}{more}; fix or remove "
                                 f"the entry")
        for name, v in accepted.items():
            self.set(name, v, save=False, notify=False)
        self._unknown = unknown
        if unknown:
            names = ", ".join(sorted(unknown))
            self.load_warnings.append(
                f"{path}: {len(unknown)} unknown entr{'y' if len(unknown) == 1 else 'ies'} "
                f"kept as they are but not used (a plug-in's parameters?): {names}")
        if converted:
            # written once in the new names, as ArduPilot saves its PARAM_CONVERSIONs
            try:
                write_atomic(path, self.file_text())
            except OSError as exc:
                self.load_warnings.append(f"{path}: not rewritten with the new names "
                                          f"({exc.strerror or exc}); converted again at "
                                          f"the next start")

    def _migrate(self, path: Path, data: dict[str, Any]) -> dict[str, Any]:
        """A file of an earlier mavquad release: its renamed entries under their
        ArduCopter 4.7 names, values converted once (:mod:`mavquad.flightcore.renames`), one
        line each in load_warnings. A converted value outside the new range is clamped
        into it (and the line says so); an entry of both names keeps the new one."""
        legacy = [n for n in data if n in RENAMED and n not in self._defs]
        if not legacy:
            return data
        out = dict(data)
        moves = [RENAMED[n] for n in legacy]
        moves += [r for n, r in UNIT_CHANGED.items() if n in data and n in self._defs]
        for r in moves:
            value = out.pop(r.old)
            if r.new not in self._defs:
                out[r.old] = value  # (not declared in this build: kept as it was)
                continue
            if r.new in data and r.new != r.old:
                self.load_warnings.append(
                    f"{path}: {r.old} dropped: the file has {r.new} as well (kept)")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                out[r.new] = value  # refused below, under the new name
                continue
            d = self._defs[r.new]
            v = r.convert(float(value))
            v = float(round(v)) if d.is_int else round(v, 6)
            clamped = min(max(v, d.min), d.max)
            note = f" (clamped to {clamped:g}: outside [{d.min:g}, {d.max:g}])" \
                if clamped != v else ""
            out[r.new] = clamped
            what = (f"{r.old} is now {r.new}" if r.new != r.old
                    else f"{r.old} is now in {r.new_unit}")
            self.load_warnings.append(
                f"{path}: {what} (ArduCopter 4.7): {value:g} {r.old_unit} -> "
                f"{clamped:g} {r.new_unit}{note}; the file is rewritten with the new name")
        return out


def _float32(v: float) -> float:
    """``v`` rounded to the nearest float32 (±inf beyond its range)."""
    try:
        return struct.unpack("<f", struct.pack("<f", v))[0]
    except OverflowError:
        return math.copysign(math.inf, v)
