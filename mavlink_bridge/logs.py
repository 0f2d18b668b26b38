"""The MAVLink log protocol: listing, downloading and erasing the onboard logs.

As ArduPilot does it (libraries/AP_Logger/AP_Logger_MAVLinkLogTransfer.cpp,
AP_Logger_File.cpp), so that QGroundControl's log download page, MAVProxy's ``log
list``/``log download`` and MAVSDK's LogFiles plugin fetch the logs:

- While armed every log message is ignored; the first one of an armed period is
  answered with the STATUSTEXT "Disarm for log download" (MAV_SEVERITY_ERROR).
- LOG_REQUEST_LIST(start, end): one LOG_ENTRY per tick for entries start..end (clamped
  to 1..num_logs), each with id, num_logs, last_log_num (the last entry of this listing),
  time_utc (the file's modification time) and size [bytes]. With no logs, one LOG_ENTRY
  with id 0, num_logs 0.
- LOG_REQUEST_DATA(id, ofs, count): LOG_DATA chunks of up to 90 bytes from ofs, at most
  :data:`DATA_PER_TICK` per tick and :data:`DATA_RATE_MAX` per wall second on a network
  link (a serial link gets half of its baud rate); the transfer ends with the requested
  count, or with a chunk shorter than 90 bytes (count 0 at or after the end of the
  file). An id outside 1..num_logs ends any transfer and gets no answer (ArduPilot's
  "request for an invalid log; cancel any current download"). A request while another
  link's transfer runs gets "Log download in progress" (INFO); on the same link it is
  dropped (MAVProxy streams gap requests). The log being written (logging while
  disarmed) is closed first, as AP_Logger_File stops logging to read.
- LOG_REQUEST_END ends the transfer; logging while disarmed starts a new log 10 s of
  simulated time after the last log message (AP_Logger::in_log_download).
- LOG_ERASE removes every log and LASTLOG.TXT (no answer, as ArduPilot).

ArduPilot's "no heartbeat from the link for 3 s: wait" is not copied: scripts that send
no HEARTBEAT get their logs too.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.mavlink_bridge.throttle import Throttle

M = mavlink

CHUNK = 90
"""MAVLINK_MSG_LOG_DATA_FIELD_DATA_LEN [bytes]."""
DATA_PER_TICK = 8
"""LOG_DATA sent per flight-loop tick at most (ArduPilot's SITL sends 40 per loop)."""
DATA_RATE_MAX = 4000.0
"""LOG_DATA per wall-clock second at most on a network link (≈ 360 kB/s): a lockstep
vehicle ticks thousands of times a second, more than a receiving socket holds."""
REPORT_INTERVAL_S = 2.0
"""At most one log line per kind of refused request per this time [s, wall clock]."""
LOG_DATA_FRAME_BYTES = 109
"""One LOG_DATA on the wire (MAVLink 2: 10 header + 97 payload + 2 checksum)."""

IDLE, LISTING, SENDING = 0, 1, 2


class LogService:
    """LOG_* requests for one vehicle (module docstring). ``onboard`` is the vehicle's
    :class:`mavquad.onboard_log.OnboardLog` (None: a vehicle without onboard logs, which
    lists none)."""

    def __init__(self, send: Callable[[Any, Any], None],
                 statustext: Callable[[int, str, Any], None],
                 is_armed: Callable[[], bool], wall_clock: Callable[[], float],
                 log: Callable[[str], None]) -> None:
        self._send = send
        self._text = statustext
        self._armed = is_armed
        self._wall = wall_clock
        self.log = log
        self._report = Throttle(log, REPORT_INTERVAL_S)
        self.onboard: Any = None
        self.activity = IDLE
        self._link: Any = None
        """The requester (a Source) of the listing or transfer under way."""
        self._warned_armed = False
        self._next_entry = self._last_entry = self._num_logs = 0
        self._entries: list[int] = []
        self._data_id = 0
        self._data_ofs = 0
        self._remaining = 0
        self._file: Any = None
        self._tokens = 0.0
        self._token_t = 0.0
        self._rate = DATA_RATE_MAX
        self.sent_chunks = 0

    @property
    def busy(self) -> bool:
        """A listing or a transfer is under way (the bridge pumps it every tick)."""
        return self.activity != IDLE

    # ------------------------------------------------------------------ requests
    def handle(self, m: Any, src: Any) -> None:
        """One LOG_REQUEST_LIST / LOG_REQUEST_DATA / LOG_REQUEST_END / LOG_ERASE."""
        if self._armed():
            if not self._warned_armed:
                self._warned_armed = True
                self._text(M.MAV_SEVERITY_ERROR, "Disarm for log download", src)
            return
        self._warned_armed = False
        if self.onboard is not None:
            self.onboard.note_transfer()
        mid = m.get_msgId()
        if mid == M.MAVLINK_MSG_ID_LOG_REQUEST_LIST:
            self._request_list(m, src)
        elif mid == M.MAVLINK_MSG_ID_LOG_REQUEST_DATA:
            self._request_data(m, src)
        elif mid == M.MAVLINK_MSG_ID_LOG_ERASE:
            self.end()
            if self.onboard is not None:
                self.onboard.erase_all()
                self._report("erase", "onboard logs erased (LOG_ERASE)")
        elif mid == M.MAVLINK_MSG_ID_LOG_REQUEST_END:
            self.end()

    def _request_list(self, m: Any, src: Any) -> None:
        if self._link is not None:
            self._text(M.MAV_SEVERITY_INFO, "Log download in progress", src)
            return
        self._link = src
        self.activity = LISTING
        self._entries = []
        self._pending_list = (int(m.start), int(m.end))
        self._next_entry = -1  # filled in when the writer is idle (pump)

    def _fill_list(self) -> None:
        start, end = self._pending_list
        self._entries = self.onboard.directory.entries() if self.onboard is not None else []
        n = self._num_logs = len(self._entries)
        if n == 0:
            self._next_entry = self._last_entry = 0
        else:
            self._next_entry = max(1, start)
            self._last_entry = min(end, n)

    def _request_data(self, m: Any, src: Any) -> None:
        if self._link is not None:
            if self._link.link is not src.link or self._link.addr != src.addr:
                self._text(M.MAV_SEVERITY_INFO, "Log download in progress", src)
            return
        self._link = src
        self.activity = SENDING
        self._pending_data = (int(m.id), int(m.ofs), int(m.count))
        self._data_id = -1  # opened when the writer is idle (pump)
        if self.onboard is not None and self.onboard.log_num:
            self.onboard.pause()  # the log being written is closed first

    def _open_data(self) -> bool:
        log_id, ofs, count = self._pending_data
        entries = self.onboard.directory.entries() if self.onboard is not None else []
        if not 1 <= log_id <= len(entries):
            self._report("bad id", f"LOG_REQUEST_DATA for log {log_id}: no such log "
                         f"({len(entries)} logs); transfer ended")
            self.end()
            return False
        self._close_file()
        try:
            self._file = open(self.onboard.directory.file_of(entries[log_id - 1]), "rb")
        except OSError as exc:
            self.log(f"log {log_id}: cannot open ({exc.strerror or exc})")
            self.end()
            return False
        self._data_id = log_id
        size = self.onboard.directory.info(entries[log_id - 1])[0]
        self._data_ofs = ofs
        self._remaining = max(0, min(size - ofs, count))
        link = self._link.link
        baud = getattr(getattr(link, "port", None), "baudrate", None)
        self._rate = (0.5 * baud / 10.0 / LOG_DATA_FRAME_BYTES if link.kind == "serial"
                      and baud else DATA_RATE_MAX)
        self._token_t = self._wall()
        self._tokens = min(self._tokens, float(DATA_PER_TICK))
        return True

    def end(self) -> None:
        """End any listing or transfer (LOG_REQUEST_END, an invalid id, completion)."""
        self.activity = IDLE
        self._link = None
        self._close_file()
        if self.onboard is not None:
            self.onboard.resume()

    def _close_file(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            f.close()

    # ------------------------------------------------------------------ every tick
    def pump(self) -> None:
        """Send what is due of the listing or transfer (called every tick while busy)."""
        if self._armed():  # might be flying (AP_Logger::handle_log_send)
            return
        if self.onboard is not None and self.onboard.busy:
            return  # the log directory is being written; list and read after that
        if self.activity == LISTING:
            if self._next_entry < 0:
                self._fill_list()
            self._send_entry()
        elif self.activity == SENDING:
            if self._data_id < 0 and not self._open_data():
                return
            now = self._wall()
            self._tokens = min(float(DATA_PER_TICK),
                               self._tokens + (now - self._token_t) * self._rate)
            self._token_t = now
            while self.activity == SENDING and self._tokens >= 1.0:
                self._tokens -= 1.0
                self._send_data()

    def _send_entry(self) -> None:
        n = self._next_entry
        if n > self._last_entry:  # an empty range (start beyond the logs): nothing to say
            self.end()
            return
        size = time_utc = 0
        if n:
            size, time_utc = self.onboard.directory.info(self._entries[n - 1])
        self._send(self._link, M.MAVLink_log_entry_message(
            n, self._num_logs, self._last_entry, time_utc & 0xFFFFFFFF, size & 0xFFFFFFFF))
        if n == self._last_entry:
            self.activity = IDLE
            self._link = None
        else:
            self._next_entry = n + 1

    def _send_data(self) -> None:
        want = min(self._remaining, CHUNK)
        data = b""
        if want:
            try:
                self._file.seek(self._data_ofs)
                data = self._file.read(want)
            except OSError:
                data = b""  # reported as the end of the file, as ArduPilot does
        nbytes = len(data)
        self._send(self._link, M.MAVLink_log_data_message(
            self._data_id, self._data_ofs, nbytes, list(data.ljust(CHUNK, b"\0"))))
        self.sent_chunks += 1
        self._data_ofs += nbytes
        self._remaining -= nbytes
        if nbytes < CHUNK or self._remaining == 0:
            self.end()
