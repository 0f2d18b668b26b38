"""Stored files that survive anything: crash-safe writes, off the flight loop.

Every file the vehicle keeps (parameters, missions, fences, rally points, the signing key)
goes through this module:

- :func:`write_atomic` writes a temporary file beside the target (``.NAME.XXXX.tmp``),
  flushes and fsyncs it, renames it over the target (``os.replace``, atomic on POSIX and
  Windows) and fsyncs the folder, so a ``kill -9`` or a power cut at any moment leaves the
  old file or the new one, never a torn one. The target keeps its permission bits (a new
  file gets 0666 less the umask, as ``open`` would give it).
- :func:`clean_orphans` removes the temporary files an earlier kill left beside a target;
  :func:`read_stored` (used at start by every loader) does it, then reads the file as UTF-8
  text and refuses, with one line naming the file, a folder, an unreadable or empty file
  or one that is not UTF-8 (:class:`StoredFileError`). A file that cannot be read is never
  written over: its owner refuses to start.
- :class:`StoreWriter` does the writing in a background thread, so the flight loop does
  not wait for the disk (an fsync costs 5-30 ms): ``submit(path, data, on_done)`` returns
  at once; the newest data for a path wins (a burst of changes becomes one write holding
  the newest state), and every ``on_done(error)`` of the submits a write covers is called,
  in the flight loop's thread, from :meth:`StoreWriter.run_callbacks` (the bridge calls it
  at the top of every tick), with ``None`` once the data is durable or the ``OSError``
  that stopped it. Acknowledge a change only from ``on_done``. In lockstep the loop calls
  :meth:`StoreWriter.wait` first, so the answer always comes in the tick after the
  request and the same seed gives the same flight.

For another stored file, switch ``write_atomic(path, text)`` (synchronous, from
``mavquad.flightcore.params`` or here) to ``bridge.store.submit(path, text, on_done)``.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

Data = str | bytes | Callable[[], str | bytes]
"""What :meth:`StoreWriter.submit` writes: text (UTF-8), bytes, or a function that renders
them (called in the writer's thread: it must only read a snapshot)."""
Done = Callable[[OSError | None], None]

TMP_SUFFIX = ".tmp"

_UMASK = os.umask(0)
os.umask(_UMASK)


class StoredFileError(ValueError):
    """A stored file that cannot be used; the message is one line naming the file."""


def _tmp_prefix(path: Path) -> str:
    return f".{path.name}."


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` so that a crash at any moment leaves the old or the new
    file; the file keeps its mode. Raises OSError (the target untouched) if it cannot."""
    path = Path(path)
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        mode = os.stat(path).st_mode & 0o7777
    except FileNotFoundError:
        mode = 0o666 & ~_UMASK
    fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(path), suffix=TMP_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            if hasattr(os, "fchmod"):
                os.fchmod(f.fileno(), mode)
            f.write(raw)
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
        pass  # folders cannot be opened for fsync everywhere (Windows)


def clean_orphans(path: Path) -> list[Path]:
    """Remove the temporary files an interrupted :func:`write_atomic` left beside
    ``path``; returns those removed."""
    path = Path(path)
    removed = []
    try:
        candidates = list(path.parent.glob(_tmp_prefix(path) + "*" + TMP_SUFFIX))
    except OSError:
        return removed
    for p in candidates:
        try:
            if p.is_file():
                p.unlink()
                removed.append(p)
        except OSError:
            pass
    return removed


def read_stored(path: Path, what: str = "file") -> str | None:
    """The text of a stored file (None if there is none yet), after removing orphaned
    temporary files beside it. Raises :class:`StoredFileError` (one line naming the
    file) for a folder, an unreadable or empty file, or one that is not UTF-8."""
    path = Path(path)
    clean_orphans(path)
    if not path.exists():
        return None
    if path.is_dir():
        raise StoredFileError(f"{what} {path}: is a directory, not a file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise StoredFileError(f"{what} {path}: cannot read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StoredFileError(f"{what} {path}: not UTF-8 text (byte {exc.start}); "
                              f"fix or remove it") from None
    if not text.strip():
        raise StoredFileError(f"{what} {path}: is empty (truncated?); fix or remove it")
    return text


@dataclass(slots=True)
class _Job:
    data: Data
    callbacks: list[Done | None] = field(default_factory=list)


class StoreWriter:
    """Writes files with :func:`write_atomic` in a background thread (module docstring).

    ``outstanding`` (submits whose callback has not run yet) is a plain int the flight loop
    may test every tick for nothing."""

    def __init__(self, name: str = "mavquad-store") -> None:
        self._name = name
        self._cv = threading.Condition()
        self._pending: dict[Path, _Job] = {}
        self._inflight: Path | None = None
        self._done: deque[tuple[list[Done | None], OSError | None]] = deque()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.outstanding = 0
        self.writes = 0
        """Writes done (a burst of submits to one path counts once)."""

    def submit(self, path: Path, data: Data, on_done: Done | None = None) -> None:
        """Write ``data`` to ``path`` soon; ``on_done(error)`` after the write that holds
        it (from :meth:`run_callbacks`). A later submit to the same path before the write
        starts replaces the data (newest wins) and shares the write."""
        path = Path(path)
        with self._cv:
            if self._closed:
                raise RuntimeError("the store is closed")
            job = self._pending.get(path)
            if job is None:
                job = self._pending[path] = _Job(data)
            else:
                job.data = data
            job.callbacks.append(on_done)
            self.outstanding += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self._name,
                                                daemon=True)
                self._thread.start()
            self._cv.notify_all()

    def pending(self, path: Path) -> bool:
        """A write of ``path`` is waiting or under way."""
        path = Path(path)
        with self._cv:
            return path in self._pending or self._inflight == path

    def _run(self) -> None:
        cv = self._cv
        while True:
            with cv:
                while not self._pending and not self._closed:
                    cv.wait()
                if not self._pending:
                    return
                path = next(iter(self._pending))
                job = self._pending.pop(path)
                self._inflight = path
            error: OSError | None = None
            try:
                data = job.data() if callable(job.data) else job.data
                write_atomic(path, data)
            except OSError as exc:
                error = exc
            except Exception as exc:  # noqa: BLE001  (a render bug: report it as a failure)
                error = OSError(f"cannot render {path.name}: {exc!r}")
            with cv:
                self._inflight = None
                self.writes += 1
                self._done.append((job.callbacks, error))
                cv.notify_all()

    def run_callbacks(self) -> int:
        """Call the callbacks of finished writes (in this thread); returns how many. A
        failed write's callbacks run newest first, so undo steps unwind in order."""
        if not self._done:
            return 0
        with self._cv:
            done = list(self._done)
            self._done.clear()
        n = 0
        for callbacks, error in done:
            order = callbacks if error is None else reversed(callbacks)
            for cb in order:
                n += 1
                self.outstanding -= 1
                if cb is not None:
                    cb(error)
        return n

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until every submitted write has finished (then run the callbacks);
        False if ``timeout_s`` passed first."""
        with self._cv:
            ok = self._cv.wait_for(lambda: not self._pending and self._inflight is None,
                                   timeout_s)
        self.run_callbacks()
        return ok

    def close(self, timeout_s: float = 30.0) -> None:
        """Finish the writes already submitted, then stop the thread (callbacks that
        have not run are dropped: nobody is left to answer)."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        t = self._thread
        if t is not None:
            t.join(timeout_s)
