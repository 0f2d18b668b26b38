# The examples' code below is kept as DroneKit wrote it (%-formatting, long lines, a bare
# except, an unused loop variable, a semicolon): the project's style rules are not applied to it.
# ruff: noqa: UP031, E501, E722, B007, E703
"""DroneKit-Python 2.9.2 flies its own documented examples against the emulator (another
process, ``python -m mavquad.cli run`` at a speed-up, home at ArduPilot SITL's default
CMAC field, where the examples' coordinates lie): ``vehicle_state``, ``simple_goto`` and
``mission_basic`` from dronekit-python's examples/ (tag v2.9.2), their code kept as
written. What differs, each marked ``# CHANGED`` in the code:

- the examples' argparse / dronekit_sitl start-up: the connection string is given;
- ``time.sleep`` is :class:`SimTime.sleep`, which waits for that many *simulated*
  seconds (the vehicle runs SPEEDUP times faster than the wall clock, more slowly when the
  machine is loaded) and stops a run that overruns its wall-clock budget;
- vehicle_state reads and writes THR_MIN and THR_MID, parameters of ArduCopter 3.3 that
  ArduCopter 4 no longer has; two harmless parameters of ArduCopter 4.7 (and of the
  emulator) stand in: RALLY_LIMIT_KM for THR_MIN and FENCE_ALT_MAX for THR_MID, with the
  same values; and ``parameters.iteritems()`` (Python 2) is ``items()``.

The two workarounds DroneKit 2.9.2 needs on Python 3.10+ are applied here only: the
``collections.MutableMapping`` alias and the ``future`` package (in the test extra).
Nothing in the emulator is special-cased for DroneKit: ``wait_ready`` and
``is_armable`` become true from the HEARTBEAT, GPS_RAW_INT and EKF_STATUS_REPORT that
any client gets. A passive pymavlink :class:`Monitor` on a second ``--out`` port checks
what the vehicle did."""

from __future__ import annotations

import collections
import collections.abc
import math
import time as _wall
from typing import Any

import pytest

from mavquad.pytest_plugin import EmulatorProcess, Monitor

if not hasattr(collections, "MutableMapping"):  # DroneKit 2.9.2 on Python >= 3.10
    collections.MutableMapping = collections.abc.MutableMapping  # type: ignore[attr-defined]

dronekit = pytest.importorskip("dronekit")
from dronekit import (  # noqa: E402
    Command,
    LocationGlobal,
    LocationGlobalRelative,
    VehicleMode,
    connect,
)
from pymavlink import mavutil  # noqa: E402

pytestmark = pytest.mark.slow

SPEEDUP = 5
CMAC = (-35.363261, 149.165230, 584.0)
"""ArduPilot SITL's default home (the examples' coordinates are around it)."""
BUDGET_S = 150.0
"""Wall-clock budget of one example [s] (it takes 15-40 s on an idle machine)."""
EARTH_R = 6378137.0


class SimTime:
    """Stands in for the examples' ``time`` module: ``sleep(s)`` lasts ``s`` seconds of
    the vehicle's clock (ATTITUDE.time_boot_ms on the monitor link), so the examples'
    "fly for 30 s" holds at any speed-up and load; past the wall-clock deadline it raises
    (a loop waiting for something that never comes ends the test instead of hanging)."""

    def __init__(self, monitor: Monitor, budget_s: float = BUDGET_S) -> None:
        self.monitor = monitor
        self.deadline = _wall.monotonic() + budget_s

    def now_s(self) -> float:
        m = self.monitor.latest.get("ATTITUDE")
        return -1.0 if m is None else m.time_boot_ms / 1000.0

    def sleep(self, s: float) -> None:
        t0 = self.now_s()
        while True:
            if _wall.monotonic() > self.deadline:
                raise TimeoutError("example overran its wall-clock budget")
            t = self.now_s()
            if t0 < 0.0 <= t:
                t0 = t
            if t0 >= 0.0 and t >= t0 + s:
                return
            _wall.sleep(0.02)


def _new_emulator() -> EmulatorProcess:
    emu = EmulatorProcess("--home=" + ",".join(str(v) for v in CMAC), speedup=SPEEDUP, n_out=2)
    emu.start()
    return emu


@pytest.fixture(scope="module")
def spares(request):
    """A fresh vehicle for every example, the next one started while the present one
    flies (a start takes seconds on a loaded machine)."""
    wanted = [sum(1 for it in request.session.items if it.module is request.module)]
    pool: list[EmulatorProcess] = []

    def take() -> EmulatorProcess:
        emu = pool.pop(0) if pool else _new_emulator()
        wanted[0] -= 1
        if wanted[0] > 0 and not pool:
            pool.append(_new_emulator())
        return emu
    try:
        yield take
    finally:
        for emu in pool:
            emu.cleanup()


@pytest.fixture
def rig(spares):
    emu = spares()
    mon = Monitor(emu.out_ports[1], keep=("GLOBAL_POSITION_INT", "MISSION_CURRENT",
                                          "EKF_STATUS_REPORT"))
    try:
        assert mon.wait("HEARTBEAT", timeout=40.0) is not None, emu.log_tail()
        yield emu, mon, SimTime(mon)
    finally:
        mon.close()
        emu.cleanup()


def _ne_m(m: Any) -> tuple[float, float]:
    """GLOBAL_POSITION_INT → metres north, east of CMAC."""
    dn = math.radians(m.lat * 1e-7 - CMAC[0]) * EARTH_R
    de = math.radians(m.lon * 1e-7 - CMAC[1]) * EARTH_R * math.cos(math.radians(CMAC[0]))
    return dn, de


def _history(mon: Monitor, mtype: str) -> list[Any]:
    with mon._cv:
        return [m for _, m in mon.history if m.get_type() == mtype]


def _explain(emu: EmulatorProcess, mon: Monitor, out: str = "") -> str:
    return (f"\n--- example output (tail):\n{out[-3000:]}\n--- custom modes: "
            f"{mon.custom_modes()}\n--- texts: {mon.texts()[-10:]}\n--- emulator log:\n"
            f"{emu.log_tail(20)}")


# --------------------------------------------------------------------------- the examples
# The bodies below are dronekit-python v2.9.2's examples/*/ *.py, from "Connect to the
# Vehicle" on; ``time`` is a SimTime (see the module docstring), print() is captured.


def vehicle_state(connection_string: str, time: SimTime) -> None:
    """examples/vehicle_state/vehicle_state.py"""
    # Connect to the Vehicle.
    #   Set `wait_ready=True` to ensure default attributes are populated before `connect()` returns.
    print("\nConnecting to vehicle on: %s" % connection_string)
    vehicle = connect(connection_string, wait_ready=True)

    vehicle.wait_ready('autopilot_version')

    # Get all vehicle attributes (state)
    print("\nGet all vehicle attribute values:")
    print(" Autopilot Firmware version: %s" % vehicle.version)
    print("   Major version number: %s" % vehicle.version.major)
    print("   Minor version number: %s" % vehicle.version.minor)
    print("   Patch version number: %s" % vehicle.version.patch)
    print("   Release type: %s" % vehicle.version.release_type())
    print("   Release version: %s" % vehicle.version.release_version())
    print("   Stable release?: %s" % vehicle.version.is_stable())
    print(" Autopilot capabilities")
    print("   Supports MISSION_FLOAT message type: %s" % vehicle.capabilities.mission_float)
    print("   Supports PARAM_FLOAT message type: %s" % vehicle.capabilities.param_float)
    print("   Supports MISSION_INT message type: %s" % vehicle.capabilities.mission_int)
    print("   Supports COMMAND_INT message type: %s" % vehicle.capabilities.command_int)
    print("   Supports PARAM_UNION message type: %s" % vehicle.capabilities.param_union)
    print("   Supports ftp for file transfers: %s" % vehicle.capabilities.ftp)
    print("   Supports commanding attitude offboard: %s" % vehicle.capabilities.set_attitude_target)
    print("   Supports commanding position and velocity targets in local NED frame: %s" % vehicle.capabilities.set_attitude_target_local_ned)
    print("   Supports set position + velocity targets in global scaled integers: %s" % vehicle.capabilities.set_altitude_target_global_int)
    print("   Supports terrain protocol / data handling: %s" % vehicle.capabilities.terrain)
    print("   Supports direct actuator control: %s" % vehicle.capabilities.set_actuator_target)
    print("   Supports the flight termination command: %s" % vehicle.capabilities.flight_termination)
    print("   Supports mission_float message type: %s" % vehicle.capabilities.mission_float)
    print("   Supports onboard compass calibration: %s" % vehicle.capabilities.compass_calibration)
    print(" Global Location: %s" % vehicle.location.global_frame)
    print(" Global Location (relative altitude): %s" % vehicle.location.global_relative_frame)
    print(" Local Location: %s" % vehicle.location.local_frame)
    print(" Attitude: %s" % vehicle.attitude)
    print(" Velocity: %s" % vehicle.velocity)
    print(" GPS: %s" % vehicle.gps_0)
    print(" Gimbal status: %s" % vehicle.gimbal)
    print(" Battery: %s" % vehicle.battery)
    print(" EKF OK?: %s" % vehicle.ekf_ok)
    print(" Last Heartbeat: %s" % vehicle.last_heartbeat)
    print(" Rangefinder: %s" % vehicle.rangefinder)
    print(" Rangefinder distance: %s" % vehicle.rangefinder.distance)
    print(" Rangefinder voltage: %s" % vehicle.rangefinder.voltage)
    print(" Heading: %s" % vehicle.heading)
    print(" Is Armable?: %s" % vehicle.is_armable)
    print(" System status: %s" % vehicle.system_status.state)
    print(" Groundspeed: %s" % vehicle.groundspeed)    # settable
    print(" Airspeed: %s" % vehicle.airspeed)    # settable
    print(" Mode: %s" % vehicle.mode.name)    # settable
    print(" Armed: %s" % vehicle.armed)    # settable

    # Get Vehicle Home location - will be `None` until first set by autopilot
    while not vehicle.home_location:
        cmds = vehicle.commands
        cmds.download()
        cmds.wait_ready()
        if not vehicle.home_location:
            print(" Waiting for home location ...")
    # We have a home location, so print it!
    print("\n Home location: %s" % vehicle.home_location)

    # Set vehicle home_location, mode, and armed attributes (the only settable attributes)

    print("\nSet new home location")
    # Home location must be within 50km of EKF home location (or setting will fail silently)
    # In this case, just set value to current location with an easily recognisable altitude (222)
    my_location_alt = vehicle.location.global_frame
    my_location_alt.alt = 222.0
    vehicle.home_location = my_location_alt
    print(" New Home Location (from attribute - altitude should be 222): %s" % vehicle.home_location)

    #Confirm current value on vehicle by re-downloading commands
    cmds = vehicle.commands
    cmds.download()
    cmds.wait_ready()
    print(" New Home Location (from vehicle - altitude should be 222): %s" % vehicle.home_location)

    print("\nSet Vehicle.mode = GUIDED (currently: %s)" % vehicle.mode.name)
    vehicle.mode = VehicleMode("GUIDED")
    while not vehicle.mode.name=='GUIDED':  #Wait until mode has changed
        print(" Waiting for mode change ...")
        time.sleep(1)

    # Check that vehicle is armable
    while not vehicle.is_armable:
        print(" Waiting for vehicle to initialise...")
        time.sleep(1)
        # If required, you can provide additional information about initialisation
        # using `vehicle.gps_0.fix_type` and `vehicle.mode.name`.

    #print "\nSet Vehicle.armed=True (currently: %s)" % vehicle.armed
    #vehicle.armed = True
    #while not vehicle.armed:
    #    print " Waiting for arming..."
    #    time.sleep(1)
    #print " Vehicle is armed: %s" % vehicle.armed

    # Add and remove and attribute callbacks

    #Define callback for `vehicle.attitude` observer
    last_attitude_cache = None
    def attitude_callback(self, attr_name, value):
        # `attr_name` - the observed attribute (used if callback is used for multiple attributes)
        # `self` - the associated vehicle object (used if a callback is different for multiple vehicles)
        # `value` is the updated attribute value.
        nonlocal last_attitude_cache  # CHANGED: `global` in the example's module scope
        # Only publish when value changes
        if value!=last_attitude_cache:
            print(" CALLBACK: Attitude changed to", value)
            last_attitude_cache=value

    print("\nAdd `attitude` attribute callback/observer on `vehicle`")
    vehicle.add_attribute_listener('attitude', attitude_callback)

    print(" Wait 2s so callback invoked before observer removed")
    time.sleep(2)

    print(" Remove Vehicle.attitude observer")
    # Remove observer added with `add_attribute_listener()` specifying the attribute and callback function
    vehicle.remove_attribute_listener('attitude', attitude_callback)

    # Add mode attribute callback using decorator (callbacks added this way cannot be removed).
    print("\nAdd `mode` attribute callback/observer using decorator")
    @vehicle.on_attribute('mode')
    def decorated_mode_callback(self, attr_name, value):
        # `attr_name` is the observed attribute (used if callback is used for multiple attributes)
        # `attr_name` - the observed attribute (used if callback is used for multiple attributes)
        # `value` is the updated attribute value.
        print(" CALLBACK: Mode changed to", value)

    print(" Set mode=STABILIZE (currently: %s) and wait for callback" % vehicle.mode.name)
    vehicle.mode = VehicleMode("STABILIZE")

    print(" Wait 2s so callback invoked before moving to next example")
    time.sleep(2)

    print("\n Attempt to remove observer added with `on_attribute` decorator (should fail)")
    try:
        vehicle.remove_attribute_listener('mode', decorated_mode_callback)
    except:
        print(" Exception: Cannot remove observer added using decorator")

    # Demonstrate getting callback on any attribute change
    def wildcard_callback(self, attr_name, value):
        print(" CALLBACK: (%s): %s" % (attr_name,value))

    print("\nAdd attribute callback detecting ANY attribute change")
    vehicle.add_attribute_listener('*', wildcard_callback)

    print(" Wait 1s so callback invoked before observer removed")
    time.sleep(1)

    print(" Remove Vehicle attribute observer")
    # Remove observer added with `add_attribute_listener()`
    vehicle.remove_attribute_listener('*', wildcard_callback)

    # Get/Set Vehicle Parameters
    # CHANGED: THR_MIN → RALLY_LIMIT_KM, THR_MID → FENCE_ALT_MAX (see the module docstring)
    print("\nRead and write parameters")
    print(" Read vehicle param 'RALLY_LIMIT_KM': %s" % vehicle.parameters['RALLY_LIMIT_KM'])

    print(" Write vehicle param 'RALLY_LIMIT_KM' : 10")
    vehicle.parameters['RALLY_LIMIT_KM']=10
    print(" Read new value of param 'RALLY_LIMIT_KM': %s" % vehicle.parameters['RALLY_LIMIT_KM'])

    print("\nPrint all parameters (iterate `vehicle.parameters`):")
    for key, value in vehicle.parameters.items():  # CHANGED: iteritems() is Python 2
        print(" Key:%s Value:%s" % (key,value))

    print("\nCreate parameter observer using decorator")
    # Parameter string is case-insensitive
    # Value is cached (listeners are only updated on change)
    # Observer added using decorator can't be removed.

    @vehicle.parameters.on_attribute('RALLY_LIMIT_KM')
    def decorated_thr_min_callback(self, attr_name, value):
        print(" PARAMETER CALLBACK: %s changed to: %s" % (attr_name, value))

    print("Write vehicle param 'RALLY_LIMIT_KM' : 20 (and wait for callback)")
    vehicle.parameters['RALLY_LIMIT_KM']=20
    for x in range(1,5):
        #Callbacks may not be updated for a few seconds
        if vehicle.parameters['RALLY_LIMIT_KM']==20:
            break
        time.sleep(1)

    #Callback function for "any" parameter
    print("\nCreate (removable) observer for any parameter using wildcard string")
    def any_parameter_callback(self, attr_name, value):
        print(" ANY PARAMETER CALLBACK: %s changed to: %s" % (attr_name, value))

    #Add observer for the vehicle's any/all parameters parameter (defined using wildcard string ``'*'``)
    vehicle.parameters.add_attribute_listener('*', any_parameter_callback)
    print(" Change FENCE_ALT_MAX and RALLY_LIMIT_KM parameters (and wait for callback)")
    vehicle.parameters['FENCE_ALT_MAX']=400
    vehicle.parameters['RALLY_LIMIT_KM']=30

    ## Reset variables to sensible values.
    print("\nReset vehicle attributes/parameters and exit")
    vehicle.mode = VehicleMode("STABILIZE")
    #vehicle.armed = False
    vehicle.parameters['RALLY_LIMIT_KM']=130
    vehicle.parameters['FENCE_ALT_MAX']=500

    #Close vehicle object before exiting script
    print("\nClose vehicle object")
    vehicle.close()

    print("Completed")


def simple_goto(connection_string: str, time: SimTime) -> None:
    """examples/simple_goto/simple_goto.py"""
    # Connect to the Vehicle
    print('Connecting to vehicle on: %s' % connection_string)
    vehicle = connect(connection_string, wait_ready=True)

    def arm_and_takeoff(aTargetAltitude):
        """
        Arms vehicle and fly to aTargetAltitude.
        """

        print("Basic pre-arm checks")
        # Don't try to arm until autopilot is ready
        while not vehicle.is_armable:
            print(" Waiting for vehicle to initialise...")
            time.sleep(1)

        print("Arming motors")
        # Copter should arm in GUIDED mode
        vehicle.mode = VehicleMode("GUIDED")
        vehicle.armed = True

        # Confirm vehicle armed before attempting to take off
        while not vehicle.armed:
            print(" Waiting for arming...")
            time.sleep(1)

        print("Taking off!")
        vehicle.simple_takeoff(aTargetAltitude)  # Take off to target altitude

        # Wait until the vehicle reaches a safe height before processing the goto
        #  (otherwise the command after Vehicle.simple_takeoff will execute
        #   immediately).
        while True:
            print(" Altitude: ", vehicle.location.global_relative_frame.alt)
            # Break and return from function just below target altitude.
            if vehicle.location.global_relative_frame.alt >= aTargetAltitude * 0.95:
                print("Reached target altitude")
                break
            time.sleep(1)

    arm_and_takeoff(10)

    print("Set default/target airspeed to 3")
    vehicle.airspeed = 3

    print("Going towards first point for 30 seconds ...")
    point1 = LocationGlobalRelative(-35.361354, 149.165218, 20)
    vehicle.simple_goto(point1)

    # sleep so we can see the change in map
    time.sleep(30)

    print("Going towards second point for 30 seconds (groundspeed set to 10 m/s) ...")
    point2 = LocationGlobalRelative(-35.363244, 149.168801, 20)
    vehicle.simple_goto(point2, groundspeed=10)

    # sleep so we can see the change in map
    time.sleep(30)

    print("Returning to Launch")
    vehicle.mode = VehicleMode("RTL")

    # Close vehicle object before exiting script
    print("Close vehicle object")
    vehicle.close()


def mission_basic(connection_string: str, time: SimTime) -> None:
    """examples/mission_basic/mission_basic.py"""
    # Connect to the Vehicle
    print('Connecting to vehicle on: %s' % connection_string)
    vehicle = connect(connection_string, wait_ready=True)

    def get_location_metres(original_location, dNorth, dEast):
        """
        Returns a LocationGlobal object containing the latitude/longitude `dNorth` and `dEast` metres from the
        specified `original_location`. The returned Location has the same `alt` value
        as `original_location`.

        The function is useful when you want to move the vehicle around specifying locations relative to
        the current vehicle position.
        The algorithm is relatively accurate over small distances (10m within 1km) except close to the poles.
        For more information see:
        http://gis.stackexchange.com/questions/2951/algorithm-for-offsetting-a-latitude-longitude-by-some-amount-of-meters
        """
        earth_radius=6378137.0 #Radius of "spherical" earth
        #Coordinate offsets in radians
        dLat = dNorth/earth_radius
        dLon = dEast/(earth_radius*math.cos(math.pi*original_location.lat/180))

        #New position in decimal degrees
        newlat = original_location.lat + (dLat * 180/math.pi)
        newlon = original_location.lon + (dLon * 180/math.pi)
        return LocationGlobal(newlat, newlon,original_location.alt)

    def get_distance_metres(aLocation1, aLocation2):
        """
        Returns the ground distance in metres between two LocationGlobal objects.

        This method is an approximation, and will not be accurate over large distances and close to the
        earth's poles. It comes from the ArduPilot test code:
        https://github.com/diydrones/ardupilot/blob/master/Tools/autotest/common.py
        """
        dlat = aLocation2.lat - aLocation1.lat
        dlong = aLocation2.lon - aLocation1.lon
        return math.sqrt((dlat*dlat) + (dlong*dlong)) * 1.113195e5

    def distance_to_current_waypoint():
        """
        Gets distance in metres to the current waypoint.
        It returns None for the first waypoint (Home location).
        """
        nextwaypoint = vehicle.commands.next
        if nextwaypoint==0:
            return None
        missionitem=vehicle.commands[nextwaypoint-1] #commands are zero indexed
        lat = missionitem.x
        lon = missionitem.y
        alt = missionitem.z
        targetWaypointLocation = LocationGlobalRelative(lat,lon,alt)
        distancetopoint = get_distance_metres(vehicle.location.global_frame, targetWaypointLocation)
        return distancetopoint

    def download_mission():
        """
        Download the current mission from the vehicle.
        """
        cmds = vehicle.commands
        cmds.download()
        cmds.wait_ready() # wait until download is complete.

    def adds_square_mission(aLocation, aSize):
        """
        Adds a takeoff command and four waypoint commands to the current mission.
        The waypoints are positioned to form a square of side length 2*aSize around the specified LocationGlobal (aLocation).

        The function assumes vehicle.commands matches the vehicle mission state
        (you must have called download at least once in the session and after clearing the mission)
        """

        cmds = vehicle.commands

        print(" Clear any existing commands")
        cmds.clear()

        print(" Define/add new commands.")
        # Add new commands. The meaning/order of the parameters is documented in the Command class.

        #Add MAV_CMD_NAV_TAKEOFF command. This is ignored if the vehicle is already in the air.
        cmds.add(Command( 0, 0, 0, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0, 10))

        #Define the four MAV_CMD_NAV_WAYPOINT locations and add the commands
        point1 = get_location_metres(aLocation, aSize, -aSize)
        point2 = get_location_metres(aLocation, aSize, aSize)
        point3 = get_location_metres(aLocation, -aSize, aSize)
        point4 = get_location_metres(aLocation, -aSize, -aSize)
        cmds.add(Command( 0, 0, 0, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, point1.lat, point1.lon, 11))
        cmds.add(Command( 0, 0, 0, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, point2.lat, point2.lon, 12))
        cmds.add(Command( 0, 0, 0, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, point3.lat, point3.lon, 13))
        cmds.add(Command( 0, 0, 0, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, point4.lat, point4.lon, 14))
        #add dummy waypoint "5" at point 4 (lets us know when have reached destination)
        cmds.add(Command( 0, 0, 0, mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, point4.lat, point4.lon, 14))

        print(" Upload new commands to vehicle")
        cmds.upload()

    def arm_and_takeoff(aTargetAltitude):
        """
        Arms vehicle and fly to aTargetAltitude.
        """

        print("Basic pre-arm checks")
        # Don't let the user try to arm until autopilot is ready
        while not vehicle.is_armable:
            print(" Waiting for vehicle to initialise...")
            time.sleep(1)

        print("Arming motors")
        # Copter should arm in GUIDED mode
        vehicle.mode = VehicleMode("GUIDED")
        vehicle.armed = True

        while not vehicle.armed:
            print(" Waiting for arming...")
            time.sleep(1)

        print("Taking off!")
        vehicle.simple_takeoff(aTargetAltitude) # Take off to target altitude

        # Wait until the vehicle reaches a safe height before processing the goto (otherwise the command
        #  after Vehicle.simple_takeoff will execute immediately).
        while True:
            print(" Altitude: ", vehicle.location.global_relative_frame.alt)
            if vehicle.location.global_relative_frame.alt>=aTargetAltitude*0.95: #Trigger just below target alt.
                print("Reached target altitude")
                break
            time.sleep(1)

    print('Create a new mission (for current location)')
    adds_square_mission(vehicle.location.global_frame,50)

    # From Copter 3.3 you will be able to take off using a mission item. Plane must take off using a mission item (currently).
    arm_and_takeoff(10)

    print("Starting mission")
    # Reset mission set to first (0) waypoint
    vehicle.commands.next=0

    # Set mode to AUTO to start mission
    vehicle.mode = VehicleMode("AUTO")

    # Monitor mission.
    # Demonstrates getting and setting the command number
    # Uses distance_to_current_waypoint(), a convenience function for finding the
    #   distance to the next waypoint.

    while True:
        nextwaypoint=vehicle.commands.next
        print('Distance to waypoint (%s): %s' % (nextwaypoint, distance_to_current_waypoint()))

        if nextwaypoint==3: #Skip to next waypoint
            print('Skipping to Waypoint 5 when reach waypoint 3')
            vehicle.commands.next = 5
        if nextwaypoint==5: #Dummy waypoint - as soon as we reach waypoint 4 this is true and we exit.
            print("Exit 'standard' mission when start heading to final waypoint (5)")
            break;
        time.sleep(1)

    print('Return to launch')
    vehicle.mode = VehicleMode("RTL")

    #Close vehicle object before exiting script
    print("Close vehicle object")
    vehicle.close()


# --------------------------------------------------------------------------- the tests


def _run(example: Any, rig: Any, capsys: Any) -> str:
    emu, mon, clock = rig
    try:
        example(f"udpin:127.0.0.1:{emu.out_port}", clock)
    except BaseException:
        out = capsys.readouterr().out
        print(_explain(emu, mon, out))
        raise
    return capsys.readouterr().out


def test_vehicle_state(rig, capsys) -> None:
    emu, mon, _ = rig
    t0 = _wall.monotonic()
    out = _run(vehicle_state, rig, capsys)
    why = _explain(emu, mon, out)
    assert "Completed" in out, why
    assert "Autopilot Firmware version: APM:Copter-" in out, why
    assert "Supports MISSION_INT message type: True" in out, why
    # home downloaded (MISSION_REQUEST → MISSION_ITEM 0), then moved to 222 m AMSL
    assert "Home location: LocationGlobal:lat=-35.36326" in out, why
    assert "New Home Location (from vehicle - altitude should be 222): " \
           "LocationGlobal:lat=-35.36326" in out and "alt=222.0" in out.split(
               "from vehicle - altitude should be 222")[1].splitlines()[0], why
    assert " CALLBACK: Mode changed to VehicleMode:STABILIZE" in out, why
    assert " PARAMETER CALLBACK: RALLY_LIMIT_KM changed to: 20.0" in out, why
    assert " ANY PARAMETER CALLBACK: FENCE_ALT_MAX changed to: 400.0" in out, why
    last = {m.param_id: m.param_value for m in _history(mon, "PARAM_VALUE")}
    assert last.get("RALLY_LIMIT_KM") == 130.0 and last.get("FENCE_ALT_MAX") == 500.0, last
    assert mon.custom_modes()[-1] == 0 and 4 in mon.custom_modes(), why  # GUIDED, STABILIZE
    print(f"vehicle_state: {_wall.monotonic() - t0:.1f} s wall")


def test_simple_goto(rig, capsys) -> None:
    emu, mon, _ = rig
    t0 = _wall.monotonic()
    out = _run(simple_goto, rig, capsys)
    why = _explain(emu, mon, out)
    assert "Reached target altitude" in out, why
    assert mon.wait("HEARTBEAT", lambda m: m.custom_mode == 6, 10.0) is not None, why  # RTL
    modes = mon.custom_modes()
    assert modes.index(4) < modes.index(6), why  # GUIDED, then RTL
    pos = _history(mon, "GLOBAL_POSITION_INT")
    ne = [_ne_m(m) for m in pos]
    p1 = (212.1, -1.1)  # point1 from CMAC [m]
    # leg 1: 30 s at 3 m/s towards point1 (212 m north): some 80 m covered, not more
    north = max(n for n, _ in ne)
    assert 60.0 < north < 110.0, (north, why)
    # then towards point2 (324 m east of CMAC) at 10 m/s for 30 s
    east = max(e for _, e in ne)
    assert east > 150.0, (east, why)
    assert max(m.relative_alt for m in pos) / 1000.0 == pytest.approx(20.0, abs=1.5), why
    assert min(math.hypot(n - p1[0], e - p1[1]) for n, e in ne) > 100.0  # never got there
    flags = [m.flags for m in _history(mon, "EKF_STATUS_REPORT")]
    assert flags and flags[-1] == 0x33F, flags[-5:]
    print(f"simple_goto: {_wall.monotonic() - t0:.1f} s wall; "
          f"furthest north {north:.0f} m, east {east:.0f} m")


def test_mission_basic(rig, capsys) -> None:
    emu, mon, _ = rig
    t0 = _wall.monotonic()
    out = _run(mission_basic, rig, capsys)
    why = _explain(emu, mon, out)
    assert "Reached target altitude" in out and "Skipping to Waypoint 5" in out, why
    assert "Exit 'standard' mission" in out, why
    assert mon.wait("HEARTBEAT", lambda m: m.custom_mode == 6, 10.0) is not None, why
    modes = mon.custom_modes()
    assert modes.index(4) < modes.index(3) < modes.index(6), why  # GUIDED, AUTO, RTL
    reached = [m.seq for m in _history(mon, "MISSION_ITEM_REACHED")]
    assert reached[:2] == [1, 2], (reached, why)
    seqs = [m.seq for m in _history(mon, "MISSION_CURRENT")]
    assert 3 in seqs and seqs[-1] == 5 and 4 not in seqs[seqs.index(3):], (seqs[-20:], why)
    # the uploaded square (DroneKit's item 0, its take-off, is the home slot: as on
    # ArduCopter, the vehicle's own home stands there)
    assert any(m.total == 5 for m in _history(mon, "MISSION_CURRENT")), why
    assert "got MISSION_ITEM; GCS should send MISSION_ITEM_INT" in mon.texts(), why
    print(f"mission_basic: {_wall.monotonic() - t0:.1f} s wall")
