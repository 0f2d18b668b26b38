"""A MAVLink fuzzer for the bridge: random and mutated packets of every message type it
handles, sent over a real loopback UDP socket to an in-process vehicle ticked in lockstep.

Each input is one datagram, built from a valid message of a type in the bridge's handler
table (random field values from a pool of the interesting ones: 0, ±1, NaN, ±inf, huge,
tiny, known parameter names, names with spaces, known MAV_CMDs, the vehicle's ids), packed
by pymavlink and then, most of the time, mutated:

- ``valid``: sent as packed;
- ``bits``: 1-4 payload bits flipped, CRC recomputed (so it reaches the handler);
- ``length``: the payload cut or grown with random bytes, length byte and CRC fixed;
- ``msgid``: the payload sent as another handled type (CRC fixed with that type's extra);
- ``noise``: bits flipped anywhere, CRC left stale (the parser must drop it);
- ``cut``: the packet truncated (the rest never comes);
- ``random``: random bytes, sometimes starting with a MAVLink magic byte.

:func:`run_fuzz` drives a :class:`~mavquad.simulation.Simulation` with a bridge on a
loopback ``udpin`` link and reports the inputs per second, the slowest tick and the
bridge's handler error counts (which must stay empty). Used by tests/test_fuzz.py and by
``mavquad bench`` (:func:`mavquad.bench_mavlink.fuzz_figures`).
"""

from __future__ import annotations

import math
import os
import random
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

M = mavlink

MUTATIONS = ("valid", "bits", "length", "msgid", "noise", "cut", "random")
WEIGHTS = (25, 25, 15, 10, 10, 5, 10)
FLOATS = (0.0, 1.0, -1.0, 0.5, 2.0, 10.0, math.nan, math.inf, -math.inf, 3.4e38, -3.4e38,
          1e-45, 1e9, -1e9, 1.2, 0.1, 100.0, 400.0, 4.0, 6.0)
_INT_RANGE = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
              "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1),
              "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1)}
_COMMANDS = tuple(sorted(M.enums["MAV_CMD"]))


class LoopbackClient:
    """A UDP socket on 127.0.0.1 speaking MAVLink 2 to a bridge's ``udpin`` port, with a
    pymavlink encoder (sysid 255, compid 190) and parser; nothing mocked."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.addr = ("127.0.0.1", port)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True

    def pack(self, msg: Any) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf

    def send(self, msg: Any) -> None:
        self.sock.sendto(self.pack(msg), self.addr)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def receive(self) -> list[Any]:
        """Every message that has arrived (non-blocking)."""
        out: list[Any] = []
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return out
            out.extend(m for m in (self.mav.parse_buffer(data) or ())
                       if m.get_type() != "BAD_DATA")

    def close(self) -> None:
        self.sock.close()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _crc(buf: bytes | bytearray, extra: int) -> int:
    crc = M.x25crc(buf)
    crc.accumulate(bytes((extra,)))
    return crc.crc


def recrc(packet: bytearray, msgid: int | None = None) -> bytearray:
    """Fix a MAVLink 2 packet's CRC (as the type ``msgid`` if given, else its own id)
    after its header or payload was changed."""
    n = packet[1]
    mid = packet[7] | packet[8] << 8 | packet[9] << 16 if msgid is None else msgid
    cls = M.mavlink_map.get(mid)
    extra = cls.crc_extra if cls is not None else 0
    crc = _crc(packet[1:10 + n], extra)
    return packet[:10 + n] + bytearray(struct.pack("<H", crc)) + packet[12 + n:]


@dataclass(slots=True)
class Fuzzer:
    """Builds fuzz inputs for the message types in ``msg_ids`` (see the module
    docstring); ``param_names`` seeds the parameter names it tries."""

    msg_ids: list[int]
    param_names: list[str]
    seed: int = 0
    rng: random.Random = field(init=False)
    mav: Any = field(init=False)
    counts: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        names = list(self.param_names)
        self.param_names = names + [" " + n for n in names[:5]] + [n.lower() for n in names[:5]] \
            + ["", " ", "X" * 16, "\x00ABC", "A\x00B", "é"]

    def _value(self, name: str, ftype: str, length: int) -> Any:
        r = self.rng
        if ftype == "char":
            if name == "param_id":
                return r.choice(self.param_names).encode("utf-8", "replace")[:16]
            return r.randbytes(r.randrange(length + 1))
        if length:
            if ftype == "uint8_t":
                return list(r.randbytes(length))
            return [self._value(name, ftype, 0) for _ in range(length)]
        if ftype in ("float", "double"):
            return r.choice(FLOATS) if r.random() < 0.6 else r.uniform(-1e3, 1e3)
        lo, hi = _INT_RANGE[ftype]
        if name in ("target_system", "target") and r.random() < 0.9:
            return r.choice((1, 1, 1, 0))
        if name == "target_component" and r.random() < 0.9:
            return r.choice((1, 1, 0))
        if name == "command" and r.random() < 0.9:
            return r.choice(_COMMANDS) & 0xFFFF
        p = r.random()
        if p < 0.3:
            return r.choice((0, 1, 2, lo, hi, max(lo, -1)))
        if p < 0.7:
            return r.randint(max(lo, -10), min(hi, 1000))
        return r.randint(lo, hi)

    def message(self, mid: int) -> Any:
        """A message of type ``mid`` with random field values."""
        cls = M.mavlink_map[mid]
        args = []
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
            args.append(self._value(name, ftype, length))
        return cls(*args)

    def packet(self) -> bytes:
        """One fuzz input."""
        r = self.rng
        kind = r.choices(MUTATIONS, WEIGHTS)[0]
        self.counts[kind] += 1
        if kind == "random":
            data = bytearray(r.randbytes(r.randrange(1, 300)))
            if r.random() < 0.5:
                data[0] = r.choice((0xFD, 0xFE))
            return bytes(data)
        mid = r.choice(self.msg_ids)
        buf = bytearray(self.message(mid).pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        n = buf[1]
        if kind == "bits" and n:
            for _ in range(r.randint(1, 4)):
                i = 10 + r.randrange(n)
                buf[i] ^= 1 << r.randrange(8)
            buf = recrc(buf)
        elif kind == "length":
            payload = buf[10:10 + n]
            new_n = r.randrange(256)
            payload = (payload + r.randbytes(256))[:new_n]
            buf = buf[:10] + payload + bytearray(2)
            buf[1] = new_n
            buf = recrc(buf)
        elif kind == "msgid":
            other = r.choice(self.msg_ids)
            buf[7:10] = bytes((other & 0xFF, other >> 8 & 0xFF, other >> 16))
            buf = recrc(buf)
        elif kind == "noise":
            for _ in range(r.randint(1, 6)):
                i = r.randrange(len(buf))
                buf[i] ^= 1 << r.randrange(8)
        elif kind == "cut":
            buf = buf[:r.randrange(1, len(buf))]
        return bytes(buf)


@dataclass(slots=True)
class FuzzResult:
    inputs: int
    wall_s: float
    """Wall time of sending and ticking (building the inputs not counted) [s]."""
    ticks: int
    max_tick_s: float
    handler_errors: dict[str, int]
    rx_messages: int
    garbage_bursts: int
    mutations: dict[str, int]
    slow_ticks: list[tuple[int, float, list[str]]] = field(default_factory=list)
    """The slowest ticks over SLOW_TICK_S: (tick, seconds, the batch's message types)."""

    @property
    def rate_per_s(self) -> float:
        """Fuzz inputs handled per wall-clock second (sent, parsed, handled, and the
        flight loop ticked)."""
        return self.inputs / self.wall_s if self.wall_s > 0 else math.inf


SLOW_TICK_S = 0.25
"""A tick slower than this is recorded with the types of the inputs it handled [s]."""


def _types(batch: list[bytes]) -> list[str]:
    """The message types named in a batch's packets (as their headers say)."""
    out = []
    for b in batch:
        if len(b) >= 10 and b[0] == 0xFD:
            cls = M.mavlink_map.get(b[7] | b[8] << 8 | b[9] << 16)
            out.append(cls.msgname if cls is not None else "?")
    return sorted(set(out))


def _input_waiting(bridge: Any) -> bool:
    """Datagrams still in the sockets or parsed messages held back by the input budget."""
    return bool(bridge._backlog or bridge._poll_fds())


def run_fuzz(sim: Any, port: int, inputs: int, per_tick: int = 50, seed: int = 0,
             every: Callable[[Any], None] | None = None) -> FuzzResult:
    """Send ``inputs`` fuzz inputs to the bridge of ``sim`` (listening on udpin
    127.0.0.1:``port``), ``per_tick`` datagrams before each lockstep tick; ``every(sim)``
    runs after each tick (a test's invariant check). Ticks on until the input is read."""
    bridge = sim.bridge
    # SETUP_SIGNING from loopback is obeyed by design (a valid one turns signing on, and
    # every unsigned input after it is refused, which would end the fuzzing): left out;
    # tests/test_signing.py covers it
    ids = sorted(i for i in bridge._handlers if i != M.MAVLINK_MSG_ID_SETUP_SIGNING)
    fz = Fuzzer(ids, sim.params.names(), seed)
    client = LoopbackClient(port)
    sent = 0
    ticks = 0
    max_tick = 0.0
    wall = time.perf_counter
    busy = 0.0
    slow: list[tuple[int, float, list[str]]] = []
    try:
        while sent < inputs:
            k = min(per_tick, inputs - sent)
            batch = [fz.packet() for _ in range(k)]
            t0 = wall()
            for data in batch:
                client.send_raw(data)
            sent += k
            # tick until the batch is read: the bridge reads at most its per-tick input
            # budget (mavlink_bridge/bridge.py), the rest waits in the socket
            first = True
            while first or (_input_waiting(bridge) and ticks < 100 * (sent // per_tick + 1)):
                t = wall()
                sim.tick()
                t1 = wall()
                busy += t1 - (t0 if first else t)
                first = False
                max_tick = max(max_tick, t1 - t)
                if t1 - t > SLOW_TICK_S:
                    slow.append((ticks, t1 - t, _types(batch)))
                    slow.sort(key=lambda x: -x[1])
                    del slow[5:]
                ticks += 1
                if every is not None:
                    every(sim)
        for _ in range(200):  # what is still queued in the socket
            t = wall()
            sim.tick()
            dt = wall() - t
            busy += dt
            max_tick = max(max_tick, dt)
            ticks += 1
    finally:
        client.close()
    return FuzzResult(sent, busy, ticks, max_tick, dict(bridge._handler_errors),
                      bridge.rx_messages, bridge.garbage_bursts, dict(fz.counts), slow)
