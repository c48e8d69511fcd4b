"""Local NED metres <-> WGS-84 latitude/longitude around a fixed origin (flat-earth, as PX4's map projection
is locally)."""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS = 6371000.0  # m


@dataclass(frozen=True)
class GeoOrigin:
    lat: float  # deg
    lon: float  # deg
    alt: float  # m AMSL of local z = 0

    def to_global(self, north: float, east: float, down: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a local NED point."""
        lat = self.lat + math.degrees(north / EARTH_RADIUS)
        lon = self.lon + math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(self.lat))))
        return lat, lon, self.alt - down

    def to_local(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        """Local NED of (lat deg, lon deg, alt m AMSL)."""
        north = math.radians(lat - self.lat) * EARTH_RADIUS
        east = math.radians(lon - self.lon) * EARTH_RADIUS * math.cos(math.radians(self.lat))
        return north, east, self.alt - alt


def parse_home(text: str) -> GeoOrigin:
    """Parse ``LAT,LON,ALT`` (degrees, degrees, metres AMSL)."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"--home must be LAT,LON,ALT (e.g. 47.397742,8.545594,488.0), got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--home must be three numbers LAT,LON,ALT, got {text!r}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        raise ValueError(f"--home values must be finite, got {text!r}")
    if not -85.0 <= lat <= 85.0:
        raise ValueError(f"--home latitude {lat:g} is outside [-85, 85] degrees")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"--home longitude {lon:g} is outside [-180, 180] degrees")
    if not -500.0 <= alt <= 9000.0:
        raise ValueError(f"--home altitude {alt:g} m is outside [-500, 9000] m")
    return GeoOrigin(lat, lon, alt)
