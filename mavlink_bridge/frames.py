"""The one boundary between the flight core's frames and MAVLink's (SPEC §2).

The flight core works in an earth frame NWU (x north, y west, z up) and a body frame FLU
(x forward, y left, z up) with the thesis's Euler angles (φ, ϑ, ψ), C = Rz(ψ)·Ry(ϑ)·Rx(φ).
MAVLink speaks NED (earth) and FRD (body). Both changes of frame are the same rotation by
π about x, T = diag(1, −1, −1), so:

=================================  =====================================================
quantity                           NED / FRD from NWU / FLU
=================================  =====================================================
position, velocity, acceleration   x_N = x, y_E = −y, z_D = −z
roll, pitch, yaw                   roll = φ, pitch = −ϑ, yaw = −ψ (wrapped to (−π, π])
body rates                         p = p, q = −q, r = −r
specific force (accelerometer)     a_F = a_x, a_R = −a_y, a_D = −a_z
magnetic field (body)              m_F = m_x, m_R = −m_y, m_D = −m_z
=================================  =====================================================

(T·Rz(ψ)·T = Rz(−ψ), T·Ry(ϑ)·T = Ry(−ϑ), T·Rx(φ)·T = Rx(φ), hence the Euler row.)

MAVLink headings are degrees clockwise from north (0..360); thesis ψ is counter-clockwise,
so heading = −ψ. Every conversion is its own inverse except the wrapping.

Global positions use a flat earth around a geodetic origin (:class:`GeoOrigin`): the
local frame's (0, 0, 0) is the origin's latitude, longitude and altitude above mean sea
level, with ArduPilot's scaling (1e-7 degree of latitude = 0.011131884502145034 m, a
sphere of radius 6378137 m; a degree of longitude shrinks with cos(latitude of origin)).
Within a few kilometres of the origin the error is far below a GPS's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

LOCATION_SCALING_M_PER_E7 = 0.011131884502145034
"""Metres per 1e-7 degree of latitude (ArduPilot's LOCATION_SCALING_FACTOR)."""
M_PER_DEG = LOCATION_SCALING_M_PER_E7 * 1e7
"""Metres per degree of latitude [m/deg]."""

TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """Wrap an angle to (−π, π] [rad]."""
    a = math.fmod(a + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


# --------------------------------------------------------------------------- vectors


def ned_from_nwu(v: Vec3) -> Vec3:
    """Earth vector NWU → NED (position [m], velocity [m/s], acceleration [m/s²])."""
    return (v[0], -v[1], -v[2])


def nwu_from_ned(v: Vec3) -> Vec3:
    """Earth vector NED → NWU (the same flip)."""
    return (v[0], -v[1], -v[2])


def frd_from_flu(v: Vec3) -> Vec3:
    """Body vector FLU → FRD: rates [rad/s], specific force [m/s²], field [gauss]."""
    return (v[0], -v[1], -v[2])


def flu_from_frd(v: Vec3) -> Vec3:
    """Body vector FRD → FLU (the same flip)."""
    return (v[0], -v[1], -v[2])


# --------------------------------------------------------------------------- attitude


def mav_euler_from_thesis(euler_rad: Vec3) -> Vec3:
    """Thesis (φ, ϑ, ψ) → MAVLink (roll, pitch, yaw) in NED/FRD [rad], yaw in (−π, π]."""
    return (euler_rad[0], -euler_rad[1], wrap_pi(-euler_rad[2]))


def thesis_euler_from_mav(roll: float, pitch: float, yaw: float) -> Vec3:
    """MAVLink (roll, pitch, yaw) NED/FRD → thesis (φ, ϑ, ψ) [rad], ψ in (−π, π]."""
    return (roll, -pitch, wrap_pi(-yaw))


def thesis_yaw_from_mav(yaw: float) -> float:
    """MAVLink yaw (clockwise from north) → thesis ψ (counter-clockwise) [rad]."""
    return wrap_pi(-yaw)


def mav_yaw_from_thesis(psi: float) -> float:
    """Thesis ψ → MAVLink yaw in (−π, π] [rad]."""
    return wrap_pi(-psi)


def heading_deg_from_thesis(psi: float) -> float:
    """Thesis ψ → compass heading, degrees clockwise from north in [0, 360)."""
    h = math.degrees(-psi) % 360.0
    return 0.0 if h >= 360.0 else h


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """MAVLink quaternion (w, x, y, z) of the ZYX Euler angles (NED → FRD rotation)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q: Quat) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) [rad] of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else -1.0 if s < -1.0 else s)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def mav_quat_from_thesis(euler_rad: Vec3) -> Quat:
    """Thesis (φ, ϑ, ψ) → MAVLink attitude quaternion (w, x, y, z), NED → FRD."""
    r, p, y = mav_euler_from_thesis(euler_rad)
    return quat_from_euler(r, p, y)


def body_yaw_rotate_ne(forward: float, right: float, yaw: float) -> tuple[float, float]:
    """A horizontal vector given along the heading (forward, right) → (north, east), with
    ``yaw`` the MAVLink yaw [rad] (clockwise from north)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * forward - s * right, s * forward + c * right)


# --------------------------------------------------------------------------- geodesy


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """The geodetic point at the local frame's origin: latitude, longitude [deg] and
    altitude above mean sea level [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat_deg < 90.0 and -180.0 <= self.lon_deg <= 180.0
                and math.isfinite(self.alt_m)):
            raise ValueError(f"bad geodetic origin {self.lat_deg}, {self.lon_deg}, "
                             f"{self.alt_m}")

    @property
    def lon_scale(self) -> float:
        """Metres per degree of longitude at the origin's latitude [m/deg]."""
        return M_PER_DEG * max(math.cos(math.radians(self.lat_deg)), 0.01)

    def global_from_nwu(self, pos_nwu_m: Vec3) -> Vec3:
        """Local NWU position [m] → (latitude [deg], longitude [deg], altitude AMSL [m])."""
        x, y, z = pos_nwu_m
        return (self.lat_deg + x / M_PER_DEG, self.lon_deg - y / self.lon_scale,
                self.alt_m + z)

    def global_int_from_nwu(self, pos_nwu_m: Vec3) -> tuple[int, int, int]:
        """Local NWU [m] → (lat [1e-7 deg], lon [1e-7 deg], altitude AMSL [mm])."""
        lat, lon, alt = self.global_from_nwu(pos_nwu_m)
        return (int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)))

    def nwu_from_global(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> Vec3:
        """(latitude [deg], longitude [deg], altitude AMSL [m]) → local NWU position [m]."""
        north = (lat_deg - self.lat_deg) * M_PER_DEG
        dlon = (lon_deg - self.lon_deg + 180.0) % 360.0 - 180.0
        east = dlon * self.lon_scale
        return (north, -east, alt_amsl_m - self.alt_m)

    def nwu_xy_from_global(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Horizontal part of :meth:`nwu_from_global` (x north, y west) [m]."""
        p = self.nwu_from_global(lat_deg, lon_deg, self.alt_m)
        return (p[0], p[1])
