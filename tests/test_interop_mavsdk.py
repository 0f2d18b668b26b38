"""MAVSDK 4.x (the native ``mavsdk`` binding, asyncio API) flies the emulator over UDP, as
a user's offboard script would: discovery, health, arm/disarm, take-off, offboard
position control, hold, goto_location, return-to-launch altitude, parameters (float and
int, a controller switched in flight), mission_raw upload/download and a mission flown
in AUTO, land.

MAVSDK 4.x is not the gRPC MAVSDK-Python of 3.x: there is no ``mavsdk_server`` and no
``System().connect(system_address=...)``; a ``Mavsdk(Configuration)`` takes
``add_any_connection("udpin://HOST:PORT")``, ``first_autopilot()`` gives the system and
each plugin is built on it (``TelemetryAsync(system)``).

MAVSDK listens (``udpin://127.0.0.1:P``) on the emulator's first ``--out`` port, so the
vehicle must speak first (SPEC §6). A passive pymavlink :class:`Monitor` on a second
``--out`` port checks the raw side: ArduCopter mode numbers, altitudes, STATUSTEXT.

The tests of this module are the steps of one flight and run in file order on one
emulator and one MAVSDK instance (one asyncio loop kept across tests, since there is no
pytest-asyncio); a failed step makes the later ones fail too, so read the first failure.
Speed-up 2: MAVSDK's own time-outs are wall-clock (command ACK 0.5 s x 3, heartbeat
loss 3 s), which 2x leaves ample room for."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from typing import Any

import pytest

from mavquad.pytest_plugin import EmulatorProcess, M, Monitor

mavsdk = pytest.importorskip("mavsdk", minversion="4.0")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import (  # noqa: E402
    FlightMode,
    LandedState,
    TelemetryAsync,
)
from mavsdk.autopilot import Autopilot  # noqa: E402
from mavsdk.vehicle import Vehicle as VehicleType  # noqa: E402

pytestmark = pytest.mark.slow

SPEEDUP = 2
HOME = (47.397742, 8.545594, 488.0)  # the emulator's default --home
TAKEOFF_ALT_M = 5.0
OFFBOARD_TARGET_NED = (5.0, 0.0, -5.0)
CRUISE_ALT_M = 6.0  # after goto_location

FIGURES: dict[str, float] = {}
"""Measured figures, printed at the end of the module (seen with pytest -s)."""


class Flight:
    """One emulator, one Monitor, one Mavsdk and its plugins, one asyncio loop."""

    def __init__(self) -> None:
        self.emu = EmulatorProcess(speedup=SPEEDUP, n_out=2)
        self.loop = asyncio.new_event_loop()
        self.monitor: Monitor | None = None
        self.sdk: Any = None
        self.system: Any = None
        self.tel: Any = None
        self.action: Any = None
        self.offboard: Any = None
        self.param: Any = None
        self.mission: Any = None
        self.connected_wall_s: float | None = None

    def run(self, coro: Coroutine[Any, Any, Any], timeout: float) -> Any:
        """Run ``coro`` on the flight's loop, at most ``timeout`` wall seconds."""
        return self.loop.run_until_complete(asyncio.wait_for(coro, timeout))

    def explain(self) -> str:
        modes = self.monitor.custom_modes() if self.monitor else []
        texts = self.monitor.texts()[-15:] if self.monitor else []
        return (f"\n  heartbeat custom_mode sequence: {modes}\n  STATUSTEXT: {texts}"
                f"\n  emulator log:\n{self.emu.log_tail(25)}")

    def close(self) -> None:
        for plugin in (self.offboard, self.mission, self.param, self.action, self.tel):
            if plugin is not None:
                with contextlib.suppress(Exception):
                    plugin.destroy()
        if self.sdk is not None:
            with contextlib.suppress(Exception):
                self.sdk.destroy()
        with contextlib.suppress(Exception):
            self.loop.run_until_complete(self.loop.shutdown_asyncgens())
            self.loop.run_until_complete(self.loop.shutdown_default_executor())
        self.loop.close()
        if self.monitor is not None:
            self.monitor.close()
        self.emu.cleanup()


@pytest.fixture(scope="module")
def flight():
    f = Flight()
    f.emu.start()
    f.monitor = Monitor(f.emu.out_ports[1])
    try:
        yield f
    finally:
        modes = f.monitor.custom_modes()
        f.close()
        print(f"\nheartbeat custom_mode sequence seen by the monitor: {modes}")
        if FIGURES:
            print("\nMAVSDK figures (wall seconds, speed-up "
                  f"{SPEEDUP}): " + ", ".join(f"{k} {v:.2f}" for k, v in FIGURES.items()))


def _show(item: Any) -> Any:
    if hasattr(item, "position") and hasattr(item.position, "__dict__"):
        return vars(item.position)
    return vars(item) if hasattr(item, "__dict__") else item


async def first(agen: AsyncIterator[Any], cond: Callable[[Any], bool], timeout: float) -> Any:
    """The first item of a MAVSDK subscription satisfying ``cond`` (unsubscribes after);
    AssertionError with the last item seen if none does within ``timeout`` wall s."""
    seen: list[Any] = []

    async def scan() -> Any:
        async with contextlib.aclosing(agen):  # type: ignore[type-var]
            async for item in agen:
                seen[:] = [item]
                if cond(item):
                    return item
        raise AssertionError("subscription ended")

    try:
        return await asyncio.wait_for(scan(), timeout)
    except TimeoutError:
        last = _show(seen[0]) if seen else "nothing at all"
        raise AssertionError(f"no update satisfied the condition in {timeout:g} s; "
                             f"last: {last}") from None


async def samples(agen: AsyncIterator[Any], seconds: float) -> list[Any]:
    """Every item of a subscription for ``seconds`` wall seconds."""
    out: list[Any] = []

    async def collect() -> None:
        async with contextlib.aclosing(agen):  # type: ignore[type-var]
            async for item in agen:
                out.append(item)

    with contextlib.suppress(asyncio.TimeoutError):
        await asyncio.wait_for(collect(), seconds)
    return out


def _need(flight: Flight) -> None:
    if flight.system is None:
        pytest.fail("no system discovered (see test_connect_and_discover)")


# --------------------------------------------------------------------------- steps


def test_connect_and_discover(flight: Flight) -> None:
    async def go() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        flight.sdk = Mavsdk(cfg)
        await flight.sdk.add_any_connection(f"udpin://127.0.0.1:{flight.emu.out_port}")
        system = await flight.sdk.first_autopilot(timeout_s=45.0)
        assert system is not None, "MAVSDK found no autopilot" + flight.explain()
        flight.connected_wall_s = time.monotonic()
        FIGURES["process_start_to_discovered_s"] = \
            flight.connected_wall_s - flight.emu.started_wall_s
        flight.system = system
        # connection state (4.x: is_connected(); its subscription only reports changes)
        assert await system.is_connected()
        assert await system.has_autopilot()
        assert await system.get_system_id() == 1
        assert 1 in await system.component_ids()
        assert await system.autopilot_type() == Autopilot.ARDUPILOT
        assert await system.vehicle_type() == VehicleType.MULTICOPTER
        flight.tel = TelemetryAsync(system)
        flight.action = ActionAsync(system)
        flight.offboard = OffboardAsync(system)
        flight.param = ParamAsync(system)
        flight.mission = MissionRawAsync(system)

    flight.run(go(), 60.0)


def test_health_all_ok_and_home(flight: Flight) -> None:
    _need(flight)
    tel = flight.tel

    async def go() -> None:
        t0 = flight.connected_wall_s or time.monotonic()
        h = await first(tel.subscribe_health(),
                        lambda h: h.is_global_position_ok and h.is_home_position_ok
                        and h.is_armable, 60.0)
        FIGURES["discovered_to_health_ok_s"] = time.monotonic() - t0
        assert h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
        assert h.is_magnetometer_calibration_ok and h.is_local_position_ok
        await first(tel.subscribe_health_all_ok(), bool, 10.0)
        FIGURES["discovered_to_health_all_ok_s"] = time.monotonic() - t0
        FIGURES["process_start_to_health_all_ok_s"] = time.monotonic() \
            - flight.emu.started_wall_s
        home = await tel.home()  # the cached value (HOME_POSITION is sent on change/request)
        assert home.latitude_deg == pytest.approx(HOME[0], abs=2e-6)
        assert home.longitude_deg == pytest.approx(HOME[1], abs=2e-6)
        assert home.absolute_altitude_m == pytest.approx(HOME[2], abs=1.0)
        pos = await first(tel.subscribe_position(), lambda p: p.latitude_deg != 0.0, 10.0)
        assert pos.latitude_deg == pytest.approx(HOME[0], abs=1e-5)
        assert abs(pos.relative_altitude_m) < 0.5
        assert not await tel.armed()
        assert await first(tel.subscribe_landed_state(), lambda s: True, 10.0) \
            == LandedState.ON_GROUND

    flight.run(go(), 90.0)


def test_arm_and_disarm_on_the_ground(flight: Flight) -> None:
    _need(flight)
    tel, action = flight.tel, flight.action

    async def go() -> None:
        await action.arm()
        await first(tel.subscribe_armed(), bool, 10.0)
        hb = flight.monitor.wait("HEARTBEAT",
                                 lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10.0)
        assert hb is not None, "armed never seen in HEARTBEAT.base_mode" + flight.explain()
        await action.disarm()
        await first(tel.subscribe_armed(), lambda a: not a, 10.0)

    flight.run(go(), 40.0)


def test_takeoff_to_5m(flight: Flight) -> None:
    _need(flight)
    tel, action = flight.tel, flight.action

    async def go() -> None:
        await action.arm()
        await first(tel.subscribe_armed(), bool, 10.0)
        await action.set_takeoff_altitude(TAKEOFF_ALT_M)
        assert await action.get_takeoff_altitude() == pytest.approx(TAKEOFF_ALT_M)
        t0 = time.monotonic()
        await action.takeoff()  # DO_SET_MODE(GUIDED) + NAV_TAKEOFF(param7 = 5)
        p = await first(tel.subscribe_position(),
                        lambda p: abs(p.relative_altitude_m - TAKEOFF_ALT_M) < 0.3, 60.0)
        FIGURES["takeoff_command_to_5m_s"] = time.monotonic() - t0
        assert abs(p.latitude_deg - HOME[0]) < 1e-5 and abs(p.longitude_deg - HOME[1]) < 1e-5
        assert await first(tel.subscribe_in_air(), bool, 10.0)
        # it holds there (not an overshoot passing through)
        alts = [s.relative_altitude_m for s in await samples(tel.subscribe_position(), 2.0)]
        assert alts and max(abs(a - TAKEOFF_ALT_M) for a in alts) < 0.4, alts
        mode = await first(tel.subscribe_flight_mode(), lambda m: True, 10.0)
        assert mode == FlightMode.OFFBOARD  # how MAVSDK names ArduCopter's GUIDED
        assert flight.monitor.latest["HEARTBEAT"].custom_mode == 4

    flight.run(go(), 120.0)


def test_offboard_position_ned_then_hold(flight: Flight) -> None:
    _need(flight)
    tel, action, offboard = flight.tel, flight.action, flight.offboard
    n, e, d = OFFBOARD_TARGET_NED

    def near(pv: Any, tol: float) -> bool:
        p = pv.position
        return math.dist((p.north_m, p.east_m, p.down_m), (n, e, d)) < tol

    async def go() -> None:
        # a setpoint must stream before start (MAVSDK then repeats it at 20 Hz)
        await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -TAKEOFF_ALT_M, 0.0))
        await offboard.start()
        assert await offboard.is_active()
        await offboard.set_position_ned(PositionNedYaw(n, e, d, 0.0))
        t0 = time.monotonic()
        pv = await first(tel.subscribe_position_velocity_ned(), lambda pv: near(pv, 0.3), 60.0)
        FIGURES["offboard_to_5_0_-5_s"] = time.monotonic() - t0
        assert pv.position.down_m == pytest.approx(d, abs=0.3)
        got = await samples(tel.subscribe_position_velocity_ned(), 2.0)
        assert got and all(near(s, 0.5) for s in got), [vars(s.position) for s in got]
        lp = flight.monitor.latest["LOCAL_POSITION_NED"]
        assert math.dist((lp.x, lp.y, lp.z), (n, e, d)) < 0.5, lp
        await offboard.stop()
        assert not await offboard.is_active()
        await action.hold()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10.0)
        hb = flight.monitor.wait("HEARTBEAT", lambda m: m.custom_mode in (5, 17), 10.0)
        assert hb is not None, "hold is not BRAKE (17) or LOITER (5)" + flight.explain()
        got = await samples(tel.subscribe_position_velocity_ned(), 2.0)
        assert got and all(near(s, 0.6) for s in got), [vars(s.position) for s in got]

    flight.run(go(), 120.0)


def test_goto_location_and_set_current_speed(flight: Flight) -> None:
    """Action.goto_location (ArduPilot: DO_REPOSITION, altitude AMSL) and
    set_current_speed (DO_CHANGE_SPEED) while holding."""
    _need(flight)
    tel, action = flight.tel, flight.action
    n0, e0, _ = OFFBOARD_TARGET_NED
    lat = HOME[0] + (n0 + 5.0) / 111320.0
    lon = HOME[1]

    async def go() -> None:
        await action.set_current_speed(3.0)
        await action.goto_location(lat, lon, HOME[2] + 6.0, 0.0)
        p = await first(tel.subscribe_position(),
                        lambda p: abs(p.latitude_deg - lat) < 3e-6
                        and abs(p.longitude_deg - lon) < 4e-6
                        and abs(p.relative_altitude_m - 6.0) < 0.3, 60.0)
        assert abs(p.absolute_altitude_m - (HOME[2] + 6.0)) < 0.5
        # (that update may still be on the way in; once stopped it is there)
        lp = flight.monitor.wait("LOCAL_POSITION_NED",
                                 lambda m: math.hypot(m.vx, m.vy, m.vz) < 0.2, 30.0)
        assert lp is not None, "never came to rest" + flight.explain()
        assert math.dist((lp.x, lp.y, lp.z), (n0 + 5.0, 0.0, -6.0)) < 0.5, vars(lp)
        assert await tel.in_air()

    flight.run(go(), 90.0)


def test_return_to_launch_altitude(flight: Flight) -> None:
    """Action.get/set_return_to_launch_altitude: MAVSDK 4.x reads and writes ArduPilot's
    ``RTL_ALT_M`` (metres, ArduPilot 4.7's name; older ArduPilot: RTL_ALT in cm)."""
    _need(flight)
    action = flight.action

    async def go() -> None:
        alt = await action.get_return_to_launch_altitude()
        assert 1.0 <= alt <= 300.0
        await action.set_return_to_launch_altitude(20.0)
        assert await action.get_return_to_launch_altitude() == pytest.approx(20.0)
        await action.set_return_to_launch_altitude(alt)

    flight.run(go(), 60.0)


def test_params_float_int_and_controller_switch_in_flight(flight: Flight) -> None:
    _need(flight)
    tel, param = flight.tel, flight.param

    async def steady(seconds: float) -> list[float]:
        return [s.relative_altitude_m for s in await samples(tel.subscribe_position(), seconds)]

    async def go() -> None:
        p0 = await param.get_param_float("PID_RLL_P")
        assert math.isfinite(p0) and p0 > 0.0
        await param.set_param_float("PID_RLL_P", 3.0)
        assert await param.get_param_float("PID_RLL_P") == pytest.approx(3.0)
        await param.set_param_float("PID_RLL_P", p0)
        assert await param.get_param_float("PID_RLL_P") == pytest.approx(p0)
        # the declared types hold: CTRL_TYPE is an INT32, PID_RLL_P a REAL32
        with pytest.raises(ParamError) as err:
            await param.get_param_int("PID_RLL_P")
        assert err.value.result == ParamResult.WRONG_TYPE
        with pytest.raises(ParamError) as err:
            await param.get_param_float("CTRL_TYPE")
        assert err.value.result == ParamResult.WRONG_TYPE
        assert await param.get_param_int("CTRL_TYPE") == 0  # PID
        # switch the controller in flight: backstepping, sliding mode, back to PID
        for number in (1, 2, 0):
            await param.set_param_int("CTRL_TYPE", number)
            assert await param.get_param_int("CTRL_TYPE") == number
            alts = await steady(2.0)
            assert alts and max(abs(a - CRUISE_ALT_M) for a in alts) < 0.5, (number, alts)
            assert await tel.in_air()
        with pytest.raises(ParamError):
            await param.get_param_float("NO_SUCH_PARAM")
        # a refused value (out of range) is an error for MAVSDK and leaves the old one
        with pytest.raises(ParamError):
            await param.set_param_float("PID_RLL_P", -5.0)
        assert await param.get_param_float("PID_RLL_P") == pytest.approx(p0)
        allp = await param.get_all_params()
        names = {p.name for p in allp.int_params} | {p.name for p in allp.float_params}
        assert {"CTRL_TYPE", "PID_RLL_P", "WP_SPD"} <= names

    flight.run(go(), 120.0)


def _mission_items() -> list[Any]:
    """Home (item 0, ArduPilot's convention), take-off, two waypoints, land."""
    lat, lon = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
    dlat = int(20.0 / 111320.0 * 1e7)
    F = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    rows = [
        (M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 0, lat, lon, 0.0),
        (F, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 10.0),
        (F, M.MAV_CMD_NAV_WAYPOINT, 0, lat + dlat, lon, 10.0),
        (F, M.MAV_CMD_NAV_WAYPOINT, 0, lat + dlat, lon + dlat, 12.0),
        (F, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0.0),
    ]
    return [MissionItem(seq=i, frame=fr, command=cmd, current=int(i == 0), autocontinue=1,
                        param1=0.0, param2=p2, param3=0.0, param4=0.0, x=x, y=y, z=z,
                        mission_type=0)
            for i, (fr, cmd, p2, x, y, z) in enumerate(rows)]


def test_mission_raw_upload_and_download(flight: Flight) -> None:
    _need(flight)
    mission = flight.mission
    sent = _mission_items()

    async def go() -> None:
        await mission.upload_mission(sent)
        got = await mission.download_mission()
        assert len(got) == len(sent), [vars(i) for i in got]
        for a, b in zip(sent[1:], got[1:], strict=True):
            assert (b.seq, b.command, b.frame) == (a.seq, a.command, a.frame), vars(b)
            assert abs(b.x - a.x) <= 1 and abs(b.y - a.y) <= 1, vars(b)
            assert b.z == pytest.approx(a.z, abs=0.01), vars(b)
        assert got[0].command == M.MAV_CMD_NAV_WAYPOINT  # home
        assert abs(got[0].x - sent[0].x) < 100 and abs(got[0].y - sent[0].y) < 100

    flight.run(go(), 60.0)


def test_mission_uploaded_by_pymavlink_downloaded_by_mavsdk(flight: Flight) -> None:
    _need(flight)
    mission = flight.mission
    script = flight.emu.script_client()
    lat, lon = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
    items = [(M.MAV_CMD_NAV_WAYPOINT, lat, lon, 0.0),
             (M.MAV_CMD_NAV_WAYPOINT, lat + 900, lon, 7.0),
             (M.MAV_CMD_NAV_WAYPOINT, lat + 900, lon + 900, 7.0)]
    script.mav.mission_count_send(1, 1, len(items), 0)
    deadline = time.monotonic() + 20.0
    ack = None
    while time.monotonic() < deadline:
        req = script.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                                blocking=True, timeout=1.0)
        if req is None:
            continue
        if req.get_type() == "MISSION_ACK":
            ack = req
            break
        cmd, x, y, z = items[req.seq]
        script.mav.mission_item_int_send(1, 1, req.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                         cmd, 0, 1, 0, 0, 0, 0, x, y, z, 0)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack

    async def go() -> None:
        got = await mission.download_mission()
        assert len(got) == len(items), [vars(i) for i in got]
        assert [(i.x, i.y) for i in got[1:]] == [(x, y) for _, x, y, _ in items[1:]]
        assert [i.z for i in got[1:]] == pytest.approx([7.0, 7.0])

    flight.run(go(), 60.0)


MISSION_LEG_M = 8.0


def test_mission_raw_flown_in_flight(flight: Flight) -> None:
    """Upload home + two waypoints, start_mission (AUTO) from the hover, follow
    mission_progress to the end; the vehicle then holds at the last waypoint."""
    _need(flight)
    tel, mission = flight.tel, flight.mission
    lat, lon = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
    n1 = OFFBOARD_TARGET_NED[0] + 5.0 + MISSION_LEG_M  # north of the goto point
    dlat = int(n1 / 111320.0 * 1e7)
    dlon = int(MISSION_LEG_M / (111320.0 * math.cos(math.radians(HOME[0]))) * 1e7)
    F = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    rows = [(M.MAV_FRAME_GLOBAL_INT, lat, lon, 0.0), (F, lat + dlat, lon, CRUISE_ALT_M),
            (F, lat + dlat, lon + dlon, CRUISE_ALT_M)]
    items = [MissionItem(seq=i, frame=fr, command=M.MAV_CMD_NAV_WAYPOINT, current=int(i == 0),
                         autocontinue=1, param1=0.0, param2=1.0, param3=0.0, param4=0.0,
                         x=x, y=y, z=z, mission_type=0)
             for i, (fr, x, y, z) in enumerate(rows)]

    async def go() -> None:
        await mission.upload_mission(items)
        t0 = time.monotonic()
        await mission.start_mission()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION, 10.0)
        assert flight.monitor.wait("HEARTBEAT", lambda m: m.custom_mode == 3, 10.0), \
            flight.explain()
        seen: list[tuple[int, int]] = []

        def done(pr: Any) -> bool:
            seen.append((pr.current, pr.total))
            return pr.total == len(items) and pr.current == pr.total

        await first(mission.subscribe_mission_progress(), done, 90.0)
        FIGURES["mission_start_to_finished_s"] = time.monotonic() - t0
        # progress (from MISSION_CURRENT) and "finished" (from the last
        # MISSION_ITEM_REACHED) arrive in separate messages: give the second its moment
        finished = False
        for _ in range(30):
            finished = await mission.is_mission_finished()
            if finished:
                break
            await asyncio.sleep(0.1)
        assert finished, seen[-5:]
        assert flight.monitor.wait("MISSION_ITEM_REACHED", lambda m: m.seq == 2, 5.0), \
            flight.explain()
        lp = flight.monitor.wait("LOCAL_POSITION_NED",
                                 lambda m: math.hypot(m.vx, m.vy) < 0.3, 20.0)
        assert lp is not None
        assert math.dist((lp.x, lp.y), (n1, MISSION_LEG_M)) < 1.0, lp
        assert abs(-lp.z - CRUISE_ALT_M) < 0.5, lp
        assert await tel.in_air()

    flight.run(go(), 150.0)


def test_land_in_air_false_and_disarm(flight: Flight) -> None:
    _need(flight)
    tel, action = flight.tel, flight.action

    async def go() -> None:
        assert await tel.in_air()
        t0 = time.monotonic()
        await action.land()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 10.0)
        assert flight.monitor.wait("HEARTBEAT", lambda m: m.custom_mode == 9, 10.0) \
            is not None, flight.explain()
        await first(tel.subscribe_in_air(), lambda a: not a, 90.0)
        FIGURES["land_command_to_on_ground_s"] = time.monotonic() - t0
        await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 20.0)
        # ArduCopter's LAND disarms by itself at touchdown; a disarm then is harmless
        await first(tel.subscribe_armed(), lambda a: not a, 30.0)
        try:
            await action.disarm()
        except ActionError as exc:  # pragma: no cover  (reported, not required)
            pytest.fail(f"disarm of a landed, disarmed vehicle refused: {exc}")
        pos = await first(tel.subscribe_position(), lambda p: True, 10.0)
        assert abs(pos.relative_altitude_m) < 0.3
        lp = flight.monitor.latest["LOCAL_POSITION_NED"]
        n1 = OFFBOARD_TARGET_NED[0] + 5.0 + MISSION_LEG_M
        assert math.hypot(lp.x - n1, lp.y - MISSION_LEG_M) < 1.0, lp  # straight down
        assert flight.emu.alive()

    flight.run(go(), 150.0)
