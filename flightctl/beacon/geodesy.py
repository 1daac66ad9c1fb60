"""WGS84 geodetic fixes to the local ENU frame at a configured origin (pymap3d).

Heights: the beacon's MAVLink ``alt`` is MSL; the origin's altitude is given in the same
datum, so ``u`` is the height above the origin (the geoid-ellipsoid separation cancels over the
few hundred metres a flight spans).
"""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d

from flightctl.errors import ConfigError


@dataclass(frozen=True)
class GeoOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def parse(cls, text: str, where: str = "--origin") -> GeoOrigin:
        """``LAT,LON,ALT`` in degrees and metres."""
        parts = text.split(",")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"{where}: expected LAT,LON,ALT (degrees, degrees, metres), "
                              f"got {text!r}") from None
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ConfigError(f"{where}: latitude/longitude out of range in {text!r}")
        return cls(lat, lon, alt)

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float
               ) -> tuple[float, float, float]:
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, self.lat_deg, self.lon_deg,
                                       self.alt_m)
        return float(e), float(n), float(u)

    def to_geodetic(self, e: float, n: float, u: float) -> tuple[float, float, float]:
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, self.lat_deg, self.lon_deg, self.alt_m)
        return float(lat), float(lon), float(alt)


DEFAULT_ORIGIN = GeoOrigin(45.2745, 13.7213, 280.0)
"""Near Visnjan, Croatia (where the recorded car track was driven)."""
