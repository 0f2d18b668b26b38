"""Faults of the simulated world: ArduPilot's SIM_* parameters and MAV_CMD_INJECT_FAILURE.

Everything here belongs to the simulator, not to the flight controller: the flight core
only sees what the faulty sensors and motors give it. Two ways in, one state:

- SIM_* parameters (names as ArduPilot's SITL, libraries/SITL/SITL.cpp, SIM_GPS.cpp and
  SIM_Baro.cpp of ArduPilot 4.7), declared by :func:`sim_param_defs` and set like any
  other parameter (PARAM_SET, MAVProxy's ``param set``, ``--param``, the vehicle file's
  ``[faults]`` table), in flight too;
- MAV_CMD_INJECT_FAILURE as MAVSDK's Failure plugin sends it (param1 FAILURE_UNIT, param2
  FAILURE_TYPE, param3 instance), answered by :meth:`SimFaults.inject`, allowed only while
  SYS_FAILURE_EN is 1 (PX4's name: the parameter MAVSDK's examples set).

:class:`SimFaults` listens to the parameter store (``ParamStore.subscribe``): a change
sets plain attributes on the :class:`~mavquad.sim_plant.environment.Environment` and on itself,
read by the plant at its next step and by the sensors at their next sample; nothing is
done per tick while no fault is active (``SensorSuite.sample`` tests one boolean).

Sensor fault types (FAILURE_TYPE), per unit; the rest are answered UNSUPPORTED:

============  =============================================================================
off           no samples (gyro or accelerometer: no IMU sample at all, one chip)
stuck         the last sample again, with a fresh time stamp (a GPS repeats its last
              solution, measurement time included, as a frozen receiver does)
garbage       uniform random values over the sensor's range (±34.9 rad/s, ±157 m/s²,
              ±4 gauss, altitude ±1000 m, GPS position ±1000 m and velocity ±50 m/s)
wrong         a constant error: gyro +0.2 rad/s per axis, accelerometer +2 m/s² forward,
              magnetometer turned 90° about the vertical, baro +20 m, GPS 50 m north
slow          one sample in ten delivered
delayed       GPS only: fixes arrive 1 s later than normal (still stamped when measured)
intermittent  each sample dropped with probability 0.5 (seeded)
============  =============================================================================

Motors (instance 0 = all, 1..4 = motor 1..4): ``off`` stops the motor (efficiency 0),
``wrong`` halves its thrust and torque (efficiency 0.5), ``ok`` restores it. Battery (the
power module's readings, not the pack): off, stuck, garbage (0–60 V, −10–200 A), wrong
(the voltage reads 2.5 V low), slow, intermittent.
"""

from __future__ import annotations

import math
import random
from collections import deque

from mavquad.flightcore.params import ParamDef
from mavquad.flightcore.types import BaroSample, BatterySample, GpsSample, ImuSample, MagSample
from mavquad.sim_plant.environment import Environment

# MAVLink FAILURE_UNIT / FAILURE_TYPE (common.xml)
UNIT_GYRO, UNIT_ACCEL, UNIT_MAG, UNIT_BARO, UNIT_GPS = 0, 1, 2, 3, 4
UNIT_BATTERY, UNIT_MOTOR = 100, 101
TYPE_OK, TYPE_OFF, TYPE_STUCK, TYPE_GARBAGE, TYPE_WRONG = 0, 1, 2, 3, 4
TYPE_SLOW, TYPE_DELAYED, TYPE_INTERMITTENT = 5, 6, 7

UNIT_NAMES = {UNIT_GYRO: "gyro", UNIT_ACCEL: "accel", UNIT_MAG: "mag", UNIT_BARO: "baro",
              UNIT_GPS: "gps", UNIT_BATTERY: "battery", UNIT_MOTOR: "motor"}
TYPE_NAMES = {TYPE_OK: "ok", TYPE_OFF: "off", TYPE_STUCK: "stuck", TYPE_GARBAGE: "garbage",
              TYPE_WRONG: "wrong", TYPE_SLOW: "slow", TYPE_DELAYED: "delayed",
              TYPE_INTERMITTENT: "intermittent"}
SENSOR_TYPES = frozenset({TYPE_OK, TYPE_OFF, TYPE_STUCK, TYPE_GARBAGE, TYPE_WRONG,
                          TYPE_SLOW, TYPE_INTERMITTENT})
GPS_TYPES = SENSOR_TYPES | {TYPE_DELAYED}
MOTOR_TYPES = frozenset({TYPE_OK, TYPE_OFF, TYPE_WRONG})

SLOW_DIVIDER = 10
"""``slow``: one sample in this many is delivered."""
BATTERY_WRONG_V = 2.5
"""``wrong`` (battery): the voltage reading's error [V]."""
GPS_DELAY_S = 1.0
"""``delayed`` (GPS): extra latency [s]."""
M_PER_DEG = 111319.49
"""Metres per degree of latitude (mean earth radius 6 378 137 m · π/180)."""

# MAV_RESULT
ACCEPTED, DENIED, UNSUPPORTED = 0, 2, 3


def sim_param_defs() -> list[ParamDef]:
    """The simulator's parameters (ArduPilot's SITL names; SYS_FAILURE_EN is PX4's)."""
    return [
        ParamDef("SYS_FAILURE_EN", 0, 0, 1, "",
                 "1 allows MAV_CMD_INJECT_FAILURE (simulated faults; PX4's name)", is_int=True),
        ParamDef("SIM_WIND_SPD", 0.0, 0.0, 40.0, "m/s", "Simulated wind speed"),
        ParamDef("SIM_WIND_DIR", 180.0, 0.0, 360.0, "deg",
                 "Direction the simulated wind comes from (true)"),
        ParamDef("SIM_WIND_TURB", 0.0, 0.0, 20.0, "m/s",
                 "Simulated wind variation (1 sigma, 5 s correlation time)"),
        ParamDef("SIM_ENGINE_FAIL", 0, 0, 15, "",
                 "Bitmask of failed motors (bit 0 = motor 1); see SIM_ENGINE_MUL", is_int=True),
        ParamDef("SIM_ENGINE_MUL", 1.0, 0.0, 1.0, "",
                 "Thrust multiplier of the motors in SIM_ENGINE_FAIL (0 = stopped)"),
        ParamDef("SIM_GPS1_ENABLE", 1, 0, 1, "", "0 = the simulated GPS gives no fixes",
                 is_int=True),
        ParamDef("SIM_GPS1_GLTCH_X", 0.0, -1.0, 1.0, "deg", "GPS glitch: latitude offset"),
        ParamDef("SIM_GPS1_GLTCH_Y", 0.0, -1.0, 1.0, "deg", "GPS glitch: longitude offset"),
        ParamDef("SIM_GPS1_GLTCH_Z", 0.0, -1000.0, 1000.0, "m", "GPS glitch: altitude offset"),
        ParamDef("SIM_BARO_DRIFT", 0.0, -10.0, 10.0, "m/s", "Barometer altitude drift rate"),
        ParamDef("SIM_BATT_VOLTAGE", 0.0, 0.0, 100.0, "V",
                 "Set the pack's open-circuit voltage now (0 = leave the pack)"),
    ]


SIM_PARAM_NAMES = frozenset(d.name for d in sim_param_defs())


class SimFaults:
    """The simulator's fault state, fed by SIM_* parameters and INJECT_FAILURE.

    ``environment`` receives wind and motor multipliers; the sensor side is applied by
    :meth:`apply` (called by ``SensorSuite.sample`` only while :attr:`active`).
    ``home_lat_deg`` scales the GPS glitch's longitude offset into metres.
    """

    def __init__(self, environment: Environment, seed: int = 0,
                 home_lat_deg: float = 47.397742) -> None:
        self.env = environment
        self.home_lat_deg = float(home_lat_deg)
        self.enabled = False
        self.mode: dict[int, int] = {u: TYPE_OK for u in
                                     (UNIT_GYRO, UNIT_ACCEL, UNIT_MAG, UNIT_BARO, UNIT_GPS,
                                      UNIT_BATTERY)}
        self.active = False
        """True while any sensor fault, drift, glitch or GPS disable is in force."""
        self._engine_fail = 0
        self._engine_mul = 1.0
        self._injected_eff = [1.0, 1.0, 1.0, 1.0]
        self._gps_enabled = True
        self._glitch_nwu_m = (0.0, 0.0, 0.0)
        self._baro_drift_ms = 0.0
        self._baro_drift_m = 0.0
        self._baro_last_t: float | None = None
        self._rng = random.Random(seed ^ 0xFA17)
        self._last: dict[int, object] = {}
        self._count = {u: 0 for u in self.mode}
        self._gps_held: deque[tuple[float, GpsSample]] = deque(maxlen=64)

    # ------------------------------------------------------------------ parameters
    def on_param(self, name: str, value: float) -> None:
        """ParamStore listener: take a SIM_* / SYS_FAILURE_EN value (others ignored)."""
        if name not in SIM_PARAM_NAMES:
            return
        env = self.env
        if name == "SYS_FAILURE_EN":
            self.enabled = value == 1.0
        elif name == "SIM_WIND_SPD":
            env.wind_speed_ms = value
        elif name == "SIM_WIND_DIR":
            env.wind_dir_deg = value
        elif name == "SIM_WIND_TURB":
            env.wind_turb_ms = value
        elif name == "SIM_ENGINE_FAIL":
            self._engine_fail = int(value)
            self._update_motors()
        elif name == "SIM_ENGINE_MUL":
            self._engine_mul = value
            self._update_motors()
        elif name == "SIM_GPS1_ENABLE":
            self._gps_enabled = value != 0.0
        elif name.startswith("SIM_GPS1_GLTCH_"):
            x, y, z = self._glitch_nwu_m
            if name.endswith("X"):
                x = value * M_PER_DEG
            elif name.endswith("Y"):  # east offset → NWU y = −east
                y = -value * M_PER_DEG * math.cos(math.radians(self.home_lat_deg))
            else:
                z = value
            self._glitch_nwu_m = (x, y, z)
        elif name == "SIM_BARO_DRIFT":
            self._baro_drift_ms = value
        self._update_active()

    def load(self, values: dict[str, float]) -> None:
        """Take every simulator parameter's present value (at start, after a file load)."""
        for name in SIM_PARAM_NAMES:
            if name in values:
                self.on_param(name, values[name])

    def _update_motors(self) -> None:
        eff = []
        for i in range(4):
            e = self._injected_eff[i]
            if self._engine_fail >> i & 1:
                e *= self._engine_mul
            eff.append(e)
        self.env.motor_mul = (eff[0], eff[1], eff[2], eff[3])

    def _update_active(self) -> None:
        self.active = (
            any(m != TYPE_OK for m in self.mode.values())
            or not self._gps_enabled
            or self._glitch_nwu_m != (0.0, 0.0, 0.0)
            or self._baro_drift_ms != 0.0
            or self._baro_drift_m != 0.0
        )

    # ------------------------------------------------------------------ injection
    def clear_injected(self) -> None:
        """Forget every INJECT_FAILURE fault (on a reboot); SIM_* parameters stay."""
        for u in self.mode:
            self.mode[u] = TYPE_OK
        self._injected_eff = [1.0, 1.0, 1.0, 1.0]
        self._last.clear()
        self._gps_held.clear()
        self._update_motors()
        self._update_active()

    def inject(self, unit: float, ftype: float, instance: float) -> tuple[int, str]:
        """MAV_CMD_INJECT_FAILURE: (MAV_RESULT, text for the STATUSTEXT or "")."""
        if not self.enabled:
            return DENIED, "Failure injection disabled: set SYS_FAILURE_EN 1"
        if not all(math.isfinite(v) and v == round(v) for v in (unit, ftype, instance)):
            return DENIED, "INJECT_FAILURE: unit, type and instance must be whole numbers"
        u, t, inst = int(unit), int(ftype), int(instance)
        uname = UNIT_NAMES.get(u)
        tname = TYPE_NAMES.get(t)
        if uname is None or tname is None:
            return UNSUPPORTED, ""
        if u == UNIT_MOTOR:
            if t not in MOTOR_TYPES or not 0 <= inst <= 4:
                return UNSUPPORTED, ""
            eff = {TYPE_OK: 1.0, TYPE_OFF: 0.0, TYPE_WRONG: 0.5}[t]
            for i in range(4):
                if inst in (0, i + 1):
                    self._injected_eff[i] = eff
            self._update_motors()
            which = "all motors" if inst == 0 else f"motor {inst}"
            return ACCEPTED, f"Failure injected: {which} {tname}"
        allowed = GPS_TYPES if u == UNIT_GPS else SENSOR_TYPES
        if t not in allowed or inst not in (0, 1):
            return UNSUPPORTED, ""
        self.mode[u] = t
        self._last.pop(u, None)
        self._count[u] = 0
        if u == UNIT_GPS:
            self._gps_held.clear()
        self._update_active()
        return ACCEPTED, f"Failure injected: {uname} {tname}"

    # ------------------------------------------------------------------ the sensors
    def _keep(self, unit: int, sample: object | None) -> bool:
        """Common part of off/slow/intermittent: False if ``sample`` is to be dropped."""
        m = self.mode[unit]
        if m == TYPE_OFF:
            return False
        if m == TYPE_SLOW:
            n = self._count[unit]
            self._count[unit] = n + 1
            return n % SLOW_DIVIDER == 0
        if m == TYPE_INTERMITTENT:
            return self._rng.random() >= 0.5
        return True

    def apply(
        self,
        t: float,
        imu: ImuSample | None,
        baro: BaroSample | None,
        mag: MagSample | None,
        gps: GpsSample | None,
    ) -> tuple[ImuSample | None, BaroSample | None, MagSample | None, GpsSample | None]:
        """The samples of one tick as the faulty sensors give them."""
        mode = self.mode
        rng = self._rng
        if imu is not None and (mode[UNIT_GYRO] != TYPE_OK or mode[UNIT_ACCEL] != TYPE_OK):
            imu = self._imu(t, imu)
        if baro is not None:
            if self._baro_drift_ms != 0.0:
                if self._baro_last_t is not None:
                    self._baro_drift_m += self._baro_drift_ms * (t - self._baro_last_t)
                self._baro_last_t = t
            elif self._baro_drift_m != 0.0:
                self._baro_last_t = None  # drift stops where it got to (as ArduPilot's)
            if self._baro_drift_m != 0.0:
                baro = BaroSample(baro.t_s, baro.pressure_pa, baro.temperature_c,
                                  baro.alt_m + self._baro_drift_m)
            m = mode[UNIT_BARO]
            if m != TYPE_OK:
                if not self._keep(UNIT_BARO, baro):
                    baro = None
                elif m == TYPE_STUCK:
                    baro = self._stuck(UNIT_BARO, baro, t)
                elif m == TYPE_GARBAGE:
                    baro = BaroSample(t, baro.pressure_pa, baro.temperature_c,
                                      rng.uniform(-1000.0, 1000.0))
                elif m == TYPE_WRONG:
                    baro = BaroSample(t, baro.pressure_pa, baro.temperature_c, baro.alt_m + 20.0)
        if mag is not None and mode[UNIT_MAG] != TYPE_OK:
            m = mode[UNIT_MAG]
            if not self._keep(UNIT_MAG, mag):
                mag = None
            elif m == TYPE_STUCK:
                mag = self._stuck(UNIT_MAG, mag, t)
            elif m == TYPE_GARBAGE:
                mag = MagSample(t, (rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-4, 4)))
            elif m == TYPE_WRONG:
                bx, by, bz = mag.field_flu_gauss
                mag = MagSample(t, (-by, bx, bz))
        return imu, baro, mag, self._gps(t, gps)

    def battery(self, t: float, batt: BatterySample | None) -> BatterySample | None:
        """The power module's reading as the faulty sensor gives it (the pack itself is
        untouched: use SIM_BATT_VOLTAGE for that). ``wrong`` reads 2.5 V low, which trips
        the low-battery failsafe of a full 3S pack."""
        m = self.mode[UNIT_BATTERY]
        if batt is None or m == TYPE_OK:
            return batt
        if not self._keep(UNIT_BATTERY, batt):
            return None
        if m == TYPE_STUCK:
            return self._stuck(UNIT_BATTERY, batt, t)
        if m == TYPE_GARBAGE:
            return BatterySample(t, self._rng.uniform(0.0, 60.0), self._rng.uniform(-10, 200))
        if m == TYPE_WRONG:
            return BatterySample(t, batt.voltage_v - BATTERY_WRONG_V, batt.current_a)
        return batt

    def _stuck(self, unit: int, sample, t: float):  # noqa: ANN001, ANN202 (any sample type)
        """The first sample since the fault, again and again, with time ``t``."""
        first = self._last.get(unit)
        if first is None:
            self._last[unit] = first = sample
        new = type(first)(*[getattr(first, f) for f in first.__slots__])
        new.t_s = t
        return new

    def _imu(self, t: float, imu: ImuSample) -> ImuSample | None:
        rng = self._rng
        gyro, accel = imu.gyro_flu_rads, imu.accel_flu_mss
        for unit in (UNIT_GYRO, UNIT_ACCEL):
            m = self.mode[unit]
            if m == TYPE_OK:
                continue
            if not self._keep(unit, imu):
                return None
            if m == TYPE_STUCK:
                first = self._last.setdefault(unit, gyro if unit == UNIT_GYRO else accel)
                if unit == UNIT_GYRO:
                    gyro = first  # type: ignore[assignment]
                else:
                    accel = first  # type: ignore[assignment]
            elif m == TYPE_GARBAGE:
                lim = 34.9 if unit == UNIT_GYRO else 156.9
                v = (rng.uniform(-lim, lim), rng.uniform(-lim, lim), rng.uniform(-lim, lim))
                if unit == UNIT_GYRO:
                    gyro = v
                else:
                    accel = v
            elif m == TYPE_WRONG:
                if unit == UNIT_GYRO:
                    gyro = (gyro[0] + 0.2, gyro[1] + 0.2, gyro[2] + 0.2)
                else:
                    accel = (accel[0] + 2.0, accel[1], accel[2])
        return ImuSample(t, gyro, accel)

    def _gps(self, t: float, gps: GpsSample | None) -> GpsSample | None:
        if not self._gps_enabled:
            return None
        m = self.mode[UNIT_GPS]
        if m == TYPE_DELAYED:
            if gps is not None:
                self._gps_held.append((t + GPS_DELAY_S, gps))
            gps = None
            held = self._gps_held
            while held and held[0][0] <= t + 1e-6:
                gps = held.popleft()[1]
        if gps is None:
            return None
        gx, gy, gz = self._glitch_nwu_m
        if gx != 0.0 or gy != 0.0 or gz != 0.0:
            x, y, z = gps.pos_nwu_m
            gps = GpsSample(gps.t_s, (x + gx, y + gy, z + gz), gps.vel_nwu_ms, gps.fix_type,
                            gps.num_sats, gps.eph_m, gps.epv_m)
        if m in (TYPE_OK, TYPE_DELAYED):
            return gps
        if not self._keep(UNIT_GPS, gps):
            return None
        if m == TYPE_STUCK:
            first = self._last.get(UNIT_GPS)
            if first is None:
                self._last[UNIT_GPS] = first = gps
            return first  # the same solution, measurement time included  # type: ignore
        rng = self._rng
        if m == TYPE_GARBAGE:
            return GpsSample(gps.t_s, (rng.uniform(-1e3, 1e3), rng.uniform(-1e3, 1e3),
                                       rng.uniform(-1e3, 1e3)),
                             (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-50, 50)),
                             gps.fix_type, gps.num_sats, gps.eph_m, gps.epv_m)
        if m == TYPE_WRONG:
            x, y, z = gps.pos_nwu_m
            return GpsSample(gps.t_s, (x + 50.0, y, z), gps.vel_nwu_ms, gps.fix_type,
                             gps.num_sats, gps.eph_m, gps.epv_m)
        return gps
