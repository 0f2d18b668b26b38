"""The mission protocol (upload, download, clear, set current, reached) and the mission file.

ArduPilot's convention, which QGroundControl, MAVProxy and MAVSDK (mission_raw) expect
of an ArduPilot autopilot: **item 0 is the home position**. An upload of N items carries
home (ignored, as ArduPilot ignores it) at seq 0 and the N − 1 real items at 1..N − 1;
a download always reports count = items + 1 with the present home at seq 0 (frame
GLOBAL, altitude above mean sea level). So flight-core item k is MAVLink item k + 1, in
MISSION_CURRENT, MISSION_ITEM_REACHED, MISSION_SET_CURRENT, DO_JUMP targets and
MAV_CMD_MISSION_START. Uploading only the home item (MAVSDK's way of clearing an
ArduPilot mission), a count of 0 or MISSION_CLEAR_ALL empties the mission.

Items flown (others are refused with MAV_MISSION_UNSUPPORTED): NAV_WAYPOINT (param1 hold
[s], param2 acceptance radius [m], param4 yaw [deg, clockwise; NaN keeps yaw]),
NAV_LOITER_TIME (param1 [s]), NAV_TAKEOFF (z = altitude; lat/lon ignored: straight up),
NAV_LAND (lat/lon 0 or NaN: where it is), NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED (param1
speed type 0/1 = horizontal; 2/3 = climb/descent are kept but not flown; param2 [m/s],
−1 = no change), DO_JUMP (param1 MAVLink seq, param2 repeats, −1 = forever). Frames:
GLOBAL / GLOBAL_INT (altitude AMSL), GLOBAL_RELATIVE_ALT(_INT) (above home),
GLOBAL_TERRAIN_ALT(_INT) (no terrain model: treated as above home), LOCAL_NED (metres from
the local origin), MISSION (for items without a position). NaN in a parameter means its
default; ±inf, positions outside the globe and the flight core's own objections refuse the
upload with the matching MAV_MISSION_INVALID_PARAMx / MAV_MISSION_INVALID.

Upload timing (simulated clock, like ArduPilot): the next item is asked for again after
1 s of silence and the upload is cancelled (MAV_MISSION_OPERATION_CANCELLED) after 8 s.

Both generations of the protocol, as ArduCopter 4.7 (libraries/GCS_MAVLink/
MissionItemProtocol.cpp, GCS_Common.cpp handle_mission_item): items are asked for with
MISSION_REQUEST (ArduPilot's queued_request_send, for missions, fences and rally points
alike), which every client answers: DroneKit and other pymavlink-era scripts with
MISSION_ITEM, MAVSDK (which treats an ArduPilot's MISSION_REQUEST as _INT),
QGroundControl and MAVProxy with MISSION_ITEM_INT; either answer is taken. Downloads
answer MISSION_REQUEST_INT with MISSION_ITEM_INT and MISSION_REQUEST with MISSION_ITEM.
The first MISSION_ITEM of an upload and the first MISSION_REQUEST of a download since
boot are told in a STATUSTEXT (WARNING) with ArduPilot's words ("got MISSION_ITEM; GCS
should send MISSION_ITEM_INT", "got MISSION_REQUEST; use MISSION_REQUEST_INT!").
MISSION_ITEM / MISSION_ITEM_INT with current = 2 or 3 are guided requests, not upload
items (:mod:`mavquad.mavlink_bridge.guided_item`).

FENCE and RALLY (MAV_MISSION_TYPE_FENCE / _RALLY, no home item at seq 0): the same
upload, download and clear, with the items and refusals of
:mod:`mavquad.mavlink_bridge.fence_rally`; a refused upload keeps the old list. One upload at a
time per type, as ArduPilot (one MissionItemProtocol per type): another client's
MISSION_COUNT of that type is DENIED meanwhile. A client that sends its MISSION_COUNT
again restarts its upload but not the time-out, which runs from its last item (or its
first count): a peer that never sends an item loses the lock after 8 s however often it
asks again. MISSION_CLEAR_ALL (or an empty upload) while AUTO flies the mission is
refused with MAV_MISSION_ERROR, as ArduPilot's AP_Mission::clear; the vehicle flies on.

The mission file (JSON) keeps the items as uploaded, written crash-safely
(:mod:`mavquad.flightcore.storage`: the old or the new file survives a kill) by the bridge's
:class:`~mavquad.flightcore.storage.StoreWriter`, off the flight loop, and loaded at start. An
upload (or a clear) takes effect and is ACKed MAV_MISSION_ACCEPTED only once the file
holding it is durable; one that cannot be stored is answered MAV_MISSION_ERROR with a
STATUSTEXT, and the old mission stays in force. A mission file that cannot be read, is not
a mission or holds items the vehicle refuses stops the start (:class:`MissionFileError`,
one line naming the file); it is never written over.
The fence and rally files lie beside it (:func:`mavquad.mavlink_bridge.fence_rally.store_path`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavquad.flightcore.failsafe import envelope_violation
from mavquad.flightcore.mission import MissionCmd, MissionItem, envelope_field, validate_mission
from mavquad.flightcore.storage import StoredFileError, read_stored, write_atomic
from mavquad.mavlink_bridge import fence_rally, frames
from mavquad.mavlink_bridge.links import Source

M = mavlink

MAX_ITEMS = 1000
"""Largest mission accepted (MAVLink items including home)."""
REQUEST_RETRY_S = 1.0
UPLOAD_TIMEOUT_S = 8.0
FILE_VERSION = 1

GLOBAL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT,
                           M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                           M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
AMSL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT})
LOCAL_FRAMES = frozenset({M.MAV_FRAME_LOCAL_NED})
POSITION_FRAMES = GLOBAL_FRAMES | LOCAL_FRAMES
SUPPORTED = frozenset(int(c) for c in MissionCmd)

Send = Callable[[Source | None, Any], None]
"""send(dest, message): to one requester, or to every link when dest is None."""


@dataclass(frozen=True, slots=True)
class RawItem:
    """A mission item as a client uploaded it (x, y in degrees for global frames, metres
    for local ones, as given for MISSION frame items; z in the frame's unit)."""

    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    autocontinue: int = 1

    @classmethod
    def from_message(cls, m: Any) -> RawItem:
        """From MISSION_ITEM_INT or MISSION_ITEM."""
        frame = int(m.frame)
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM_INT":
            if frame in GLOBAL_FRAMES:
                x, y = int(x) * 1e-7, int(y) * 1e-7
            elif frame in LOCAL_FRAMES:
                x, y = int(x) * 1e-4, int(y) * 1e-4
        return cls(frame, int(m.command), float(m.param1), float(m.param2), float(m.param3),
                   float(m.param4), float(x), float(y), float(m.z), int(m.autocontinue))

    def int_xy(self) -> tuple[int, int]:
        """x, y as MISSION_ITEM_INT carries them."""
        def conv(v: float, scale: float) -> int:
            if not math.isfinite(v):
                return 0
            return max(-2**31, min(2**31 - 1, int(round(v * scale))))
        if self.frame in GLOBAL_FRAMES:
            return conv(self.x, 1e7), conv(self.y, 1e7)
        if self.frame in LOCAL_FRAMES:
            return conv(self.x, 1e4), conv(self.y, 1e4)
        return conv(self.x, 1.0), conv(self.y, 1.0)

    def to_json(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RawItem:
        def f(k: str) -> float:
            v = d.get(k)
            return math.nan if v is None else float(v)
        return cls(int(d["frame"]), int(d["command"]), f("param1"), f("param2"), f("param3"),
                   f("param4"), f("x"), f("y"), f("z"), int(d.get("autocontinue", 1)))


class MissionFileError(StoredFileError):
    """A mission file that cannot be used (one line naming the file and the problem)."""


class ItemError(ValueError):
    """An item the vehicle cannot take; ``result`` is the MAV_MISSION_RESULT."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


_INVALID_PARAM = (M.MAV_MISSION_INVALID_PARAM1, M.MAV_MISSION_INVALID_PARAM2,
                  M.MAV_MISSION_INVALID_PARAM3, M.MAV_MISSION_INVALID_PARAM4)


def _param(raw: RawItem, i: int, default: float, mav_seq: int,
           lo: float = -math.inf, hi: float = math.inf) -> float:
    """Parameter i (1..4): NaN → default; ±inf or outside [lo, hi] → ItemError."""
    v = (raw.param1, raw.param2, raw.param3, raw.param4)[i - 1]
    if math.isnan(v):
        return default
    if not math.isfinite(v) or not lo <= v <= hi:
        raise ItemError(_INVALID_PARAM[i - 1], f"item {mav_seq}: bad param{i} {v:g}")
    return v


def _position(raw: RawItem, origin: frames.GeoOrigin, mav_seq: int, need_xy: bool,
              need_z: bool, home_z: float = 0.0) -> tuple[float, float, float]:
    """The item's position in local NWU [m]; NaN where not given and not needed. A
    relative altitude is above home (``home_z``, home's local altitude [m]), as
    ArduCopter's; an AMSL one above mean sea level."""
    f = raw.frame
    if f not in POSITION_FRAMES:
        if need_xy or need_z:
            raise ItemError(M.MAV_MISSION_UNSUPPORTED_FRAME,
                            f"item {mav_seq}: frame {f} unsupported")
        return (math.nan, math.nan, math.nan)
    x = y = z = math.nan
    if f in LOCAL_FRAMES:
        if math.isfinite(raw.x) and math.isfinite(raw.y):
            x, y = raw.x, -raw.y
        elif need_xy:
            raise ItemError(M.MAV_MISSION_INVALID_PARAM5_X, f"item {mav_seq}: bad x/y")
        if math.isfinite(raw.z):
            z = -raw.z
    else:
        lat, lon = raw.x, raw.y
        given = math.isfinite(lat) and math.isfinite(lon) and not (lat == 0.0 and lon == 0.0)
        if given:
            if not -90.0 <= lat <= 90.0:
                raise ItemError(M.MAV_MISSION_INVALID_PARAM5_X,
                                f"item {mav_seq}: latitude {lat:g}")
            if not -180.0 <= lon <= 180.0:
                raise ItemError(M.MAV_MISSION_INVALID_PARAM6_Y,
                                f"item {mav_seq}: longitude {lon:g}")
            x, y = origin.nwu_xy_from_global(lat, lon)
        elif need_xy:
            raise ItemError(M.MAV_MISSION_INVALID_PARAM5_X,
                            f"item {mav_seq}: needs latitude/longitude")
        if math.isfinite(raw.z):
            z = raw.z - origin.alt_m if f in AMSL_FRAMES else raw.z + home_z
    if need_z and not (math.isfinite(z) and abs(z) < 1e5):
        raise ItemError(M.MAV_MISSION_INVALID_PARAM7, f"item {mav_seq}: bad altitude")
    if math.isfinite(x) and max(abs(x), abs(y)) > 1e6:
        raise ItemError(M.MAV_MISSION_INVALID_PARAM5_X, f"item {mav_seq}: too far away")
    return (x, y, z)


def flight_item(fc_seq: int, raw: RawItem, origin: frames.GeoOrigin, home_z: float = 0.0
                ) -> MissionItem:
    """Convert MAVLink item ``fc_seq + 1`` to the flight core's item (ItemError if not);
    relative altitudes above ``home_z`` (home's local altitude [m]), as the flight core
    flies them: home's altitude when the mission is installed (ArduCopter resolves them
    as it flies, so a home moved later moves them too; here it does not)."""
    s = fc_seq + 1
    cmd = raw.command
    if cmd not in SUPPORTED:
        raise ItemError(M.MAV_MISSION_UNSUPPORTED, f"item {s}: command {cmd} unsupported")
    c = MissionCmd(cmd)
    nan = math.nan
    if c == MissionCmd.NAV_WAYPOINT:
        hold = _param(raw, 1, 0.0, s, 0.0, 86400.0)
        radius = _param(raw, 2, 0.0, s, 0.0, 1e4)
        yaw_deg = _param(raw, 4, nan, s, -3600.0, 3600.0)
        psi = nan if math.isnan(yaw_deg) else frames.thesis_yaw_from_mav(math.radians(yaw_deg))
        pos = _position(raw, origin, s, True, True, home_z)
        return MissionItem(fc_seq, c, pos, hold, radius, 0.0, psi)
    if c == MissionCmd.NAV_LOITER_TIME:
        t = _param(raw, 1, 0.0, s, 0.0, 86400.0)
        pos = _position(raw, origin, s, True, True, home_z)
        return MissionItem(fc_seq, c, pos, t)
    if c == MissionCmd.NAV_TAKEOFF:
        pos = _position(raw, origin, s, False, True, home_z)
        if not pos[2] > 0.0:
            raise ItemError(M.MAV_MISSION_INVALID_PARAM7,
                            f"item {s}: take-off altitude must be > 0")
        return MissionItem(fc_seq, c, (nan, nan, pos[2]))
    if c == MissionCmd.NAV_LAND:
        pos = _position(raw, origin, s, False, False, home_z)
        return MissionItem(fc_seq, c, (pos[0], pos[1], nan))
    if c == MissionCmd.NAV_RETURN_TO_LAUNCH:
        return MissionItem(fc_seq, c)
    if c == MissionCmd.DO_CHANGE_SPEED:
        kind = _param(raw, 1, 1.0, s, 0.0, 3.0)
        speed = _param(raw, 2, -1.0, s, -1.0, 100.0)
        if kind >= 2.0:  # climb / descent speed: not flown
            speed = -1.0
        return MissionItem(fc_seq, c, param1=kind, param2=speed, param3=0.0)
    # DO_JUMP
    target = raw.param1
    if not math.isfinite(target) or target != round(target) or target < 1:
        raise ItemError(M.MAV_MISSION_INVALID_PARAM1, f"item {s}: bad jump target {target:g}")
    repeat = _param(raw, 2, 0.0, s, -1.0, 1e6)
    return MissionItem(fc_seq, c, param1=float(target - 1), param2=float(round(repeat)))


def _result_for_reason(reason: str) -> int:
    """A MAV_MISSION_RESULT for one of validate_mission's reasons."""
    r = reason.lower()
    if "mission running" in r:  # (FlightController.mission_refusal: not cleared in AUTO)
        return M.MAV_MISSION_ERROR
    if "from home" in r:  # the envelope's horizontal limit
        return M.MAV_MISSION_INVALID_PARAM5_X
    if "jump" in r:
        return M.MAV_MISSION_INVALID_PARAM1
    if "take-off" in r or "altitude" in r:
        return M.MAV_MISSION_INVALID_PARAM7
    if "position" in r:
        return M.MAV_MISSION_INVALID_PARAM5_X
    if "sequence" in r:
        return M.MAV_MISSION_INVALID_SEQUENCE
    return M.MAV_MISSION_INVALID


def flight_items(raws: list[RawItem], origin: frames.GeoOrigin, home_z: float = 0.0
                 ) -> list[MissionItem]:
    """Convert a whole mission (without home); ItemError at the first bad item."""
    return [flight_item(i, r, origin, home_z) for i, r in enumerate(raws)]


@dataclass(slots=True)
class _Upload:
    source: Source
    count: int
    items: list[RawItem | None]
    expected: int = 0
    last_rx_s: float = 0.0
    last_request_s: float = 0.0
    mtype: int = M.MAV_MISSION_TYPE_MISSION
    flight: list[MissionItem] = field(default_factory=list)
    """The flight core's items, converted as they arrived (not again at the end)."""


_TYPE_NAMES = {M.MAV_MISSION_TYPE_MISSION: "Mission", M.MAV_MISSION_TYPE_FENCE: "Fence",
               M.MAV_MISSION_TYPE_RALLY: "Rally"}
_ZONE_TYPES = (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY)


class MissionService:
    """The mission protocol for one vehicle (see the module docstring)."""

    def __init__(
        self,
        fc: Any,
        origin: frames.GeoOrigin,
        send: Send,
        statustext: Callable[[int, str], None],
        log: Callable[[str], None],
        mission_file: Path | None = None,
        storage: Any = None,
    ) -> None:
        self.fc = fc
        self.storage = storage
        """The bridge's StoreWriter (None: the file is written at once, in the loop)."""
        self._saving: list[tuple[tuple, int]] = []
        """(source key, count) of finished uploads waiting for their file write."""
        self.origin = origin
        self._send = send
        self._statustext = statustext
        self._log = log
        self.mission_file = Path(mission_file) if mission_file is not None else None
        self.items: list[RawItem] = []
        self.uploads: dict[int, _Upload] = {}
        """The upload under way per mission type (at most one each)."""
        self._last_done: tuple[tuple, int, int] | None = None
        """(source key, count, result) of the last finished upload (to re-ACK)."""
        self.next_service_s = math.inf
        self._legacy_warned: set[str] = set()
        """The legacy-message warnings already given since boot (ArduPilot: once each)."""
        self.fence_items: list[RawItem] = []
        self.rally_items: list[RawItem] = []
        self.zone_files: dict[int, Path | None] = {t: None for t in _ZONE_TYPES}
        if self.mission_file is not None:
            self.zone_files = {
                M.MAV_MISSION_TYPE_FENCE: fence_rally.store_path(self.mission_file, "fence"),
                M.MAV_MISSION_TYPE_RALLY: fence_rally.store_path(self.mission_file, "rally")}
            self.load()
            for t in _ZONE_TYPES:
                self._load_zone(t)

    # ------------------------------------------------------------------ persistence
    def load(self) -> None:
        """Load the mission file (a missing file is an empty mission). Raises
        :class:`MissionFileError` for a file that cannot be used."""
        path = self.mission_file
        if path is None:
            return
        try:
            text = read_stored(path, "mission file")
        except StoredFileError as exc:
            raise MissionFileError(str(exc)) from None
        if text is None:
            return
        try:
            data = json.loads(text)
            raws = [RawItem.from_json(d) for d in data["items"]]
        except ValueError as exc:
            raise MissionFileError(f"mission file {path}: not valid JSON: {exc}") from None
        except (KeyError, TypeError, AttributeError) as exc:
            raise MissionFileError(f"mission file {path}: not a mission file (bad or "
                                   f"missing {exc})") from None
        try:
            fitems = flight_items(raws, self.origin, self.fc.home_nwu_m[2])
        except ItemError as exc:
            raise MissionFileError(f"mission file {path}: {exc.reason}") from None
        r = self.fc.set_mission(fitems)
        if not r.ok:
            raise MissionFileError(f"mission file {path}: refused ({r.reason})")
        self.items = raws
        self._log(f"mission: {len(raws)} items loaded from {path}")

    def _load_zone(self, mtype: int) -> None:
        """Load the fence or rally file (missing = empty); like the mission file, one that
        cannot be used stops the start (:class:`MissionFileError`)."""
        path = self.zone_files[mtype]
        name = _TYPE_NAMES[mtype].lower()
        if path is None or not path.exists():
            return
        try:
            raws = fence_rally.load_items(path)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise MissionFileError(f"{name} file {path}: unreadable ({exc})") from None
        result, reason = self._install_zone(mtype, raws, save=False)
        if result != M.MAV_MISSION_ACCEPTED:
            raise MissionFileError(f"{name} file {path}: refused ({reason})")
        self._log(f"{name}: {len(raws)} items loaded from {path}")

    def _install_zone(self, mtype: int, raws: list[RawItem], save: bool = True
                      ) -> tuple[int, str]:
        """Give a fence or rally list to the flight core and store it; (result, reason).
        Nothing changes when it is refused or cannot be stored."""
        try:
            if mtype == M.MAV_MISSION_TYPE_FENCE:
                geometry = fence_rally.fence_geometry(raws, self.origin)
            else:
                points = fence_rally.rally_points(raws, self.origin)
        except ItemError as exc:
            return exc.result, exc.reason
        path = self.zone_files[mtype]
        if save and path is not None:
            try:
                fence_rally.save_items(path, _TYPE_NAMES[mtype].lower(), raws)
            except OSError as exc:
                self._log(f"{path}: cannot write ({exc})")
                return M.MAV_MISSION_ERROR, "cannot be stored"
        if mtype == M.MAV_MISSION_TYPE_FENCE:
            self.fc.set_fence(geometry)
            self.fence_items = list(raws)
        else:
            r = self.fc.set_rally_points(points)
            if not r.ok:
                return M.MAV_MISSION_INVALID, r.reason
            self.rally_items = list(raws)
        self._flag_rally_outside_fence()
        return M.MAV_MISSION_ACCEPTED, ""

    def _flag_rally_outside_fence(self) -> None:
        """Accepted as ArduPilot accepts them, but said: rally points outside an enabled
        fence are never flown to (RTL goes home or to another point instead)."""
        outside = self.fc.rally_points_outside_fence()
        if outside:
            which = ", ".join(str(i) for i in outside[:5]) + ("…" if len(outside) > 5 else "")
            self._statustext(4, f"Rally point {which} outside fence: unused"[:50])
            self._log(f"rally: point(s) {which} outside the enabled fence: RTL will not "
                      "go there")

    def items_of(self, mtype: int) -> list[RawItem] | None:
        """The stored list of a mission type (None: a type without lists)."""
        if mtype == M.MAV_MISSION_TYPE_MISSION:
            return self.items
        if mtype == M.MAV_MISSION_TYPE_FENCE:
            return self.fence_items
        if mtype == M.MAV_MISSION_TYPE_RALLY:
            return self.rally_items
        return None

    @staticmethod
    def file_text(items: tuple[RawItem, ...] | list[RawItem]) -> str:
        """The mission file's content for ``items`` (JSON)."""
        # one item a line, each by json's C encoder (indent= would use the pure-Python
        # one, holding the GIL for milliseconds against the flight loop)
        head = json.dumps({"version": FILE_VERSION,
                           "home_item": "not stored (item 0 is home)"})[:-1]
        body = ",\n  ".join(json.dumps(r.to_json()) for r in items)
        return f'{head},\n "items": [\n  {body}\n ]\n}}\n' if items else \
            f'{head}, "items": []}}\n'

    # ------------------------------------------------------------------ helpers
    def _ack(self, src: Source, result: int, mission_type: int = M.MAV_MISSION_TYPE_MISSION
             ) -> None:
        self._send(src, M.MAVLink_mission_ack_message(src.sysid, src.compid, result,
                                                      mission_type))

    def _legacy_warning(self, text: str) -> None:
        """ArduPilot's one-time STATUSTEXT about a deprecated mission message."""
        if text not in self._legacy_warned:
            self._legacy_warned.add(text)
            self._statustext(M.MAV_SEVERITY_WARNING, text)

    def _request(self, up: _Upload, now_s: float) -> None:
        src = up.source
        # MISSION_REQUEST, not _INT, as ArduPilot (see the module docstring)
        self._send(src, M.MAVLink_mission_request_message(
            src.sysid, src.compid, up.expected, up.mtype))
        up.last_request_s = now_s
        self._schedule()

    def _schedule(self) -> None:
        """When :meth:`service` is due next: the earliest re-request of an upload."""
        self.next_service_s = min((u.last_request_s + REQUEST_RETRY_S
                                   for u in self.uploads.values()), default=math.inf)

    def _drop_upload(self, mtype: int, up: _Upload | None = None) -> None:
        """End the upload of ``mtype`` (only if it is ``up``, when given)."""
        if up is None or self.uploads.get(mtype) is up:
            self.uploads.pop(mtype, None)
            self._schedule()

    def _finish(self, up: _Upload, result: int, reason: str = "") -> None:
        self._drop_upload(up.mtype, up)  # (not a later upload begun while this was stored)
        self._last_done = (up.source.key(), up.count, result)
        self._ack(up.source, result, up.mtype)
        if reason:
            name = _TYPE_NAMES.get(up.mtype, "Mission")
            self._statustext(4, f"{name} upload: {reason}")
            self._log(f"{name.lower()} upload refused: {reason}")

    def _install(self, raws: list[RawItem], done: Callable[[int, str], None],
                 key: tuple = (), count: int = 0,
                 converted: list[MissionItem] | None = None) -> None:
        """Give a mission to the flight core once it is stored; then
        ``done(MAV_MISSION_RESULT, reason)``. The old mission stays in force until the
        file holding the new one is durable, and for good if it cannot be written.
        ``converted``: the flight core's items for ``raws`` if already made."""
        if converted is not None and len(converted) == len(raws):
            fitems = converted
        else:
            try:
                fitems = flight_items(raws, self.origin, self.fc.home_nwu_m[2])
            except ItemError as exc:
                done(exc.result, exc.reason)
                return
        reason = validate_mission(fitems)
        if reason:
            done(_result_for_reason(reason), reason)
            return
        reason = self.fc.mission_refusal(fitems)
        if reason:  # (before the file is written: it must hold what is in force)
            done(_result_for_reason(reason), reason)
            return
        path = self.mission_file
        if path is None:
            self._installed(raws, fitems, done, None)
            return
        snapshot = tuple(raws)
        if self.storage is None:
            try:
                write_atomic(path, self.file_text(snapshot))
            except OSError as exc:
                self._installed(raws, fitems, done, exc)
                return
            self._installed(raws, fitems, done, None)
            return
        entry = (key, count)
        self._saving.append(entry)

        def saved(error: OSError | None) -> None:
            if entry in self._saving:
                self._saving.remove(entry)
            self._installed(raws, fitems, done, error)
        self.storage.submit(path, lambda: self.file_text(snapshot), saved)

    def _installed(self, raws: list[RawItem], fitems: list[MissionItem],
                   done: Callable[[int, str], None], error: OSError | None) -> None:
        if error is not None:
            why = getattr(error, "strerror", None) or str(error)
            self._log(f"mission file {self.mission_file}: cannot write ({error}); "
                      f"the old mission stays")
            self._statustext(3, f"Mission not saved: {why}"[:50])
            done(M.MAV_MISSION_ERROR, "")
            return
        r = self.fc.set_mission(fitems)
        if not r.ok:
            done(_result_for_reason(r.reason), r.reason)
            return
        self.items = list(raws)
        done(M.MAV_MISSION_ACCEPTED, "")

    def home_item(self) -> RawItem:
        lat, lon, alt = self.origin.global_from_nwu(self.fc.telemetry().home_nwu_m)
        return RawItem(M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0,
                       lat, lon, alt)

    # ------------------------------------------------------------------ upload
    def on_count(self, m: Any, src: Source, now_s: float) -> None:
        """MISSION_COUNT: start an upload."""
        mtype = int(getattr(m, "mission_type", 0))
        count = int(m.count)
        if mtype not in _TYPE_NAMES:
            self._ack(src, M.MAV_MISSION_ACCEPTED if count == 0 else M.MAV_MISSION_UNSUPPORTED,
                      mtype)
            return
        up = self.uploads.get(mtype)
        if up is not None and up.source.key() != src.key():
            self._ack(src, M.MAV_MISSION_DENIED, mtype)
            self._statustext(4, f"{_TYPE_NAMES[mtype]} upload busy with another client")
            return
        # the same client starting again: its time-out runs on from its last item
        last_rx_s = up.last_rx_s if up is not None else now_s
        if mtype in _ZONE_TYPES:
            self._on_zone_count(src, mtype, count, now_s, last_rx_s)
            return
        if count > MAX_ITEMS:
            self._ack(src, M.MAV_MISSION_NO_SPACE)
            return
        if count <= 1:
            self._drop_upload(mtype)

            def cleared(result: int, reason: str) -> None:
                self._last_done = (src.key(), count, result)
                self._ack(src, result)
                if result == M.MAV_MISSION_ACCEPTED:
                    self._log("mission cleared")
                elif reason:
                    self._statustext(4, f"Mission clear: {reason}")
                    self._log(f"mission clear refused: {reason}")
            self._install([], cleared)
            return
        up = _Upload(src, count, [None] * count, 0, last_rx_s, now_s)
        self.uploads[mtype] = up
        self._request(up, now_s)

    def _on_zone_count(self, src: Source, mtype: int, count: int, now_s: float,
                       last_rx_s: float) -> None:
        """MISSION_COUNT of a fence or rally list (0 clears it)."""
        limit = fence_rally.MAX_FENCE_ITEMS if mtype == M.MAV_MISSION_TYPE_FENCE \
            else fence_rally.MAX_RALLY_ITEMS
        if count > limit:
            self._ack(src, M.MAV_MISSION_NO_SPACE, mtype)
            return
        if count <= 0:
            result, reason = self._install_zone(mtype, [])
            self._last_done = (src.key(), count, result)
            self._ack(src, result, mtype)
            self._drop_upload(mtype)
            if reason:
                self._statustext(4, f"{_TYPE_NAMES[mtype]} clear: {reason}")
            return
        up = _Upload(src, count, [None] * count, 0, last_rx_s, now_s, mtype)
        self.uploads[mtype] = up
        self._request(up, now_s)

    def _check_item(self, mtype: int, seq: int, raw: RawItem) -> None:
        """Refuse one uploaded item on its own (ItemError)."""
        if mtype == M.MAV_MISSION_TYPE_FENCE:
            fence_rally.check_fence_item(seq, raw, self.origin)
        elif mtype == M.MAV_MISSION_TYPE_RALLY:
            fence_rally.check_rally_item(seq, raw, self.origin)
        # mission items are converted (and so checked) once, where the upload keeps them

    def on_item(self, m: Any, src: Source, now_s: float) -> None:
        """MISSION_ITEM_INT or MISSION_ITEM during an upload (or, with current = 2 / 3, a
        guided request: :mod:`mavquad.mavlink_bridge.guided_item`)."""
        mtype = int(getattr(m, "mission_type", 0))
        if mtype == M.MAV_MISSION_TYPE_MISSION and int(m.current) in (2, 3):
            self._guided_request(m, src)  # before any upload check, as ArduPilot
            return
        if mtype not in _TYPE_NAMES:
            self._ack(src, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        seq = int(m.seq)
        up = self.uploads.get(mtype)
        if up is None or up.source.key() != src.key():
            done = self._last_done
            if (src.key(), seq + 1) in self._saving:
                return  # a resent last item: the ACK comes once the mission is stored
            elif done is not None and done[0] == src.key() and seq == done[1] - 1:
                self._ack(src, done[2], mtype)  # our final ACK was lost: say it again
            elif up is None:
                self._ack(src, M.MAV_MISSION_ERROR, mtype)
            return
        up.last_rx_s = now_s
        if m.get_type() == "MISSION_ITEM":
            self._legacy_warning("got MISSION_ITEM; GCS should send MISSION_ITEM_INT")
        if seq < up.expected:
            self._request(up, now_s)  # a resent item: ask for the one we need
            return
        if seq > up.expected:
            self._finish(up, M.MAV_MISSION_INVALID_SEQUENCE,
                         f"item {seq} sent, {up.expected} expected")
            return
        raw = RawItem.from_message(m)
        try:
            self._check_item(mtype, seq, raw)
        except ItemError as exc:
            self._finish(up, exc.result, exc.reason)
            return
        if mtype == M.MAV_MISSION_TYPE_MISSION and seq > 0:
            try:
                item = flight_item(seq - 1, raw, self.origin, self.fc.home_nwu_m[2])
            except ItemError as exc:
                self._finish(up, exc.result, exc.reason)
                return
            # the flight envelope (flightcore/failsafe.py), refused at the item that leaves it
            out = envelope_field(item, self.fc.home_nwu_m) if item.is_nav else ""
            if out:
                reason = envelope_violation(item.pos_nwu_m, self.fc.home_nwu_m)
                self._finish(up, M.MAV_MISSION_INVALID_PARAM5_X if out == "xy"
                             else M.MAV_MISSION_INVALID_PARAM7,
                             f"item {seq}: outside the envelope: {reason}")
                return
            up.flight.append(item)
        up.items[seq] = raw
        up.expected += 1
        if up.expected < up.count:
            self._request(up, now_s)
            return
        if mtype in _ZONE_TYPES:
            zraws = [r for r in up.items if r is not None]
            result, reason = self._install_zone(mtype, zraws)
            self._finish(up, result, reason)
            if result == M.MAV_MISSION_ACCEPTED:
                self._log(f"{_TYPE_NAMES[mtype].lower()}: {len(zraws)} items uploaded")
            return
        raws = [r for r in up.items[1:] if r is not None]
        self._drop_upload(mtype, up)  # the next upload may start while this one is stored

        def stored(result: int, reason: str) -> None:
            self._finish(up, result, reason)
            if result == M.MAV_MISSION_ACCEPTED:
                self._log(f"mission: {len(raws)} items uploaded")
                self._send(None, self.mission_current_message())
        self._install(raws, stored, up.source.key(), up.count, up.flight)

    def _guided_request(self, m: Any, src: Source) -> None:
        """current = 2 (fly there in GUIDED) or 3 (change altitude): one MISSION_ACK."""
        from mavquad.mavlink_bridge.guided_item import CHANGE_ALTITUDE, guided_request

        result, reason = guided_request(self.fc, self.origin, m)
        self._ack(src, result)
        kind = "change-altitude" if int(m.current) == CHANGE_ALTITUDE else "guided waypoint"
        if reason:
            self._statustext(4, f"Guided WP refused: {reason}"[:50])
            self._log(f"{kind} request refused: {reason}")
        elif int(m.current) == CHANGE_ALTITUDE:
            self._log("change-altitude request (current = 3) accepted and ignored, "
                      "as ArduCopter does")

    def service(self, now_s: float) -> None:
        """Re-ask for the next item after REQUEST_RETRY_S; give up after UPLOAD_TIMEOUT_S
        without an item (each upload on its own)."""
        for up in list(self.uploads.values()):
            if now_s - up.last_rx_s > UPLOAD_TIMEOUT_S:
                self._finish(up, M.MAV_MISSION_OPERATION_CANCELLED, "timed out")
            elif now_s - up.last_request_s >= REQUEST_RETRY_S:
                self._request(up, now_s)
        self._schedule()

    # ------------------------------------------------------------------ download
    def on_request_list(self, m: Any, src: Source) -> None:
        mtype = int(getattr(m, "mission_type", 0))
        items = self.items_of(mtype)
        count = 0 if items is None else len(items)
        if mtype == M.MAV_MISSION_TYPE_MISSION:
            count += 1  # home at 0
        self._send(src, M.MAVLink_mission_count_message(src.sysid, src.compid, count, mtype))

    def on_request(self, m: Any, src: Source, as_int: bool) -> None:
        """MISSION_REQUEST_INT (as_int) or MISSION_REQUEST: send that item."""
        mtype = int(getattr(m, "mission_type", 0))
        seq = int(m.seq)
        up = self.uploads.get(mtype)
        if up is not None and up.source.key() == src.key():
            return  # the client confuses directions; the upload goes on
        items = self.items_of(mtype)
        if mtype in _ZONE_TYPES and items is not None and 0 <= seq < len(items):
            raw, current = items[seq], 0
        elif mtype == M.MAV_MISSION_TYPE_MISSION and 0 <= seq <= len(self.items):
            raw = self.home_item() if seq == 0 else self.items[seq - 1]
            current = 1 if seq == self.current_seq() else 0
        else:
            self._ack(src, M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        if not as_int:
            self._legacy_warning("got MISSION_REQUEST; use MISSION_REQUEST_INT!")
        if as_int:
            x, y = raw.int_xy()
            msg = M.MAVLink_mission_item_int_message(
                src.sysid, src.compid, seq, raw.frame, raw.command, current, raw.autocontinue,
                raw.param1, raw.param2, raw.param3, raw.param4, x, y, raw.z, mtype)
        else:
            msg = M.MAVLink_mission_item_message(
                src.sysid, src.compid, seq, raw.frame, raw.command, current, raw.autocontinue,
                raw.param1, raw.param2, raw.param3, raw.param4, raw.x, raw.y, raw.z, mtype)
        self._send(src, msg)

    # ------------------------------------------------------------------ clear, current
    def on_clear_all(self, m: Any, src: Source) -> None:
        mtype = int(getattr(m, "mission_type", 0))
        if mtype in _ZONE_TYPES or mtype == M.MAV_MISSION_TYPE_ALL:
            for t in _ZONE_TYPES if mtype == M.MAV_MISSION_TYPE_ALL else (mtype,):
                result, reason = self._install_zone(t, [])
                if reason:
                    self._statustext(4, f"{_TYPE_NAMES[t]} clear: {reason}")
            if mtype != M.MAV_MISSION_TYPE_ALL:
                self._ack(src, result, mtype)
                return
        if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
            def cleared(result: int, reason: str) -> None:
                if reason:
                    self._statustext(4, f"Mission clear: {reason}")
                self._ack(src, result, mtype)
                self._send(None, self.mission_current_message())
            self._install([], cleared)
            return
        self._ack(src, M.MAV_MISSION_ACCEPTED, mtype)

    def current_seq(self) -> int:
        """The current item as MAVLink numbers it (0 when there is no mission)."""
        if not self.items:
            return 0
        return min(int(self.fc.telemetry().mission_seq), len(self.items) - 1) + 1

    def set_current(self, mav_seq: int) -> tuple[bool, str]:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: (ok, reason)."""
        if not self.items:
            return False, "no mission"
        if not 0 <= mav_seq <= len(self.items):
            return False, f"no mission item {mav_seq}"
        r = self.fc.set_mission_current(max(mav_seq - 1, 0))
        if not r.ok:
            return False, r.reason
        self._send(None, self.mission_current_message())
        return True, ""

    def on_set_current(self, m: Any, src: Source) -> None:
        ok, reason = self.set_current(int(m.seq))
        if not ok:
            self._statustext(4, f"Set mission current: {reason}")

    def mission_current_message(self) -> Any:
        from mavquad.mavlink_bridge.telemetry import TelemetryContext, build_mission_current

        ctx = TelemetryContext(self.fc, self.origin, 0, mission_count=len(self.items))
        return build_mission_current(ctx, self.fc.telemetry())

    def reached_message(self, fc_seq: int) -> Any:
        return M.MAVLink_mission_item_reached_message((fc_seq + 1) & 0xFFFF)
