"""The MAVLink face of the emulator: links in, FlightController calls; telemetry out.

The bridge translates, it does not decide: each incoming message becomes a call on the
:class:`~mavquad.flightcore.flight_controller.FlightController` (commands, setpoints, parameters,
missions) and every outgoing message is built from ``fc.telemetry()``. It runs in the
emulator's one thread: the runner calls :meth:`Bridge.poll` (non-blocking reads of every
link, messages handled at once) and :meth:`Bridge.send_due` (streams and queued
answers due at ``clock()``) on every flight-loop tick.

Identity (SPEC §6): system id ``sysid`` (default 1), component 1, MAV_TYPE_QUADROTOR,
MAV_AUTOPILOT_ARDUPILOTMEGA, ArduCopter's mode numbers, MAVLink 2 from the first packet,
HEARTBEAT.mavlink_version = 3. Messages addressed to another system, or to a component
other than 0 or 1, are left alone; anything from any sender id is served (pymavlink sends
no heartbeat, and none is required).

Time: nothing the protocol stamps reads the wall clock. ``clock()`` gives simulated
seconds since boot; ``time_boot_ms`` and every rate and timeout follow it (at 4x speed a
10 Hz stream is 40 messages per wall second). UNIX times (SYSTEM_TIME, tlog stamps) are
``boot_epoch_s`` + clock, with the epoch read once at construction unless given.

Replies go to whoever asked (link and address); telemetry, STATUSTEXT and PARAM_SET echoes
go to every peer of every link. Garbage on a link is parsed past, counted
(SYS_STATUS.errors_comm), logged once per burst, and never raises.

MAVFTP (FILE_TRANSFER_PROTOCOL, claimed in AUTOPILOT_VERSION) is served read-only by
:class:`~mavquad.mavlink_bridge.ftp.FtpServer`: ``@PARAM/param.pck`` (every parameter in
ArduPilot's packed format, so QGroundControl and MAVProxy fetch them in one burst) and
the log directory as ``/APM/LOGS``; bursts are paced per tick (mavlink_bridge/ftp.py).
"""

from __future__ import annotations

import functools
import math
import select
import selectors
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.flightcore.storage import StoreWriter
from mavquad.mavlink_bridge import frames
from mavquad.mavlink_bridge.commands import CommandHandler
from mavquad.mavlink_bridge.ftp import FtpServer
from mavquad.mavlink_bridge.links import (
    Addr,
    Link,
    Source,
    all_interfaces_warning,
    is_loopback,
    open_link,
)
from mavquad.mavlink_bridge.logs import LogService
from mavquad.mavlink_bridge.missions import MissionService
from mavquad.mavlink_bridge.params import ParamService
from mavquad.mavlink_bridge.setpoints import Setpoints
from mavquad.mavlink_bridge.signing import Signing
from mavquad.mavlink_bridge.telemetry import (
    STREAM_BY_ID,
    STREAM_GROUPS,
    StreamSchedule,
    TelemetryContext,
    build_home_position,
    build_servo_output_raw,
)
from mavquad.mavlink_bridge.tlog import TlogWriter

M = mavlink

COMPID = 1
"""The autopilot's component id (QGC and MAVSDK look for 1)."""

EVENTS_INTERVAL_S = 0.1
"""How often reached items, home changes and flight-core events are looked at [s]
(events come at once through the owner's fan-out, see :meth:`Bridge.take_events_from`;
this poll only serves a bridge that drains the flight core itself)."""
SETPOINT_REJECT_INTERVAL_S = 1.0
"""At most one STATUSTEXT per kind of refused setpoint per this time [s]."""
MAX_REQUEST_DATA_STREAM_HZ = 50.0
GARBAGE_QUIET_S = 1.0
"""A new garbage burst is logged after this long without garbage [s]."""
MAX_DATAGRAMS_PER_POLL = 64
"""Datagrams (or TCP/serial reads) taken from all links in one :meth:`Bridge.poll`; the
rest wait in the sockets for the next tick (the kernel drops what overflows them)."""
MAX_MESSAGES_PER_POLL = 64
"""Messages handled in one poll; the rest of a datagram waits in its parser."""
POLL_BUDGET_S = 0.001
"""Wall time one poll may spend on input before it leaves the rest for the next tick [s]
(checked after every message: one COMMAND_LONG costs ~0.1-0.4 ms of Python), so that no
flood can stop the flight loop."""

CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | M.MAV_PROTOCOL_CAPABILITY_FTP
)
"""What AUTOPILOT_VERSION claims: only what is implemented (mission, fence and rally
protocols, FTP; no terrain or signing bits)."""

ARDUCOPTER_VERSION = (4, 7, 0)
"""The ArduCopter release whose parameters, units and behaviour the vehicle follows
(reported in AUTOPILOT_VERSION.flight_sw_version): QGroundControl picks its parameter
name remapping (ArduCopterFirmwarePlugin.cc, remapV4_7) and metadata by it."""
ARDUCOPTER_VERSION_TYPE = M.FIRMWARE_VERSION_TYPE_DEV
"""4.7.0 as a development build ("4.7.0-dev"), as ArduPilot master reports itself.
QGroundControl compares only OFFICIAL versions with the latest stable release
(FirmwarePlugin::checkIfIsLatestStable), and this is no ArduPilot release."""


TLOG_MOTORS_HZ = 50.0
"""With a tlog, the motor outputs (SERVO_OUTPUT_RAW) are recorded into it at this rate of
simulated time [Hz], whatever the stream rate on the links (2 Hz by default): the tlog is
the vehicle's own record, and these entries are written to it only, never sent."""


def version_text() -> str:
    """The installed mavquad distribution's version ("0.1.0" from a bare checkout)."""
    try:
        from importlib.metadata import version

        return version("mavquad")
    except Exception:  # noqa: BLE001  (not installed: running from a checkout)
        return "0.1.0"


def gains_name(fc: Any) -> str:
    """The gain preset the active controller's gains equal ("tuned", "thesis"), or
    "custom" when any gain differs from every preset."""
    cls = type(fc.controller)
    params = fc.params
    for name, gains in cls.PRESETS.items():
        if all(math.isclose(params[k], v, rel_tol=1e-6, abs_tol=1e-9)
               for k, v in gains.items()):
            return name
    return "custom"


def banner_text(fc: Any, seed: int | None = None) -> str:
    """The start-up STATUSTEXT, like ArduPilot's version banner ("ArduCopter V4.5.7
    (…)"): "mavquad 0.1.0 pid tuned seed 0", ≤ 50 characters; the seed only when the
    caller knows it (the bridge sees no sensor models)."""
    text = f"mavquad {version_text()} {fc.controller.name} {gains_name(fc)}"
    if seed is not None:
        text += f" seed {seed}"
    return text[:50]


def _packed_version(major: int, minor: int, patch: int, kind: int) -> int:
    """major<<24 | minor<<16 | patch<<8 | FIRMWARE_VERSION_TYPE (MAVLink's packing)."""
    major, minor, patch = (max(0, min(n, 255)) for n in (major, minor, patch))
    return (major << 24) | (minor << 16) | (patch << 8) | kind


def flight_sw_version() -> int:
    """AUTOPILOT_VERSION.flight_sw_version: ArduCopter 4.7.0, FIRMWARE_VERSION_TYPE_DEV
    (:data:`ARDUCOPTER_VERSION`)."""
    return _packed_version(*ARDUCOPTER_VERSION, ARDUCOPTER_VERSION_TYPE)


def middleware_sw_version() -> int:
    """AUTOPILOT_VERSION.middleware_sw_version: the installed mavquad distribution's own
    version, type OFFICIAL (ArduPilot leaves this field 0; the start-up banner names the
    same version)."""
    nums = []
    for part in version_text().split(".")[:3]:
        digits = "".join(ch for ch in part if ch.isdigit())
        nums.append(int(digits) if digits else 0)
    while len(nums) < 3:
        nums.append(0)
    return _packed_version(nums[0], nums[1], nums[2], M.FIRMWARE_VERSION_TYPE_OFFICIAL)


@dataclass(slots=True)
class _PeerState:
    parser: Any
    schedule: StreamSchedule
    """This peer's streams: rates one peer sets are its own."""
    in_garbage: bool = False
    last_garbage_s: float = -math.inf
    garbage_bytes: int = 0


@dataclass(slots=True)
class _LinkState:
    link: Link
    mav: Any
    """The link's encoder (its own sequence numbers)."""
    peers: dict[Addr, _PeerState] = field(default_factory=dict)
    fds: list[int] = field(default_factory=list)


class _Poller:
    """One epoll (or selectors) object watching every link's fds."""

    def __init__(self) -> None:
        self._ep = select.epoll() if hasattr(select, "epoll") else None
        self._sel = None if self._ep is not None else selectors.DefaultSelector()
        self.owner: dict[int, _LinkState] = {}

    def register(self, fd: int, st: _LinkState) -> None:
        self.owner[fd] = st
        if self._ep is not None:
            self._ep.register(fd, select.EPOLLIN)
        else:
            self._sel.register(fd, selectors.EVENT_READ)  # type: ignore[union-attr]

    def unregister(self, fd: int) -> None:
        self.owner.pop(fd, None)
        try:
            if self._ep is not None:
                self._ep.unregister(fd)
            else:
                self._sel.unregister(fd)  # type: ignore[union-attr]
        except (OSError, KeyError, ValueError):
            pass

    def poll_function(self) -> Callable[[], list]:
        """A function returning the ready fds (or (fd, events) pairs), non-blocking:
        with epoll, the bound ``poll`` itself, the cheapest call there is."""
        if self._ep is not None:
            return functools.partial(self._ep.poll, 0)
        sel = self._sel

        def select_ready() -> list:
            if not self.owner:
                return []
            return [key.fd for key, _ in sel.select(0)]  # type: ignore[union-attr]
        return select_ready

    def close(self) -> None:
        if self._ep is not None:
            self._ep.close()
        elif self._sel is not None:
            self._sel.close()


class _RequesterStore:
    """The bridge's StoreWriter as the services see it: an answer sent when a write is
    done (a PARAM_SET's echo, a refusal) reaches the message's sender as it would have
    in the tick of the message (see :meth:`Bridge.send`), even if it is no peer yet."""

    def __init__(self, bridge: Bridge) -> None:
        self._bridge = bridge

    def submit(self, path: Path, data: Any, on_done: Callable[[Any], None] | None = None
               ) -> None:
        bridge = self._bridge
        requester = bridge._requester
        if on_done is not None and requester is not None:
            inner = on_done

            def on_done(error: Any) -> None:
                bridge._requester = requester
                try:
                    inner(error)
                finally:
                    bridge._requester = None
        bridge.store.submit(path, data, on_done)

    def pending(self, path: Path) -> bool:
        return self._bridge.store.pending(path)


class Bridge:
    """MAVLink for one FlightController over any number of links (module docstring)."""

    def __init__(
        self,
        fc: Any,
        clock: Callable[[], float],
        links: list[str | Link],
        *,
        sysid: int = 1,
        home: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        mission_file: Path | None = None,
        tlog: Path | None = None,
        log: Callable[[str], None] | None = None,
        boot_epoch_s: float | None = None,
        seed: int | None = None,
        signing: Signing | None = None,
        log_dir: Path | None = None,
        stream_phase: float = 0.0,
    ) -> None:
        if not 1 <= int(sysid) <= 255:
            raise ValueError(f"sysid {sysid} outside 1..255")
        self.fc = fc
        self.clock = clock
        self.sysid = int(sysid)
        self.compid = COMPID
        self.origin = frames.GeoOrigin(float(home[0]), float(home[1]), float(home[2]))
        self.log: Callable[[str], None] = log or (lambda _msg: None)
        self.wall_clock: Callable[[], float] = time.monotonic
        """Wall-clock seconds, for what ground stations do in wall time (the GCS
        failsafe's heartbeat stamps); the owner may inject its own."""
        self.reboot_handler: Callable[[], None] | None = None
        """What PREFLIGHT_REBOOT_SHUTDOWN runs (set by the owner; None: refused)."""
        epoch = time.time() if boot_epoch_s is None else float(boot_epoch_s)
        self.boot_epoch_us = int(epoch * 1e6)
        now = clock()
        self._t0 = now
        self.stream_phase = float(stream_phase) % 1.0
        """The fraction of each stream's interval by which this vehicle's streams are
        shifted from its start [0, 1): a swarm gives its vehicles evenly spread phases, so
        that their telemetry is not all built and sent on the same ticks."""
        self.signing = signing if signing is not None else Signing(log=self.log)
        self.refused_setup_signing = 0
        self._backlog: list[tuple[_LinkState, Addr, _PeerState]] = []
        self._budget = [MAX_DATAGRAMS_PER_POLL, MAX_MESSAGES_PER_POLL, 0.0]
        self.input_deferred = 0
        """Polls that left input for the next tick (the per-tick budget was spent)."""
        self._poller = _Poller()
        self._poll_fds = self._poller.poll_function()
        self._states: list[_LinkState] = []
        self._by_link: dict[int, _LinkState] = {}
        self._unwatched: list[_LinkState] = []
        try:
            for url in links:  # a URL, or a Link made elsewhere (a router's view)
                self._add_link(url if isinstance(url, Link) else open_link(url), now)
        except BaseException:
            self.close()
            raise
        self.ctx = TelemetryContext(fc, self.origin, self.boot_epoch_us, now)
        self.tlog = TlogWriter(Path(tlog), self.boot_epoch_us) if tlog is not None else None
        self.store = StoreWriter()
        """Writes the stored files off the flight loop (mavquad.flightcore.storage); answers
        that wait for a write are sent from the top of :meth:`poll`."""
        self.store_wait = False
        """Lockstep: :meth:`poll` first waits for the writes under way, so an answer
        always comes in the tick after its request (the Simulation sets this)."""
        store = _RequesterStore(self)
        self.params = ParamService(fc.params, self.send, self.statustext, self.log, store)
        try:
            self.missions = MissionService(fc, self.origin, self.send, self.statustext,
                                           self.log, mission_file, store)
        except BaseException:  # a mission file that stops the start: free the links
            self.close()
            raise
        self.ctx.mission_count = len(self.missions.items)
        self.setpoints = Setpoints(fc, self.origin)
        self.commands = CommandHandler(self)
        self.ftp = FtpServer(fc.params, self.send, self.log, log_dir=log_dir,
                             banner=self.send_banner, wall_clock=lambda: self.wall_clock())
        """MAVFTP (mavlink_bridge/ftp.py); ``ftp.log_dir`` is the log directory served as
        /APM/LOGS (None: none)."""
        self.logs = LogService(self.send, self.statustext,
                               lambda: bool(getattr(fc, "armed", False)),
                               lambda: self.wall_clock(), self.log)
        """The log protocol (mavlink_bridge/logs.py); its logs come from
        :meth:`attach_onboard_log`."""
        self._reject_last: dict[str, float] = {}
        self._reject_suppressed: dict[str, int] = {}
        self._handler_errors: dict[str, int] = {}
        self._home_sent: tuple[float, float, float] | None = None
        self._next_events_s = now + self.stream_phase * EVENTS_INTERVAL_S
        self._next_due = now
        self._publish_events: Callable[[], int] = self._drain_own_events
        self._requester: Source | None = None
        """The sender of the message being handled (it hears what is broadcast)."""
        self.rx_messages = 0
        self.unknown_messages = 0
        self.garbage_bursts = 0
        self._handlers: dict[int, Callable[[Any, Source], None]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: _ignore,
            M.MAVLINK_MSG_ID_MISSION_ACK: _ignore,
            M.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            M.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            M.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            M.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            M.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
            M.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._on_mission_item,
            M.MAVLINK_MSG_ID_MISSION_ITEM: self._on_mission_item,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_mission_request,
            M.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_mission_request,
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self._on_mission_set_current,
            M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: self._on_request_data_stream,
            M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._on_setpoint,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_setpoint,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: self._on_setpoint,
            M.MAVLINK_MSG_ID_MANUAL_CONTROL: self._on_manual_control,
            M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE: self._on_setpoint,
            M.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._on_ftp,
            M.MAVLINK_MSG_ID_SETUP_SIGNING: self._on_setup_signing,
            M.MAVLINK_MSG_ID_LOG_REQUEST_LIST: self._on_log,
            M.MAVLINK_MSG_ID_LOG_REQUEST_DATA: self._on_log,
            M.MAVLINK_MSG_ID_LOG_REQUEST_END: self._on_log,
            M.MAVLINK_MSG_ID_LOG_ERASE: self._on_log,
        }
        self._setpoint_calls: dict[int, Callable[[Any], str]] = {
            M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self.setpoints.set_attitude_target,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                self.setpoints.set_position_target_local_ned,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
                self.setpoints.set_position_target_global_int,
            M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE: self.setpoints.rc_channels_override,
        }
        for st in self._states:
            self.log(f"mavlink: {st.link.kind} link {st.link.url}"
                     + (f" (local port {st.link.local_port})"
                        if hasattr(st.link, "local_port") else ""))
            warning = all_interfaces_warning(st.link.url, getattr(st.link, "bind_host", "-"))
            if warning:
                self.log(warning)
        self._first_heartbeat(now)
        self.seed = seed
        self.banner = banner_text(fc, seed)
        self.statustext(M.MAV_SEVERITY_INFO, self.banner)
        self._tlog_mav = M.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self._next_motors_s = now if self.tlog is not None else math.inf

    def _first_heartbeat(self, now: float) -> None:
        """Say HEARTBEAT at once, before the first tick (ground stations see the vehicle
        as early as possible); the 1 Hz stream goes on from there."""
        hb = M.MAVLINK_MSG_ID_HEARTBEAT
        tel = self.fc.telemetry()
        self.ctx.now_s = now
        msg = STREAM_BY_ID[hb].build(self.ctx, tel)
        logged = False
        for st in self._states:
            if not st.link.peers:
                continue
            buf = self._pack(st, msg)
            for addr in list(st.link.peers):
                sched = self._peer(st, addr).schedule
                if hb in sched.next_s:
                    st.link.write(buf, addr)
                    sched.next_s[hb] = now + sched.interval_s[hb]
                    sched.next_due = min(sched.next_s.values())
            if self.tlog is not None and not logged:  # once, not once per link
                self.tlog.write(now, buf)
                logged = True

    # ================================================================== links
    def _add_link(self, link: Link, now: float) -> None:
        mav = M.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self.signing.attach(mav)
        mav.signing.link_id = 0
        st = _LinkState(link, mav)
        for addr in link.peers:
            self._peer(st, addr, now)
        self._states.append(st)
        self._by_link[id(link)] = st
        self._watch(st)

    def _watch(self, st: _LinkState) -> None:
        for fd in st.fds:
            self._poller.unregister(fd)
        st.fds = list(st.link.fds())
        for fd in st.fds:
            self._poller.register(fd, st)
        watched = bool(st.fds) or st.link.closed
        if not watched and st not in self._unwatched:
            self._unwatched.append(st)
        elif watched and st in self._unwatched:
            self._unwatched.remove(st)
        st.link.changed = False

    def _peer(self, st: _LinkState, addr: Addr, now: float | None = None) -> _PeerState:
        """The bridge's state for one address of a link (created on first use)."""
        peer = st.peers.get(addr)
        if peer is None:
            parser = self.signing.new_parser(self.sysid, self.compid)
            t = self.clock() if now is None else now
            sched = StreamSchedule(t)
            # in phase with the vehicle's start: a message goes out (and into the tlog)
            # at the same moments for every peer, not once per peer
            for mid, interval in sched.interval_s.items():
                t0 = self._t0 + self.stream_phase * interval
                sched.next_s[mid] = t0 + math.ceil((t - t0) / interval - 1e-9) * interval
            sched.next_due = min(sched.next_s.values(), default=math.inf)
            peer = _PeerState(parser, sched)
            st.peers[addr] = peer
            if len(st.peers) > 64:  # forget parsers of long-gone peers
                for old in list(st.peers)[:16]:
                    if old not in st.link.peers and old != addr:
                        del st.peers[old]
        return peer

    @property
    def links(self) -> list[Link]:
        return [st.link for st in self._states]

    # ================================================================== input
    def input_pending(self) -> bool:
        """Whether :meth:`poll` would have anything to do now (bytes on a link, a link it
        must read without a descriptor to watch, deferred input, a stored write's
        answer): one epoll call when not."""
        return bool(self.store.outstanding or self._unwatched or self._backlog
                    or self._poll_fds())

    def poll(self) -> int:
        """Handle all pending input on every link; returns the number of messages
        handled. Never blocks (but in lockstep waits for the store's writes under way);
        costs one epoll call when there is nothing to read."""
        store = self.store
        if store.outstanding:  # answers for writes that finished (see mavquad.flightcore.storage)
            if self.store_wait:
                store.wait()
            if store.run_callbacks():
                self._next_due = -math.inf
        ready = self._poll_fds()
        if not ready and not self._unwatched and not self._backlog:
            return 0
        self._budget = [MAX_DATAGRAMS_PER_POLL, MAX_MESSAGES_PER_POLL,
                        time.perf_counter() + POLL_BUDGET_S]
        n = 0
        if self._backlog:
            backlog, self._backlog = self._backlog, []
            for st, addr, peer in backlog:
                n += self._take(st, addr, peer)
        seen: set[int] = set()
        owner = self._poller.owner
        for ev in ready:
            fd = ev[0] if isinstance(ev, tuple) else ev
            st = owner.get(fd)
            if st is None or id(st) in seen:
                continue
            seen.add(id(st))
            n += self._read(st)
        for st in self._unwatched:
            n += self._read(st)
        if self._backlog or self._budget[0] <= 0:
            self.input_deferred += 1
        if n:
            self._next_due = -math.inf  # answers may be queued: look at once
        return n

    def _read(self, st: _LinkState) -> int:
        link = st.link
        budget = self._budget
        if budget[0] <= 0 or budget[1] <= 0:
            return 0
        n = 0
        while budget[0] > 0 and budget[1] > 0 and time.perf_counter() < budget[2]:
            try:
                chunks = link.recv(min(8, budget[0]))
            except Exception as exc:  # noqa: BLE001  (a transport bug must not stop the loop)
                self._note_error(f"recv {link.url}", exc)
                chunks = []
            budget[0] -= len(chunks)
            for data, addr in chunks:
                peer = self._peer(st, addr)
                if budget[1] <= 0:  # spent: this datagram waits in its parser
                    peer.parser.buf.extend(data)
                    if (st, addr, peer) not in self._backlog:
                        self._backlog.append((st, addr, peer))
                    continue
                n += self._take(st, addr, peer, data)
            if len(chunks) < 8:
                break
        if link.changed:
            if link.closed:
                self.log(f"mavlink: link {link.url} closed: {link.last_error}")
            self._watch(st)
        return n

    def _feed(self, st: _LinkState, data: bytes, addr: Addr) -> int:
        peer = self._peer(st, addr)
        return self._take(st, addr, peer, data)

    def _take(self, st: _LinkState, addr: Addr, peer: _PeerState, data: bytes = b"") -> int:
        """Parse and handle what ``data`` (added to the peer's parser) holds, within the
        poll's budget; what is left waits in the parser for the next poll."""
        parser = peer.parser
        budget = self._budget
        n = 0
        accepted = signed = False
        first = True
        while True:
            if budget[1] <= 0 or (not first and time.perf_counter() > budget[2]):
                budget[1] = 0
                if first and data:  # keep the datagram's bytes for the next poll
                    parser.buf.extend(data)
                    parser.total_bytes_received += len(data)
                self._backlog.append((st, addr, peer))
                break
            try:
                msg = parser.parse_char(data if first else b"")
            except Exception as exc:  # noqa: BLE001  (MAVError and friends on bad input)
                self._garbage(st, peer, addr, len(data), f"parser: {exc}")
                parser.buf = bytearray()
                parser.buf_index = 0
                break
            first = False
            if msg is None:
                break
            budget[1] -= 1
            mid = msg.get_msgId()
            if mid == M.MAVLINK_MSG_ID_BAD_DATA:
                reason = str(getattr(msg, "reason", ""))
                if reason.startswith("unknown MAVLink message ID"):
                    self.unknown_messages += 1
                    continue
                if reason == "Invalid signature":
                    kind = parser.refusal or "unsigned"
                    parser.refusal = None
                    self.signing.note_refused(kind, f"{st.link.url} from {addr}",
                                              self.statustext)
                    continue
                self._garbage(st, peer, addr, len(msg.get_msgbuf()), reason)
                continue
            peer.in_garbage = False
            n += 1
            self.rx_messages += 1
            if not accepted:
                accepted = True
                if st.link.heard(addr):
                    self._hello(st, addr)
            if msg._signed and not signed:
                signed = True
                if addr not in st.link.peers:
                    st.link.confirm(addr)
            if self.tlog is not None:
                self.tlog.write(self.clock(), msg.get_msgbuf())
            self._dispatch(st, addr, msg)
        return n

    def _hello(self, st: _LinkState, addr: Addr) -> None:
        """A new address: HEARTBEAT to it at once (a quick answer for the client, and the
        packet whose bounce shows a forged or closed source port)."""
        now = self.clock()
        self.ctx.now_s = now
        msg = STREAM_BY_ID[M.MAVLINK_MSG_ID_HEARTBEAT].build(self.ctx, self.fc.telemetry())
        st.link.write(self._pack(st, msg), addr)

    def _garbage(self, st: _LinkState, peer: _PeerState, addr: Addr, nbytes: int,
                 reason: str) -> None:
        now = self.clock()
        peer.garbage_bytes += nbytes
        if not peer.in_garbage or now - peer.last_garbage_s > GARBAGE_QUIET_S:
            self.garbage_bursts += 1
            self.ctx.errors_comm = self.garbage_bursts
            self.log(f"mavlink: garbage on {st.link.url} from {addr}: {reason} "
                     f"({peer.garbage_bytes} bad bytes so far)")
        peer.in_garbage = True
        peer.last_garbage_s = now

    def _dispatch(self, st: _LinkState, addr: Addr, msg: Any) -> None:
        handler = self._handlers.get(msg.get_msgId())
        if handler is None:
            self.unknown_messages += 1
            return
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if sysid == self.sysid and compid == self.compid:
            return  # our own packet looped back
        src = Source(st.link, addr, sysid, compid)
        self._requester = src
        try:
            handler(msg, src)
        except Exception as exc:  # noqa: BLE001  (bad input must never stop the vehicle)
            self._note_error(f"handling {msg.get_type()}", exc)
        finally:
            self._requester = None

    def _note_error(self, what: str, exc: BaseException) -> None:
        n = self._handler_errors.get(what, 0) + 1
        self._handler_errors[what] = n
        if n <= 3 or n % 1000 == 0:
            self.log(f"mavlink: error {what} (#{n}): {exc!r}")

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, self.compid)

    # ================================================================== output
    def _pack(self, st: _LinkState, msg: Any) -> bytes:
        mav = st.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return buf

    def send(self, dest: Source | None, msg: Any) -> None:
        """Send ``msg`` to one requester, or to every peer of every link (None)."""
        tl = self.tlog
        if dest is not None:
            st = self._by_link.get(id(dest.link))
            if st is None:
                return
            buf = self._pack(st, msg)
            dest.link.write(buf, dest.addr)
            if tl is not None:
                tl.write(self.clock(), buf)
            return
        for i, st in enumerate(self._states):
            buf = self._pack(st, msg)
            st.link.broadcast(buf)
            if tl is not None and i == 0:  # the tlog records each message once
                tl.write(self.clock(), buf)
        req = self._requester
        if req is not None and req.addr not in req.link.peers:
            # what a message makes every peer hear (a PARAM_SET's echo, a refusal's
            # STATUSTEXT) its sender hears too, while it is not a peer yet (links.py)
            st = self._by_link.get(id(req.link))
            if st is not None:
                req.link.write(self._pack(st, msg), req.addr)

    def statustext(self, severity: int, text: str, dest: Source | None = None) -> None:
        """STATUSTEXT (≤ 50 bytes of UTF-8, cut at a character boundary)."""
        raw = text.encode("utf-8")
        if len(raw) > 50:
            raw = raw[:50]
            while raw and (raw[-1] & 0xC0) == 0x80:
                raw = raw[:-1]
            if raw and raw[-1] >= 0xC0:
                raw = raw[:-1]
        self.send(dest, M.MAVLink_statustext_message(int(severity), raw, 0, 0))

    def on_event(self, t_s: float, ev: Any) -> None:
        """One flight event (a :class:`~mavquad.flightcore.types.StatusEvent`) to every peer as
        STATUSTEXT: the bridge's subscription to its owner's event fan-out."""
        self.statustext(ev.severity, ev.text)

    def take_events_from(self, publish: Callable[[], int]) -> None:
        """Let the owner drain the flight core: ``publish()`` delivers the pending
        events to all its subscribers (this bridge's :meth:`on_event` among them) and
        returns how many. Without an owner the bridge drains the flight core itself."""
        self._publish_events = publish

    def flush_events(self) -> int:
        """Get the flight core's pending events out now (as STATUSTEXT, and to the
        owner's other subscribers); returns how many."""
        return self._publish_events()

    def _drain_own_events(self) -> int:
        events = self.fc.drain_events()
        now = self.clock()
        for ev in events:
            self.on_event(now, ev)
        return len(events)

    def send_due(self) -> None:
        """Send whatever is due at ``clock()``: streams, queued parameters, events,
        mission retries. A cheap comparison when nothing is due."""
        now = self.clock()
        if now < self._next_due:
            return
        self._service(now)

    def _service(self, now: float) -> None:
        ctx = self.ctx
        tel = None
        built: dict[int, Any] = {}
        logged: set[int] = set()
        eps = 1e-9
        if self.fc.mission_reached_pending():
            # an item reached goes out before any MISSION_CURRENT of this tick: clients
            # (MAVSDK) read "finished" from the last MISSION_ITEM_REACHED
            for seq in self.fc.drain_mission_reached():
                self.send(None, self.missions.reached_message(seq))
            self.send(None, self.missions.mission_current_message())
        next_stream = math.inf
        for st in self._states:
            link = st.link
            packed: dict[int, bytes] = {}
            for addr in tuple(link.peers):  # a write may find a bounce and drop a peer
                sched = st.peers[addr].schedule if addr in st.peers else \
                    self._peer(st, addr, now).schedule
                if sched.next_due > now + eps:
                    next_stream = min(next_stream, sched.next_due)
                    continue
                for mid in sched.pop_due(now):
                    buf = packed.get(mid)
                    if buf is None:
                        if mid in built:
                            msg = built[mid]
                        else:
                            if tel is None:
                                tel = self.fc.telemetry()
                                ctx.now_s = now
                            msg = STREAM_BY_ID[mid].build(ctx, tel)
                            built[mid] = msg
                        if msg is None:
                            continue
                        buf = packed[mid] = self._pack(st, msg)
                        if self.tlog is not None and mid not in logged:  # once per message
                            self.tlog.write(now, buf)
                            logged.add(mid)
                    link.write(buf, addr)
                next_stream = min(next_stream, sched.next_due)
        if now + eps >= self._next_events_s:
            self._next_events_s += EVENTS_INTERVAL_S
            if self._next_events_s <= now:
                self._next_events_s = now + EVENTS_INTERVAL_S
            self._events(now, tel)
            self.signing.tick()
            for st in self._states:
                st.link.maintain()
        if self.params.busy:
            self.params.pump()
        if self.ftp.busy:
            self.ftp.pump()
        if self.logs.busy:
            self.logs.pump()
        if now + eps >= self.missions.next_service_s:
            self.missions.service(now)
        if now + eps >= self._next_motors_s:
            self._record_motors(now, tel)
        nxt = min(self._next_events_s, self.missions.next_service_s, self._next_motors_s,
                  next_stream)
        if self.params.busy or self.ftp.busy or self.logs.busy:
            nxt = now
        self._next_due = nxt

    def _record_motors(self, now: float, tel: Any) -> None:
        """SERVO_OUTPUT_RAW into the tlog only, at TLOG_MOTORS_HZ (packed with a packer
        of its own, so the links' sequence numbers have no gaps)."""
        self._next_motors_s += 1.0 / TLOG_MOTORS_HZ
        if self._next_motors_s <= now:
            self._next_motors_s = now + 1.0 / TLOG_MOTORS_HZ
        if tel is None:
            tel = self.fc.telemetry()
            self.ctx.now_s = now
        mav = self._tlog_mav
        buf = build_servo_output_raw(self.ctx, tel).pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self.tlog.write(now, buf)

    def _events(self, now: float, tel: Any) -> None:
        self.flush_events()
        reached = self.fc.drain_mission_reached()
        for seq in reached:
            self.send(None, self.missions.reached_message(seq))
        if reached:
            self.send(None, self.missions.mission_current_message())
        self.ctx.mission_count = len(self.missions.items)
        if tel is None:
            tel = self.fc.telemetry()
            self.ctx.now_s = now
        home = tuple(tel.home_nwu_m)
        if home != self._home_sent:
            self._home_sent = home  # type: ignore[assignment]
            self.send(None, build_home_position(self.ctx, tel))

    # ================================================================== streams
    def _schedules(self, who: Link | Source) -> list[StreamSchedule]:
        """The stream schedules a rate request changes: the requesting peer's (a
        Source), or those of every peer of a link."""
        if isinstance(who, Source):
            st = self._by_link.get(id(who.link))
            return [] if st is None else [self._peer(st, who.addr).schedule]
        st = self._by_link.get(id(who))
        return [] if st is None else [self._peer(st, a).schedule for a in who.peers]

    def set_stream_rate(self, who: Link | Source, msg_id: int, hz: float | None) -> None:
        """Stream ``msg_id`` at ``hz`` (0 off, None default) to the peer that asked (a
        :class:`Source`: rates are per peer), or to every peer of a link."""
        now = self.clock()
        for sched in self._schedules(who):
            sched.set_rate(msg_id, hz, now)
        self._next_due = -math.inf

    def stream_rate(self, who: Link | Source, msg_id: int) -> float:
        """The rate of ``msg_id`` for a peer (or the first peer of a link) [Hz]."""
        scheds = self._schedules(who)
        return scheds[0].rate_hz(msg_id) if scheds else 0.0

    def autopilot_version(self) -> Any:
        uid = (0x6D61767175 << 16) | (self.sysid << 8) | self.compid
        zeros8 = (0,) * 8
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, flight_sw_version(), middleware_sw_version(), 0, 0, zeros8, zeros8,
            zeros8, 0, 0, uid,
            (0,) * 18)

    def can_send_message(self, msg_id: int) -> bool:
        """REQUEST_MESSAGE can be served for ``msg_id``."""
        return msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION or msg_id in STREAM_BY_ID

    def send_message_now(self, dest: Source, msg_id: int) -> bool:
        """REQUEST_MESSAGE: send ``msg_id`` to ``dest`` now; False if not available."""
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.send(dest, self.autopilot_version())
            return True
        d = STREAM_BY_ID.get(msg_id)
        if d is None:
            return False
        tel = self.fc.telemetry()
        now = self.clock()
        self.ctx.now_s = now
        self.ctx.mission_count = len(self.missions.items)
        msg = d.build(self.ctx, tel)
        if msg is None:
            return False
        self.send(dest, msg)
        return True

    # ================================================================== handlers
    def _on_command_long(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.commands.on_command_long(m, src)

    def _on_command_int(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.commands.on_command_int(m, src)

    def _on_set_mode(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system):
            self.commands.on_set_mode(m, src)

    def _on_param_request_list(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            # ArduPilot sends its banner to whoever downloads the parameters: a client's
            # log then names the controller and gains (the banner of the moment)
            self.statustext(M.MAV_SEVERITY_INFO, banner_text(self.fc, self.seed), src)
            self.params.on_request_list(src)

    def _on_param_request_read(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.params.on_request_read(m, src)

    def _on_param_set(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.params.on_set(m, src)

    def _on_mission_count(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.missions.on_count(m, src, self.clock())
            self.ctx.mission_count = len(self.missions.items)

    def _on_mission_item(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.missions.on_item(m, src, self.clock())
            self.ctx.mission_count = len(self.missions.items)

    def _on_mission_request_list(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.missions.on_request_list(m, src)

    def _on_mission_request(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            as_int = m.get_msgId() == M.MAVLINK_MSG_ID_MISSION_REQUEST_INT
            self.missions.on_request(m, src, as_int)

    def _on_mission_clear_all(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.missions.on_clear_all(m, src)
            self.ctx.mission_count = len(self.missions.items)

    def _on_mission_set_current(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.missions.on_set_current(m, src)

    def _on_request_data_stream(self, m: Any, src: Source) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        ids = STREAM_GROUPS.get(int(m.req_stream_id))
        if ids is None:
            return
        if int(m.start_stop) == 0:
            hz = 0.0
        else:
            hz = float(m.req_message_rate)
            if hz <= 0.0:
                return
            hz = min(hz, MAX_REQUEST_DATA_STREAM_HZ)
        for mid in ids:
            self.set_stream_rate(src, mid, hz)

    def _on_setpoint(self, m: Any, src: Source) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        if m.get_msgId() == M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE:
            self.fc.note_gcs_seen(src.sysid, self.clock(), self.wall_clock())
        reason = self._setpoint_calls[m.get_msgId()](m)
        if reason:
            self._reject_setpoint(m.get_type(), reason)

    def _on_heartbeat(self, m: Any, src: Source) -> None:
        """A ground station's heartbeat: reported to the flight core with both clocks
        (its GCS failsafe decides what counts; flightcore/failsafe.py)."""
        self.fc.note_gcs_seen(src.sysid, self.clock(), self.wall_clock())

    def _on_manual_control(self, m: Any, src: Source) -> None:
        if not self._for_us(m.target):
            return
        self.fc.note_gcs_seen(src.sysid, self.clock(), self.wall_clock())
        reason = self.setpoints.manual_control(m)
        if reason:
            self._reject_setpoint("MANUAL_CONTROL", reason)

    def _reject_setpoint(self, kind: str, reason: str) -> None:
        now = self.clock()
        last = self._reject_last.get(kind, -math.inf)
        if now - last < SETPOINT_REJECT_INTERVAL_S:
            self._reject_suppressed[kind] = self._reject_suppressed.get(kind, 0) + 1
            return
        self._reject_last[kind] = now
        more = self._reject_suppressed.pop(kind, 0)
        self.log(f"mavlink: {kind} refused: {reason}"
                 + (f" (and {more} more since the last report)" if more else ""))
        self.statustext(4, reason if reason.startswith(kind) else f"{kind}: {reason}")

    def _on_timesync(self, m: Any, src: Source) -> None:
        if int(m.tc1) != 0:
            return  # an answer to somebody's request, not a request
        now_ns = int(self.clock() * 1e9)
        self.send(src, M.MAVLink_timesync_message(now_ns, int(m.ts1)))

    def _on_ftp(self, m: Any, src: Source) -> None:
        if self._for_us(m.target_system, m.target_component):
            self.ftp.handle(m, src)

    def send_banner(self, dest: Source) -> None:
        """The version banner to ``dest`` (ArduPilot sends it to whoever downloads the
        parameters, by PARAM_REQUEST_LIST or @PARAM/param.pck, and on
        MAV_CMD_DO_SEND_BANNER)."""
        self.statustext(M.MAV_SEVERITY_INFO, banner_text(self.fc, self.seed), dest)

    def attach_onboard_log(self, onboard: Any) -> None:
        """Serve ``onboard``'s logs (a :class:`mavquad.onboard_log.OnboardLog`) with the log
        protocol, and its directory as MAVFTP's /APM/LOGS."""
        self.logs.onboard = onboard
        self.ftp.log_dir = onboard.directory.path

    def _on_log(self, m: Any, src: Source) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        self.logs.handle(m, src)
        if self.logs.busy:
            self._next_due = -math.inf

    def _on_setup_signing(self, m: Any, src: Source) -> None:
        """SETUP_SIGNING: allowed while disarmed, and then only from a packet signed with
        the key in force or, while no key is set, from this machine (a loopback address
        or a serial port: the nearest thing to ArduPilot's USB); refused silently
        otherwise, with a line in the log. MAVLink defines no answer to SETUP_SIGNING;
        one whose timestamp the signature cannot carry (over 48 bits) or that lies more
        than ``signing.FUTURE_MARGIN_S`` ahead of the clock is refused with a STATUSTEXT
        to the sender and a log line, and the old state stays."""
        if not self._for_us(m.target_system, m.target_component):
            return
        local = src.addr is None or is_loopback(src.addr)
        why = ""
        if getattr(self.fc, "armed", False):
            why = "armed"
        elif self.signing.active and not getattr(m, "_signed", False):
            why = "not signed"
        elif not self.signing.active and not local:
            why = f"from {src.addr}, not from this machine"
        if why:
            self.refused_setup_signing += 1
            self.log(f"mavlink: SETUP_SIGNING refused ({why})")
            return
        key = bytes(bytearray(m.secret_key))
        try:
            self.signing.setup(key, int(m.initial_timestamp))
        except ValueError as exc:
            self.refused_setup_signing += 1
            self.log(f"mavlink: SETUP_SIGNING refused ({exc})")
            self.statustext(M.MAV_SEVERITY_ERROR, "Signing setup refused: bad timestamp", src)
            return
        except OSError as exc:
            self.log(f"mavlink: SETUP_SIGNING: cannot store the key: {exc}")
            self.statustext(M.MAV_SEVERITY_ERROR, "Failed to save signing key")
            return
        state = "on" if self.signing.active else "off"
        self.log(f"mavlink: signing {state} (SETUP_SIGNING from {src.sysid}/{src.compid})")

    def mavlink_summary(self) -> dict[str, Any]:
        """For the run's summary: refused packets, what the per-tick input budget held
        back, writes to unconfirmed peers held back by their byte budget."""
        return {
            **self.signing.summary(),
            "refused_setup_signing": self.refused_setup_signing,
            "input_deferred_ticks": self.input_deferred,
            "tx_limited": sum(st.link.tx_limited for st in self._states),
            "peers": sum(len(st.link.peers) for st in self._states),
            **self.ftp.summary(),
        }

    # ================================================================== teardown
    def close(self) -> None:
        """Finish the stored files' writes; close every link and the tlog; store the
        signing timestamp."""
        store = getattr(self, "store", None)
        if store is not None:
            store.close()
        ftp = getattr(self, "ftp", None)
        if ftp is not None:
            ftp.close()
        signing = getattr(self, "signing", None)
        if signing is not None:
            signing.close()
        for st in getattr(self, "_states", []):
            try:
                st.link.close()
            except Exception:  # noqa: BLE001
                pass
        poller = getattr(self, "_poller", None)
        if poller is not None:
            poller.close()
        tl = getattr(self, "tlog", None)
        if tl is not None:
            tl.close()


def _ignore(msg: Any, src: Source) -> None:
    """Messages that need no answer."""
