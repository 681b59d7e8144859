"""One road event for every trace compared: from the route map, or found on the first trace
and placed on the others by where the car was (its GPS track), not by travelled distance.

A trace's travelled distance starts where its recording started, so the same bump lies at
different distances in two runs that did not start at the same spot; and detection on
each trace separately finds windows of different lengths (the threshold is crossed at a
different depth of the bump). So the event is fixed once: `--event-m` (the user's, in
every trace's travelled distance), the road heights of the route map (stations, placed
on each trace by projecting its GPS fixes on the route), or detected on the first trace
and carried to the others through the GPS positions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.common.route import RouteMap, latlon_min_to_enu
from gateway.tools import kpi
from gateway.tools.analyze import AnalysisError, TraceResult

SIG_LAT = "VBOX_RTK_LAT.LatitudeRTK"
SIG_LON = "VBOX_RTK_LON.LongitudeRTK"
ROUTE_EVENT_MM = 1.0
"""A route vertex whose height leaves the route's median by more than this is the event."""


@dataclass(frozen=True)
class Track:
    """GPS fixes of a trace: east/north [m] in a frame about `base` and the travelled
    distance [m] of the trace at each fix."""

    east: kpi.FloatArray
    north: kpi.FloatArray
    distance: kpi.FloatArray


def gps_track(r: TraceResult, base: tuple[float, float] | None = None,
              latency_s: float = 0.0) -> Track | None:
    """The trace's GPS fixes (None without any), each at the distance of the trace
    `latency_s` before its frame, east/north about `base` (lat, lon in degrees; the first
    fix when None).

    No correction by default: the wheel distance (filtered wheel speed, itself a frame
    that takes time to arrive) lags the car about as much as the logger's fix does. On
    the demo's traces station minus distance stays within 8 cm along the run so, and
    drifts by 0.2 m with the logger's 20 ms."""
    series = r.trace.series
    if SIG_LAT not in series or SIG_LON not in series or series[SIG_LAT][0].size < 2:
        return None
    t_lat, lat = series[SIG_LAT]
    t_lon, lon_all = series[SIG_LON]
    lon = np.interp(t_lat, t_lon, lon_all)
    b = base if base is not None else (float(lat[0]) / 60.0, float(lon[0]) / 60.0)
    east, north = latlon_min_to_enu(lat, lon, b[0], b[1])
    dist = np.interp(t_lat - latency_s - r.grid.t0, r.grid.t, r.distance)
    return Track(np.asarray(east), np.asarray(north), dist)


def route_event(route: RouteMap, a: float) -> tuple[float, float]:
    """The stations of the car's reference point while its front axle is on the route's
    road event (heights off the median by more than ROUTE_EVENT_MM), from the last flat
    vertex before to the first flat vertex after."""
    z = np.maximum(np.abs(route.z_left - np.median(route.z_left)),
                   np.abs(route.z_right - np.median(route.z_right)))
    off = np.flatnonzero(z > ROUTE_EVENT_MM / 1000.0)
    if off.size == 0:
        raise AnalysisError(f"{route.source}: no road event in the route map (no height "
                            f"off by more than {ROUTE_EVENT_MM:g} mm); give --event-m")
    i0, i1 = max(int(off[0]) - 1, 0), min(int(off[-1]) + 1, route.station.size - 1)
    return float(route.station[i0]) - a, float(route.station[i1]) - a


def station_offset(r: TraceResult, route: RouteMap, near: float) -> float:
    """Station minus travelled distance of a trace, from its GPS fixes projected on the
    route (the median of the fixes within 10 m of station `near`, else of all)."""
    track = gps_track(r, (route.base_lat_deg, route.base_lon_deg))
    if track is None:
        raise AnalysisError(f"{r.trace.path}: no GPS fixes ({SIG_LAT}) to place the route's "
                            "event on the trace; give --event-m")
    stations = np.array([route.project(float(e), float(n))[0]
                         for e, n in zip(track.east, track.north, strict=True)])
    offsets = stations - track.distance
    close = np.abs(stations - near) < 10.0
    return float(np.median(offsets[close] if close.any() else offsets))


def _distance_at(track: Track, east: float, north: float) -> float:
    """The distance along `track` where it passes closest to (east, north)."""
    pe, pn = track.east, track.north
    de, dn = np.diff(pe), np.diff(pn)
    seg2 = np.maximum(de * de + dn * dn, 1e-12)
    u = np.clip(((east - pe[:-1]) * de + (north - pn[:-1]) * dn) / seg2, 0.0, 1.0)
    gap = np.hypot(pe[:-1] + u * de - east, pn[:-1] + u * dn - north)
    k = int(np.argmin(gap))
    d = track.distance
    return float(d[k] + u[k] * (d[k + 1] - d[k]))


def place(first: TraceResult, other: TraceResult, event: kpi.RoadEvent
          ) -> tuple[kpi.RoadEvent, str | None]:
    """`event` (in the first trace's distance) in the other trace's distance: where the
    other car passed the spot the first car was at when it met the event. Without GPS in
    both traces: the same distance, and a warning saying so."""
    t1 = gps_track(first)
    if t1 is None:
        return event, "no GPS fixes in the first trace: event placed at the same distance"
    base = (float(first.trace.series[SIG_LAT][1][0]) / 60.0,
            float(first.trace.series[SIG_LON][1][0]) / 60.0)
    t2 = gps_track(other, base)
    if t2 is None:
        return event, "no GPS fixes: event placed at the same distance as on the first trace"
    mid = 0.5 * (event.start_m + event.end_m)
    east = float(np.interp(mid, t1.distance, t1.east))
    north = float(np.interp(mid, t1.distance, t1.north))
    shift = _distance_at(t2, east, north) - mid
    return kpi.RoadEvent(event.start_m + shift, event.end_m + shift, event.detected), None
