"""WGS84 geodesy for the Udacity GPS fixes: geodetic <-> ECEF <-> local ENU (east, north, up) about an
origin, vectorised over arrays. The importer maps fixes to metres; the simulator's export maps back."""

from __future__ import annotations

import math

import numpy as np

# WGS84 ellipsoid
WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def geodetic_to_ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
    """WGS84 geodetic (deg, deg, m above the ellipsoid) -> ECEF [n, 3] in metres."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    h = np.asarray(alt_m, dtype=np.float64)
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.stack([(n + h) * cl * np.cos(lon), (n + h) * cl * np.sin(lon), (n * (1.0 - WGS84_E2) + h) * sl],
                    axis=-1)


def ecef_to_geodetic(xyz: np.ndarray, iterations: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF [n, 3] -> WGS84 (lat deg, lon deg, alt m); fixed-point iteration on the latitude (converges to
    < 1e-12 rad within 4 iterations anywhere near the Earth's surface)."""
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    h = np.zeros_like(p)
    for _ in range(iterations):
        n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    return np.degrees(lat), np.degrees(lon), h


def _enu_rotation(lat0_deg: float, lon0_deg: float) -> np.ndarray:
    la, lo = math.radians(lat0_deg), math.radians(lon0_deg)
    sla, cla, slo, clo = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
    return np.array([[-slo, clo, 0.0], [-sla * clo, -sla * slo, cla], [cla * clo, cla * slo, sla]])


def geodetic_to_enu(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray,
                    origin: tuple[float, float, float]) -> np.ndarray:
    """WGS84 points -> local ENU [n, 3] (east, north, up; metres) about `origin` (lat deg, lon deg, alt m)."""
    p0 = geodetic_to_ecef(np.array([origin[0]]), np.array([origin[1]]), np.array([origin[2]]))[0]
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - p0
    return d @ _enu_rotation(origin[0], origin[1]).T


def enu_to_geodetic(east_m: np.ndarray, north_m: np.ndarray, up_m: np.ndarray,
                    origin: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local ENU about `origin` (lat deg, lon deg, alt m) -> WGS84 (lat deg, lon deg, alt m); inverse of
    `geodetic_to_enu`."""
    p0 = geodetic_to_ecef(np.array([origin[0]]), np.array([origin[1]]), np.array([origin[2]]))[0]
    enu = np.stack([np.asarray(east_m, np.float64), np.asarray(north_m, np.float64),
                    np.asarray(up_m, np.float64)], axis=-1)
    return ecef_to_geodetic(p0 + enu @ _enu_rotation(origin[0], origin[1]))
