"""MAVLink 2 message signing, as ArduPilot does it (libraries/GCS_MAVLink/GCS_Signing.cpp).

The signing arithmetic is pymavlink's (``MAVLink.signing``: secret key, link id,
timestamp, ``sign_outgoing``, ``allow_unsigned_callback``); this module holds the state
the vehicle keeps around it:

- one :class:`pymavlink.dialects.v20.ardupilotmega.MAVLinkSigning` object shared by every
  link's encoder and every peer's parser, so that the key, the outgoing timestamp and the
  per-stream timestamps ``(link id, system, component)`` are the vehicle's, not a link's
  (ArduPilot shares ``signing_streams`` over all channels the same way): a packet replayed
  from another address or onto another link is refused too;
- the key: from ``--signing-key FILE`` (64 hex characters, or a passphrase hashed with
  SHA-256 the way MAVProxy's ``signing setup PASSPHRASE`` does, so the same passphrase
  works in MAVProxy), or from SETUP_SIGNING (see :meth:`Signing.setup`);
- the timestamp, in 10 µs units since 1 January 2015 (UTC), on the wall clock whatever
  the speed-up (pymavlink and the MAVLink C library refuse a new stream more than a minute
  behind their own clock); it is raised to the wall clock on every :meth:`Signing.tick`;
- the state file (key and last timestamp, JSON, written with
  :func:`mavquad.flightcore.params.write_atomic`): saved every ``SAVE_INTERVAL_S`` of wall time (off
  the flight loop's thread) and on close; at start the stored timestamp plus one minute is
  used (ArduPilot's ``load_signing_key``), so packets recorded before a restart are refused
  after it.

What is refused while a key is set: every unsigned packet, every packet signed with
another key, and every packet whose timestamp is not newer than the last one of its
stream (or, for a stream not seen yet, more than a minute older than the vehicle's
clock). Exempt, as in ArduPilot's ``accept_unsigned_callback``: RADIO_STATUS and RADIO
(a telemetry radio cannot sign). ArduPilot also exempts its channel 0 (USB); mavquad has
no such link, so no link is exempt.

pymavlink's ``check_signature`` records a stream's timestamp before it compares the
signature, so one forged packet with a far-future timestamp would lock a real client out;
:class:`SigningParser` compares the signature first.
"""

from __future__ import annotations

import hashlib
import json
import math
import string
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink

EPOCH_2015_S = 1420070400
"""1 January 2015 00:00 UTC as a UNIX time [s] (the signing epoch)."""
TICKS_PER_S = 100_000
"""Signing timestamp units per second (10 µs)."""
ONE_MINUTE = 60 * TICKS_PER_S
"""Added to the stored timestamp at start, as ArduPilot's load_signing_key [10 µs]."""
MAX_TIMESTAMP = 2**48 - 1
"""The largest timestamp a MAVLink 2 signature carries (48 bits) [10 µs]."""
FUTURE_MARGIN_S = 30.0
"""How far ahead of the vehicle's own clock (:meth:`Signing.own_clock`: the wall clock, or
the start-up timestamp while that is ahead) a timestamp may be [s]: a signed packet or a
SETUP_SIGNING further ahead is refused, and a stored timestamp further ahead of the wall
clock is brought back to it at start. Not in ArduPilot, which takes any timestamp and so
can be locked out for good by one far-future packet (every new stream is then "more than
a minute old"). Accepted packets raise the vehicle's signing timestamp but not its own
clock, so they cannot ratchet it: a client on the wall clock is refused at most this long
after a key holder ran ahead. A ground station whose clock runs more than this fast is
refused ("future" in the summary)."""
SAVE_INTERVAL_S = 30.0
"""The timestamp is stored this often while a key is set [s, wall clock] (ArduPilot: 30 s)."""
NOTICE_INTERVAL_S = 5.0
"""At most one log line and one STATUSTEXT about refused packets per this time [s, wall]."""
ACCEPT_UNSIGNED = frozenset({M.MAVLINK_MSG_ID_RADIO_STATUS, M.MAVLINK_MSG_ID_RADIO})
"""Message ids accepted unsigned (or wrongly signed), as ArduPilot's accept_list."""
REFUSAL_KINDS = ("unsigned", "bad_signature", "replayed", "future")
"""The reasons a packet is refused, as counted in the summary."""


def wall_timestamp() -> int:
    """The signing clock now: 10 µs units since 1 January 2015 UTC."""
    return int((max(time.time(), EPOCH_2015_S) - EPOCH_2015_S) * TICKS_PER_S)


def latest_acceptable(margin_s: float = FUTURE_MARGIN_S, clock: int | None = None) -> int:
    """The latest timestamp taken now: ``clock`` (default the wall clock) plus
    ``margin_s``, at most :data:`MAX_TIMESTAMP` [10 µs]."""
    now = wall_timestamp() if clock is None else clock
    return min(MAX_TIMESTAMP, now + int(margin_s * TICKS_PER_S))


def key_from_text(text: str) -> bytes:
    """The 32-byte key a key file's text stands for: 64 hex characters are the key
    itself; anything else is a passphrase, hashed with SHA-256 as MAVProxy's
    ``signing setup`` / ``signing key`` do. Surrounding white space (the final newline)
    is ignored. ValueError for an empty text."""
    t = text.strip()
    if not t:
        raise ValueError("empty (expected 64 hex characters or a passphrase)")
    if len(t) == 64 and all(c in string.hexdigits for c in t):
        return bytes.fromhex(t)
    return hashlib.sha256(t.encode("utf-8")).digest()


def read_key_file(path: Path) -> bytes:
    """The key in ``path`` (see :func:`key_from_text`); ValueError with one clear line."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"signing key file {path}: {exc}") from None
    try:
        return key_from_text(text)
    except ValueError as exc:
        raise ValueError(f"signing key file {path}: {exc}") from None


def default_state_file(params_file: Path | None, key_file: Path | None) -> Path | None:
    """Where the key and timestamp are stored: beside the parameter file
    (``NAME.signing.json``), else beside the key file (``KEYFILE.state.json``), else
    nowhere (a key set by SETUP_SIGNING then lasts for the run)."""
    if params_file is not None:
        return Path(params_file).with_suffix(".signing.json")
    if key_file is not None:
        key_file = Path(key_file)
        return key_file.with_name(key_file.name + ".state.json")
    return None


class SigningParser(M.MAVLink):
    """pymavlink's parser, with the signature compared before the stream timestamp is
    recorded, a timestamp later than ``latest()`` (:meth:`Signing.latest_acceptable`)
    refused (it would raise the vehicle's timestamp and lock out every new stream), and
    the reason of the last refusal kept in ``refusal``."""

    def __init__(self, *args: Any, latest: Callable[[], int] = latest_acceptable,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.refusal: str | None = None
        self.latest = latest
        """The latest timestamp taken now [10 µs] (:meth:`Signing.latest_acceptable`)."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int
                        ) -> bool:
        key = self.signing.secret_key
        sig = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]  # type: ignore[operator]
        if sig != bytes(msgbuf[-6:]):
            self.refusal = "bad_signature"
            return False
        timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        if timestamp > self.latest():
            self.refusal = "future"
            return False
        if not super().check_signature(msgbuf, srcSystem, srcComponent):
            self.refusal = "replayed"
            return False
        return True


def _accept_unsigned(mav: Any, msg_id: int) -> bool:
    return msg_id in ACCEPT_UNSIGNED


class Signing:
    """The vehicle's signing state (module docstring). ``key`` from the command line wins
    over a stored one; ``state_file`` None keeps nothing on disk."""

    def __init__(self, key: bytes | None = None, state_file: Path | None = None,
                 log: Callable[[str], None] | None = None,
                 future_margin_s: float = FUTURE_MARGIN_S) -> None:
        self.log = log or (lambda _t: None)
        self.future_margin_s = future_margin_s
        self._boot_ts = 0
        """The timestamp taken at start [10 µs] (see :meth:`own_clock`)."""
        self.state_file = Path(state_file) if state_file is not None else None
        self.shared = M.MAVLinkSigning()
        self.shared.link_id = 0
        self.refused = dict.fromkeys(REFUSAL_KINDS, 0)
        self.accepted_signed = 0
        self._notice_next = -math.inf
        self._notice_counts = dict.fromkeys(REFUSAL_KINDS, 0)
        self._save_next = time.monotonic() + SAVE_INTERVAL_S
        self._saver: threading.Thread | None = None
        self._lock = threading.Lock()
        stored_key, stored_ts = self._load()
        if key is None:
            key = stored_key
        ts = wall_timestamp()
        if key is not None and stored_key == key and stored_ts:
            latest = latest_acceptable(future_margin_s)
            if stored_ts <= latest:  # ArduPilot's: packets from before the restart stay old
                ts = max(ts, stored_ts + ONE_MINUTE)
            else:  # (a file written before timestamps were checked, or by hand)
                self.log(f"signing: the stored timestamp of {self.state_file} is "
                         f"{(stored_ts - wall_timestamp()) / TICKS_PER_S:.0f} s ahead of "
                         f"the clock; using the clock + {future_margin_s:.0f} s")
                ts = latest
        self._boot_ts = ts
        self._activate(key, ts)
        if key is not None and self.state_file is not None and stored_key != key:
            self.save()  # remember the key from the command line

    # ------------------------------------------------------------------ state
    def _load(self) -> tuple[bytes | None, int]:
        f = self.state_file
        if f is None or not f.exists():
            return None, 0
        try:
            data = json.loads(f.read_text(encoding="utf-8"))
            key_hex = data["secret_key"]
            ts = int(data["timestamp"])
            key = bytes.fromhex(key_hex) if key_hex else None
            if key is not None and len(key) != 32:
                raise ValueError("secret_key is not 32 bytes")
            if not 0 <= ts <= MAX_TIMESTAMP:
                raise ValueError(f"timestamp {ts} does not fit the signature's 48 bits "
                                 f"(0 to {MAX_TIMESTAMP})")
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
            from mavquad.flightcore.storage import StoredFileError

            raise StoredFileError(f"signing state file {f}: {exc}") from None
        return key, ts

    def _activate(self, key: bytes | None, timestamp: int) -> None:
        s = self.shared
        if key is None or (not any(key) and timestamp == 0):
            s.secret_key = None
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
            return
        s.secret_key = bytes(key)
        s.sign_outgoing = True
        s.allow_unsigned_callback = _accept_unsigned
        s.timestamp = min(max(int(timestamp), wall_timestamp()), MAX_TIMESTAMP)
        # the streams' last timestamps are kept, as ArduPilot's load_signing_key keeps
        # its signing_streams: a packet captured before a re-key with the same key is
        # still a replay after it

    def own_clock(self) -> int:
        """The vehicle's own signing clock [10 µs]: the wall clock, or the start-up
        timestamp while that is ahead (stored + 1 min). Packets never move it."""
        return max(wall_timestamp(), self._boot_ts)

    def latest_acceptable(self) -> int:
        """The latest timestamp a packet or SETUP_SIGNING may carry now [10 µs]:
        :meth:`own_clock` + ``future_margin_s``, within 48 bits."""
        return latest_acceptable(self.future_margin_s, self.own_clock())

    def timestamp_problem(self, timestamp: int) -> str:
        """Why a SETUP_SIGNING ``initial_timestamp`` cannot be taken ("" when it can):
        more than 48 bits, or beyond :meth:`latest_acceptable`."""
        if timestamp < 0 or timestamp > MAX_TIMESTAMP:
            return f"timestamp {timestamp} does not fit the signature's 48 bits"
        if timestamp > self.latest_acceptable():
            ahead = (timestamp - self.own_clock()) / TICKS_PER_S
            return (f"timestamp {ahead:.0f} s ahead of the clock "
                    f"(at most {self.future_margin_s:.0f} s)")
        return ""

    @property
    def active(self) -> bool:
        """A key is set: outgoing packets are signed and incoming ones checked."""
        return self.shared.secret_key is not None

    def _state_text(self) -> str:
        s = self.shared
        key = s.secret_key.hex() if s.secret_key is not None else ""
        return json.dumps({"secret_key": key, "timestamp": int(s.timestamp)}, indent=1) + "\n"

    def save(self) -> None:
        """Store key and timestamp now (crash-safe: the old or the new file)."""
        if self.state_file is None:
            return
        from mavquad.flightcore.params import write_atomic

        with self._lock:
            write_atomic(self.state_file, self._state_text())

    def _save_in_background(self) -> None:
        if self._saver is not None and self._saver.is_alive():
            return

        def run() -> None:
            try:
                self.save()
            except OSError as exc:
                self.log(f"signing: cannot store the timestamp: {exc}")
        self._saver = threading.Thread(target=run, name="signing-save", daemon=True)
        self._saver.start()

    # ------------------------------------------------------------------ use
    def new_parser(self, sysid: int, compid: int) -> SigningParser:
        """A parser for one peer, sharing the vehicle's signing state."""
        p = SigningParser(None, srcSystem=sysid, srcComponent=compid,
                          latest=self.latest_acceptable)
        p.robust_parsing = True
        p.signing = self.shared
        return p

    def attach(self, mav: Any) -> None:
        """Make an encoder sign with the vehicle's state."""
        mav.signing = self.shared

    def tick(self) -> None:
        """Raise the timestamp to the wall clock; store it every SAVE_INTERVAL_S. Cheap;
        call a few times a second."""
        if self.shared.secret_key is None:
            return
        ts = wall_timestamp()
        if self.shared.timestamp < ts:
            self.shared.timestamp = ts
        if self.state_file is not None and time.monotonic() >= self._save_next:
            self._save_next = time.monotonic() + SAVE_INTERVAL_S
            self._save_in_background()

    def note_refused(self, kind: str, where: str,
                     statustext: Callable[[int, str], None] | None = None) -> None:
        """Count one refused packet; at most one log line and one STATUSTEXT per
        NOTICE_INTERVAL_S."""
        self.refused[kind] = self.refused.get(kind, 0) + 1
        self._notice_counts[kind] = self._notice_counts.get(kind, 0) + 1
        now = time.monotonic()
        if now < self._notice_next:
            return
        self._notice_next = now + NOTICE_INTERVAL_S
        parts = [f"{n} {k.replace('_', ' ')}" for k, n in self._notice_counts.items() if n]
        self._notice_counts = dict.fromkeys(REFUSAL_KINDS, 0)
        text = "refused " + ", ".join(parts)
        self.log(f"signing: {text} (last on {where})")
        if statustext is not None:
            statustext(M.MAV_SEVERITY_WARNING, f"Signing: {text}")

    def setup(self, secret_key: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING: store the new key and timestamp, then use them (all zero:
        signing off). ValueError (nothing changed) for a timestamp the signature cannot
        carry or too far ahead (:meth:`timestamp_problem`); OSError if it cannot be
        stored, the old key then stays."""
        problem = self.timestamp_problem(int(initial_timestamp))
        if problem:
            raise ValueError(problem)
        old = (self.shared.secret_key, self.shared.sign_outgoing,
               self.shared.allow_unsigned_callback, self.shared.timestamp)
        self._activate(bytes(secret_key), int(initial_timestamp))
        if not any(secret_key) and int(initial_timestamp) == 0:
            self.shared.timestamp = 0
        try:
            self.save()
        except OSError:
            s = self.shared
            s.secret_key, s.sign_outgoing, s.allow_unsigned_callback, s.timestamp = old
            raise

    def close(self) -> None:
        """Store the last timestamp (on exit)."""
        if self._saver is not None:
            self._saver.join(timeout=5.0)
        if self.active and self.state_file is not None:
            try:
                self.save()
            except OSError as exc:
                self.log(f"signing: cannot store the timestamp: {exc}")

    def summary(self) -> dict[str, Any]:
        """For the run's summary: refused packets by reason, whether signing is on."""
        return {"signing": self.active, **{f"refused_{k}": n for k, n in self.refused.items()}}
