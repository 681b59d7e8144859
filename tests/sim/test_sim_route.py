"""gateway/common/route.py: route map CSV, validation, projection and geodesy."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad

from gateway.common import route as rt
from gateway.common.route import RouteError, RouteMap, straight_route

BASE = (51.2431, -0.5895)


def test_csv_round_trip(tmp_path: Path) -> None:
    r = straight_route(50.0, 0.5, 72.0, *BASE, z_left=np.linspace(0, 0.01, 101),
                       origin_east_m=-30.0, origin_north_m=12.0)
    path = tmp_path / "route.csv"
    r.save(path)
    text = path.read_text()
    assert text.startswith("# base_lat_deg=51.243100000 base_lon_deg=-0.589500000\n")
    assert text.splitlines()[1] == ",".join(rt.COLUMNS)
    back = RouteMap.load(path)
    assert back.base_lat_deg == BASE[0] and back.base_lon_deg == BASE[1]
    for name in ("station", "east", "north", "z_left", "z_right"):
        assert np.allclose(getattr(back, name), getattr(r, name), atol=1e-4)
    assert not back.station.flags.writeable


@pytest.mark.parametrize(("text", "match"), [
    ("station_m,east_m,north_m,z_left_m,z_right_m\n0,0,0,0,0\n1,1,0,0,0\n", "base_lat_deg"),
    ("# base_lat_deg=1 base_lon_deg=2\n0,0,0,0,0\n", "expected the columns"),
    ("# base_lat_deg=1 base_lon_deg=2\nstation_m,east_m,north_m,z_left_m,z_right_m\n"
     "0,0,0,0,0\n1,1,0,0\n", ":4: expected 5 values"),
    ("# base_lat_deg=1 base_lon_deg=2\nstation_m,east_m,north_m,z_left_m,z_right_m\n"
     "0,0,0,0,0\n1,x,0,0,0\n", ":4: not a number"),
    ("# base_lat_deg=1 base_lon_deg=2\nstation_m,east_m,north_m,z_left_m,z_right_m\n"
     "0,0,0,0,0\n0,1,0,0,0\n", "increase strictly"),
    ("# base_lat_deg=95 base_lon_deg=2\nstation_m,east_m,north_m,z_left_m,z_right_m\n"
     "0,0,0,0,0\n1,1,0,0,0\n", "base_lat_deg must be"),
    ("# base_lat_deg=1 base_lon_deg=2\nstation_m,east_m,north_m,z_left_m,z_right_m\n"
     "0,0,0,0,0\n", "at least 2 points"),
    ("# base_lat_deg=1 base_lon_deg=2\nstation_m,east_m,north_m,z_left_m,z_right_m\n"
     "0,0,0,0,0\n1,0,0,0,0\n", "coincide"),
])
def test_malformed_maps_give_clear_errors(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(RouteError, match=match) as info:
        RouteMap.load(path)
    assert str(path) in str(info.value)


def test_missing_file() -> None:
    with pytest.raises(RouteError, match="cannot read"):
        RouteMap.load("/nonexistent/route.csv")


def test_constructor_validates_lengths() -> None:
    with pytest.raises(RouteError, match="column east"):
        RouteMap(np.arange(3.0), np.arange(2.0), np.zeros(3), np.zeros(3), np.zeros(3), *BASE)


def test_project_and_position_on_a_bent_polyline() -> None:
    # an L-shaped route: 10 m east, then 10 m north
    e = np.array([0.0, 5.0, 10.0, 10.0, 10.0])
    n = np.array([0.0, 0.0, 0.0, 5.0, 10.0])
    s = np.array([0.0, 5.0, 10.0, 15.0, 20.0])
    r = RouteMap(s, e, n, np.zeros(5), np.zeros(5), *BASE)
    assert r.project(3.0, 1.0) == pytest.approx((3.0, 1.0))     # left of eastward leg
    assert r.project(3.0, -2.0) == pytest.approx((3.0, -2.0))   # right
    assert r.project(11.0, 4.0) == pytest.approx((14.0, -1.0))  # right of northward leg
    assert r.project(9.0, 4.0, near_station=14.0, window_m=3.0) == pytest.approx((14.0, 1.0))
    east, north = r.position(np.array([2.5, 17.5]))
    assert np.allclose(east, [2.5, 10.0]) and np.allclose(north, [0.0, 7.5])
    assert r.heading_deg(2.0) == pytest.approx(90.0)
    assert r.heading_deg(12.0) == pytest.approx(0.0)
    st, lat = r.project(-5.0, 0.0)  # before the start: clamped to station 0
    assert st == 0.0 and abs(lat) == pytest.approx(5.0)


def test_straight_route_geometry() -> None:
    r = straight_route(100.0, 0.5, 30.0, *BASE, origin_east_m=1.0, origin_north_m=2.0)
    e, n = r.position(40.0)
    assert float(e) == pytest.approx(1.0 + 40.0 * 0.5)
    assert float(n) == pytest.approx(2.0 + 40.0 * math.sqrt(3) / 2)
    assert r.project(float(e), float(n))[0] == pytest.approx(40.0)
    assert r.length_m == pytest.approx(100.0)


def test_geodesy_round_trip_is_sub_millimetre_over_kilometres() -> None:
    e = np.array([0.0, 1.0, -1500.0, 3000.0, 2500.0, -3000.0])
    n = np.array([0.0, -2.0, 2000.0, 3000.0, -2500.0, -1000.0])
    lat, lon = rt.enu_to_latlon_min(e, n, *BASE)
    e2, n2 = rt.latlon_min_to_enu(lat, lon, *BASE)
    assert np.max(np.abs(e2 - e)) < 1e-6 and np.max(np.abs(n2 - n)) < 1e-6
    # the base point itself
    assert lat[0] == pytest.approx(BASE[0] * 60.0, abs=1e-12)
    assert lon[0] == pytest.approx(BASE[1] * 60.0, abs=1e-12)


def test_north_coordinate_matches_the_meridian_arc_to_a_millimetre() -> None:
    # a point due north of the base: its north coordinate is the meridian arc length
    # (orthographic projection shortens it by ~d^3 / 6R^2, 0.1 mm at 3 km)
    phi0 = math.radians(BASE[0])
    a, e2 = rt.WGS84_A, rt.WGS84_E2

    def meridian_radius(phi: float) -> float:
        return float(a * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5)

    for dist in (100.0, 1000.0, 3000.0):
        lat, lon = rt.enu_to_latlon_min(0.0, dist, *BASE)
        arc = quad(meridian_radius, phi0, math.radians(float(lat) / 60.0),
                   epsabs=1e-12)[0]
        assert arc == pytest.approx(dist, abs=1e-3)
        assert float(lon) == pytest.approx(BASE[1] * 60.0, abs=1e-9)


def test_east_coordinate_matches_the_parallel_near_the_base() -> None:
    # 1 km east: the tangent plane and the parallel's arc agree within a millimetre
    lat0 = math.radians(BASE[0])
    n_radius = rt.WGS84_A / math.sqrt(1 - rt.WGS84_E2 * math.sin(lat0) ** 2)
    lat, lon = rt.enu_to_latlon_min(1000.0, 0.0, *BASE)
    dlon = math.radians((float(lon) - BASE[1] * 60.0) / 60.0)
    assert n_radius * math.cos(lat0) * dlon == pytest.approx(1000.0, abs=1e-3)
    assert float(lat) < BASE[0] * 60.0  # the plane leaves the parallel towards the equator


def test_route_methods_wrap_the_geodesy() -> None:
    r = straight_route(10.0, 1.0, 0.0, *BASE)
    lat, lon = r.to_latlon_min(np.array([3.0]), np.array([4.0]))
    e, n = r.from_latlon_min(lat, lon)
    assert float(e[0]) == pytest.approx(3.0, abs=1e-6)
    assert float(n[0]) == pytest.approx(4.0, abs=1e-6)
    # one minute of latitude is about a nautical mile
    lat1, _ = r.to_latlon_min(0.0, 1852.0)
    assert float(lat1) - BASE[0] * 60.0 == pytest.approx(1.0, rel=0.01)


def _routes() -> dict[str, RouteMap]:
    """Straight, a 20 m radius arc, an S of two 30 m arcs; 0.02-0.5 m spacing."""
    out = {"straight": straight_route(80.0, 0.02, 30.0, 51.0, -0.5)}
    for name, radius, spacing in (("arc", 20.0, 0.05), ("s", 30.0, 0.5)):
        s = np.arange(0.0, 60.0 + 1e-9, spacing)
        sign = np.where(s < 30.0, 1.0, -1.0) if name == "s" else np.ones_like(s)
        heading = np.cumsum(np.r_[0.0, sign[:-1] * np.diff(s) / radius])
        east = np.cumsum(np.r_[0.0, np.sin(heading[:-1]) * np.diff(s)])
        north = np.cumsum(np.r_[0.0, np.cos(heading[:-1]) * np.diff(s)])
        z = np.zeros_like(s)
        out[name] = RouteMap(s, east, north, z, z, 51.0, -0.5)
    return out


@pytest.mark.parametrize("name", ["straight", "arc", "s"])
def test_project_near_equals_the_windowed_search(name: str) -> None:
    """The walk from the dead-reckoned station finds what the windowed search finds, up
    to 3 m off the route, for dead-reckoned stations up to 7 m off (past the 5 m window:
    the search answers) and for points before the start and beyond the end."""
    route = _routes()[name]
    rng = np.random.default_rng(11)
    end = float(route.station[-1])
    for _ in range(400):
        s_true = rng.uniform(-3.0, end + 3.0)
        e, n = route.position(min(max(s_true, 0.0), end))
        e, n = float(e) + rng.uniform(-3.0, 3.0), float(n) + rng.uniform(-3.0, 3.0)
        near = s_true + rng.uniform(-7.0, 7.0)
        got = route.project_near(e, n, near, 5.0)
        ref = route.project(e, n, near, 5.0)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_fix_to_enu_equals_the_array_form() -> None:
    rng = np.random.default_rng(2)
    lat, lon = 51.0 * 60 + rng.uniform(-2.0, 2.0, 50), -0.5 * 60 + rng.uniform(-2.0, 2.0, 50)
    ea, na = rt.latlon_min_to_enu(lat, lon, 51.0, -0.5)
    for i in range(lat.size):
        e, n = rt.fix_to_enu(float(lat[i]), float(lon[i]), 51.0, -0.5)
        assert abs(e - ea[i]) < 1e-9 and abs(n - na[i]) < 1e-9


def test_point_forms_equal_the_array_forms() -> None:
    """The plant's GPS epoch in floats gives the numbers of the numpy forms: the point and
    heading on the route exactly (np.interp's formula), the geodesy to within one unit in
    the last place (numpy's SIMD arctan2, on CPUs with AVX-512, differs from libm's by
    that much), far below the GPS frames' resolution."""
    rng = np.random.default_rng(4)
    s = np.cumsum(rng.uniform(0.1, 2.0, 200))
    r = RouteMap(s, np.cumsum(rng.normal(0, 1, 200)), np.cumsum(rng.normal(1, 1, 200)),
                 np.zeros(200), np.zeros(200), *BASE)
    probes = np.concatenate([rng.uniform(s[0] - 3.0, s[-1] + 3.0, 500), s[:20], s[-1:]])
    for x in probes.tolist():
        east, north = r.position(x)
        assert r.point_at(x) == (float(east), float(north))
        i = min(max(int(np.searchsorted(r.station, x)) - 1, 0), r.station.size - 2)
        de, dn = r.east[i + 1] - r.east[i], r.north[i + 1] - r.north[i]
        assert r.heading_deg(x) == math.degrees(math.atan2(de, dn)) % 360.0
    for e, n in rng.uniform(-3000.0, 3000.0, (300, 2)).tolist():
        lat, lon = rt.enu_to_latlon_min(e, n, *BASE)
        for one, array in zip(rt.point_to_latlon_min(e, n, *BASE), (lat, lon), strict=True):
            assert abs(one - float(array)) <= math.ulp(float(array)), (e, n)
