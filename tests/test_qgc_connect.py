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
  REQUEST_MESSAGE AVAILABLE_MODES), all parameters (ParameterManager: PARAM_REQUEST_LIST,
  then PARAM_REQUEST_READ by index for what is missing), then the mission, geofence and
  rally point lists (PlanManager: MISSION_REQUEST_LIST, MISSION_REQUEST_INT per item,
  MISSION_ACK), the last two because AUTOPILOT_VERSION claims MISSION_FENCE and
  MISSION_RALLY.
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

import time
from typing import Any

import pytest
from bridge_harness import M, Vehicle, free_udp_port
from pymavlink import mavutil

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

    def parameters(self) -> dict[str, float]:
        """ParameterManager::refreshAllParameters, then the missing indices one by one."""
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
        return {m.param_id: float(m.param_value) for m in got.values()}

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
    with Vehicle(out_port=port) as v:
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

    # ComponentInformationManager, StandardModes: answered (UNSUPPORTED → QGC falls back)
    qgc.request_message("COMPONENT_METADATA", COMPONENT_METADATA_ID, None)
    qgc.request_message("COMPONENT_INFORMATION", 395, None)
    qgc.request_message("AVAILABLE_MODES", 435, None)

    # ParameterManager
    params = qgc.parameters()
    assert params, qgc.unanswered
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
    print(f"QGC connect sequence: {connect_s:.2f} s wall, {len(params)} parameters, "
          f"{len(mission)} mission items")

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
