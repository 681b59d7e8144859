"""The surveyed route map and the local geodesy shared by the gateway and the plant.

A `RouteMap` is a polyline in a local east/north frame about a base point, with a station
(travelled distance) and the surveyed road height of the left and right wheel tracks at
each vertex. It is stored as CSV::

    # base_lat_deg=51.2431000 base_lon_deg=-0.5895000
    station_m,east_m,north_m,z_left_m,z_right_m
    0.0,0.0,0.0,0.0,0.0
    ...

Geodesy: WGS-84; east/north are the coordinates of the point's orthographic projection on
the tangent plane at the base point (a flat-earth frame). Forward and inverse are exact for
points on the ellipsoid (inverse: the ellipsoid point on the plane normal, a quadratic, then
ECEF -> geodetic by fixed-point iteration), so a round trip is sub-micrometre and the frame
differs from the true surface distances by under 1 mm within about 3 km of the base point.
Latitude and longitude are exchanged in minutes, the unit of the VBOX CAN frames.
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

# WGS-84 ellipsoid (NIMA TR8350.2).
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B = WGS84_A * (1.0 - WGS84_F)

COLUMNS = ("station_m", "east_m", "north_m", "z_left_m", "z_right_m")
SIGMA_COLUMN = "z_sigma_m"  # optional last column of a surveyed map: height uncertainty
_GEODETIC_ITERATIONS = 4

FloatArray = NDArray[np.float64]


def _interp1(x: float, xp: list[float], fp: list[float], j: int) -> float:
    """np.interp of one point given j = bisect_right(xp, x) - 1: the same formula and
    the same ends (held), so the same float."""
    if j < 0:
        return fp[0]
    if j >= len(xp) - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


class RouteError(ValueError):
    """A route map is malformed; the message names the file (or 'route') and the problem."""


def _frozen(values: ArrayLike, name: str, source: str) -> FloatArray:
    arr = np.array(values, dtype=np.float64)
    if arr.ndim != 1:
        raise RouteError(f"{source}: {name} must be one-dimensional, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RouteError(f"{source}: {name} has a non-finite value")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class RouteMap:
    """Surveyed route: stations, local east/north polyline and left/right road heights."""

    station: FloatArray
    east: FloatArray
    north: FloatArray
    z_left: FloatArray
    z_right: FloatArray
    base_lat_deg: float
    base_lon_deg: float
    source: str = "route"

    def __post_init__(self) -> None:
        src = self.source
        for name in ("station", "east", "north", "z_left", "z_right"):
            object.__setattr__(self, name, _frozen(getattr(self, name), name, src))
        n = self.station.size
        if n < 2:
            raise RouteError(f"{src}: a route needs at least 2 points, got {n}")
        for name in ("east", "north", "z_left", "z_right"):
            if getattr(self, name).size != n:
                raise RouteError(f"{src}: column {name} has {getattr(self, name).size} values, "
                                 f"station has {n}")
        steps = np.diff(self.station)
        if np.any(steps <= 0.0):
            i = int(np.argmax(steps <= 0.0))
            raise RouteError(f"{src}: stations must increase strictly (row {i + 2}: "
                             f"{self.station[i + 1]:g} after {self.station[i]:g})")
        if not (math.isfinite(self.base_lat_deg) and -90.0 < self.base_lat_deg < 90.0):
            raise RouteError(f"{src}: base_lat_deg must be in (-90, 90), got {self.base_lat_deg}")
        if not (math.isfinite(self.base_lon_deg) and -180.0 <= self.base_lon_deg <= 180.0):
            raise RouteError(f"{src}: base_lon_deg must be in [-180, 180], "
                             f"got {self.base_lon_deg}")
        seg = np.hypot(np.diff(self.east), np.diff(self.north))
        if np.any(seg <= 0.0):
            raise RouteError(f"{src}: two consecutive points coincide (row "
                             f"{int(np.argmax(seg <= 0.0)) + 2})")

    # ---- file I/O ---------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> RouteMap:
        """Read a route CSV (base point header line, column header, rows); an optional last
        column `z_sigma_m` (a survey's height uncertainty) is checked and not used."""
        src = str(path)
        try:
            lines = Path(path).read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise RouteError(f"{src}: cannot read ({exc.strerror})") from exc
        base: dict[str, float] = {}
        header: list[str] | None = None
        rows: list[list[float]] = []
        for lineno, raw in enumerate(lines, start=1):
            line = raw.strip()
            if not line:
                continue
            if line.startswith("#"):
                for item in line[1:].split():
                    key, sep, val = item.partition("=")
                    if sep and key in ("base_lat_deg", "base_lon_deg"):
                        try:
                            base[key] = float(val)
                        except ValueError as exc:
                            raise RouteError(f"{src}:{lineno}: {key} is not a number: "
                                             f"{val!r}") from exc
                continue
            cells = [c.strip() for c in line.split(",")]
            if header is None:
                header = cells
                if tuple(header) not in (COLUMNS, (*COLUMNS, SIGMA_COLUMN)):
                    raise RouteError(f"{src}:{lineno}: expected the columns "
                                     f"{','.join(COLUMNS)}[,{SIGMA_COLUMN}], got {line!r}")
                continue
            if len(cells) != len(header):
                raise RouteError(f"{src}:{lineno}: expected {len(header)} values, "
                                 f"got {len(cells)}")
            try:
                vals = [float(c) for c in cells]
                if len(vals) > len(COLUMNS) and not vals[-1] >= 0.0:
                    raise RouteError(f"{src}:{lineno}: {SIGMA_COLUMN} must be a number >= 0, "
                                     f"got {cells[-1]!r}")
                rows.append(vals[:len(COLUMNS)])
            except ValueError as exc:
                raise RouteError(f"{src}:{lineno}: not a number in {line!r}") from exc
        for key in ("base_lat_deg", "base_lon_deg"):
            if key not in base:
                raise RouteError(f"{src}: missing '# {key}=...' header line")
        if header is None:
            raise RouteError(f"{src}: missing the column header {','.join(COLUMNS)}")
        data = np.array(rows, dtype=np.float64).reshape(-1, len(COLUMNS))
        return cls(data[:, 0], data[:, 1], data[:, 2], data[:, 3], data[:, 4],
                   base["base_lat_deg"], base["base_lon_deg"], source=src)

    def save(self, path: str | Path) -> None:
        """Write the route CSV (millimetre resolution for positions, 0.1 mm for heights)."""
        out = [f"# base_lat_deg={self.base_lat_deg:.9f} base_lon_deg={self.base_lon_deg:.9f}",
               ",".join(COLUMNS)]
        for s, e, n, zl, zr in zip(self.station, self.east, self.north, self.z_left,
                                   self.z_right, strict=True):
            out.append(f"{s:.4f},{e:.4f},{n:.4f},{zl:.5f},{zr:.5f}")
        Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")

    # ---- geometry on the polyline -----------------------------------------------------
    @property
    def length_m(self) -> float:
        """Station range covered by the map."""
        return float(self.station[-1] - self.station[0])

    def position(self, station: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """East and north of the polyline point at `station` (clamped to the ends)."""
        s = np.asarray(station, dtype=np.float64)
        return (np.interp(s, self.station, self.east), np.interp(s, self.station, self.north))

    def heights(self, station: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Surveyed left and right track heights at `station` (linear, held at the ends)."""
        s = np.asarray(station, dtype=np.float64)
        return (np.interp(s, self.station, self.z_left), np.interp(s, self.station, self.z_right))

    def point_at(self, station: float) -> tuple[float, float]:
        """`position` of one station, in floats (one GPS epoch: numpy's per-call cost is
        most of the work for one point); np.interp's formula, so the same numbers."""
        st, east, north = self._lists()
        j = bisect.bisect_right(st, station) - 1
        return _interp1(station, st, east, j), _interp1(station, st, north, j)

    def heading_deg(self, station: float) -> float:
        """Direction of travel at `station`, degrees clockwise from north in [0, 360)."""
        st, east, north = self._lists()
        i = min(max(bisect.bisect_left(st, station) - 1, 0), len(st) - 2)
        de, dn = east[i + 1] - east[i], north[i + 1] - north[i]
        return math.degrees(math.atan2(de, dn)) % 360.0

    def project_near(self, east: float, north: float, near_station: float,
                     window_m: float) -> tuple[float, float]:
        """`project(east, north, near_station, window_m)` by a descent in floats: from the
        segment at `near_station`, to the neighbouring segment while its nearest point is
        nearer, on to a segment whose neighbours are not nearer. When that segment is at
        the window's edge the windowed search answers (it then searches the whole route).
        Equal to it wherever the nearest point within the window is the only local one (a
        point closer to the route than its radius of curvature)."""
        st, e, n = self._lists()
        last = len(st) - 1
        lo = min(max(bisect.bisect_left(st, near_station - window_m) - 1, 0), last - 1)
        hi = max(min(bisect.bisect_left(st, near_station + window_m) + 1, last), lo + 1)

        def nearest(k: int) -> tuple[float, float]:
            e0, n0 = e[k], n[k]
            de, dn = e[k + 1] - e0, n[k + 1] - n0
            t = ((east - e0) * de + (north - n0) * dn) / (de * de + dn * dn)
            t = min(max(t, 0.0), 1.0)
            return (east - (e0 + t * de)) ** 2 + (north - (n0 + t * dn)) ** 2, t

        i = min(max(bisect.bisect_right(st, near_station) - 1, lo), hi - 1)
        d2, t = nearest(i)
        while i + 1 < hi and (ahead := nearest(i + 1))[0] < d2:
            i, (d2, t) = i + 1, ahead
        while i > lo and (behind := nearest(i - 1))[0] <= d2:  # ties: the first, as argmin
            i, (d2, t) = i - 1, behind
        if (i == lo and lo > 0) or (i == hi - 1 and hi < last):
            return self.project(east, north, near_station, window_m)
        e0, n0 = e[i], n[i]
        de, dn = e[i + 1] - e0, n[i + 1] - n0
        station = st[i] + t * (st[i + 1] - st[i])
        cross = de * (north - n0) - dn * (east - e0)
        lateral = math.copysign(math.sqrt(d2), cross) if d2 > 0 else 0.0
        return station, lateral

    def _lists(self) -> tuple[list[float], list[float], list[float]]:
        """Station, east and north as lists of floats (built once: scalar access)."""
        cached = self.__dict__.get("_as_lists")
        if cached is None:
            cached = (self.station.tolist(), self.east.tolist(), self.north.tolist())
            object.__setattr__(self, "_as_lists", cached)
        return cast(tuple[list[float], list[float], list[float]], cached)

    def project(self, east: float, north: float, near_station: float | None = None,
                window_m: float = 50.0) -> tuple[float, float]:
        """Station of the nearest polyline point and signed lateral offset (left positive).

        With `near_station`, only segments within `window_m` of it are searched (the
        localiser's cheap path; a `near_station` off either end of the route searches the
        end segments), and the whole polyline when the nearest point found lies on the
        window's edge (the point is beyond it); otherwise the whole polyline is.
        """
        lo, hi = 0, self.station.size - 1
        if near_station is not None:
            last = self.station.size - 1
            lo = min(max(int(np.searchsorted(self.station, near_station - window_m)) - 1, 0),
                     last - 1)
            hi = min(int(np.searchsorted(self.station, near_station + window_m)) + 1, last)
            hi = max(hi, lo + 1)
        e0, n0 = self.east[lo:hi], self.north[lo:hi]
        de, dn = self.east[lo + 1:hi + 1] - e0, self.north[lo + 1:hi + 1] - n0
        seg2 = de * de + dn * dn
        t = np.clip(((east - e0) * de + (north - n0) * dn) / seg2, 0.0, 1.0)
        pe, pn = e0 + t * de, n0 + t * dn
        d2 = (east - pe) ** 2 + (north - pn) ** 2
        k = int(np.argmin(d2))
        if near_station is not None and ((k == 0 < lo and t[0] <= 0.0) or (
                k == t.size - 1 and hi < self.station.size - 1 and t[k] >= 1.0)):
            return self.project(east, north)
        i = lo + k
        station = float(self.station[i] + t[k] * (self.station[i + 1] - self.station[i]))
        cross = de[k] * (north - n0[k]) - dn[k] * (east - e0[k])
        lateral = math.copysign(math.sqrt(float(d2[k])), cross) if d2[k] > 0 else 0.0
        return station, lateral

    # ---- geodesy ----------------------------------------------------------------------
    def to_latlon_min(self, east: ArrayLike, north: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Latitude and longitude in minutes of local east/north (metres)."""
        return enu_to_latlon_min(east, north, self.base_lat_deg, self.base_lon_deg)

    def from_latlon_min(self, lat_min: ArrayLike, lon_min: ArrayLike
                        ) -> tuple[FloatArray, FloatArray]:
        """Local east/north (metres) of latitude and longitude in minutes."""
        return latlon_min_to_enu(lat_min, lon_min, self.base_lat_deg, self.base_lon_deg)


def straight_route(length_m: float, spacing_m: float, heading_deg: float,
                   base_lat_deg: float, base_lon_deg: float,
                   z_left: ArrayLike | None = None, z_right: ArrayLike | None = None,
                   origin_east_m: float = 0.0, origin_north_m: float = 0.0) -> RouteMap:
    """A straight route from the origin along `heading_deg` (clockwise from north)."""
    if not (length_m > 0.0 and spacing_m > 0.0):
        raise RouteError(f"route: length and spacing must be positive, got {length_m}, "
                         f"{spacing_m}")
    n = math.floor(length_m / spacing_m + 1e-9) + 1
    s = np.arange(n, dtype=np.float64) * spacing_m
    psi = math.radians(heading_deg)
    zl = np.zeros(n) if z_left is None else np.asarray(z_left, dtype=np.float64)
    zr = np.zeros(n) if z_right is None else np.asarray(z_right, dtype=np.float64)
    return RouteMap(s, origin_east_m + s * math.sin(psi), origin_north_m + s * math.cos(psi),
                    zl, zr, base_lat_deg, base_lon_deg)


def _ecef(lat: FloatArray, lon: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sl * sl)
    return n * cl * np.cos(lon), n * cl * np.sin(lon), n * (1.0 - WGS84_E2) * sl


@functools.lru_cache(maxsize=64)
def _frame(base_lat_deg: float, base_lon_deg: float) -> tuple[
        tuple[float, float, float], tuple[float, float, float], tuple[float, float, float],
        tuple[float, float, float]]:
    """ECEF origin and east, north, up unit vectors of the base point's tangent plane."""
    lat0, lon0 = math.radians(base_lat_deg), math.radians(base_lon_deg)
    sl, cl, so, co = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    origin = (n * cl * co, n * cl * so, n * (1.0 - WGS84_E2) * sl)
    return origin, (-so, co, 0.0), (-sl * co, -sl * so, cl), (cl * co, cl * so, sl)


def fix_to_enu(lat_min: float, lon_min: float, base_lat_deg: float,
               base_lon_deg: float) -> tuple[float, float]:
    """`latlon_min_to_enu` of one point, in floats (a fix each cycle: numpy's per-call
    cost is most of the work for one point)."""
    lat, lon = math.radians(lat_min / 60.0), math.radians(lon_min / 60.0)
    sl, cl = math.sin(lat), math.cos(lat)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    x, y, z = n * cl * math.cos(lon), n * cl * math.sin(lon), n * (1.0 - WGS84_E2) * sl
    (x0, y0, z0), e, nv, _ = _frame(float(base_lat_deg), float(base_lon_deg))
    dx, dy, dz = x - x0, y - y0, z - z0
    return dx * e[0] + dy * e[1] + dz * e[2], dx * nv[0] + dy * nv[1] + dz * nv[2]


def point_to_latlon_min(east: float, north: float, base_lat_deg: float,
                        base_lon_deg: float) -> tuple[float, float]:
    """`enu_to_latlon_min` of one point, in floats (the plant's GPS epoch: numpy's
    per-call cost is most of the work for one point): the same formula, and so the same
    numbers as far as math's functions and numpy's agree (to the last bit with libm's
    loops; within one unit in the last place where numpy runs its own SIMD arctan2, as
    on CPUs with AVX-512: far below the GPS frames' resolution)."""
    lat, lon = _enu_to_latlon(east, north, base_lat_deg, base_lon_deg, _FLOATS)
    return float(lat), float(lon)


def latlon_min_to_enu(lat_min: ArrayLike, lon_min: ArrayLike, base_lat_deg: float,
                      base_lon_deg: float) -> tuple[FloatArray, FloatArray]:
    """East/north on the base point's tangent plane of points given in minutes."""
    lat = np.radians(np.asarray(lat_min, dtype=np.float64) / 60.0)
    lon = np.radians(np.asarray(lon_min, dtype=np.float64) / 60.0)
    x, y, z = _ecef(lat, lon)
    (x0, y0, z0), e, n, _ = _frame(float(base_lat_deg), float(base_lon_deg))
    dx, dy, dz = x - x0, y - y0, z - z0
    return dx * e[0] + dy * e[1] + dz * e[2], dx * n[0] + dy * n[1] + dz * n[2]


def enu_to_latlon_min(east: ArrayLike, north: ArrayLike, base_lat_deg: float,
                      base_lon_deg: float) -> tuple[FloatArray, FloatArray]:
    """Latitude/longitude in minutes of the ellipsoid point projecting to (east, north)."""
    ea = np.asarray(east, dtype=np.float64)
    no = np.asarray(north, dtype=np.float64)
    lat, lon = _enu_to_latlon(ea, no, base_lat_deg, base_lon_deg, _ARRAYS)
    return cast(FloatArray, lat), cast(FloatArray, lon)


# the functions `_enu_to_latlon` computes with: numpy's for arrays, math's for one point
_ARRAYS = SimpleNamespace(sqrt=np.sqrt, atan2=np.arctan2, hypot=np.hypot, sin=np.sin,
                          degrees=np.degrees)
_FLOATS = SimpleNamespace(sqrt=math.sqrt, atan2=math.atan2, hypot=math.hypot, sin=math.sin,
                          degrees=math.degrees)


def _enu_to_latlon(ea: Any, no: Any, base_lat_deg: float, base_lon_deg: float,
                   fn: SimpleNamespace) -> tuple[Any, Any]:
    """`enu_to_latlon_min` with the functions of `fn` (`_ARRAYS` or `_FLOATS`)."""
    (x0, y0, z0), e, n, u = _frame(float(base_lat_deg), float(base_lon_deg))
    px = x0 + ea * e[0] + no * n[0]
    py = y0 + ea * e[1] + no * n[1]
    pz = z0 + ea * e[2] + no * n[2]
    # Point p + h*u on the ellipsoid (x^2+y^2)/a^2 + z^2/b^2 = 1: quadratic in h.
    ia2, ib2 = 1.0 / WGS84_A**2, 1.0 / WGS84_B**2
    qa = (u[0] ** 2 + u[1] ** 2) * ia2 + u[2] ** 2 * ib2
    qb = 2.0 * ((px * u[0] + py * u[1]) * ia2 + pz * u[2] * ib2)
    qc = (px * px + py * py) * ia2 + pz * pz * ib2 - 1.0
    h = (-qb + fn.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa)
    x, y, z = px + h * u[0], py + h * u[1], pz + h * u[2]
    lon = fn.atan2(y, x)
    p = fn.hypot(x, y)
    lat = fn.atan2(z, p * (1.0 - WGS84_E2))
    for _ in range(_GEODETIC_ITERATIONS):  # converges to ~1e-15 rad in 3 steps at h ~ 0
        sl = fn.sin(lat)
        nn = WGS84_A / fn.sqrt(1.0 - WGS84_E2 * sl * sl)
        lat = fn.atan2(z + WGS84_E2 * nn * sl, p)
    return fn.degrees(lat) * 60.0, fn.degrees(lon) * 60.0
