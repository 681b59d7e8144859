"""Localiser: fixes folded into odometry, and re-acquisition after a jump along the route."""

from __future__ import annotations

import pytest

from gateway.common.route import RouteMap, straight_route
from gateway.config import RouteConfig
from gateway.localisation import GpsFix, Localiser

BASE = (51.2431, -0.5895)
CFG = RouteConfig()


def route() -> RouteMap:
    return straight_route(200.0, 0.5, 30.0, *BASE)


def fix_at(r: RouteMap, station: float, t: float, lateral_m: float = 0.0) -> GpsFix:
    east, north = r.position(station)
    # heading 30 deg: the left normal is (-cos 30, sin 30) in (east, north)
    lat, lon = r.to_latlon_min(float(east) - 0.866 * lateral_m, float(north) + 0.5 * lateral_m)
    return GpsFix(t, float(lat), float(lon), solution_type=4, satellites=12)


def localiser(r: RouteMap) -> Localiser:
    return Localiser(r, CFG, lookahead_m=5.0, lookbehind_m=2.0, gps_timeout_s=0.3)


def test_fixes_on_a_moving_vehicle_keep_it_valid() -> None:
    r, speed, dt = route(), 8.0, 0.01
    loc = localiser(r)
    t, s = 0.0, 20.0
    for k in range(300):
        t, s = t + dt, s + speed * dt
        fix = fix_at(r, s - speed * CFG.gps_latency_s, t) if k % 10 == 0 else None
        out = loc.update(t, dt, speed, fix)
    assert out.valid and out.station == pytest.approx(s, abs=0.05)


@pytest.mark.parametrize("late_cycles", [0, 1, 3])
def test_a_fix_folded_in_cycles_after_it_arrived_is_aged_by_that_time(late_cycles: int) -> None:
    """A fix whose frame came just after a cycle started is folded in at a later cycle;
    the station must not fall behind by speed x the wait (8 cm per 10 ms at 8 m/s)."""
    r, speed, dt = route(), 8.0, 0.01
    loc = localiser(r)
    t, s, pending = 0.0, 20.0, []
    for k in range(300):
        t, s = round(t + dt, 9), s + speed * dt
        if k % 10 == 0:  # arrives 1 ms after the cycle at t: the cycle at t + dt sees it
            pending.append((k + 1 + late_cycles, fix_at(r, s - speed * CFG.gps_latency_s
                                                        + speed * 0.001, t + 0.001)))
        due = [f for at, f in pending if at == k]
        out = loc.update(t, dt, speed, due[0] if due else None)
    assert out.valid and out.station == pytest.approx(s, abs=0.005)


def test_off_route_fix_is_rejected() -> None:
    r = route()
    loc = localiser(r)
    loc.update(0.0, 0.01, 0.0, fix_at(r, 50.0, 0.0))
    out = loc.update(0.01, 0.01, 0.0, fix_at(r, 50.0, 0.01, lateral_m=5.0))
    assert not out.valid and out.reason.startswith("off route")
    assert loc.rejected == 1


def test_relocalises_after_a_jump_back_along_the_route() -> None:
    """A restarted run: the vehicle reappears 150 m behind the dead-reckoned station."""
    r = route()
    loc = localiser(r)
    assert loc.update(0.0, 0.01, 0.0, fix_at(r, 160.0, 0.0)).valid
    first = loc.update(0.1, 0.1, 0.0, fix_at(r, 10.0, 0.1))
    assert not first.valid and first.reason.startswith("innovation")
    again = loc.update(0.2, 0.1, 0.0, fix_at(r, 10.0, 0.2))
    assert again.valid and again.station == pytest.approx(10.0, abs=1e-6)


def test_dead_reckoning_past_the_route_end_is_outside_map_not_an_error() -> None:
    r = route()
    loc = localiser(r)
    loc.update(0.0, 0.01, 10.0, fix_at(r, 190.0, 0.0))
    out = None
    for k in range(1, 200):  # 20 m/s for 2 s, fixes far off the route
        out = loc.update(0.01 * k, 0.01, 20.0,
                         fix_at(r, 100.0, 0.01 * k, lateral_m=50.0) if k % 10 == 0 else None)
    assert out is not None and not out.valid and out.station > r.station[-1] + 20.0
    back = loc.update(2.0, 0.01, 0.0, fix_at(r, 100.0, 2.0))
    assert not back.valid  # innovation: re-acquired, valid from the next consistent fix
    assert loc.update(2.1, 0.01, 0.0, fix_at(r, 100.0, 2.1)).valid


def test_project_near_a_station_beyond_either_end_searches_the_end_segment() -> None:
    r = route()  # 0.5 m spacing
    east, north = r.position(0.2)
    assert r.project(float(east), float(north), near_station=-300.0) == pytest.approx((0.2, 0.0))
    # the end segment's nearest point is its edge: the point lies beyond the window
    east, north = r.position(199.2)
    assert r.project(float(east), float(north), near_station=400.0) == pytest.approx((199.2, 0.0))


def test_project_beyond_the_window_searches_the_whole_route() -> None:
    r = route()
    east, north = r.position(120.0)
    for near in (100.0, 140.0, 119.0, 121.0):  # 20 m away either side, and within a window
        assert r.project(float(east), float(north), near_station=near,
                         window_m=5.0) == pytest.approx((120.0, 0.0), abs=1e-9)
