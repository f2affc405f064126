"""The Earth's field where the board is: given directly, or from the World Magnetic Model for a location.

A level turn shows the board only the horizontal field, so it cannot tell the vertical hard iron from the
vertical field: both are constant in the board's z axis. The field's dip settles it
(`magcal.fit.vertical.vertical_from_dip`). The World Magnetic Model comes from the `pygeomag` package (a port
of NOAA's WMM with its coefficients), so no model is written here.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass

from pygeomag import GeoMag

from magcal.errors import UsageError


@dataclass(frozen=True)
class EarthField:
    strength_uT: float
    dip_deg: float  # inclination, + down (northern hemisphere)
    declination_deg: float | None = None  # east of true north, when known (from a location)
    source: str = "given"

    def summary(self) -> dict:
        return {"strength_uT": round(self.strength_uT, 2), "dip_deg": round(self.dip_deg, 2),
                "declination_deg": None if self.declination_deg is None else round(self.declination_deg, 2),
                "source": self.source}


def _numbers(text: str, option: str, count: tuple[int, ...]) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in count or not all(math.isfinite(v) for v in values):
        raise UsageError(f"{option} {text!r} is not {'/'.join(map(str, count))} comma-separated numbers.")
    return values


def parse_earth_field(text: str) -> EarthField:
    """`--earth-field STRENGTH_uT,DIP_deg`."""
    strength, dip = _numbers(text, "--earth-field", (2,))
    if not 10.0 <= strength <= 100.0:
        raise UsageError(f"--earth-field strength {strength:g} µT is outside 10-100 µT "
                         "(the Earth's field is 22-67 µT).")
    if not -90.0 <= dip <= 90.0:
        raise UsageError(f"--earth-field dip {dip:g}° is outside -90..90°.")
    return EarthField(strength, dip, None, "given")


def from_location(text: str, when: _dt.date | None = None) -> EarthField:
    """`--location LAT,LON[,ALT_km]` through the World Magnetic Model (pygeomag) at `when` (default today)."""
    values = _numbers(text, "--location", (2, 3))
    lat, lon = values[0], values[1]
    alt_km = values[2] if len(values) == 3 else 0.0
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 360.0):
        raise UsageError(f"--location {text!r}: latitude must be within -90..90 and longitude -180..360 degrees.")
    day = when or _dt.date.today()
    year = day.year + (day.timetuple().tm_yday - 0.5) / (366 if _is_leap(day.year) else 365)
    result = GeoMag().calculate(glat=lat, glon=lon, alt=alt_km, time=year, allow_date_outside_lifespan=True)
    return EarthField(result.f / 1000.0, result.i, result.d, f"World Magnetic Model at {lat:g}, {lon:g}")


def _is_leap(year: int) -> bool:
    return year % 4 == 0 and (year % 100 != 0 or year % 400 == 0)
