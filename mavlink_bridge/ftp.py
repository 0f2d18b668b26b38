"""A read-only MAVFTP server (FILE_TRANSFER_PROTOCOL), as ArduPilot's.

What it serves (paths as a ground station types them; a leading ``/`` is optional):

``/``
    ``APM`` (when the vehicle has a log directory) and ``@PARAM``.
``@PARAM/param.pck``
    Every parameter of the flight core's ParamStore in ArduPilot's packed format
    (:func:`pack_params`; libraries/AP_Filesystem/AP_Filesystem_Param.cpp), built when
    the file is opened, with the query strings ArduPilot takes: ``?withdefaults=1``
    (magic 0x671c, each parameter that differs from its default followed by the
    default), ``?start=N`` and ``?count=C`` (a slice; ``num_params`` then counts it).
    QGroundControl, MAVProxy (``param ftp``, and at connect) and Mission Planner fetch
    all parameters this way in one burst instead of one PARAM_VALUE each. Opening it
    sends the version banner STATUSTEXT to the client, as ArduPilot does.
``/APM/LOGS/``
    The vehicle's log directory (``log_dir``: the DataFlash ``NNNNNNNN.BIN`` files), where
    an ArduPilot board's SD card has its logs. Regular files and subdirectories directly
    below it, sorted by name; nothing outside it is ever reached (``..`` or a symbolic
    link that leads out is "not found").

The protocol (https://mavlink.io/en/services/ftp.html, and ArduPilot's
libraries/GCS_MAVLink/GCS_FTP.cpp, whose behaviour is copied where the two differ in
what a client sees):

- Every reply has ``seq`` = request ``seq`` + 1 (mod 2^16), the request's session and
  ``req_opcode``, and goes to the requesting system/component on the link it came from.
- Sessions are numbered by the client (ArduPilot master's multi-session GCS_FTP): the
  session byte of OpenFileRO names the session, per sender (link, address, system,
  component). At most ``MAX_SESSIONS`` may hold an open file; another open is refused
  with NoSessionsAvailable unless the oldest one has been idle ``SESSION_TIMEOUT_S``
  (it is then closed and reused). A session idle ``SESSION_KILL_S`` is closed.
  The table of sessions is bounded: ``MAX_KNOWN_SESSIONS`` in all and
  ``MAX_PEER_SESSIONS`` per peer (link and address, whatever system ids it uses); a
  request on a new session when the table is full and no idle session (no file, no
  work under way) can be forgotten is refused with NoSessionsAvailable and creates
  nothing. A session in the table is never dropped while it has a file open or work
  under way.
- Work spread over ticks (bursts, CRCs) is shared between peers in turn, a step each
  (a burst packet, a CRC chunk), so one peer's CRCs cannot starve another's download.
  A request repeated while its CRC is still being computed is not started again.
- A request repeated byte for byte on its session (the client missed the reply and
  sent it again with the same sequence number) is answered with the reply already sent,
  not executed again; a repeated BurstReadFile is a new burst from its offset, as on
  ArduPilot.
- ListDirectory: entries ``F<name>\\t<size>\\0`` and ``D<name>\\0``, as many as fit in 239
  bytes, from entry ``offset``; past the last entry, NAK EndOfFile.
- OpenFileRO answers the file's size (4 bytes, exact: the parameter file is built at
  once); ReadFile ``size`` bytes at ``offset``; BurstReadFile streams packets of
  ``size`` bytes (239 when 0) from ``offset``, at most ``BURST_PACKETS`` per request,
  the last with ``burst_complete``, then a NAK EndOfFile when the file ended. Bursts
  are bounded per flight-loop tick (:meth:`FtpServer.pump`: ``PACKETS_PER_PUMP``
  packets, ``PUMP_BUDGET_S``) and paced in wall time: a third of a serial link's
  bandwidth (as GCS_FTP.cpp), and on UDP/TCP ``NETWORK_BURST_BPS`` to a new client,
  halved when it has to fill gaps and raised with each clean burst.
- CalcFileCRC32: ArduPilot's crc_crc32 (the reflected 0xEDB88320 table from a zero seed,
  no final inversion: :func:`ap_crc32`), computed over ticks for a large file.
- NAKs: InvalidDataSize (a path whose length disagrees with ``size``), FileNotFound (no
  such path), FailErrno with errno ENOTDIR/EISDIR/EINVAL (a file listed, a directory
  opened, a bad query), EndOfFile, InvalidSession (ReadFile/BurstReadFile/WriteFile on a
  session with no open file: the spec's "session is not currently open"; ArduPilot
  master says FileNotFound there), Fail (OpenFileRO on a session that already has a
  file open, WriteFile on a read-only session), NoSessionsAvailable, UnknownCommand (an
  opcode it does not know, such as PX4's ListDirectoryWithTime 16; MAVProxy then lists
  without times).
- Read-only: CreateFile, OpenFileWO, CreateDirectory and TruncateFile are answered
  FailErrno with errno EROFS (30), which is what ArduPilot answers for its read-only
  @ROMFS (AP_Filesystem_ROMFS::open); RemoveFile, RemoveDirectory and Rename the same
  for a path that exists and FileNotFound for one that does not.

Every refusal but EndOfFile is logged (one line per kind per ``REPORT_INTERVAL_S``).
"""

from __future__ import annotations

import errno
import os
import struct
import time
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.mavlink_bridge.links import Source, is_loopback
from mavquad.mavlink_bridge.throttle import Throttle

M = mavlink

# opcodes (MAV_FTP_OPCODE)
OP_NONE = 0
OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_LIST_DIRECTORY = 3
OP_OPEN_FILE_RO = 4
OP_READ_FILE = 5
OP_CREATE_FILE = 6
OP_WRITE_FILE = 7
OP_REMOVE_FILE = 8
OP_CREATE_DIRECTORY = 9
OP_REMOVE_DIRECTORY = 10
OP_OPEN_FILE_WO = 11
OP_TRUNCATE_FILE = 12
OP_RENAME = 13
OP_CALC_FILE_CRC32 = 14
OP_BURST_READ_FILE = 15
OP_ACK = 128
OP_NAK = 129

# NAK codes (MAV_FTP_ERR)
ERR_FAIL = 1
ERR_FAIL_ERRNO = 2
ERR_INVALID_DATA_SIZE = 3
ERR_INVALID_SESSION = 4
ERR_NO_SESSIONS_AVAILABLE = 5
ERR_EOF = 6
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_EXISTS = 8
ERR_FILE_PROTECTED = 9
ERR_FILE_NOT_FOUND = 10

OPCODE_NAMES = {
    OP_NONE: "None", OP_TERMINATE_SESSION: "TerminateSession",
    OP_RESET_SESSIONS: "ResetSessions", OP_LIST_DIRECTORY: "ListDirectory",
    OP_OPEN_FILE_RO: "OpenFileRO", OP_READ_FILE: "ReadFile", OP_CREATE_FILE: "CreateFile",
    OP_WRITE_FILE: "WriteFile", OP_REMOVE_FILE: "RemoveFile",
    OP_CREATE_DIRECTORY: "CreateDirectory", OP_REMOVE_DIRECTORY: "RemoveDirectory",
    OP_OPEN_FILE_WO: "OpenFileWO", OP_TRUNCATE_FILE: "TruncateFile", OP_RENAME: "Rename",
    OP_CALC_FILE_CRC32: "CalcFileCRC32", OP_BURST_READ_FILE: "BurstReadFile",
}

HEADER = struct.Struct("<HBBBBBBI")
"""seq_number, session, opcode, size, req_opcode, burst_complete, padding, offset."""
PAYLOAD_LEN = 251
DATA_MAX = PAYLOAD_LEN - HEADER.size
"""Data bytes per packet (239)."""

MAX_SESSIONS = 5
"""Sessions that may hold an open file at once (ArduPilot's AP_MAVLINK_FTP_MAX_SESSIONS)."""
SESSION_TIMEOUT_S = 3.0
"""A session idle this long may be taken over by a new one [s, wall clock]
(GCS_FTP.cpp FTP_SESSION_TIMEOUT)."""
SESSION_KILL_S = 20.0
"""A session idle this long is closed [s, wall clock] (FTP_SESSION_KILL_TIMEOUT)."""
BURST_PACKETS = 2000
"""Packets one BurstReadFile request sends at most (GCS_FTP.cpp's transfer_size)."""
PACKETS_PER_PUMP = 8
"""Burst packets sent in one flight-loop tick at most (all bursts together)."""
PUMP_BUDGET_S = 0.0003
"""Wall time one :meth:`FtpServer.pump` may spend before it leaves the rest for the next
tick [s] (one packet costs ~0.06-0.1 ms of Python: pymavlink's packing and its CRC; at
400 Hz this still moves ~300 kB/s)."""
CRC_CHUNK = 65536
"""Bytes read per step of a CRC over a log file (steps run within PUMP_BUDGET_S)."""
PACKET_BYTES = 12 + 3 + PAYLOAD_LEN
"""A full FILE_TRANSFER_PROTOCOL packet on the wire: MAVLink 2 header and checksum,
target bytes, payload [bytes]."""
NETWORK_BURST_BPS = 200_000.0
"""Starting burst rate to a client on UDP or TCP [bytes/s, wall clock]. A Python client
(MAVProxy, pymavlink) busy with telemetry too cannot read much faster without its socket
buffer overflowing, and each packet lost costs it a ReadFile round trip to fill; the rate
adapts per client (:meth:`FtpServer._loss`): halved when the client starts filling the
gaps of a burst, raised a quarter with each burst it asks for without having lost any."""
NETWORK_BURST_MIN_BPS = 10_000.0
NETWORK_BURST_MAX_BPS = 2_000_000.0
LOSS_HOLD_S = 0.3
"""After a cut of the rate, gap reads in this time are the same loss [s, wall clock]."""
NETWORK_BURST_BYTES = 8 * PACKET_BYTES
"""Bytes a network burst may send at once (a tick's worth after a pause)."""
SERIAL_SHARE = 1.0 / 3.0
"""Share of a serial link's bandwidth a burst may use (GCS_FTP.cpp burst_delay_ms: a
third, so that telemetry and the client's requests still get through)."""
REPORT_INTERVAL_S = 5.0
"""One log line per kind of refusal per this time [s, wall clock]."""
MAX_KNOWN_SESSIONS = 64
"""Session entries remembered (with their last reply) before idle ones are forgotten;
with none idle, a new session is refused (NoSessionsAvailable)."""
MAX_PEER_SESSIONS = 8
"""Session entries one peer (link and address) may hold; its oldest idle one is forgotten
for a new one, and with none idle the new one is refused. A ground station uses one or
two; this bounds one peer's files, CRCs and bursts under way."""

PARAM_PCK_MAGIC = 0x671B
PARAM_PCK_MAGIC_DEFAULTS = 0x671C
AP_PARAM_INT32 = 3
AP_PARAM_FLOAT = 4
_TYPE_FORMATS = {1: "<b", 2: "<h", 3: "<i", 4: "<f"}

LOG_DIR_PATH = "APM/LOGS"
"""Where the log directory appears (an ArduPilot board's SD card: /APM/LOGS)."""

Send = Callable[[Source, Any], None]


class FtpError(Exception):
    """A request that gets a NAK: ``code`` (MAV_FTP_ERR) and, for FailErrno, ``errno``."""

    def __init__(self, code: int, err: int = 0, why: str = "") -> None:
        super().__init__(why)
        self.code = code
        self.errno = err
        self.why = why

    def data(self) -> bytes:
        if self.code == ERR_FAIL_ERRNO:
            return bytes((ERR_FAIL_ERRNO, self.errno & 0xFF))
        return bytes((self.code,))


def _os_error(exc: OSError, why: str) -> FtpError:
    """GCS_FTP::error's translation of errno: ENOENT is FileNotFound, EEXIST
    FileExists, anything else FailErrno with the errno."""
    if exc.errno == errno.ENOENT:
        return FtpError(ERR_FILE_NOT_FOUND, why=why)
    if exc.errno == errno.EEXIST:
        return FtpError(ERR_FILE_EXISTS, why=why)
    return FtpError(ERR_FAIL_ERRNO, exc.errno or errno.EIO, why)


# --------------------------------------------------------------------------- CRC


def ap_crc32(data: bytes, crc: int = 0) -> int:
    """ArduPilot's crc_crc32(crc, buf, size) (libraries/AP_Math/crc.cpp): the reflected
    0xEDB88320 table from seed ``crc`` with no inversion before or after, which is what
    CalcFileCRC32 answers (seed 0) and what MAVProxy's and MAVSDK's clients compute.
    zlib's CRC-32 inverts on the way in and out; seeding it with the inverse and
    inverting its result cancels both."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


# --------------------------------------------------------------------------- param.pck


@dataclass(frozen=True, slots=True)
class PackedParam:
    """One entry of a param.pck file."""

    name: str
    value: float
    ptype: int
    """AP_Param type: 1 INT8, 2 INT16, 3 INT32, 4 FLOAT."""
    default: float | None = None
    """The default, when the file was asked ``?withdefaults=1`` and the value differs."""


def pack_params(store: Any, *, with_defaults: bool = False, start: int = 0,
                count: int = 0, block: int = DATA_MAX) -> bytes:
    """``store`` (a ParamStore) as ArduPilot's @PARAM/param.pck (AP_Filesystem_Param.cpp).

    Header ``<HHH``: magic (0x671b, or 0x671c when ``with_defaults``), num_params (in the
    file), total_params. Then per parameter, in index order from ``start`` (``count``
    of them, 0 for all): a byte ``type | flags << 4`` (type 3 INT32 for an integer
    parameter, 4 FLOAT otherwise, as PARAM_VALUE types them; flag 1: a default follows),
    a byte ``common_len | (name_len - 1) << 4`` (name bytes shared with the previous
    name, then the rest of the name), the value little-endian, and the default when
    flagged. Zero pad bytes go before an entry whose value would otherwise cross a
    ``block``-byte boundary of the file (reads of one size can then be re-fetched without
    splitting a value), as ArduPilot pads for the first read's size; the file is built
    whole here, so any read size gets the same bytes.

    Raises ValueError when ``start`` is at or past the end (ArduPilot: EINVAL)."""
    names = store.names()
    total = len(names)
    if start >= total or start < 0 or count < 0:
        raise ValueError(f"start {start} outside 0..{total - 1}")
    chosen = names[start:] if count == 0 else names[start:start + count]
    out = bytearray(struct.pack("<HHH", PARAM_PCK_MAGIC_DEFAULTS if with_defaults
                                else PARAM_PCK_MAGIC, len(chosen), total))
    last = b""
    for name in chosen:
        d = store.definition(name)
        raw = name.encode("ascii", "replace")[:16]
        if d.is_int:
            ptype, fmt = AP_PARAM_INT32, "<i"
            value = struct.pack(fmt, int(round(store.get(name))))
            default = struct.pack(fmt, int(round(d.default)))
        else:
            ptype, fmt = AP_PARAM_FLOAT, "<f"
            value = struct.pack(fmt, store.get(name))
            default = struct.pack(fmt, d.default)
        add_default = with_defaults and value != default
        common = 0
        limit = min(len(raw), len(last), 15)
        while common < limit and raw[common] == last[common]:
            common += 1
        if common == len(raw):  # the name is a prefix of the last one: send one byte
            common -= 1
        rest = raw[common:]
        type_len = len(value)
        packed_len = 2 + len(rest) + type_len * (2 if add_default else 1)
        if type_len > 1:
            ofs_mod = (len(out) + packed_len) % block
            if 0 < ofs_mod < type_len:
                out += bytes(type_len - ofs_mod)
        out.append(ptype | (int(add_default) << 4))
        out.append(common | ((len(rest) - 1) << 4))
        out += rest
        out += value
        if add_default:
            out += default
        last = raw
    return bytes(out)


def unpack_params(data: bytes) -> tuple[int, int, int, list[PackedParam]]:
    """Decode a param.pck file: (magic, num_params, total_params, entries), the way
    MAVProxy's param_ftp.ftp_param_decode reads it. Raises ValueError on a malformed
    file. QGroundControl's ParameterManager::_parseParamFile is stricter: it also refuses
    a file whose num_params differs from total_params (a ``?start=``/``?count=`` slice)
    and one with entries past num_params (tests/test_qgc_connect.py replays it)."""
    if len(data) < 6:
        raise ValueError("shorter than the header")
    magic, num, total = struct.unpack_from("<HHH", data)
    if magic not in (PARAM_PCK_MAGIC, PARAM_PCK_MAGIC_DEFAULTS):
        raise ValueError(f"bad magic 0x{magic:04x}")
    with_defaults = magic == PARAM_PCK_MAGIC_DEFAULTS
    i = 6
    last = b""
    out: list[PackedParam] = []
    n = len(data)
    while i < n:
        if data[i] == 0:  # pad
            i += 1
            continue
        if i + 2 > n:
            raise ValueError("truncated entry")
        ptype = data[i] & 0x0F
        flags = data[i] >> 4
        common = data[i + 1] & 0x0F
        name_len = (data[i + 1] >> 4) + 1
        fmt = _TYPE_FORMATS.get(ptype)
        if fmt is None:
            raise ValueError(f"bad type {ptype}")
        if common > len(last):
            raise ValueError("common length longer than the last name")
        i += 2
        name = last[:common] + data[i:i + name_len]
        i += name_len
        size = struct.calcsize(fmt)
        has_default = with_defaults and bool(flags & 1)
        need = size * (2 if has_default else 1)
        if i + need > n:
            raise ValueError("truncated value")
        (value,) = struct.unpack_from(fmt, data, i)
        default = struct.unpack_from(fmt, data, i + size)[0] if has_default else None
        i += need
        out.append(PackedParam(name.decode("ascii", "replace"), float(value), ptype,
                               None if default is None else float(default)))
        last = name
    if len(out) != num:
        raise ValueError(f"{len(out)} entries, header says {num}")
    return magic, num, total, out


def _param_query(query: str) -> tuple[bool, int, int]:
    """``withdefaults``, ``start``, ``count`` from a param.pck query string (unknown
    keys ignored, as AP_Filesystem_Param::open skips them); ValueError when a value is
    not a number in range (ArduPilot: EINVAL)."""
    with_defaults, start, count = False, 0, 0
    for item in query.split("&"):
        key, _, value = item.partition("=")
        if key not in ("withdefaults", "start", "count"):
            continue
        if not (value.isascii() and value.isdigit()):  # (str.isdigit takes "٣" too)
            raise ValueError(f"{key}={value!r}")
        v = int(value)
        if key == "withdefaults":
            if v > 1:
                raise ValueError(f"withdefaults={v}")
            with_defaults = v == 1
        elif v >= 0xFFFF:
            raise ValueError(f"{key}={v}")
        elif key == "start":
            start = v
        else:
            count = v
    return with_defaults, start, count


# --------------------------------------------------------------------------- tree


class _Open:
    """An open file: the bytes of a generated one, or a real file read with pread."""

    __slots__ = ("data", "fd", "size", "name")

    def __init__(self, name: str, data: bytes | None = None, fd: int | None = None,
                 size: int = 0) -> None:
        self.name = name
        self.data = data
        self.fd = fd
        self.size = len(data) if data is not None else size

    def read(self, offset: int, n: int) -> bytes:
        if self.data is not None:
            return self.data[offset:offset + n]
        assert self.fd is not None
        return os.pread(self.fd, n, offset)

    def close(self) -> None:
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = None


@dataclass(slots=True)
class _Node:
    kind: str
    """"root", "params", "apm", "logs" (directories), "pck" (the parameter file),
    "dir" or "file" (below the log directory)."""
    path: Path | None = None
    query: str = ""


# --------------------------------------------------------------------------- sessions


@dataclass(slots=True)
class _Session:
    key: tuple
    ident: int
    src: Source
    file: _Open | None = None
    last_s: float = 0.0
    last_request: bytes = b""
    """The payload of the request the cached reply answers."""
    last_reply: bytes | None = None
    bursts: int = 0
    """BurstReadFile requests on the open file."""

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None
        self.bursts = 0


@dataclass(slots=True, eq=False)
class _Job:
    """Work spread over ticks for one session: a burst or a CRC."""

    session: _Session
    src: Source
    opcode: int
    seq: int
    """The sequence number of the next reply."""
    offset: int
    size: int = DATA_MAX
    sent: int = 0
    request: bytes = b""
    """The request's payload (a CRC's reply is cached against it)."""
    crc: int = 0
    crc_file: _Open | None = None
    eof_next: bool = False
    """The file ended in the last packet: the EndOfFile NAK comes next."""
    tokens: float = 0.0
    """Serial links: bytes the burst may send now."""
    refill_s: float = field(default=0.0)


class FtpServer:
    """MAVFTP for one vehicle (module docstring): ``handle`` each FILE_TRANSFER_PROTOCOL
    addressed to it, ``pump`` while ``busy``."""

    def __init__(self, params: Any, send: Send, log: Callable[[str], None], *,
                 log_dir: Path | None = None,
                 banner: Callable[[Source], None] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.params = params
        self._send = send
        self.log_dir = None if log_dir is None else Path(log_dir)
        """The vehicle's log directory, served as /APM/LOGS (None: no APM directory)."""
        self._banner = banner
        self.wall_clock = wall_clock
        self._sessions: dict[tuple, _Session] = {}
        self._jobs: list[_Job] = []
        self._pck_cache: dict[tuple, tuple[tuple, bytes]] = {}
        self._request = b""
        """The payload of the request being handled."""
        self._turn = 0
        """Rotates which peer's work goes first in :meth:`pump`."""
        self._rates: dict[tuple, list[float]] = {}
        """Per client (Source.key()): [burst rate bytes/s, time of the last cut, lost
        since the last burst request (0/1)]."""
        self.busy = False
        """A burst or CRC is under way (the bridge then calls :meth:`pump` every tick)."""
        self._report = Throttle(log, REPORT_INTERVAL_S, clock=lambda: self.wall_clock())
        self.requests = 0
        self.naks = 0
        self.packets_sent = 0

    # ------------------------------------------------------------------ input
    def handle(self, m: Any, src: Source) -> None:
        """One FILE_TRANSFER_PROTOCOL request from ``src`` (already known to be for this
        vehicle): answered at once, or started as a job for :meth:`pump`."""
        payload = bytes(bytearray(m.payload))
        if len(payload) < PAYLOAD_LEN:
            payload += bytes(PAYLOAD_LEN - len(payload))
        seq, ident, opcode, size, _req, _burst, _pad, offset = HEADER.unpack_from(payload)
        data = payload[HEADER.size:]
        if opcode in (OP_ACK, OP_NAK):
            return  # a reply, not a request (GCS_FTP eats these)
        self.requests += 1
        now = self.wall_clock()
        self._expire(now)
        if opcode == OP_RESET_SESSIONS:
            # every session of this sender ends; always ACKed
            owner = src.key()
            for key in [k for k, s in self._sessions.items() if k[0] == owner]:
                self._end(self._sessions.pop(key))
            self._reply(src, seq + 1, ident, OP_ACK, opcode, 0, b"")
            return
        key = (src.key(), ident)
        sess = self._sessions.get(key)
        if sess is None:
            if not self._make_room(_peer(src)):
                self.naks += 1
                self._report(("table", 0), f"mavftp: session {ident} from {src.sysid}/"
                             f"{src.compid} refused: {len(self._sessions)} sessions known, "
                             "none idle")
                self._reply(src, seq + 1, ident, OP_NAK, opcode, offset,
                            bytes((ERR_NO_SESSIONS_AVAILABLE,)))
                return
            sess = _Session(key, ident, src, last_s=now)
            self._sessions[key] = sess
        sess.src = src
        if sess.last_request == payload and sess.last_reply is not None:
            # the client missed our reply and asked again: the same reply, not a re-run
            # (GCS_FTP.cpp matches the sequence number only; MAVSDK starts every
            # operation at sequence 0, so two CRCs of different files would get the same
            # answer: here the whole request must be the same)
            sess.last_s = now
            self._send_payload(src, sess.last_reply)
            return
        if any(j.session is sess and j.opcode == OP_CALC_FILE_CRC32 and j.request == payload
               for j in self._jobs):
            sess.last_s = now
            return  # asked again while its CRC is being computed: the answer is coming
        self._request = payload
        try:
            reply = self._dispatch(sess, opcode, seq, size, offset, data, now)
        except FtpError as exc:
            self.naks += 1
            if exc.code != ERR_EOF:  # the normal end of a listing or a read
                what = OPCODE_NAMES.get(opcode, f"opcode {opcode}")
                self._report((opcode, exc.code), f"mavftp: {what} from {src.sysid}/"
                             f"{src.compid} refused: {exc.why or _err_name(exc.code)}")
            reply = (OP_NAK, exc.data(), offset)
        if reply is None:
            return  # a job answers
        op, body, reply_offset = reply
        buf = self._reply(src, seq + 1, ident, op, opcode, reply_offset, body)
        sess.last_request = payload
        sess.last_reply = buf
        sess.last_s = now

    def _dispatch(self, sess: _Session, opcode: int, seq: int, size: int, offset: int,
                  data: bytes, now: float) -> tuple[int, bytes, int] | None:
        """Execute one request: (opcode, data, offset) of the reply, or None when a job
        will answer. Raises FtpError for a NAK."""
        if size > DATA_MAX:
            raise FtpError(ERR_INVALID_DATA_SIZE, why=f"size {size} > {DATA_MAX}")
        if opcode == OP_NONE:
            return OP_ACK, b"", 0
        if opcode == OP_TERMINATE_SESSION:
            self._end(sess)
            return OP_ACK, b"", 0
        if opcode == OP_LIST_DIRECTORY:
            return OP_ACK, self._list(_path(data, size), offset), offset
        if opcode == OP_OPEN_FILE_RO:
            return self._open(sess, _path(data, size), now)
        if opcode == OP_READ_FILE:
            f = self._file_of(sess)
            if sess.bursts:  # a read after a burst fills a gap: packets were lost
                self._loss(sess.src.key(), now)
            chunk = self._read(f, offset, min(size, DATA_MAX))
            if not chunk:
                raise FtpError(ERR_EOF, why=f"offset {offset} at or past the end")
            return OP_ACK, chunk, offset
        if opcode == OP_BURST_READ_FILE:
            self._file_of(sess)
            sess.bursts += 1
            self._gain(sess.src.key())
            self._start_job(_Job(sess, sess.src, opcode, (seq + 1) & 0xFFFF, offset,
                                 size=min(size, DATA_MAX) or DATA_MAX))
            return None
        if opcode == OP_CALC_FILE_CRC32:
            return self._crc(sess, _path(data, size), seq)
        if opcode in (OP_CREATE_FILE, OP_OPEN_FILE_WO, OP_CREATE_DIRECTORY,
                      OP_TRUNCATE_FILE):
            path = _path(data, size)
            raise FtpError(ERR_FAIL_ERRNO, errno.EROFS, f"{path!r}: read-only")
        if opcode in (OP_REMOVE_FILE, OP_REMOVE_DIRECTORY, OP_RENAME):
            path = _rename_source(data, size) if opcode == OP_RENAME else _path(data, size)
            if self._resolve(path) is None:
                raise FtpError(ERR_FILE_NOT_FOUND, why=f"{path!r}: no such file")
            raise FtpError(ERR_FAIL_ERRNO, errno.EROFS, f"{path!r}: read-only")
        if opcode == OP_WRITE_FILE:
            self._file_of(sess)
            raise FtpError(ERR_FAIL, why="the session's file is open read-only")
        raise FtpError(ERR_UNKNOWN_COMMAND, why=f"unknown opcode {opcode}")

    # ------------------------------------------------------------------ operations
    def _file_of(self, sess: _Session) -> _Open:
        if sess.file is None:
            raise FtpError(ERR_INVALID_SESSION, why=f"session {sess.ident} has no open file")
        return sess.file

    @staticmethod
    def _read(f: _Open, offset: int, n: int) -> bytes:
        try:
            return f.read(offset, n)
        except OSError as exc:
            raise _os_error(exc, f"reading {f.name}: {exc.strerror}") from None

    def _open(self, sess: _Session, path: str, now: float) -> tuple[int, bytes, int]:
        if sess.file is not None:
            if now - sess.last_s <= SESSION_TIMEOUT_S:
                raise FtpError(ERR_FAIL, why=f"session {sess.ident} already has a file open")
            self._end(sess)  # the client gave up on the open's reply: start again
        holders = [s for s in self._sessions.values() if s.file is not None]
        if len(holders) >= MAX_SESSIONS:
            oldest = min(holders, key=lambda s: s.last_s)
            if now - oldest.last_s < SESSION_TIMEOUT_S:
                raise FtpError(ERR_NO_SESSIONS_AVAILABLE,
                               why=f"{MAX_SESSIONS} sessions have files open")
            self._end(oldest)
        node = self._resolve(path)
        if node is None:
            raise FtpError(ERR_FILE_NOT_FOUND, why=f"{path!r}: no such file")
        if node.kind == "pck":
            sess.file = _Open(path, data=self._param_file(node.query, path))
            if self._banner is not None:
                # GCS_FTP.cpp: "compatibility with old protocol banner download"
                self._banner(sess.src)
        elif node.kind == "file":
            assert node.path is not None
            try:
                fd = os.open(node.path, os.O_RDONLY)
                size = os.fstat(fd).st_size
            except OSError as exc:
                raise _os_error(exc, f"{path!r}: {exc.strerror}") from None
            sess.file = _Open(path, fd=fd, size=size)
        else:
            raise FtpError(ERR_FAIL_ERRNO, errno.EISDIR, f"{path!r} is a directory")
        return OP_ACK, struct.pack("<I", sess.file.size), 0

    def _crc(self, sess: _Session, path: str, seq: int) -> tuple[int, bytes, int] | None:
        node = self._resolve(path)
        if node is None:
            raise FtpError(ERR_FILE_NOT_FOUND, why=f"{path!r}: no such file")
        if node.kind == "pck":
            data = self._param_file(node.query, path)
            return OP_ACK, struct.pack("<I", ap_crc32(data)), 0
        if node.kind != "file":
            raise FtpError(ERR_FAIL_ERRNO, errno.EISDIR, f"{path!r} is a directory")
        assert node.path is not None
        try:
            fd = os.open(node.path, os.O_RDONLY)
        except OSError as exc:
            raise _os_error(exc, f"{path!r}: {exc.strerror}") from None
        f = _Open(path, fd=fd, size=0)
        self._start_job(_Job(sess, sess.src, OP_CALC_FILE_CRC32, (seq + 1) & 0xFFFF, 0,
                             crc_file=f))
        return None

    def _param_file(self, query: str, path: str) -> bytes:
        """@PARAM/param.pck with ``query``, as the parameters are now (the last few
        kept while no value changes: building it costs ~1-2 ms of Python for ~120
        parameters, once per change instead of once per download)."""
        try:
            with_defaults, start, count = _param_query(query)
            key = (with_defaults, start, count)
            values = tuple(self.params.values().values())
            hit = self._pck_cache.get(key)
            if hit is not None and hit[0] == values:
                return hit[1]
            data = pack_params(self.params, with_defaults=with_defaults, start=start,
                               count=count)
        except ValueError as exc:
            raise FtpError(ERR_FAIL_ERRNO, errno.EINVAL, f"{path!r}: {exc}") from None
        if len(self._pck_cache) >= 4:
            self._pck_cache.clear()
        self._pck_cache[key] = (values, data)
        return data

    def _list(self, path: str, offset: int) -> bytes:
        node = self._resolve(path)
        if node is None:
            raise FtpError(ERR_FILE_NOT_FOUND, why=f"{path!r}: no such directory")
        entries = self._entries(node, path)
        out = bytearray()
        for text in entries[offset:]:
            if len(out) + len(text) >= DATA_MAX:
                break  # the rest in the next request (GCS_FTP list_dir)
            out += text
        if not out:
            raise FtpError(ERR_EOF, why=f"{path!r}: no entry {offset}")
        return bytes(out)

    def _entries(self, node: _Node, path: str) -> list[bytes]:
        """The directory's entries as they are sent, one encoded entry each (entries
        that could never fit a packet are left out, so offsets stay consistent)."""
        if node.kind == "root":
            names = ([b"DAPM\0"] if self.log_dir is not None else []) + [b"D@PARAM\0"]
            return names
        if node.kind == "apm":
            return [b"DLOGS\0"]
        if node.kind == "params":
            size = len(self._param_file("", path)) if len(self.params) else 0
            return [b"Fparam.pck\t%d\0" % size]
        if node.kind in ("logs", "dir"):
            assert node.path is not None
            out = []
            if node.kind == "logs" and not node.path.exists():
                return out
            try:
                with os.scandir(node.path) as it:
                    items = sorted(it, key=lambda e: e.name)
            except OSError as exc:
                raise _os_error(exc, f"{path!r}: {exc.strerror}") from None
            for e in items:
                try:
                    if not self._inside(Path(e.path)):
                        continue
                    if e.is_dir():
                        text = b"D" + e.name.encode("utf-8", "replace") + b"\0"
                    elif e.is_file():
                        text = (b"F" + e.name.encode("utf-8", "replace")
                                + b"\t%d\0" % e.stat().st_size)
                    else:
                        continue
                except OSError:
                    continue
                if len(text) < DATA_MAX:
                    out.append(text)
            return out
        raise FtpError(ERR_FAIL_ERRNO, errno.ENOTDIR, f"{path!r} is not a directory")

    def _inside(self, p: Path) -> bool:
        """``p`` (following symbolic links) is the log directory or below it."""
        assert self.log_dir is not None
        try:
            return p.resolve().is_relative_to(self.log_dir.resolve())
        except (OSError, RuntimeError):
            return False

    def _resolve(self, path: str) -> _Node | None:
        """The node a client's path names, or None (not found). Nothing outside the
        tree: ``..`` never resolves, and a real path must stay inside the log dir."""
        parts = [p for p in path.split("/") if p not in ("", ".")]
        if ".." in parts:
            return None
        if not parts:
            return _Node("root")
        head = parts[0]
        if head == "@PARAM":
            if len(parts) == 1:
                return _Node("params")
            name, sep, query = parts[1].partition("?")
            if len(parts) == 2 and name == "param.pck":
                return _Node("pck", query=query)
            return None
        if self.log_dir is None or head != "APM":
            return None
        if len(parts) == 1:
            return _Node("apm")
        if parts[1] != "LOGS":
            return None
        if len(parts) == 2:  # listed (empty) even before the first log creates it
            return _Node("logs", path=self.log_dir)
        p = self.log_dir.joinpath(*parts[2:])
        if not self._inside(p):
            return None
        try:
            if p.is_dir():
                return _Node("dir", path=p)
            if p.is_file():
                return _Node("file", path=p)
        except OSError:
            return None
        return None

    # ------------------------------------------------------------------ sessions
    def _end(self, sess: _Session) -> None:
        """Close a session's file and stop its jobs."""
        sess.close()
        if self._jobs:
            for job in [j for j in self._jobs if j.session is sess]:
                self._stop_job(job)

    def _expire(self, now: float) -> None:
        for s in self._sessions.values():
            if s.file is not None and now - s.last_s > SESSION_KILL_S:
                self._end(s)

    def _make_room(self, peer: tuple) -> bool:
        """Room in the session table for one more session of ``peer``: forget idle
        sessions (no file, no job) as needed, the peer's own oldest first when it is at
        ``MAX_PEER_SESSIONS``; False when there is none to forget."""
        busy = {id(j.session) for j in self._jobs}

        def idle(of_peer: bool) -> list[_Session]:
            return sorted((s for s in self._sessions.values()
                           if s.file is None and id(s) not in busy
                           and (not of_peer or _peer(s.src) == peer)),
                          key=lambda s: s.last_s)
        mine = sum(1 for s in self._sessions.values() if _peer(s.src) == peer)
        if mine >= MAX_PEER_SESSIONS:
            own = idle(True)
            if not own:
                return False
            self._forget(own[0])
        if len(self._sessions) >= MAX_KNOWN_SESSIONS:
            others = idle(False)
            if not others:
                return False
            for s in others[:max(1, len(self._sessions) - MAX_KNOWN_SESSIONS // 2)]:
                self._forget(s)
        return True

    def _forget(self, sess: _Session) -> None:
        self._end(sess)  # (idle: nothing open; closed all the same)
        self._sessions.pop(sess.key, None)

    def close(self) -> None:
        """Close every open file (the bridge is closing)."""
        for s in self._sessions.values():
            self._end(s)
        self._sessions.clear()

    # ------------------------------------------------------------------ jobs
    def _start_job(self, job: _Job) -> None:
        # a new burst or CRC on a session replaces the one under way (the client asked
        # again: it is waiting for this one)
        for old in [j for j in self._jobs if j.session is job.session]:
            self._stop_job(old)
        job.refill_s = self.wall_clock()
        job.request = self._request
        job.tokens = 2.0 * PACKET_BYTES
        self._jobs.append(job)
        self.busy = True

    def _stop_job(self, job: _Job) -> None:
        if job.crc_file is not None:
            job.crc_file.close()
        if job in self._jobs:
            self._jobs.remove(job)
        self.busy = bool(self._jobs)

    def pump(self) -> None:
        """Send the next burst packets and step CRCs: at most ``PACKETS_PER_PUMP``
        packets and about ``PUMP_BUDGET_S`` of wall time per call (the flight loop calls
        this once per tick while :attr:`busy`). Peers take turns, one step each (a
        burst packet or a CRC chunk), starting with the next peer at every call; within
        a peer its jobs take turns too."""
        if not self._jobs:
            self.busy = False
            return
        deadline = time.perf_counter() + PUMP_BUDGET_S
        by_peer: dict[tuple, list[_Job]] = {}
        for job in self._jobs:
            by_peer.setdefault(_peer(job.src), []).append(job)
        peers = list(by_peer.values())
        self._turn = (self._turn + 1) % (1 << 30)
        start = self._turn % len(peers)
        peers = peers[start:] + peers[:start]
        packets, rnd, progress = 0, 0, True
        while progress and packets < PACKETS_PER_PUMP:
            progress = False
            for jobs in peers:
                live = [j for j in jobs if j in self._jobs]
                for k in range(len(live)):
                    job = live[(rnd + self._turn + k) % len(live)]
                    if job.opcode == OP_CALC_FILE_CRC32:
                        self._step_crc(job)
                    elif self._may_send(job):
                        self._step_burst(job)
                        packets += 1
                    else:
                        continue  # waits for its rate: the peer's next job
                    progress = True
                    break
                if packets >= PACKETS_PER_PUMP or time.perf_counter() > deadline:
                    progress = False
                    break
            rnd += 1
        self.busy = bool(self._jobs)

    def _may_send(self, job: _Job) -> bool:
        """The link can take a burst packet now: not to a remote address that is not a
        confirmed peer yet (its byte budget would drop it); within a third of a serial
        link's bandwidth; within ``NETWORK_BURST_BPS`` on UDP and TCP."""
        link, addr = job.src.link, job.src.addr
        if addr is not None and addr not in link.peers and not is_loopback(addr):
            return False
        rate, cap = self._rate(job.src.key())[0], NETWORK_BURST_BYTES
        if link.kind == "serial":
            baud = getattr(getattr(link, "port", None), "baudrate", None)
            if baud:
                rate, cap = float(baud) / 10.0 * SERIAL_SHARE, 2.0 * PACKET_BYTES
        now = self.wall_clock()
        job.tokens = min(cap, job.tokens + (now - job.refill_s) * rate)
        job.refill_s = now
        return job.tokens >= PACKET_BYTES - DATA_MAX + job.size

    def burst_rate_bps(self, client: tuple) -> float:
        """The burst rate to a client (``Source.key()``) on UDP or TCP now [bytes/s]."""
        return self._rate(client)[0]

    def _rate(self, client: tuple) -> list[float]:
        r = self._rates.get(client)
        if r is None:
            if len(self._rates) >= MAX_KNOWN_SESSIONS:
                self._rates.clear()
            r = self._rates[client] = [NETWORK_BURST_BPS, -1e9, 1.0]  # first: no raise
        return r

    def _loss(self, client: tuple, now: float) -> None:
        """The client fills a gap: halve its burst rate, once per burst request (the
        gaps of one burst are one loss) and at most once per LOSS_HOLD_S."""
        r = self._rate(client)
        if not r[2] and now - r[1] >= LOSS_HOLD_S:
            r[0] = max(NETWORK_BURST_MIN_BPS, r[0] / 2.0)
            r[1] = now
        r[2] = 1.0

    def _gain(self, client: tuple) -> None:
        """A new burst asked for: a quarter faster if nothing was lost since the last."""
        r = self._rate(client)
        if not r[2]:
            r[0] = min(NETWORK_BURST_MAX_BPS, r[0] * 1.25)
        r[2] = 0.0

    def _step_burst(self, job: _Job) -> None:
        sess = job.session
        f = sess.file
        if f is None:  # closed under it
            self._stop_job(job)
            return
        at = job.offset + job.sent * job.size
        if job.eof_next:
            # after the short packet that ended the file, the EndOfFile NAK at its end
            # (GCS_FTP.cpp's loop reads again and NAKs; QGroundControl expects it)
            self._burst_reply(job, OP_NAK, bytes((ERR_EOF,)), job.offset, False)
            self._stop_job(job)
            return
        try:
            chunk = f.read(at, job.size)
        except OSError as exc:
            err = _os_error(exc, f"reading {f.name}: {exc.strerror}")
            self._burst_reply(job, OP_NAK, err.data(), at, False)
            self._stop_job(job)
            return
        if not chunk:
            self._burst_reply(job, OP_NAK, bytes((ERR_EOF,)), at, False)
            self._stop_job(job)
            return
        job.sent += 1
        short = len(chunk) < job.size
        self._burst_reply(job, OP_ACK, chunk, at, short or job.sent >= BURST_PACKETS)
        job.tokens -= PACKET_BYTES - DATA_MAX + len(chunk)
        if short:
            job.eof_next, job.offset = True, at + len(chunk)
        elif job.sent >= BURST_PACKETS:
            self._stop_job(job)

    def _burst_reply(self, job: _Job, op: int, body: bytes, offset: int,
                     complete: bool) -> None:
        sess = job.session
        self._reply(job.src, job.seq, sess.ident, op, OP_BURST_READ_FILE, offset, body,
                    burst_complete=complete)
        job.seq = (job.seq + 1) & 0xFFFF
        sess.last_s = self.wall_clock()
        self.packets_sent += 1

    def _step_crc(self, job: _Job) -> None:
        """One CRC_CHUNK of a CRC (or its answer, at the end of the file)."""
        f = job.crc_file
        assert f is not None
        try:
            chunk = f.read(job.offset, CRC_CHUNK)
        except OSError as exc:
            err = _os_error(exc, f"reading {f.name}: {exc.strerror}")
            self._finish_crc(job, OP_NAK, err.data())
            return
        if not chunk:
            self._finish_crc(job, OP_ACK, struct.pack("<I", job.crc))
            return
        job.crc = ap_crc32(chunk, job.crc)
        job.offset += len(chunk)

    def _finish_crc(self, job: _Job, op: int, body: bytes) -> None:
        sess = job.session
        buf = self._reply(job.src, job.seq, sess.ident, op, OP_CALC_FILE_CRC32, 0, body)
        sess.last_request = job.request
        sess.last_reply = buf
        sess.last_s = self.wall_clock()
        self._stop_job(job)

    # ------------------------------------------------------------------ output
    def _reply(self, src: Source, seq: int, ident: int, op: int, req_op: int, offset: int,
               body: bytes, burst_complete: bool = False) -> bytes:
        """Send one reply; returns its payload (for the repeat cache)."""
        payload = HEADER.pack(seq & 0xFFFF, ident, op, len(body), req_op,
                              1 if burst_complete else 0, 0, offset & 0xFFFFFFFF) + body
        payload += bytes(PAYLOAD_LEN - len(payload))
        self._send_payload(src, payload)
        return payload

    def _send_payload(self, src: Source, payload: bytes) -> None:
        self._send(src, M.MAVLink_file_transfer_protocol_message(
            0, src.sysid, src.compid, payload))

    def summary(self) -> dict[str, int]:
        """For the run's summary: requests, NAKs, burst packets sent."""
        return {"ftp_requests": self.requests, "ftp_naks": self.naks,
                "ftp_burst_packets": self.packets_sent}


def _peer(src: Source) -> tuple:
    """The peer a request comes from, for the per-peer bounds and turns: its link and
    address (one program, whatever system and component ids it sends with)."""
    return (id(src.link), src.addr)


def _path(data: bytes, size: int) -> str:
    """The path in a request's data (``size`` bytes, with or without its NUL), checked
    as GCS_FTP::Session::check_name_len: InvalidDataSize when ``size`` is 0 or does
    not match the NUL-terminated string."""
    name_len = data.find(b"\0")
    if name_len < 0:
        name_len = len(data)
    if size == 0 or not (name_len == size or (size - name_len == 1 and data[-1] == 0)):
        raise FtpError(ERR_INVALID_DATA_SIZE,
                       why=f"path of {name_len} bytes with size {size}")
    return data[:name_len].decode("utf-8", "replace")


def _rename_source(data: bytes, size: int) -> str:
    """The first path of a Rename's "from\\0to" data, checked as GCS_FTP.cpp does."""
    len1 = data.find(b"\0")
    if len1 < 0:
        raise FtpError(ERR_INVALID_DATA_SIZE, why="rename without a second path")
    len2 = data.find(b"\0", len1 + 1)
    len2 = (len(data) if len2 < 0 else len2) - len1 - 1
    if size == 0 or not (len1 + len2 + 1 == size or size - (len1 + len2) == 2):
        raise FtpError(ERR_INVALID_DATA_SIZE, why=f"rename paths with size {size}")
    return data[:len1].decode("utf-8", "replace")


def _err_name(code: int) -> str:
    return {ERR_FAIL: "Fail", ERR_FAIL_ERRNO: "FailErrno",
            ERR_INVALID_DATA_SIZE: "InvalidDataSize", ERR_INVALID_SESSION: "InvalidSession",
            ERR_NO_SESSIONS_AVAILABLE: "NoSessionsAvailable", ERR_EOF: "EndOfFile",
            ERR_UNKNOWN_COMMAND: "UnknownCommand", ERR_FILE_EXISTS: "FileExists",
            ERR_FILE_PROTECTED: "FileProtected",
            ERR_FILE_NOT_FOUND: "FileNotFound"}.get(code, str(code))


def decode_listing(data: bytes) -> Iterable[tuple[str, str, int]]:
    """(kind "F"/"D", name, size) of each entry of a ListDirectory reply's data."""
    for raw in data.split(b"\0"):
        if not raw:
            continue
        text = raw.decode("utf-8", "replace")
        if text[0] == "F":
            name, _, size = text[1:].rpartition("\t")
            yield "F", name, int(size) if size.isdigit() else 0
        elif text[0] == "D":
            yield "D", text[1:], 0
