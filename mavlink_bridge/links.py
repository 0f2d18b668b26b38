"""Transports: one small class per kind of link, like pymavlink's mavudp / mavserial.

Every link is non-blocking and exposes the same four things:

- ``fds()``: file descriptors to watch for input (the bridge polls them all with one
  ``epoll``/``select`` call per tick, so a tick with nothing to read costs well under a µs
  per link); ``changed`` is set when that list changes (TCP clients come and go);
- ``recv()``: everything that has arrived, as ``(data, addr)`` pairs, never blocking;
- ``write(data, addr)``: send to one peer (the one that asked); ``broadcast(data)``: send
  to every peer of the link (telemetry);
- ``close()``.

Link URLs (:func:`open_link`):

``udpout:HOST:PORT``
    The vehicle sends to a ground station listening there (QGroundControl's 14550,
    MAVSDK's 14540: clients in ``udpin`` mode cannot speak first). Any address that
    sends to the link's own (ephemeral) port becomes a peer too and gets answers and
    telemetry.
``udpin:IP:PORT`` (alias ``udp:``)
    Bind and listen; every address that sends to it (e.g. a pymavlink ``udpout:``
    script) becomes a peer.
``serial:DEVICE[:BAUD]``
    A serial port through pyserial (a telemetry radio or a pty); 57600 baud by default.
``tcpin:HOST:PORT``
    Listen for TCP clients; each connection is a peer.

Peers (who gets telemetry and broadcasts): the ``udpout`` target, every TCP client and
the serial port's other end from the start; a UDP address only once it has proven to be
a real two-way peer (:meth:`Link.heard` is called for every accepted message):

- on a loopback address, when the vehicle's first packets to it have not bounced (ICMP
  port unreachable, read with ``IP_RECVERR``) for ``CONFIRM_S``: a forged source port
  or one nobody listens on is never confirmed;
- anywhere, when it sent a packet signed with the vehicle's key (the bridge calls
  :meth:`Link.confirm`);
- elsewhere, unsigned, when it has kept sending: ``CONFIRM_REMOTE_PACKETS`` packets over
  ``CONFIRM_REMOTE_S`` (a ground station's HEARTBEAT), and it is forgotten again after
  ``PEER_TIMEOUT_S`` of silence, so a forged source must keep sending to keep a stream.

Until then it is *pending*: it gets the answers to what it asks and one HEARTBEAT, within
a byte budget (``PENDING_BURST_BYTES``, refilled at ``PENDING_RATE_BPS``; none on loopback,
whose source addresses cannot come from the network), never the streams; at most
``MAX_PENDING`` pending addresses are kept (the oldest go), and a pending address never
pushes a peer off. A link keeps the ``MAX_PEERS`` most recently heard peers.
Peers on loopback are kept without a time limit (pymavlink scripts send nothing
periodically, so a script that only listens keeps its telemetry) until packets to them
bounce (the script has exited); peers elsewhere are forgotten after ``PEER_TIMEOUT_S``
without a packet. A failed write is counted in ``tx_dropped``, a write held back by the
budget in ``tx_limited``; neither raises.

Binding: a ``udpout`` link's socket is bound to the local address that reaches its
target (127.0.0.1 for a loopback target), not to every interface; a ``udpin`` or
``tcpin`` link on all interfaces (0.0.0.0, ::, or no host) is allowed, and
:func:`all_interfaces_warning` gives the one line to say about it.

A link that cannot be opened (unknown host, port in use, no such serial device) raises
:class:`LinkError` naming the URL and the reason. ``udpin`` sockets are bound without
``SO_REUSEADDR``, so a port another emulator already listens on is refused rather than
shared (which of the two a script would reach is undefined).
"""

from __future__ import annotations

import errno
import socket
import sys
import time
from collections.abc import Callable, Hashable

Addr = Hashable
"""A peer's address on its link: (host, port) for UDP, a client number for TCP, None
for a serial port."""

MAX_PEERS = 8
"""Peers remembered per link (the most recently heard win)."""

MAX_DATAGRAMS_PER_RECV = 256
"""Datagrams read from one socket per ``recv()`` (bounds the time of one poll)."""

TCP_BACKLOG_MAX_BYTES = 256 * 1024
"""Unsent bytes kept per TCP client before its backlog is dropped."""

CONFIRM_S = 0.2
"""A pending loopback address whose packets have not bounced this long after the first
one is a peer [s, wall clock]."""
CONFIRM_REMOTE_PACKETS = 3
CONFIRM_REMOTE_S = 1.0
"""An address that is not loopback and not signed becomes a peer once it has sent this
many accepted packets over at least this long [s, wall clock] (a ground station or a
script on another machine that sends HEARTBEAT; a single forged packet never does)."""
PENDING_BURST_BYTES = 2048
"""Bytes a pending address may be sent at once (answers, one HEARTBEAT)."""
PENDING_RATE_BPS = 256.0
"""Refill of a pending address's budget [bytes/s, wall clock]."""
PENDING_TIMEOUT_S = 10.0
"""A pending address not confirmed within this time is forgotten [s, wall clock]."""
MAX_PENDING = 64
"""Pending addresses remembered per link (the oldest go)."""
PEER_TIMEOUT_S = 30.0
"""A UDP peer on other than a loopback address is forgotten after this long without a
packet [s, wall clock] (a ground station sends HEARTBEAT at 1 Hz)."""
_IP_RECVERR = 11
"""Linux's IP_RECVERR (not exported by Python's socket module)."""
_IPV6_RECVERR = 25


def is_loopback(addr: Addr) -> bool:
    """``addr`` is a UDP (host, port) on a loopback address."""
    if not isinstance(addr, tuple) or not addr:
        return False
    host = str(addr[0])
    return host.startswith("127.") or host in ("::1", "localhost") \
        or host.startswith("::ffff:127.")


def all_interfaces_warning(url: str, host: str) -> str | None:
    """The one line to say when a listening link binds every interface, else None."""
    if host in ("", "0.0.0.0", "::", "[::]"):
        return (f"mavlink: {url} listens on every network interface: anyone who can reach "
                "this machine can command the vehicle (use a signing key, or 127.0.0.1)")
    return None


class _Pending:
    """An address heard from but not yet a peer."""

    __slots__ = ("first_heard", "first_write", "tokens", "refill_t", "packets")

    def __init__(self, now: float) -> None:
        self.first_heard = now
        self.packets = 1
        self.first_write: float | None = None
        self.tokens = float(PENDING_BURST_BYTES)
        self.refill_t = now


class LinkError(OSError):
    """A link that cannot be opened; ``url`` is the link, the message says why."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"{url}: {reason}")
        self.url = url
        self.reason = reason

    def __str__(self) -> str:
        return f"{self.url}: {self.reason}"


class Link:
    """Base of the transports (see the module docstring)."""

    kind = "link"

    def __init__(self, url: str) -> None:
        self.url = url
        self.changed = False
        self.closed = False
        self.peers: dict[Addr, None] = {}
        """Peers in order of last activity (oldest first)."""
        self.rx_bytes = 0
        self.tx_bytes = 0
        self.tx_dropped = 0
        self.tx_limited = 0
        """Writes to pending addresses held back by their byte budget."""
        self.last_error = ""
        self.pending: dict[Addr, _Pending] = {}
        self.last_heard: dict[Addr, float] = {}
        """Wall-clock time of the last accepted packet of each peer [s]."""
        self.fixed: set[Addr] = set()
        """Peers that are never timed out (the udpout target)."""
        self.on_bounce: Callable[[Addr], None] | None = None
        """Called with each address whose packets bounce (a shared link's router tells
        the vehicles that use the link, :mod:`mavquad.mavlink_bridge.router`)."""

    def fds(self) -> list[int]:
        """File descriptors to watch for input."""
        return []

    def recv(self, limit: int = MAX_DATAGRAMS_PER_RECV) -> list[tuple[bytes, Addr]]:
        """What has arrived, at most ``limit`` datagrams or reads (non-blocking)."""
        return []

    def write(self, data: bytes, addr: Addr) -> None:
        """Send ``data`` to one peer."""

    def send_raw(self, data: bytes, addr: Addr) -> None:
        """Send ``data`` to ``addr`` without the peer checks of :meth:`write` (a shared
        link's router, whose vehicles keep their own peer lists)."""
        self.write(data, addr)

    def broadcast(self, data: bytes) -> None:
        """Send ``data`` to every peer."""
        for addr in tuple(self.peers):  # a write may find a bounce and drop a peer
            self.write(data, addr)

    def close(self) -> None:
        self.closed = True

    def heard(self, addr: Addr, now: float | None = None) -> bool:
        """An accepted packet from ``addr``; returns True when the address is new (the
        bridge then says HEARTBEAT to it at once)."""
        if addr in self.peers:
            self._seen(addr)
            self.last_heard[addr] = time.monotonic() if now is None else now
            return False
        t = time.monotonic() if now is None else now
        p = self.pending.get(addr)
        if p is not None:
            # an address elsewhere that keeps talking (a ground station's 1 Hz
            # HEARTBEAT) is a peer once it has for CONFIRM_REMOTE_S; until it falls silent
            # for PEER_TIMEOUT_S (a forged source must keep sending to keep its stream)
            p.packets += 1
            if p.packets >= CONFIRM_REMOTE_PACKETS and t - p.first_heard >= CONFIRM_REMOTE_S:
                self.confirm(addr)
            return False
        self.pending[addr] = _Pending(t)
        while len(self.pending) > MAX_PENDING:
            del self.pending[next(iter(self.pending))]
        return True

    def confirm(self, addr: Addr) -> None:
        """``addr`` is a real two-way peer: it gets telemetry from now on."""
        self.pending.pop(addr, None)
        self.last_heard[addr] = time.monotonic()
        self._seen(addr)

    def maintain(self, now: float | None = None) -> None:
        """Confirm pending loopback addresses that did not bounce, forget stale pending
        addresses and peers elsewhere that fell silent. Call a few times a second."""
        now = time.monotonic() if now is None else now
        if self.pending:
            for addr, p in list(self.pending.items()):
                if p.first_write is not None and now - p.first_write >= CONFIRM_S \
                        and is_loopback(addr):
                    self.confirm(addr)
                elif now - p.first_heard > PENDING_TIMEOUT_S:
                    del self.pending[addr]
        for addr, t in list(self.last_heard.items()):
            if addr not in self.peers:
                del self.last_heard[addr]
            elif addr not in self.fixed and not is_loopback(addr) \
                    and now - t > PEER_TIMEOUT_S and isinstance(addr, tuple):
                self._forget(addr)
                self.last_heard.pop(addr, None)

    def _bounced(self, addr: Addr) -> None:
        """Packets to ``addr`` bounce: nobody listens there."""
        if self.on_bounce is not None:
            self.on_bounce(addr)
        self.pending.pop(addr, None)
        if addr in self.peers and addr not in self.fixed:
            self._forget(addr)
            self.last_heard.pop(addr, None)

    def _budget_ok(self, addr: Addr, nbytes: int) -> bool:
        """May ``nbytes`` go to an address that is not a peer?"""
        p = self.pending.get(addr)
        if p is None:
            self.tx_limited += 1
            return False
        now = time.monotonic()
        if p.first_write is None:
            p.first_write = now
        if is_loopback(addr):
            # a loopback source cannot be forged from the network: its answers (a whole
            # parameter list) go out in full; only the streams wait for CONFIRM_S
            return True
        p.tokens = min(float(PENDING_BURST_BYTES),
                       p.tokens + (now - p.refill_t) * PENDING_RATE_BPS)
        p.refill_t = now
        if p.tokens < nbytes:
            self.tx_limited += 1
            return False
        p.tokens -= nbytes
        return True

    def _seen(self, addr: Addr) -> None:
        """Note traffic from ``addr`` (most recent last; forget the oldest)."""
        peers = self.peers
        if addr in peers:
            if next(reversed(peers)) != addr:
                del peers[addr]
                peers[addr] = None
            return
        peers[addr] = None
        while len(peers) > MAX_PEERS:
            # the oldest peer elsewhere goes first: addresses off this machine never push
            # a quiet local script off the link
            remote = [a for a in peers if not is_loopback(a) and a not in self.fixed]
            oldest = remote[0] if remote else next(iter(peers))
            if not self._forget(oldest):
                break

    def _forget(self, addr: Addr) -> bool:
        """Drop a peer; returns False if it must be kept."""
        del self.peers[addr]
        return True

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.url}>"


# --------------------------------------------------------------------------- UDP


class _UdpLink(Link):
    def __init__(self, url: str, sock: socket.socket) -> None:
        super().__init__(url)
        self.sock = sock
        sock.setblocking(False)
        self._recvfrom = sock.recvfrom
        self._sendto = sock.sendto
        self._errqueue = False
        if sys.platform.startswith("linux"):
            try:
                if sock.family == socket.AF_INET6:
                    sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_RECVERR, 1)
                else:
                    sock.setsockopt(socket.IPPROTO_IP, _IP_RECVERR, 1)
                self._errqueue = True
            except OSError:
                pass

    def fds(self) -> list[int]:
        return [] if self.closed else [self.sock.fileno()]

    def recv(self, limit: int = MAX_DATAGRAMS_PER_RECV) -> list[tuple[bytes, Addr]]:
        out: list[tuple[bytes, Addr]] = []
        rf = self._recvfrom
        for _ in range(min(limit, MAX_DATAGRAMS_PER_RECV)):
            try:
                data, addr = rf(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # ICMP errors reported on the socket, and the like
                if self._errqueue and self._drain_errors():
                    continue
                self.last_error = str(exc)
                break
            self.rx_bytes += len(data)
            out.append((data, addr))
        return out

    def _drain_errors(self) -> bool:
        """Read the socket's error queue (ICMP port unreachable: the destination of each
        bounced packet); returns True if there was anything."""
        any_ = False
        for _ in range(MAX_DATAGRAMS_PER_RECV):
            try:
                _data, _anc, _flags, addr = self.sock.recvmsg(1, 512, socket.MSG_ERRQUEUE)
            except OSError:
                break
            any_ = True
            if addr:
                self._bounced(addr[:2])
        return any_

    def write(self, data: bytes, addr: Addr) -> None:
        if addr not in self.peers and not self._budget_ok(addr, len(data)):
            return
        self.send_raw(data, addr)

    def send_raw(self, data: bytes, addr: Addr) -> None:
        # write() without the peer check (one Python call beside a sendto syscall)
        for attempt in (0, 1):
            try:
                self._sendto(data, addr)  # type: ignore[arg-type]
                self.tx_bytes += len(data)
                return
            except OSError as exc:
                # an earlier packet's ICMP error is reported here: read it, send again
                if attempt == 0 and self._errqueue and self._drain_errors():
                    continue
                self.tx_dropped += 1
                self.last_error = str(exc)
                return

    def close(self) -> None:
        if not self.closed:
            self.sock.close()
        super().close()


class UdpOutLink(_UdpLink):
    """Send to a fixed ground-station address; also serve whoever talks back."""

    kind = "udpout"

    def __init__(self, url: str, host: str, port: int) -> None:
        family, addr = _resolve_udp(host, port)
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        except OSError:
            pass
        sock.bind((_local_address_for(family, addr), 0))
        super().__init__(url, sock)
        self.target = addr
        self.peers[addr] = None
        self.fixed.add(addr)

    def _forget(self, addr: Addr) -> bool:
        if addr == self.target:
            # keep the configured ground station; move it to the recent end
            del self.peers[addr]
            self.peers[addr] = None
            return len(self.peers) > 1
        del self.peers[addr]
        return True

    @property
    def local_port(self) -> int:
        return int(self.sock.getsockname()[1])


class UdpInLink(_UdpLink):
    """Bind and listen; every address heard from is a peer."""

    kind = "udpin"

    def __init__(self, url: str, host: str, port: int) -> None:
        family, addr = _resolve_udp(host or "0.0.0.0", port)
        sock = socket.socket(family, socket.SOCK_DGRAM)
        # no SO_REUSEADDR: two emulators on one port would split the scripts' packets
        # between them; UDP has no TIME_WAIT, so a restarted emulator binds at once anyway
        try:
            sock.bind(addr)
        except OSError:
            sock.close()
            raise
        super().__init__(url, sock)
        self.bind_host = str(addr[0])

    @property
    def local_port(self) -> int:
        return int(self.sock.getsockname()[1])


def _local_address_for(family: int, dest: tuple) -> str:
    """The local address the system would send to ``dest`` from (a connected UDP socket
    asks the routing table and sends nothing); every interface if that fails (a
    broadcast address, no route yet)."""
    try:
        with socket.socket(family, socket.SOCK_DGRAM) as probe:
            probe.connect(dest)
            return str(probe.getsockname()[0])
    except OSError:
        return "" if family == socket.AF_INET else "::"


def _resolve_udp(host: str, port: int) -> tuple[int, tuple]:
    try:
        infos = socket.getaddrinfo(host, port, 0, socket.SOCK_DGRAM)
    except socket.gaierror:
        infos = []
    if not infos:
        raise _Unresolved(host)
    # prefer IPv4 (ground stations listen on IPv4 almost always)
    infos.sort(key=lambda i: i[0] != socket.AF_INET)
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr[:2]


# --------------------------------------------------------------------------- serial


class SerialLink(Link):
    """A serial port via pyserial (one peer: the other end)."""

    kind = "serial"

    def __init__(self, url: str, device: str, baud: int) -> None:
        super().__init__(url)
        import serial  # pyserial; imported here so UDP-only users do not pay for it

        self._serial_mod = serial
        self.port = serial.Serial(device, baud, timeout=0, write_timeout=0)
        self.peers[None] = None

    def fds(self) -> list[int]:
        if self.closed:
            return []
        try:
            return [self.port.fileno()]
        except (AttributeError, OSError, ValueError):  # no fd on this platform
            return []

    def recv(self, limit: int = MAX_DATAGRAMS_PER_RECV) -> list[tuple[bytes, Addr]]:
        if self.closed:
            return []
        try:
            n = self.port.in_waiting
            data = self.port.read(n if n > 0 else 1)
        except (OSError, self._serial_mod.SerialException) as exc:
            self.last_error = f"serial read failed: {exc}"
            self._fail()
            return []
        if not data:
            return []
        self.rx_bytes += len(data)
        return [(bytes(data), None)]

    def write(self, data: bytes, addr: Addr = None) -> None:
        if self.closed:
            return
        try:
            n = self.port.write(data)
            if n is not None and n < len(data):
                self.tx_dropped += 1
            self.tx_bytes += len(data) if n is None else n
        except self._serial_mod.SerialTimeoutException:
            self.tx_dropped += 1
        except (OSError, self._serial_mod.SerialException) as exc:
            self.last_error = f"serial write failed: {exc}"
            self.tx_dropped += 1
            self._fail()

    def broadcast(self, data: bytes) -> None:
        self.write(data, None)

    def _fail(self) -> None:
        """The port is gone (unplugged, pty closed): stop watching it."""
        self.close()
        self.changed = True

    def close(self) -> None:
        if not self.closed:
            try:
                self.port.close()
            except (OSError, self._serial_mod.SerialException):
                pass
        super().close()


# --------------------------------------------------------------------------- TCP


class TcpInLink(Link):
    """Listen for TCP clients; each connection is one peer (numbered)."""

    kind = "tcpin"

    def __init__(self, url: str, host: str, port: int) -> None:
        super().__init__(url)
        self.bind_host = host or "0.0.0.0"
        self.server = socket.create_server((self.bind_host, port), reuse_port=False)
        self.server.setblocking(False)
        self.clients: dict[int, socket.socket] = {}
        self._by_fd: dict[int, int] = {}
        self._backlog: dict[int, bytearray] = {}
        self._next_id = 1

    @property
    def local_port(self) -> int:
        return int(self.server.getsockname()[1])

    def fds(self) -> list[int]:
        if self.closed:
            return []
        return [self.server.fileno(), *self._by_fd]

    def recv(self, limit: int = MAX_DATAGRAMS_PER_RECV) -> list[tuple[bytes, Addr]]:
        out: list[tuple[bytes, Addr]] = []
        while True:
            try:
                conn, _ = self.server.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.last_error = str(exc)
                break
            conn.setblocking(False)
            try:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass
            cid = self._next_id
            self._next_id += 1
            self.clients[cid] = conn
            self._by_fd[conn.fileno()] = cid
            self._seen(cid)
            self.changed = True
        for cid, conn in list(self.clients.items()):
            while len(out) < limit:
                try:
                    data = conn.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    data = b""
                if not data:
                    self._drop(cid)
                    break
                self.rx_bytes += len(data)
                self._seen(cid)
                out.append((data, cid))
        return out

    def write(self, data: bytes, addr: Addr) -> None:
        conn = self.clients.get(addr)  # type: ignore[arg-type]
        if conn is None:
            return
        cid: int = addr  # type: ignore[assignment]
        backlog = self._backlog.get(cid)
        if backlog:
            backlog += data
            data = bytes(backlog)
            backlog.clear()
        try:
            n = conn.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                self._drop(cid)
                return
            n = 0
        self.tx_bytes += n
        if n < len(data):
            rest = data[n:]
            if len(rest) > TCP_BACKLOG_MAX_BYTES:
                self.tx_dropped += 1
                rest = b""
            self._backlog.setdefault(cid, bytearray()).extend(rest)

    def _drop(self, cid: int) -> None:
        conn = self.clients.pop(cid, None)
        if conn is not None:
            self._by_fd = {fd: c for fd, c in self._by_fd.items() if c != cid}
            try:
                conn.close()
            except OSError:
                pass
        self._backlog.pop(cid, None)
        self.peers.pop(cid, None)
        self.changed = True

    def _forget(self, addr: Addr) -> bool:
        self._drop(addr)  # type: ignore[arg-type]
        return True

    def close(self) -> None:
        if not self.closed:
            for cid in list(self.clients):
                self._drop(cid)
            self.server.close()
        super().close()


# --------------------------------------------------------------------------- URLs


class _Unresolved(OSError):
    """A host name or address that does not resolve."""


def _host_port(rest: str, url: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise ValueError(f"link {url!r}: expected HOST:PORT")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"link {url!r}: bad port {port!r}") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"link {url!r}: port {p} out of range")
    return host.strip("[]"), p


SCHEMES = ("udpout", "udpin", "udp", "tcpin", "serial")


def check_link_url(url: str) -> str:
    """"" if ``url`` is a well-formed link URL, else what is wrong with it (without the
    URL). Only the form is checked: whether a host resolves or a port is free is known
    when the link is opened."""
    scheme, sep, rest = url.partition(":")
    scheme = scheme.lower()
    if not sep or scheme not in SCHEMES:
        return f"unknown link type {scheme!r} (udpout:, udpin:, tcpin:, serial:)"
    if scheme == "serial":
        device, sep, baud = rest.rpartition(":")
        if sep and baud.isdigit() and int(baud) <= 0:
            return f"baud rate must be positive, got {baud}"
        return "" if rest.strip() and (device.strip() or not sep) else "expected DEVICE[:BAUD]"
    host, sep, port = rest.rpartition(":")
    if not sep or not port:
        return "expected HOST:PORT (no port given)"
    lowest = 1 if scheme == "udpout" else 0  # 0 = any free port, for a listening link
    if not port.isdigit() or not lowest <= int(port) <= 65535:
        return f"port must be a number {lowest}..65535, got {port!r}"
    return ""


def open_link(url: str) -> Link:
    """Open the link a URL names (see the module docstring); ValueError for a bad URL,
    :class:`LinkError` (an OSError) when it cannot be opened."""
    scheme, sep, rest = url.partition(":")
    if not sep:
        raise ValueError(f"link {url!r}: expected SCHEME:ADDRESS")
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        raise ValueError(f"link {url!r}: unknown scheme {scheme!r} "
                         "(udpout, udpin, serial, tcpin)")
    if scheme == "serial":
        device, sep2, baud_s = rest.rpartition(":")
        if not (sep2 and baud_s.isdigit()):
            device, baud_s = rest, "57600"
        try:
            return SerialLink(url, device, int(baud_s))
        except OSError as exc:  # serial.SerialException is an OSError
            raise LinkError(url, f"cannot open serial device {device}: "
                            f"{_serial_reason(exc)}") from None
        except ValueError as exc:  # pyserial: a baud rate it does not take
            raise LinkError(url, f"cannot open serial device {device}: {exc}") from None
    host, port = _host_port(rest, url)
    try:
        if scheme == "udpout":
            return UdpOutLink(url, host or "127.0.0.1", port)
        if scheme in ("udpin", "udp"):
            return UdpInLink(url, host, port)
        return TcpInLink(url, host, port)
    except _Unresolved as exc:
        raise LinkError(url, f"cannot resolve host {exc.args[0]!r}") from None
    except OSError as exc:
        raise LinkError(url, _bind_reason(exc, host, port)) from None


def _bind_reason(exc: OSError, host: str, port: int) -> str:
    """Why a socket could not be bound or opened, for a user."""
    if isinstance(exc, socket.gaierror) or (exc.errno is not None and exc.errno < 0):
        return f"cannot resolve host {host!r}"  # getaddrinfo's EAI_* codes are negative
    if exc.errno == errno.EADDRINUSE:
        return (f"port {port} is already in use (another emulator or program listens "
                "there); choose another port")
    if exc.errno == errno.EADDRNOTAVAIL:
        return f"address {host} is not an address of this machine"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"not allowed to use port {port} (ports below 1024 need privileges)"
    return exc.strerror or str(exc)


def _serial_reason(exc: OSError) -> str:
    text = exc.strerror or str(exc)
    # pyserial: "[Errno 2] could not open port X: [Errno 2] No such file or directory: 'X'"
    if "] " in text:
        text = text.rsplit("] ", 1)[1]
    return text.split(": '", 1)[0]


class Source:
    """Where a message came from: the link and address to answer on, and the sender's
    MAVLink system and component ids."""

    __slots__ = ("link", "addr", "sysid", "compid")

    def __init__(self, link: Link, addr: Addr, sysid: int, compid: int) -> None:
        self.link = link
        self.addr = addr
        self.sysid = sysid
        self.compid = compid

    def key(self) -> tuple:
        """Identity of the sender (for duplicate detection and sessions)."""
        return (id(self.link), self.addr, self.sysid, self.compid)

    def __repr__(self) -> str:
        return f"<Source {self.link.url} {self.addr} {self.sysid}/{self.compid}>"
