"""Telemetry log (``--tlog FILE``): every MAVLink packet sent and received, in the
standard tlog format that ``pymavlink.mavutil.mavlink_connection(FILE)``, mavlogdump and
MAVProxy read: for each packet an 8-byte big-endian timestamp [µs since the UNIX epoch]
followed by the raw packet bytes.

Timestamps are the emulator's boot epoch plus the simulated clock, so a log of a run at
10x speed shows the simulated times, not the wall's. Writes are buffered; ``close()``
flushes.
"""

from __future__ import annotations

import struct
from pathlib import Path

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends packets to a tlog file."""

    def __init__(self, path: Path, boot_epoch_us: int) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb", buffering=256 * 1024)  # noqa: SIM115
        self._epoch_us = int(boot_epoch_us)
        self.packets = 0

    def write(self, t_s: float, packet: bytes | bytearray) -> None:
        """Record one packet at simulated time ``t_s`` [s since boot]."""
        f = self._f
        if f.closed:
            return
        f.write(_STAMP.pack(self._epoch_us + int(t_s * 1e6)))
        f.write(packet)
        self.packets += 1

    def flush(self) -> None:
        if not self._f.closed:
            self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()
