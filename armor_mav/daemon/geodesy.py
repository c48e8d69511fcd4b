"""Geodetic <-> local NED, decoded the way PX4's map projection (and the SITL) encodes it.

A flat earth of radius ``EARTH_RADIUS`` around a reference point: the exact inverse of the
SITL's ``GeoOrigin.to_global``, good to centimetres over the few kilometres a flight covers.
"""

from __future__ import annotations

import math

import numpy as np

EARTH_RADIUS = 6_371_000.0  # m, PX4's map-projection radius (not WGS-84's equatorial 6,378,137 m)


def ned_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float, ref: tuple[float, float, float]) -> np.ndarray:
    """Local NED (m) of a point relative to a reference (lat deg, lon deg, alt m AMSL)."""
    lat0, lon0, alt0 = ref
    n = math.radians(lat_deg - lat0) * EARTH_RADIUS
    e = math.radians(lon_deg - lon0) * EARTH_RADIUS * math.cos(math.radians(lat0))
    return np.array([n, e, -(alt_m - alt0)])
