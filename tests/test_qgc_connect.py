"""QGroundControl's connect sequence against the emulator, replayed with pymavlink over real
UDP, failing on every request left unanswered and every warning QGroundControl would show.

What is replayed, from QGroundControl's source (mavlink/qgroundcontrol, master):

- src/FirmwarePlugin/APM/APMFirmwarePluginFactory.cc: the ArduPilot plugin is chosen by
  HEARTBEAT.autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA, ArduCopter's by a multirotor type.
- src/FirmwarePlugin/APM/APMFirmwarePlugin.cc, initializeVehicle → initializeStreamRates:
  REQUEST_DATA_STREAM for seven stream groups, SET_MESSAGE_INTERVAL for HOME_POSITION and
  EXTENDED_SYS_STATE (1 s); streams are set up again whenever BATTERY_STATUS or
  HOME_POSITION stop for 10 s (adjustIncomingMavlinkMessage).
- src/Vehicle/InitialConnectStateMachine.cc: REQUEST_MESSAGE AUTOPILOT_VERSION (version,
  capabilities, then FirmwarePlugin::checkIfIsLatestStable), PROTOCOL_VERSION skipped
  for ArduPilot, component information (ComponentInformationManager: REQUEST_MESSAGE
  COMPONENT_METADATA, then COMPONENT_INFORMATION), standard modes (StandardModes:
  REQUEST_MESSAGE AVAILABLE_MODES), all parameters (below), then the mission, geofence
  and rally point lists (PlanManager: MISSION_REQUEST_LIST, MISSION_REQUEST_INT per item,
  MISSION_ACK), the last two because AUTOPILOT_VERSION claims MISSION_FENCE and
  MISSION_RALLY. ComponentInformationManager only downloads ``mftp://`` metadata when
  COMPONENT_METADATA or COMPONENT_INFORMATION is ACCEPTED; the emulator refuses both, so
  QGC uses its built-in metadata and no FTP happens there.
- Parameters of an ArduPilot vehicle come through MAVFTP, whatever the capability bits
  say (src/FactSystem/ParameterManager.cc: ``_tryftp(vehicle->apmFirmware())``;
  refreshAllParameters; newer masters: ParameterLoadStateMachine.cc,
  _onFTPDownloadingEntry): FTPManager::download(MAV_COMP_ID_AUTOPILOT1,
  "@PARAM/param.pck", no ``?withdefaults=1``, checksize false). PARAM_VALUE from the
  autopilot is ignored until that load completes (ParameterManager::mavlinkMessageReceived).
- src/Vehicle/FTPManager.cc, the download state machine: _openFileROBegin (session 0,
  no retry: a lost reply fails the download), _burstReadFileWorker (BurstReadFile of 239
  bytes at the next expected offset; after a packet with burst_complete another burst
  from there; a timeout of 1 s (_ackOrNakTimeoutMsecs) repeats the request with the same
  sequence number, at most _maxRetry = 3 times; a hole in the offsets is noted; a NAK
  EndOfFile with the expected sequence number ends the bursts, one with another number
  restarts them), _fillMissingBlocksWorker (ReadFile per hole), _resetSessionsBegin
  (ResetSessions, whose ACK must come: else "Downloaded file, but ..." in newer
  masters). Sequence numbers: each request is the last reply's + 1 and its reply + 2;
  replies at or below the last one seen are dropped as old (_mavlinkMessageReceived).
- ParameterManager::_parseParamFile: magic 0x671b or 0x671c, num_params must equal
  total_params, zero bytes between entries are padding, types 1-4 only (INT8, INT16,
  INT32, FLOAT; anything else fails the file), name_len + common_len <= 16, no more
  entries than num_params and EOF exactly after num_params of them; a default value
  (flag 1) is read and dropped. A file that fails to parse is retried / replaced by
  PARAM_REQUEST_LIST after the 5 s initial-request timeout.
- _ftpDownloadComplete: the fallback to PARAM_REQUEST_LIST (then PARAM_REQUEST_READ by
  index for what is missing) is taken at once on a "File Not Found" NAK, otherwise when
  a second FTP attempt (5 s later) fails or the file does not parse. The emulator serves
  the file, so QGC never takes it; it is replayed after the connect sequence to check
  that it gives the same names, values and types. Last, Parameters > Refresh (FTP again)
  with two burst packets lost on purpose replays QGC's recovery: ReadFile for the hole,
  a new burst after the out-of-sequence EndOfFile NAK.
- src/FirmwarePlugin/FirmwarePlugin.cc, _versionFileDownloadFinished: "Vehicle is not
  running latest stable firmware!" is shown only for FIRMWARE_VERSION_TYPE_OFFICIAL.
- src/FirmwarePlugin/APM/ArduCopterFirmwarePlugin.cc: remapV4_7, the 4.7 names QGC uses
  for the older ones it asks for (ArduRoverFirmwarePlugin.cc maps ARMING_CHECK to
  ARMING_SKIPCHK the same way).
- src/AutoPilotPlugins/AutoPilotPlugin.cc, parametersReadyPreChecks: "One or more vehicle
  components require setup prior to flight" unless every component's setupComplete():
  APMAirframeComponent.cc, APMRadioComponent.cc, Sensors/APMSensorsComponent.cc,
  APMPowerComponent.cc, APMFlightModesComponent.cc; each component's
  setupCompleteChangedTriggerList and the summaries' getParameterFact calls
  (APMSensorParams.qml, APM*ComponentSummary.qml) read parameters that, if absent, make
  ParameterManager::getParameter report "Parameters are missing from firmware"
  (QGCApplication::reportMissingParameter).
- src/Vehicle/Vehicle.cc, _handleStatusText: STATUSTEXT of severity CRITICAL or worse pops
  up (QGCApplication::showCriticalVehicleMessage), except "PreArm"/"preflight" texts.
"""

from __future__ import annotations

import struct
import time
from typing import Any

import pytest
from pymavlink import mavutil

from mavquad.mavlink_bridge import ftp as F
from mavquad.pytest_plugin import M, VehicleProcess, free_udp_port

QGC_SYSID, QGC_COMPID = 255, M.MAV_COMP_ID_MISSIONPLANNER  # MAVLinkProtocol's defaults
COMPONENT_METADATA_ID = 397
"""COMPONENT_METADATA (development.xml: not in pymavlink's ardupilotmega dialect);
COMPONENT_INFORMATION is 395, AVAILABLE_MODES 435."""

STREAM_RATES = ((M.MAV_DATA_STREAM_RAW_SENSORS, 2), (M.MAV_DATA_STREAM_EXTENDED_STATUS, 2),
                (M.MAV_DATA_STREAM_RC_CHANNELS, 2), (M.MAV_DATA_STREAM_POSITION, 3),
                (M.MAV_DATA_STREAM_EXTRA1, 10), (M.MAV_DATA_STREAM_EXTRA2, 10),
                (M.MAV_DATA_STREAM_EXTRA3, 3))
"""APMMavlinkStreamRateSettings' defaults, as initializeStreamRates sends them."""

REMAP_V4_7 = {  # ArduCopterFirmwarePlugin.cc, remapV4_7 (old name QGC asks → 4.7 name)
    "RTL_ALT": "RTL_ALT_M", "WPNAV_SPEED": "WP_SPD", "WPNAV_SPEED_UP": "WP_SPD_UP",
    "WPNAV_SPEED_DN": "WP_SPD_DN", "WPNAV_ACCEL": "WP_ACC", "WPNAV_RADIUS": "WP_RADIUS_M",
    "LAND_SPEED": "LAND_SPD_MS", "LAND_SPEED_HIGH": "LAND_SPD_HIGH_MS",
    "LAND_ALT_LOW": "LAND_ALT_LOW_M", "LOIT_SPEED": "LOIT_SPEED_MS",
    "PILOT_SPEED_UP": "PILOT_SPD_UP", "PILOT_SPEED_DN": "PILOT_SPD_DN",
    "ANGLE_MAX": "ATC_ANGLE_MAX", "ARMING_CHECK": "ARMING_SKIPCHK",
}

READ_UNGUARDED = (
    # APMAirframeComponent, APMAirframeComponentSummary.qml
    "FRAME_CLASS", "FRAME_TYPE",
    # APMRadioComponent (and RC<n>_MIN/MAX/TRIM of the mapped channels, below)
    "RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_YAW", "RCMAP_THROTTLE",
    # APMSensorsComponent trigger list, APMSensorParams.qml
    "COMPASS_DEV_ID", "COMPASS_DEV_ID2", "COMPASS_DEV_ID3",
    "COMPASS_USE", "COMPASS_USE2", "COMPASS_USE3",
    *(f"COMPASS_OFS{k}_{a}" for k in ("", "2", "3") for a in "XYZ"),
    "COMPASS_DEC", "INS_ACCOFFS_X", "INS_ACCOFFS_Y", "INS_ACCOFFS_Z",
    # APMPowerComponent, APMPowerComponentSummary.qml
    "BATT_CAPACITY", "BATT_MONITOR",
    # APMFlightModesComponentSummary.qml
    *(f"FLTMODE{i}" for i in range(1, 7)),
    # APMSafetyComponentSummaryCopter.qml
    "FS_THR_ENABLE", "FENCE_ACTION", "FENCE_ENABLE", "FENCE_TYPE", "RTL_ALT",
    "ARMING_CHECK", "BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT",
    # toolbar indicators (APMBatteryIndicator.qml, APMMainStatusIndicator.qml)
    "BATT_LOW_VOLT", "BATT_LOW_MAH", "BATT_CRT_VOLT", "BATT_CRT_MAH",
    "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_OPTIONS", "FLTMODE_CH",
)
"""Parameters QGroundControl reads without first asking whether they exist."""

FTP_ACK_TIMEOUT_S = 1.0
"""FTPManager::_ackOrNakTimeoutMsecs [s]."""
FTP_MAX_RETRY = 3
"""FTPManager::_maxRetry."""
PCK_TYPES = {1: ("<b", M.MAV_PARAM_TYPE_INT8), 2: ("<h", M.MAV_PARAM_TYPE_INT16),
             3: ("<i", M.MAV_PARAM_TYPE_INT32), 4: ("<f", M.MAV_PARAM_TYPE_REAL32)}
"""_parseParamFile's ap_var_type cases (AP_PARAM_INT8..FLOAT) and the fact types they
become (as MAV_PARAM_TYPE, to compare with PARAM_VALUE.param_type)."""


def qgc_parse_param_file(data: bytes) -> dict[str, tuple[float, int]]:
    """ParameterManager::_parseParamFile: name -> (value, MAV_PARAM_TYPE), or ValueError
    with the reason QGC logs where it rejects the file. Stricter in two places where QGC
    would silently take a wrong value: a truncated last value (QDataStream reads 0 and
    the loop ends in Success) and a common prefix longer than the last name (QGC's name
    buffer then holds a NUL and the name is cut)."""
    if len(data) < 6:
        raise ValueError("Could not read Header")
    magic, num, total = struct.unpack_from("<HHH", data)
    if magic not in (F.PARAM_PCK_MAGIC, F.PARAM_PCK_MAGIC_DEFAULTS):
        raise ValueError("File does not start with Magic")
    if num > total:
        raise ValueError("total_params > num_params")
    if num != total:
        raise ValueError("total_params != num_params")
    out: dict[str, tuple[float, int]] = {}
    found, i, last = 0, 6, b""
    while True:
        while i < len(data) and data[i] == 0:  # eat padding bytes
            i += 1
        if i >= len(data):
            if found == num:
                return out
            raise ValueError(f"unexpected EOF: {num} parameters expected, {found} read")
        ptype, withdefault = data[i] & 0x0F, bool((data[i] >> 4) & 0x01)
        if i + 1 >= len(data):
            raise ValueError("Unexpected EOF while reading flags")
        name_len, common_len = (data[i + 1] >> 4) + 1, data[i + 1] & 0x0F
        i += 2
        if name_len + common_len > 16:
            raise ValueError(f"common_len + name_len > 16 ({common_len} + {name_len})")
        if common_len > len(last):
            raise ValueError(f"common_len {common_len} longer than the last name {last!r}")
        if i + name_len > len(data):
            raise ValueError("Unexpected EOF while reading parameterName")
        name = last[:common_len] + data[i:i + name_len]
        i += name_len
        if ptype not in PCK_TYPES:
            raise ValueError(f"type is out of range {ptype}")
        fmt, mav_type = PCK_TYPES[ptype]
        size = struct.calcsize(fmt) * (2 if withdefault else 1)
        if i + size > len(data):
            raise ValueError(f"{name!r}: value cut by the end of the file")
        (value,) = struct.unpack_from(fmt, data, i)
        i += size
        found += 1
        if found > num:
            raise ValueError(f"more parameters in file than expected: {num}")
        key = name.decode("latin-1")
        if key in out:
            raise ValueError(f"{key} twice (QGC keeps one fact: fewer parameters shown)")
        out[key] = (float(value), mav_type)
        last = name


class Qgc:
    """The QGroundControl side: one UDP link listening for the vehicle (as QGC's default
    UDP link on its port), a heartbeat a second, and a record of what it was told."""

    def __init__(self, port: int) -> None:
        self.c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}",
                                            source_system=QGC_SYSID,
                                            source_component=QGC_COMPID,
                                            dialect="ardupilotmega")
        self.c.target_system, self.c.target_component = 1, 1
        self.unanswered: list[str] = []
        self.warnings: list[str] = []
        self.seen: dict[str, float] = {}
        """Message type → wall time it was last received."""
        self._next_hb = 0.0
        self.ftp_expected = 0
        """FTPManager::_expectedIncomingSeqNumber (kept across downloads, as QGC does)."""
        self.ftp_file_size = 0
        """The size OpenFileRO gave for the last download [bytes]."""
        self.ftp_log: list[str] = []
        """What the FTP download did, one line per request (for a failure's message)."""

    def close(self) -> None:
        self.c.close()

    def pump(self, want: str | None = None, cond: Any = None, timeout: float = 3.0) -> Any:
        """Read everything for up to ``timeout`` [s] (sending QGC's heartbeat every second,
        noting what QGC would warn about); return the first ``want`` (with ``cond``)."""
        end = time.monotonic() + timeout
        while True:
            now = time.monotonic()
            if now >= self._next_hb:
                self._next_hb = now + 1.0
                try:
                    self.c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                              M.MAV_STATE_ACTIVE)
                except OSError:  # (no peer yet: udpin learns it from the first datagram)
                    pass
            if now >= end:
                return None
            m = self.c.recv_match(blocking=True, timeout=min(0.2, end - now))
            if m is None:
                continue
            kind = m.get_type()
            if kind == "BAD_DATA":
                continue
            self.seen[kind] = time.monotonic()
            if kind == "STATUSTEXT" and m.severity <= M.MAV_SEVERITY_CRITICAL \
                    and not m.text.startswith("PreArm") \
                    and not m.text.lower().startswith("preflight"):
                self.warnings.append(f"critical vehicle message: {m.text!r}")
            if kind == want and (cond is None or cond(m)):
                return m

    def command(self, what: str, cmd: int, *params: float) -> Any:
        """COMMAND_LONG as Vehicle::sendMavCommand sends it (up to 3 tries, 1 s apart)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(3):
            self.c.mav.command_long_send(1, M.MAV_COMP_ID_AUTOPILOT1, cmd, attempt, *p)
            ack = self.pump("COMMAND_ACK", lambda a: a.command == cmd, 1.5)
            if ack is not None:
                return ack
        self.unanswered.append(f"{what}: no COMMAND_ACK")
        return None

    def request_message(self, what: str, msg_id: int, reply: str | None) -> Any:
        """Vehicle::requestMessage: REQUEST_MESSAGE, its ACK, then the message if ACCEPTED."""
        ack = self.command(f"REQUEST_MESSAGE {what}", M.MAV_CMD_REQUEST_MESSAGE, msg_id)
        if ack is None or reply is None or ack.result != M.MAV_RESULT_ACCEPTED:
            return ack
        m = self.pump(reply, None, 3.0)
        if m is None:
            self.unanswered.append(f"REQUEST_MESSAGE {what}: accepted but never sent")
        return m

    # ------------------------------------------------------------------ MAVFTP
    def _ftp_send(self, opcode: int, *, session: int = 0, offset: int = 0, size: int = 0,
                  data: bytes = b"", repeat: bool = False) -> None:
        """FTPManager::_sendRequestExpectAck (``repeat``: a timeout's retry, which first
        backs the sequence up by 2 so that the request goes out with the same number)."""
        if repeat:
            self.ftp_expected = (self.ftp_expected - 2) & 0xFFFF
        seq = (self.ftp_expected + 1) & 0xFFFF
        self.ftp_expected = (self.ftp_expected + 2) & 0xFFFF
        payload = F.HEADER.pack(seq, session, opcode, size, 0, 0, 0, offset) + data
        payload += bytes(F.PAYLOAD_LEN - len(payload))
        self.c.mav.file_transfer_protocol_send(0, 1, M.MAV_COMP_ID_AUTOPILOT1,
                                               list(payload))
        self.ftp_log.append(f"-> {F.OPCODE_NAMES.get(opcode, opcode)} seq {seq} "
                            f"session {session} offset {offset} size {size}")

    def _ftp_reply(self) -> dict | None:
        """The next FILE_TRANSFER_PROTOCOL reply FTPManager::_mavlinkMessageReceived
        passes on (from the autopilot, to QGC's system id, not an old sequence number)
        within FTP_ACK_TIMEOUT_S, decoded; None on the timeout."""
        def ours(m: Any) -> bool:
            return (m.get_srcSystem() == 1 and m.get_srcComponent() == 1
                    and m.target_system == QGC_SYSID)
        end = time.monotonic() + FTP_ACK_TIMEOUT_S
        while True:
            m = self.pump("FILE_TRANSFER_PROTOCOL", ours, end - time.monotonic())
            if m is None:
                return None
            p = bytes(bytearray(m.payload))
            p += bytes(F.PAYLOAD_LEN - len(p))
            seq, session, opcode, size, req, burst, _pad, offset = F.HEADER.unpack_from(p)
            r = {"seq": seq, "session": session, "opcode": opcode, "size": size,
                 "req_opcode": req, "burst_complete": burst, "offset": offset,
                 "data": p[F.HEADER.size:F.HEADER.size + size]}
            old = ((self.ftp_expected - 1) - seq) & 0xFFFF < 0x7FFF
            self.ftp_log.append(f"<- {'ACK' if opcode == F.OP_ACK else 'NAK'} "
                                f"{F.OPCODE_NAMES.get(req, req)} seq {seq} offset {offset} "
                                f"size {size}{' burst_complete' if burst else ''}"
                                f"{' (old: dropped)' if old else ''}")
            if not old:
                return r

    def _ftp_failed(self, why: str) -> None:
        self.warnings.append(f"MAVFTP @PARAM/param.pck: {why} (QGC: download failed, "
                             "tried again after 5 s, then PARAM_REQUEST_LIST)\n  "
                             + "\n  ".join(self.ftp_log[-12:]))

    def ftp_download(self, path: str, lose: frozenset[int] = frozenset()) -> bytes | None:
        """FTPManager::download(MAV_COMP_ID_AUTOPILOT1, path, checksize=false): OpenFileRO,
        bursts, ReadFile per hole, ResetSessions. Every timeout, retry, hole or refusal
        is noted as a warning (QGC copes with some silently, but none should happen
        against the emulator on loopback); returns the file, or None when QGC's download
        would fail. ``lose``: offsets of burst packets to treat as lost on the link
        (once each), to replay QGC's recovery."""
        lost: set[int] = set()
        name = path.encode()
        # _openFileROBegin / _openFileROAckOrNak (no retry on a timeout)
        self._ftp_send(F.OP_OPEN_FILE_RO, size=len(name), data=name)
        while True:
            r = self._ftp_reply()
            if r is None:
                self._ftp_failed("OpenFileRO unanswered in 1 s")
                return None
            if r["req_opcode"] == F.OP_OPEN_FILE_RO and r["seq"] == self.ftp_expected:
                break
        if r["opcode"] != F.OP_ACK:
            self._ftp_failed(f"OpenFileRO NAK {tuple(r['data'])}")
            return None
        if r["size"] != 4:
            self._ftp_failed(f"OpenFileRO ACK of size {r['size']}, not 4")
            return None
        session = r["session"]
        (file_size,) = struct.unpack("<I", r["data"])
        self.ftp_file_size = file_size
        buf = bytearray()
        missing: list[tuple[int, int]] = []
        expected_offset, retries = 0, 0

        def burst(repeat: bool = False) -> None:  # _burstReadFileWorker
            self._ftp_send(F.OP_BURST_READ_FILE, session=session, offset=expected_offset,
                           size=F.DATA_MAX, repeat=repeat)

        def write(offset: int, data: bytes) -> None:
            if len(buf) < offset:
                buf.extend(bytes(offset - len(buf)))
            buf[offset:offset + len(data)] = data

        burst()
        while True:  # _burstReadFileAckOrNak / _burstReadFileTimeout
            r = self._ftp_reply()
            if r is None:
                retries += 1
                self.warnings.append(f"MAVFTP: BurstReadFile timed out at offset "
                                     f"{expected_offset} (QGC retries, {retries}/3)")
                if retries > FTP_MAX_RETRY:
                    self._ftp_failed("BurstReadFile retries exceeded")
                    return None
                burst(repeat=True)
                continue
            if r["req_opcode"] != F.OP_BURST_READ_FILE or r["session"] != session:
                continue
            if r["opcode"] == F.OP_ACK and r["offset"] in lose - lost:
                lost.add(r["offset"])
                self.ftp_log[-1] += " (lost on purpose)"
                continue
            if r["opcode"] == F.OP_ACK:
                if r["seq"] < self.ftp_expected:
                    continue
                if r["offset"] != expected_offset:
                    if r["offset"] < expected_offset:
                        continue
                    missing.append((expected_offset, r["offset"] - expected_offset))
                write(r["offset"], r["data"])
                expected_offset = r["offset"] + r["size"]
                if r["burst_complete"]:
                    self.ftp_expected = r["seq"]
                    retries = 0
                    burst()
                else:
                    self.ftp_expected = (r["seq"] + 1) & 0xFFFF
                continue
            if r["data"][:1] != bytes((F.ERR_EOF,)):
                self._ftp_failed(f"BurstReadFile NAK {tuple(r['data'])}")
                return None
            if r["seq"] != self.ftp_expected:  # EOF out of sequence: data is missing
                self.warnings.append(f"MAVFTP: EndOfFile NAK with sequence {r['seq']}, "
                                     f"{self.ftp_expected} expected (QGC bursts again)")
                self.ftp_expected = r["seq"]
                retries = 0
                burst()
                continue
            break
        if missing:
            self.warnings.append(f"MAVFTP: the bursts left holes {missing} (QGC reads them "
                                 "with ReadFile)")
        for offset, count in missing:  # _fillMissingBlocksWorker
            while count > 0:
                n = min(F.DATA_MAX, count)
                for attempt in range(FTP_MAX_RETRY + 1):
                    self._ftp_send(F.OP_READ_FILE, session=session, offset=offset, size=n,
                                   repeat=attempt > 0)
                    r = self._ftp_reply()
                    while r is not None and not (r["req_opcode"] == F.OP_READ_FILE
                                                 and r["seq"] == self.ftp_expected):
                        r = self._ftp_reply()
                    if r is not None:
                        break
                if r is None or r["opcode"] != F.OP_ACK or r["offset"] != offset \
                        or r["size"] == 0:
                    self._ftp_failed(f"ReadFile at {offset}: {r}")
                    return None
                write(offset, r["data"])
                offset, count = offset + r["size"], count - r["size"]
        # _resetSessionsBegin / _resetSessionsAckOrNak / _resetSessionsTimeout
        self._ftp_send(F.OP_RESET_SESSIONS)
        while True:
            r = self._ftp_reply()
            if r is None:
                self.warnings.append("MAVFTP: ResetSessions unanswered (QGC: 'Downloaded "
                                     "file, but no response while resetting remote "
                                     "sessions')")
                break
            if r["req_opcode"] == F.OP_RESET_SESSIONS and r["seq"] == self.ftp_expected:
                if r["opcode"] != F.OP_ACK:
                    self.warnings.append(f"MAVFTP: ResetSessions NAK {tuple(r['data'])}")
                break
        if len(buf) != file_size:  # checksize=false: QGC does not check, but it should fit
            self.warnings.append(f"MAVFTP: {len(buf)} bytes downloaded, OpenFileRO said "
                                 f"{file_size}")
        return bytes(buf)

    def parameters_by_ftp(self) -> dict[str, tuple[float, int]]:
        """ParameterManager::refreshAllParameters for an ArduPilot vehicle: the file,
        parsed as _parseParamFile does; name -> (value, MAV_PARAM_TYPE)."""
        data = self.ftp_download("@PARAM/param.pck")
        if data is None:
            return {}
        try:
            return qgc_parse_param_file(data)
        except ValueError as exc:
            self.warnings.append(f"_parseParamFile: Error: {exc} (QGC: PARAM_REQUEST_LIST "
                                 "after 5 s)")
            return {}

    # ------------------------------------------------------------------ PARAM_*
    def parameters(self) -> dict[str, Any]:
        """The fallback: ParameterManager::refreshAllParameters with _tryftp false
        (PARAM_REQUEST_LIST), then the missing indices one by one; name -> PARAM_VALUE."""
        self.c.mav.param_request_list_send(1, M.MAV_COMP_ID_ALL)
        got: dict[int, Any] = {}
        count = None
        quiet_until = time.monotonic() + 10.0
        while time.monotonic() < quiet_until:
            m = self.pump("PARAM_VALUE", None, 1.0)
            if m is None:
                if count is not None:
                    break
                continue
            if count is None:
                count = m.param_count
            elif m.param_count != count:
                self.warnings.append(f"PARAM_VALUE {m.param_id}: param_count {m.param_count} "
                                     f"!= {count} (QGC restarts the download)")
            got[m.param_index] = m
            if count is not None and len(got) >= count:
                break
            quiet_until = time.monotonic() + 3.0
        if count is None:
            self.unanswered.append("PARAM_REQUEST_LIST: no PARAM_VALUE")
            return {}
        for index in range(count):
            for _ in range(3):
                if index in got:
                    break
                self.c.mav.param_request_read_send(1, 1, b"", index)
                m = self.pump("PARAM_VALUE", lambda m, i=index: m.param_index == i, 1.0)
                if m is not None:
                    got[index] = m
            if index not in got:
                self.unanswered.append(f"PARAM_REQUEST_READ index {index}: no PARAM_VALUE "
                                       "(QGC: unable to retrieve the full set of parameters)")
        return {m.param_id: m for m in got.values()}

    def plan(self, mission_type: int) -> list[Any]:
        """PlanManager::loadFromVehicle for one mission type."""
        name = {0: "mission", 1: "geofence", 2: "rally points"}[mission_type]
        self.c.mav.mission_request_list_send(1, 1, mission_type)
        count = self.pump("MISSION_COUNT", lambda m: m.mission_type == mission_type, 3.0)
        if count is None:
            self.unanswered.append(f"{name}: MISSION_REQUEST_LIST without MISSION_COUNT")
            return []
        items = []
        for seq in range(count.count):
            self.c.mav.mission_request_int_send(1, 1, seq, mission_type)
            item = self.pump("MISSION_ITEM_INT",
                             lambda m, s=seq: m.seq == s and m.mission_type == mission_type,
                             3.0)
            if item is None:
                self.unanswered.append(f"{name}: MISSION_REQUEST_INT {seq} unanswered")
                return items
            items.append(item)
        self.c.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
        return items


def _param(params: dict[str, float], name: str) -> float:
    return params[REMAP_V4_7.get(name, name)]


def _setup_incomplete(params: dict[str, float]) -> list[str]:
    """The components whose setupComplete() is false, as QGroundControl computes it."""
    out = []
    if _param(params, "FRAME_CLASS") == 0:  # APMAirframeComponent::setupComplete
        out.append("Frame: FRAME_CLASS is 0")
    # APMRadioComponent::setupComplete
    maps = [int(_param(params, n)) for n in ("RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_YAW",
                                               "RCMAP_THROTTLE")]
    if any(ch <= 0 for ch in maps):
        out.append(f"Radio: an RCMAP_* is 0 ({maps})")
    elif all(_param(params, f"RC{ch}_MIN") == 1100 and _param(params, f"RC{ch}_MAX") == 1900
             and _param(params, f"RC{ch}_TRIM") == 1500 for ch in maps):
        out.append("Radio: the mapped channels are uncalibrated (1100/1900/1500)")
    # APMSensorsComponent::compassSetupNeeded / accelSetupNeeded
    for k, suffix in enumerate(("", "2", "3")):
        if _param(params, f"COMPASS_DEV_ID{suffix}") == 0 \
                or _param(params, f"COMPASS_USE{suffix}") == 0:
            continue
        if any(_param(params, f"COMPASS_OFS{suffix}_{a}") == 0 for a in "XYZ"):
            out.append(f"Sensors: compass {k + 1} uncalibrated")
    if all(_param(params, f"INS_ACCOFFS_{a}") == 0 for a in "XYZ"):
        out.append("Sensors: accelerometer uncalibrated")
    if int(_param(params, "BATT_CAPACITY")) == 0:  # APMPowerComponent::setupComplete
        out.append("Power: BATT_CAPACITY is 0")
    return out


@pytest.fixture()
def connected():
    """The emulator sending to QGroundControl's UDP port; QGC listens there."""
    port = free_udp_port()
    with VehicleProcess(out_port=port) as v:
        qgc = Qgc(port)
        try:
            yield v, qgc
        finally:
            qgc.close()


def test_qgroundcontrol_connects_with_every_request_answered_and_no_warning(connected):
    v, qgc = connected
    hb = qgc.pump("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 40.0)
    assert hb is not None, "no heartbeat:\n" + v.log_text()
    t0 = time.monotonic()  # QGC's vehicle is created at the first heartbeat
    # APMFirmwarePluginFactory / ArduCopterFirmwarePlugin: picked by autopilot and type
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == M.MAV_TYPE_QUADROTOR

    # APMFirmwarePlugin::initializeStreamRates
    for stream, hz in STREAM_RATES:
        qgc.c.mav.request_data_stream_send(1, 1, stream, hz, 1)
    for what, msg_id in (("HOME_POSITION", M.MAVLINK_MSG_ID_HOME_POSITION),
                         ("EXTENDED_SYS_STATE", M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)):
        ack = qgc.command(f"SET_MESSAGE_INTERVAL {what}", M.MAV_CMD_SET_MESSAGE_INTERVAL,
                          msg_id, 1_000_000)
        assert ack is None or ack.result == M.MAV_RESULT_ACCEPTED, (what, ack)

    # InitialConnectStateMachine: AUTOPILOT_VERSION
    av = qgc.request_message("AUTOPILOT_VERSION", M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                             "AUTOPILOT_VERSION")
    assert av is not None, qgc.unanswered
    version = ((av.flight_sw_version >> 24) & 0xFF, (av.flight_sw_version >> 16) & 0xFF,
               (av.flight_sw_version >> 8) & 0xFF)
    assert version == (4, 7, 0)  # remapV4_7 applies (highest minor 7 for major 4)
    if av.flight_sw_version & 0xFF == M.FIRMWARE_VERSION_TYPE_OFFICIAL:
        qgc.warnings.append("4.7.0 OFFICIAL: 'Vehicle is not running latest stable "
                            "firmware!' once 4.7.x is released")
    caps = av.capabilities
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
                M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY):
        assert caps & bit, bit

    # ComponentInformationManager, StandardModes: answered (UNSUPPORTED → QGC falls back;
    # ACCEPTED metadata would send QGC to its mftp:// URI, which is not replayed here)
    for what, msg_id in (("COMPONENT_METADATA", COMPONENT_METADATA_ID),
                         ("COMPONENT_INFORMATION", 395)):
        ack = qgc.request_message(what, msg_id, None)
        assert ack is None or ack.result != M.MAV_RESULT_ACCEPTED, (what, ack)
    qgc.request_message("AVAILABLE_MODES", 435, None)

    # ParameterManager (ArduPilot: MAVFTP @PARAM/param.pck)
    t_params = time.monotonic()
    typed = qgc.parameters_by_ftp()
    params_s = time.monotonic() - t_params
    assert typed, "\n".join(qgc.unanswered + qgc.warnings)
    params = {name: value for name, (value, _) in typed.items()}
    maps = [int(params.get(n, 0)) for n in ("RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_YAW",
                                            "RCMAP_THROTTLE")]
    wanted = list(READ_UNGUARDED) + [f"RC{ch}_{k}" for ch in maps if ch > 0
                                     for k in ("MIN", "MAX", "TRIM")]
    missing = sorted({REMAP_V4_7.get(n, n) for n in wanted} - set(params))
    if missing:
        qgc.warnings.append(f"Parameters are missing from firmware: {', '.join(missing)}")
    else:
        qgc.warnings += [f"One or more vehicle components require setup prior to flight: "
                         f"{why}" for why in _setup_incomplete(params)]

    # PlanManager: mission (ArduPilot's item 0 is home), geofence, rally points
    mission = qgc.plan(M.MAV_MISSION_TYPE_MISSION)
    assert mission and mission[0].seq == 0, qgc.unanswered
    qgc.plan(M.MAV_MISSION_TYPE_FENCE)
    qgc.plan(M.MAV_MISSION_TYPE_RALLY)
    connect_s = time.monotonic() - t0
    print(f"QGC connect sequence: {connect_s:.2f} s wall, {len(params)} parameters by "
          f"MAVFTP in {params_s:.2f} s, {len(mission)} mission items")

    # the fallback (PARAM_REQUEST_LIST, QGC's path when the FTP download fails) gives the
    # same set: same names, values and types (a parameter file saved on one path and
    # loaded on the other would otherwise be refused: readParametersFromStream's "type
    # mismatch")
    t_list = time.monotonic()
    listed = qgc.parameters()
    print(f"fallback PARAM_REQUEST_LIST: {len(listed)} parameters in "
          f"{time.monotonic() - t_list:.2f} s")
    assert set(listed) == set(typed), sorted(set(listed) ^ set(typed))
    for name, (value, mav_type) in typed.items():
        pv = listed[name]
        assert pv.param_type == mav_type, (name, pv.param_type, mav_type)
        assert float(pv.param_value) == value or abs(float(pv.param_value) - value) \
            <= 1e-6 * max(1.0, abs(value)), (name, pv.param_value, value)

    # the streams QGC set up keep coming (else it sets them up again every 10 s)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        qgc.pump(None, None, 0.5)
    for kind in ("HOME_POSITION", "EXTENDED_SYS_STATE", "BATTERY_STATUS", "SYS_STATUS",
                 "GLOBAL_POSITION_INT", "ATTITUDE"):
        last = qgc.seen.get(kind)
        if last is None or time.monotonic() - last > 2.5:
            qgc.unanswered.append(f"{kind} not streamed after QGC's requests")

    assert not qgc.unanswered, "\n".join(qgc.unanswered) + "\n" + v.log_text()[-3000:]
    assert not qgc.warnings, "\n".join(qgc.warnings)
    assert connect_s < 60.0, connect_s

    # Parameters > Refresh (refreshAllParameters: MAVFTP again) on a lossy link: a packet
    # lost inside the burst is read again with ReadFile; losing the last one makes the
    # EndOfFile NAK arrive out of sequence and QGC bursts again from where it is. The
    # same file, and nothing worse than those two recoveries.
    last_offset = (qgc.ftp_file_size - 1) // F.DATA_MAX * F.DATA_MAX
    again = qgc.ftp_download("@PARAM/param.pck", lose=frozenset({F.DATA_MAX, last_offset}))
    assert again is not None, "\n".join(qgc.warnings)
    assert qgc_parse_param_file(again).keys() == typed.keys()
    kinds = sorted({w.split(" (")[0].split(" with sequence")[0] for w in qgc.warnings})
    assert kinds == ["MAVFTP: EndOfFile NAK", f"MAVFTP: the bursts left holes "
                     f"[({F.DATA_MAX}, {F.DATA_MAX})]"], "\n".join(qgc.warnings
                                                               + qgc.ftp_log[-30:])


def test_the_emulators_param_files_pass_qgcs_parser() -> None:
    """pack_params' output as _parseParamFile takes it: the whole store with and without
    defaults, and names that share prefixes up to 16 characters; what QGC refuses
    (a slice: num_params != total_params; a VECTOR3F or GROUP type) is refused."""
    from mavquad.flightcore.params import ParamDef, ParamStore
    from mavquad.simulation import SimConfig, Simulation

    store = Simulation(SimConfig(sensors="perfect")).fc.params
    tricky = ParamStore([ParamDef("PID_Z_IMAX", 1.0, 0, 5, "", "a"),
                         ParamDef("PID_Z", 2.0, 0, 5, "", "b"),
                         ParamDef("PID_Z_P", -3, -5, 5, "", "c", is_int=True),
                         ParamDef("ABCDEFGHIJKLMNOP", 4.0, 0, 5, "", "d"),
                         ParamDef("ABCDEFGHIJKLMNOQ", 5.0, 0, 5, "", "e")])
    tricky.set("PID_Z_P", 4, save=False)
    for s in (store, tricky):
        for with_defaults in (False, True):
            data = F.pack_params(s, with_defaults=with_defaults)
            parsed = qgc_parse_param_file(data)
            _magic, _num, _total, entries = F.unpack_params(data)
            assert list(parsed) == s.names()
            assert [(e.value, PCK_TYPES[e.ptype][1]) for e in entries] \
                == list(parsed.values())
    with pytest.raises(ValueError, match="total_params != num_params"):
        qgc_parse_param_file(F.pack_params(store, start=1))
    bad = bytearray(F.pack_params(tricky))
    bad[6] = (bad[6] & 0xF0) | 5  # AP_PARAM_VECTOR3F
    with pytest.raises(ValueError, match="type is out of range"):
        qgc_parse_param_file(bytes(bad))
    with pytest.raises(ValueError, match="unexpected EOF"):
        qgc_parse_param_file(F.pack_params(tricky)[:-7])  # the last entry
