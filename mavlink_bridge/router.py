"""Links shared by several vehicles (a swarm): one socket, routing by target system.

``mavquad run --count N`` puts every vehicle on the default links (14550, 14540 out,
14560 in), so that one QGroundControl or one MAVProxy sees all N at once, told apart by
their system ids. A socket can be read by one owner only, so a :class:`Router` owns each
shared link and gives every vehicle's :class:`~mavquad.mavlink_bridge.bridge.Bridge` a
:class:`RoutedLink`, a view of the link that behaves as a link of its own:

- input: the router reads the socket, parses each packet (pymavlink) and hands its bytes
  to the views of the vehicles it is for, as ArduPilot's router does
  (libraries/GCS_MAVLink/MAVLink_routing.cpp, ``check_and_forward``/``get_targets``): a
  message with no ``target_system`` field, or with ``target_system`` 0 (broadcast),
  goes to every vehicle; a message with a target goes to that system only, and a target
  no vehicle has is dropped (ArduPilot forwards it only where that system has been seen;
  here no vehicle is it). Packets that do not parse are dropped and counted
  (``dropped_garbage``); each vehicle's own parser sees only whole packets;
- output: each view writes through the shared socket, so every vehicle's packets come
  from the same address (a ground station sees one link with N systems on it); each
  vehicle keeps its own peer list, pending addresses and MAVLink sequence numbers, as if
  the link were its own; bounces found on the socket are passed to every view.

A view signals input with an ``eventfd`` (Linux), so the bridge's one ``epoll`` call per
tick stays the whole cost of a quiet tick; elsewhere it has no descriptor and the bridge
reads it every tick.

With worker processes (``--workers K``) the router stays in the main process, the one
place that routes; see :mod:`mavquad.swarm`.
"""

from __future__ import annotations

import os
import select
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.mavlink_bridge.links import MAX_DATAGRAMS_PER_RECV, Addr, Link, LinkError, open_link

M = mavlink

MAX_ROUTED_PER_POLL = 512
"""Datagrams the router reads from one shared link per poll (bounds one poll's time)."""


def target_system_of(msg: Any) -> int:
    """The system a message is for: its ``target_system`` field, 0 (broadcast) when it
    has none (HEARTBEAT, SYSTEM_TIME, ...), as MAVLink_routing.cpp's ``get_targets``."""
    t = getattr(msg, "target_system", 0)
    return int(t) if isinstance(t, int) else 0


class RoutedLink(Link):
    """One vehicle's view of a shared link (module docstring): input arrives from the
    router in ``deliver``; output goes through ``send`` (the shared socket)."""

    kind = "shared"

    def __init__(self, shared: Link, send: Callable[[bytes, Addr], None]) -> None:
        super().__init__(shared.url)
        self.shared = shared
        self._send = send
        self.inbox: list[tuple[bytes, Addr]] = []
        self._efd = -1
        if hasattr(os, "eventfd"):
            self._efd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._signalled = False
        target = getattr(shared, "target", None)
        if target is not None:  # a udpout link: its ground station is a peer from the start
            self.peers[target] = None
            self.fixed.add(target)
        elif shared.kind == "serial":
            self.peers[None] = None

    @property
    def local_port(self) -> int:
        return int(getattr(self.shared, "local_port", 0))

    @property
    def bind_host(self) -> str:
        return str(getattr(self.shared, "bind_host", "-"))

    def deliver(self, data: bytes, addr: Addr) -> None:
        """From the router: one packet for this vehicle."""
        self.inbox.append((data, addr))
        if not self._signalled and self._efd >= 0:
            self._signalled = True
            os.eventfd_write(self._efd, 1)

    def peer_joined(self, addr: Addr) -> None:
        """From the router: a TCP client connected (a peer at once, as in links.py)."""
        self._seen(addr)

    def peer_left(self, addr: Addr) -> None:
        """From the router: a TCP client went away."""
        self.peers.pop(addr, None)

    def fds(self) -> list[int]:
        return [self._efd] if self._efd >= 0 and not self.closed else []

    def recv(self, limit: int = MAX_DATAGRAMS_PER_RECV) -> list[tuple[bytes, Addr]]:
        box = self.inbox
        if not box:
            return []
        if len(box) <= limit:
            out, self.inbox = box, []
            if self._signalled:
                self._signalled = False
                try:
                    os.eventfd_read(self._efd)
                except OSError:
                    pass
        else:
            out, self.inbox = box[:limit], box[limit:]
        for data, _addr in out:
            self.rx_bytes += len(data)
        return out

    def write(self, data: bytes, addr: Addr) -> None:
        if addr not in self.peers and not self._budget_ok(addr, len(data)):
            return
        self.tx_bytes += len(data)
        self._send(data, addr)

    def _forget(self, addr: Addr) -> bool:
        if addr in self.fixed:  # keep the configured ground station (UdpOutLink)
            del self.peers[addr]
            self.peers[addr] = None
            return len(self.peers) > 1
        del self.peers[addr]
        return True

    def close(self) -> None:
        if not self.closed and self._efd >= 0:
            os.close(self._efd)
            self._efd = -1
        super().close()


class _Shared:
    """A shared link, its parsers (one per peer address) and its vehicles' views."""

    __slots__ = ("link", "views", "parsers", "fds", "clients")

    def __init__(self, link: Link) -> None:
        self.link = link
        self.views: dict[int, Any] = {}
        """System id → the view (or a worker's stand-in with the same
        ``deliver``, ``_bounced``, ``peer_joined``, ``peer_left``)."""
        self.parsers: dict[Addr, Any] = {}
        self.fds: list[int] = []
        self.clients: set[Addr] = set()
        """A TCP link's connected clients, as last told to the views."""


class Router:
    """Owns the shared links of a swarm and routes their input by target system."""

    def __init__(self, urls: Sequence[str], log: Callable[[str], None] | None = None) -> None:
        self.log: Callable[[str], None] = log or (lambda _m: None)
        self.shared: list[_Shared] = []
        self._ep = select.epoll() if hasattr(select, "epoll") else None
        self._owner: dict[int, _Shared] = {}
        self.routed = 0
        """Packets handed to one vehicle."""
        self.broadcast = 0
        """Packets handed to every vehicle (no target, or target 0)."""
        self.dropped_unknown_target = 0
        self.dropped_garbage = 0
        try:
            for url in urls:
                self._add(open_link(url))
        except BaseException:
            self.close()
            raise

    def _add(self, link: Link) -> None:
        sh = _Shared(link)
        self.shared.append(sh)
        link.on_bounce = lambda addr, sh=sh: self._bounced(sh, addr)
        self._watch(sh)

    def _watch(self, sh: _Shared) -> None:
        for fd in sh.fds:
            self._owner.pop(fd, None)
            if self._ep is not None:
                try:
                    self._ep.unregister(fd)
                except OSError:
                    pass
        sh.fds = list(sh.link.fds())
        for fd in sh.fds:
            self._owner[fd] = sh
            if self._ep is not None:
                self._ep.register(fd, select.EPOLLIN)
        sh.link.changed = False

    @property
    def urls(self) -> list[str]:
        return [sh.link.url for sh in self.shared]

    def fds(self) -> list[int]:
        """Every shared link's descriptors (for a caller that waits on them)."""
        return [fd for sh in self.shared for fd in sh.fds]

    def views_for(self, sysid: int) -> list[RoutedLink]:
        """A view of every shared link for vehicle ``sysid`` (made once)."""
        out = []
        for sh in self.shared:
            if sysid in sh.views:
                raise ValueError(f"system id {sysid} is already on {sh.link.url}")
            view = RoutedLink(sh.link, sh.link.send_raw)
            sh.views[sysid] = view
            out.append(view)
        return out

    def attach(self, index: int, sysid: int, sink: Any) -> None:
        """Route shared link ``index``'s traffic for ``sysid`` to ``sink`` (anything with
        ``deliver(data, addr)`` and ``_bounced(addr)``: a worker's stand-in)."""
        self.shared[index].views[sysid] = sink

    # ------------------------------------------------------------------ input
    def poll(self, timeout_s: float = 0.0) -> int:
        """Read every shared link and route what arrived; returns the packets routed.
        Non-blocking unless ``timeout_s`` > 0 (then waits that long for input)."""
        if self._ep is not None:
            ready = self._ep.poll(timeout_s)
            if not ready:
                unwatched = [sh for sh in self.shared if not sh.fds and not sh.link.closed]
                if not unwatched:
                    return 0
                todo = unwatched
            else:
                todo = list({id(self._owner[fd]): self._owner[fd] for fd, _ in ready
                             if fd in self._owner}.values())
        else:
            todo = self.shared
        n = 0
        for sh in todo:
            n += self._read(sh)
        return n

    def _read(self, sh: _Shared) -> int:
        link = sh.link
        n = 0
        left = MAX_ROUTED_PER_POLL
        while left > 0:
            try:
                chunks = link.recv(min(64, left))
            except Exception as exc:  # noqa: BLE001  (a transport bug must not stop the loop)
                self.log(f"mavlink: router: recv {link.url}: {exc!r}")
                break
            left -= len(chunks)
            for data, addr in chunks:
                n += self._route(sh, data, addr)
            if len(chunks) < 64:
                break
        if link.changed:
            if link.closed:
                self.log(f"mavlink: link {link.url} closed: {link.last_error}")
            self._clients_changed(sh)
            self._watch(sh)
        return n

    def _clients_changed(self, sh: _Shared) -> None:
        """TCP clients that came or went: peers of every view from their connection on,
        as of a TCP link of one vehicle (links.py)."""
        clients = getattr(sh.link, "clients", None)
        if clients is None:
            return
        now = set(clients)
        for cid in now - sh.clients:
            for view in sh.views.values():
                view.peer_joined(cid)
        for cid in sh.clients - now:
            for view in sh.views.values():
                view.peer_left(cid)
        sh.clients = now

    def _route(self, sh: _Shared, data: bytes, addr: Addr) -> int:
        parser = sh.parsers.get(addr)
        if parser is None:
            parser = M.MAVLink(None)
            parser.robust_parsing = True
            if len(sh.parsers) > 256:  # forget long-gone peers' parsers
                sh.parsers.clear()
            sh.parsers[addr] = parser
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001  (MAVError and friends on bad input)
            parser.buf = bytearray()
            parser.buf_index = 0
            self._garbage(sh, addr, str(exc))
            return 0
        n = 0
        views = sh.views
        for msg in msgs:
            if msg.get_msgId() == M.MAVLINK_MSG_ID_BAD_DATA:
                self._garbage(sh, addr, str(getattr(msg, "reason", "bad data")))
                continue
            buf = bytes(msg.get_msgbuf())
            target = target_system_of(msg)
            if target == 0:
                self.broadcast += 1
                for view in views.values():
                    view.deliver(buf, addr)
                n += 1
                continue
            view = views.get(target)
            if view is None:
                self.dropped_unknown_target += 1
                continue
            self.routed += 1
            view.deliver(buf, addr)
            n += 1
        return n

    def _garbage(self, sh: _Shared, addr: Addr, reason: str) -> None:
        """Bytes that are no MAVLink packet: dropped, counted, said (the first time and
        every 1000th, so a flood costs no log flood)."""
        self.dropped_garbage += 1
        if self.dropped_garbage == 1 or self.dropped_garbage % 1000 == 0:
            self.log(f"mavlink: router: garbage on {sh.link.url} from {addr}: {reason} "
                     f"({self.dropped_garbage} dropped so far)")

    def _bounced(self, sh: _Shared, addr: Addr) -> None:
        for view in sh.views.values():
            view._bounced(addr)

    # ------------------------------------------------------------------ the rest
    def maintain(self) -> None:
        """The shared sockets' own housekeeping (a few times a second)."""
        for sh in self.shared:
            sh.link.maintain()

    def summary(self) -> dict[str, int]:
        return {"routed": self.routed, "broadcast": self.broadcast,
                "dropped_unknown_target": self.dropped_unknown_target,
                "dropped_garbage": self.dropped_garbage}

    def close(self) -> None:
        for sh in self.shared:
            for view in sh.views.values():
                if isinstance(view, RoutedLink):
                    view.close()
            try:
                sh.link.close()
            except OSError:
                pass
        if self._ep is not None:
            self._ep.close()
            self._ep = None


__all__ = ["LinkError", "RoutedLink", "Router", "target_system_of"]
