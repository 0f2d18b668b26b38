"""ArduPilot's DataFlash binary log format (the ``.bin`` of MAVExplorer, UAV Log Viewer and
pymavlink's ``DFReader``), written off the flight loop, and the log directory as
ArduPilot keeps it.

The format (libraries/AP_Logger/LogStructure.h): a stream of messages, each ``0xA3 0x95``,
a one-byte type and the packed little-endian fields of that type. Type 128 (FMT) defines
every type (name, length, format characters, column labels) before its first use; UNIT,
MULT and FMTU give each column a unit and a multiplier, so that viewers show units.

Writing (:class:`DataFlashWriter`): messages are packed with :mod:`struct` into one
preallocated buffer in the caller's thread (the flight loop: a ``pack_into``, no file
work); a full block (:data:`BLOCK_BYTES`) or :meth:`DataFlashWriter.flush` hands the
bytes to a background thread that appends them to the file (``os.write``: in the
kernel's page cache at once, so a ``kill -9`` loses only the block not yet handed over)
and fsyncs at most every :data:`FSYNC_INTERVAL_S`. Blocks end on message boundaries, so a
log cut anywhere by a crash reads up to its last whole message.

The directory (:class:`LogDirectory`, AP_Logger_File.cpp): files ``NNNNNNNN.BIN``
(eight digits) and ``LASTLOG.TXT`` holding the newest log's number; numbers go 1, 2, …
LOG_MAX_FILES, then start again at 1, overwriting the oldest (rotation by count). The
log protocol's list entries 1..num_logs are the logs from the oldest to the newest.
"""

from __future__ import annotations

import os
import re
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

HEAD = b"\xa3\x95"
FMT_TYPE = 128

# format character → struct code (LogStructure.h "Format characters")
_STRUCT = {
    "a": "32h", "b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f",
    "d": "d", "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I",
    "L": "i", "M": "B", "q": "q", "Q": "Q",
}

UNITS: dict[str, str] = {
    "-": "", "?": "UNKNOWN", "A": "A", "a": "Ah", "d": "deg", "b": "B", "k": "deg/s",
    "D": "deglatitude", "e": "deg/s/s", "E": "rad/s", "G": "Gauss", "h": "degheading",
    "i": "A.s", "J": "W.s", "l": "l", "L": "rad/s/s", "m": "m", "n": "m/s", "o": "m/s/s",
    "O": "degC", "%": "%", "S": "satellites", "s": "s", "q": "rpm", "r": "rad",
    "U": "deglongitude", "u": "ppm", "v": "V", "P": "Pa", "w": "Ohm", "W": "Watt",
    "X": "W.h", "y": "l/s", "Y": "us", "z": "Hz", "#": "instance",
    # the emulator's own (ArduPilot's table has no force or torque unit)
    "N": "N", "T": "N.m",
}
"""Unit ids (LogStructure.h log_Units, plus N and T for the controller's efforts)."""

MULTIPLIERS: dict[str, float] = {
    "-": 0.0, "?": 1.0, "2": 1e2, "1": 1e1, "0": 1e0, "A": 1e-1, "B": 1e-2, "C": 1e-3,
    "D": 1e-4, "E": 1e-5, "F": 1e-6, "G": 1e-7, "I": 1e-9, "!": 3.6, "/": 3600.0,
}
"""Multiplier ids (LogStructure.h log_Multipliers)."""


@dataclass(frozen=True, slots=True)
class LogFormat:
    """One message type: ``packer`` packs header + fields (``pack_into(buf, ofs, 0xA3,
    0x95, type, *fields)``)."""

    type: int
    name: str
    fmt: str
    labels: str
    units: str
    mults: str
    packer: struct.Struct

    @property
    def length(self) -> int:
        """Bytes of one message, header included."""
        return self.packer.size


def log_format(type_id: int, name: str, fmt: str, labels: str, units: str = "",
               mults: str = "") -> LogFormat:
    """Declare a message type (checks what ArduPilot's structure checks: lengths)."""
    n = len(fmt)
    if len(labels.split(",")) != n:
        raise ValueError(f"{name}: {n} format characters but {labels.count(',') + 1} labels")
    if (units and len(units) != n) or (mults and len(mults) != n):
        raise ValueError(f"{name}: units/multipliers must have one character per field")
    if len(name) > 4 or n > 16 or len(labels) > 64:
        raise ValueError(f"{name}: name ≤ 4, format ≤ 16, labels ≤ 64 characters")
    packer = struct.Struct("<BBB" + "".join(_STRUCT[c] for c in fmt))
    return LogFormat(type_id, name, fmt, labels, units, mults, packer)


FMT = log_format(FMT_TYPE, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", "-b---",
                 "-----")
UNIT = log_format(35, "UNIT", "QbZ", "TimeUS,Id,Label", "s--", "F--")
FMTU = log_format(34, "FMTU", "QBNN", "TimeUS,FmtType,UnitIds,MultIds", "s---", "F---")
MULT = log_format(36, "MULT", "Qbd", "TimeUS,Id,Mult", "s--", "F--")
PARM = log_format(32, "PARM", "QNff", "TimeUS,Name,Value,Default", "s---", "F---")
MSG = log_format(33, "MSG", "QZ", "TimeUS,Message", "s-", "F-")
COMMON = (FMT, UNIT, FMTU, MULT, PARM, MSG)

BLOCK_BYTES = 16 * 1024
"""Bytes packed before the buffer is handed to the writer thread."""
BUFFER_BYTES = 256 * 1024
"""The preallocated buffer; more than this between two hand-overs is dropped (counted)."""
FSYNC_INTERVAL_S = 2.0
"""The writer thread fsyncs the open log at most this often [s, wall clock]."""


class _FileThread:
    """One background thread doing every file operation of the log, in order: open a new
    log, append blocks, close, and any other callable (LASTLOG.TXT, erase)."""

    def __init__(self, name: str = "mavquad-dataflash") -> None:
        self._cv = threading.Condition()
        self._jobs: deque[tuple[str, object]] = deque()
        self._busy = False
        self._thread: threading.Thread | None = None
        self._fd: int | None = None
        self._last_sync = 0.0
        self._name = name
        self.errors: list[str] = []
        """What went wrong (OSError texts), for the owner to report; kept short."""
        self.bytes_written = 0

    def put(self, kind: str, arg: object = None) -> None:
        with self._cv:
            self._jobs.append((kind, arg))
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name=self._name,
                                                daemon=True)
                self._thread.start()
            self._cv.notify_all()

    @property
    def idle(self) -> bool:
        """Nothing queued and nothing under way (a plain read, cheap)."""
        return not self._jobs and not self._busy

    def wait(self, timeout_s: float | None = None) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: not self._jobs and not self._busy, timeout_s)

    def _run(self) -> None:
        cv = self._cv
        while True:
            with cv:
                while not self._jobs:
                    cv.wait()
                kind, arg = self._jobs.popleft()
                self._busy = True
            try:
                self._do(kind, arg)
            except OSError as exc:
                if len(self.errors) < 16:
                    self.errors.append(f"{kind}: {exc.strerror or exc}")
            finally:
                with cv:
                    self._busy = False
                    cv.notify_all()
            if kind == "stop":
                return

    def _do(self, kind: str, arg: object) -> None:
        if kind == "open":
            self._close()
            path = Path(str(arg))
            path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
            self._last_sync = time.monotonic()
        elif kind == "data":
            if self._fd is None:
                return
            data = memoryview(arg)  # type: ignore[arg-type]
            while data:
                n = os.write(self._fd, data)
                data = data[n:]
                self.bytes_written += n
            now = time.monotonic()
            if now - self._last_sync >= FSYNC_INTERVAL_S:
                self._last_sync = now
                os.fsync(self._fd)
        elif kind == "close" or kind == "stop":
            self._close()
        elif kind == "call":
            arg()  # type: ignore[operator]

    def _close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


class DataFlashWriter:
    """Packs messages into a preallocated buffer (caller's thread) and appends them to
    the open log from a background thread (module docstring).

    ``write(fmt, *fields)`` costs one ``struct.pack_into``; formats are defined (FMT and
    FMTU) in the log the first time they are written, or all at once by :meth:`open`."""

    def __init__(self, formats: Iterable[LogFormat] = ()) -> None:
        self.formats: dict[int, LogFormat] = {f.type: f for f in COMMON}
        for f in formats:
            if f.type in self.formats and self.formats[f.type] != f:
                raise ValueError(f"log type {f.type} declared twice")
            self.formats[f.type] = f
        self.buf = bytearray(BUFFER_BYTES)
        self.n = 0
        self.dropped = 0
        """Messages dropped because the buffer was full."""
        self.path: Path | None = None
        self._io = _FileThread()

    # -- life cycle
    @property
    def is_open(self) -> bool:
        return self.path is not None

    def open(self, path: Path, time_us: int) -> None:
        """Start a new log at ``path`` (truncated if it exists) with every format, unit
        and multiplier defined at its head (as AP_Logger's startup messages)."""
        self.close()
        self.path = Path(path)
        self._io.put("open", self.path)
        for f in self.formats.values():
            self._write_fmt(f)
        for uid, label in UNITS.items():
            self.write(UNIT, time_us, ord(uid), label.encode())
        for mid, mult in MULTIPLIERS.items():
            self.write(MULT, time_us, ord(mid), mult)
        for f in self.formats.values():
            if f.units:
                self.write(FMTU, time_us, f.type, f.units.encode(), f.mults.encode())

    def _write_fmt(self, f: LogFormat) -> None:
        self.write(FMT, f.type, f.length, f.name.encode(), f.fmt.encode(),
                   f.labels.encode())

    def close(self) -> None:
        """Hand over what is buffered and close the log (in the background)."""
        if self.path is None:
            return
        self.flush()
        self._io.put("close")
        self.path = None

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Close, finish every file operation and stop the thread (a later write opens
        no file: :meth:`open` starts again)."""
        self.close()
        if self._io._thread is None or not self._io._thread.is_alive():
            return
        self._io.put("stop")
        self._io.wait(timeout_s)

    # -- writing (the flight loop)
    def write(self, fmt: LogFormat, *fields: object) -> None:
        """Append one message (dropped, and counted, while no log is open: callers check
        :attr:`is_open` first where it matters)."""
        n = self.n
        size = fmt.packer.size
        if n + size > BUFFER_BYTES:
            self.flush()
            n = 0
            if size > BUFFER_BYTES:
                self.dropped += 1
                return
        fmt.packer.pack_into(self.buf, n, 0xA3, 0x95, fmt.type, *fields)
        n += size
        self.n = n
        if n >= BLOCK_BYTES:
            self.flush()

    def flush(self) -> None:
        """Hand what is buffered to the writer thread (a copy of the used bytes)."""
        if self.n and self.path is not None:
            self._io.put("data", bytes(memoryview(self.buf)[: self.n]))
        self.n = 0

    # -- the background thread, for the owner
    def run_in_background(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` in the writer thread, after every file operation queued so far."""
        self._io.put("call", fn)

    @property
    def idle(self) -> bool:
        """Every handed-over block is in the file (a cheap read)."""
        return self._io.idle

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until every queued file operation is done; False on time-out."""
        return self._io.wait(timeout_s)

    @property
    def errors(self) -> list[str]:
        return self._io.errors

    @property
    def bytes_written(self) -> int:
        return self._io.bytes_written


# --------------------------------------------------------------------------- the directory

_LOG_NAME = re.compile(r"^(\d+)\.BIN$")
LASTLOG = "LASTLOG.TXT"


class LogDirectory:
    """The logs in one directory, numbered as AP_Logger_File numbers them."""

    def __init__(self, path: Path, max_files: Callable[[], int] = lambda: 500) -> None:
        self.path = Path(path)
        self.max_files = max_files

    def file_of(self, log_num: int) -> Path:
        """``NNNNNNNN.BIN`` (AP_Logger_File::_log_file_name)."""
        return self.path / f"{int(log_num):08d}.BIN"

    def read_lastlog(self) -> tuple[int, bool]:
        """(the newest log's number or 0, marked for discard — LOG_DISARMED 3); (0,
        False) when there is no LASTLOG.TXT. Any other OSError (EMFILE, EIO) is raised:
        taken as "no log yet" it would make the next log number 1 and truncate a log
        that exists."""
        try:
            text = (self.path / LASTLOG).read_text(encoding="ascii", errors="replace")
        except FileNotFoundError:
            return 0, False
        m = re.match(r"\s*(\d+)(D?)", text)
        if not m:
            return 0, False
        return int(m.group(1)), bool(m.group(2))

    def write_lastlog(self, log_num: int, discard: bool = False) -> None:
        """LASTLOG.TXT: ``N\\r\\n`` or ``ND\\r\\n`` (AP_Logger_File::write_lastlog_file),
        written atomically."""
        from mavquad.flightcore.storage import write_atomic

        write_atomic(self.path / LASTLOG, f"{int(log_num)}{'D' if discard else ''}\r\n")

    def numbers(self) -> list[int]:
        """Log numbers present, 1..LOG_MAX_FILES (AP_Logger_File::dirent_to_log_num)."""
        top = self.max_files()
        try:
            names = os.listdir(self.path)
        except OSError:
            return []
        out = []
        for name in names:
            m = _LOG_NAME.match(name)
            if m and 0 < int(m.group(1)) <= top:
                out.append(int(m.group(1)))
        return sorted(out)

    def entries(self) -> list[int]:
        """Log numbers in list-entry order, oldest first: after a wrap the numbers above
        LASTLOG's come first (AP_Logger_File::find_oldest_log / get_num_logs)."""
        try:
            last, _ = self.read_lastlog()
        except OSError:
            last = 0  # (a listing only: by number)
        nums = self.numbers()
        return [n for n in nums if n > last] + [n for n in nums if n <= last]

    def next_number(self) -> int:
        """The number of the next log (AP_Logger_File::start_new_log): LASTLOG's + 1 (an
        empty newest log is reused), back to 1 after LOG_MAX_FILES. OSError when the
        directory cannot be read (no number is guessed)."""
        last, _ = self.read_lastlog()
        try:
            size = self.file_of(last).stat().st_size if last else 0
        except FileNotFoundError:
            size = 0
        if size > 0 or last == 0:
            last += 1
        if last > self.max_files():
            last = 1
        return last

    def info(self, log_num: int) -> tuple[int, int]:
        """(size [bytes], modification time [UNIX s]) of a log; (0, 0) if it is gone."""
        try:
            st = self.file_of(log_num).stat()
        except OSError:
            return 0, 0
        return st.st_size, int(st.st_mtime)

    def erase_all(self) -> None:
        """Remove every log and LASTLOG.TXT (AP_Logger_File::erase_next)."""
        try:
            names = os.listdir(self.path)
        except OSError:
            return
        for name in names:
            if _LOG_NAME.match(name) or name == LASTLOG:
                try:
                    os.unlink(self.path / name)
                except OSError:
                    pass
