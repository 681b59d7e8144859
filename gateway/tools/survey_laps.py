"""Survey of a route from passive laps: path and station by GPS, road heights per lap.

`lap_from_trace` takes one decoded trace (VBOX RTK fixes, suspension travels, IMU, wheel
speeds, motor torque) to the lap's GPS track in a local east/north frame and its road
under each tyre (`gateway.tools.road_estimate`). `reference_path` builds the route's
polyline from one lap's fixes; `lap_stations` places a lap on it: each fix is projected
on the path, and the front-left wheel's odometry carries the station between fixes (a
linear fit of the fix stations against the odometry, then the residual interpolated), so
that every travel frame has the station of the centre of gravity, where the logger's
position refers to. A fix off the path (farther than `max_lateral_m`) or a gap in the
fixes longer than `max_gap_s` marks that stretch of the lap as unusable.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, sosfiltfilt

from gateway.common.route import RouteMap, latlon_min_to_enu
from gateway.tools.analyze import DecodedTrace
from gateway.tools.road_estimate import CornerRoad, InversionTuning, invert_lap
from nmpc.model import ModelParams

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
CORNER_NAMES = ("FL", "FR", "RL", "RR")
LAT, LON = "VBOX_RTK_LAT.LatitudeRTK", "VBOX_RTK_LON.LongitudeRTK"
SOLUTION, SATS = "VBOX_RTK_LAT.SolutionType", "VBOX_1.Satellites"
EDGE_S = 1.0  # the start and end of a lap (filter transients) are not used
NEEDED = (*(f"SuspensionTravel.SuspTravel{c}" for c in CORNER_NAMES),
          "IMU_Accel.AccelVertical", "IMU_Accel.AccelLongitudinal",
          "WheelSpeeds.WheelSpeedFL", LAT, LON)


class SurveyError(ValueError):
    """A trace or a set of laps that cannot be surveyed; the message says why."""


@dataclass
class Lap:
    """One lap: fixes (epoch, east, north), the travel frames' times and the road."""

    name: str
    fix_t: FloatArray
    fix_e: FloatArray
    fix_n: FloatArray
    time: FloatArray
    odometry: FloatArray
    road: CornerRoad
    station: FloatArray = field(default_factory=lambda: np.zeros(0))
    usable: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    notes: list[str] = field(default_factory=list)


def lap_from_trace(trace: DecodedTrace, base: tuple[float, float] | None,
                   gps_latency_s: float, min_solution_type: int, min_satellites: int,
                   m: ModelParams, tune: InversionTuning | None = None) -> Lap:
    """One decoded trace to a lap (fixes in the frame of `base`, or of the first fix)."""
    s = trace.series
    missing = [k for k in NEEDED if k not in s]
    if missing:
        raise SurveyError(f"{trace.path}: no valid {missing[0]} frame in the trace")
    t_lat, lat = s[LAT]
    t_lon, lon = s[LON]
    n = min(lat.size, lon.size)
    t_fix, lat, lon = t_lat[:n], lat[:n], np.interp(t_lat[:n], t_lon, lon)
    good = np.ones(n, dtype=bool)
    if SOLUTION in s:
        good &= np.interp(t_fix, *s[SOLUTION]) >= min_solution_type
    if SATS in s:
        good &= np.interp(t_fix, *s[SATS]) >= min_satellites
    if good.sum() < 2:
        raise SurveyError(f"{trace.path}: fewer than 2 usable GPS fixes")
    b = base or (float(lat[good][0]) / 60.0, float(lon[good][0]) / 60.0)
    e, no = latlon_min_to_enu(lat[good], lon[good], b[0], b[1])
    t, _ = s[NEEDED[0]]
    if t.size < 100:
        raise SurveyError(f"{trace.path}: too short ({t.size} suspension frames)")

    def at(key: str) -> FloatArray:
        ts, vs = s[key]
        return np.interp(t, ts, vs)

    travel = np.column_stack([at(f"SuspensionTravel.SuspTravel{c}") for c in CORNER_NAMES])
    speed = at("WheelSpeeds.WheelSpeedFL") * m.radius_front
    torque = at("INV_Feedback.TorqueActual") if "INV_Feedback.TorqueActual" in s \
        else np.zeros_like(t)
    road = invert_lap(t, travel / 1000.0, at("IMU_Accel.AccelVertical"),
                      at("IMU_Accel.AccelLongitudinal"), torque, np.gradient(speed, t), m, tune)
    odo = np.concatenate(([0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))))
    lap = Lap(str(trace.path), t_fix[good] - gps_latency_s, e, no, t, odo, road)
    lap.notes.append(f"base {b[0]:.7f},{b[1]:.7f}")
    return lap


def reference_path(lap: Lap, spacing_m: float, base: tuple[float, float],
                   min_step_m: float = 0.5) -> RouteMap:
    """The route's polyline from a lap's fixes (thinned to `min_step_m`, resampled)."""
    keep = [0]
    for i in range(1, lap.fix_e.size):
        j = keep[-1]
        if np.hypot(lap.fix_e[i] - lap.fix_e[j], lap.fix_n[i] - lap.fix_n[j]) >= min_step_m:
            keep.append(i)
    e, n = lap.fix_e[keep], lap.fix_n[keep]
    if e.size < 3:
        raise SurveyError(f"{lap.name}: the car hardly moved (GPS track under "
                          f"{2 * min_step_m:g} m)")
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(e), np.diff(n)))))
    grid = np.arange(0.0, s[-1], spacing_m)
    zeros = np.zeros(grid.size)
    return RouteMap(grid, np.interp(grid, s, e), np.interp(grid, s, n), zeros, zeros,
                    base[0], base[1], source="survey")


def lap_stations(lap: Lap, path: RouteMap, max_lateral_m: float, max_gap_s: float) -> None:
    """Station of the CG at every travel frame of `lap`, and which frames are usable."""
    st = np.empty(lap.fix_e.size)
    lat = np.empty(lap.fix_e.size)
    near = None
    for i, (e, n) in enumerate(zip(lap.fix_e.tolist(), lap.fix_n.tolist(), strict=True)):
        st[i], lat[i] = path.project(e, n, near)
        near = st[i] if abs(lat[i]) <= max_lateral_m else None
    on = np.abs(lat) <= max_lateral_m
    off = int((~on).sum())
    if off:
        lap.notes.append(f"{off} GPS fixes off the route (up to {np.abs(lat).max():.1f} m "
                         f"from it): not used")
    if on.sum() < 2:
        raise SurveyError(f"{lap.name}: the lap does not follow the route (no fix within "
                          f"{max_lateral_m:g} m of it)")
    tf, sf = lap.fix_t[on], st[on]
    odo_f = np.interp(tf, lap.time, lap.odometry)
    coef = np.polyfit(odo_f, sf, 1)
    resid = sf - np.polyval(coef, odo_f)
    lap.station = np.polyval(coef, lap.odometry) + np.interp(lap.time, tf, resid)
    usable = (lap.time >= tf[0]) & (lap.time <= tf[-1])
    gaps = np.diff(tf) > max_gap_s
    for i in np.flatnonzero(gaps).tolist():
        usable &= ~((lap.time > tf[i]) & (lap.time < tf[i + 1]))
        lap.notes.append(f"GPS gap of {tf[i + 1] - tf[i]:.2f} s at station {sf[i]:.1f} m: "
                         f"that stretch not used")
    on_all = np.interp(lap.time, lap.fix_t, on.astype(float)) > 0.999
    usable &= on_all
    # the ends of a lap (filter start-up) and standstill are not used
    moving = np.gradient(lap.odometry, lap.time) > 1.0
    edge = (lap.time > lap.time[0] + EDGE_S) & (lap.time < lap.time[-1] - EDGE_S)
    lap.usable = usable & moving & edge


def tie_front_rear(lap: Lap, lx: FloatArray, cutoff_hz: float) -> float:
    """Correct the lap's slow pitch from its front and rear tyres on the same road.

    The rear tyres roll the front tyres' road a wheelbase later; a slow body pitch the
    inversion cannot see (high-passed at `cutoff_hz`: the squat under a long pull) shows
    as a front-rear difference d = -(l_f p(t_f) + l_r p(t_r)) at the same station. The
    pitch error p is that difference over the wheelbase, low-passed below `cutoff_hz`, and
    every corner's road is corrected by its arm times it (in place). Returns the rms of
    the correction at the front axle (m)."""
    w, ok = lap.road.w, lap.road.contact
    t, s = lap.time, lap.station
    use = lap.usable & np.all(ok, axis=1)
    mono = np.r_[True, np.diff(s) > 1e-4] & use
    if mono.sum() < 10:
        return 0.0
    base = float(lx[0] - lx[2])
    # the time the rear axle reaches each frame's front-axle station
    t_rear = np.interp(s + base, s[mono], t[mono], left=np.nan, right=np.nan)
    both = use & np.isfinite(t_rear)
    if both.sum() < 10:
        return 0.0
    front = 0.5 * (w[:, 0] + w[:, 1])
    rear = np.interp(t_rear[both], t, 0.5 * (w[:, 2] + w[:, 3]))
    # at the middle of the two times (the pitch is slow over the wheelbase's passage)
    t_mid = 0.5 * (t[both] + t_rear[both])
    p = np.interp(t, t_mid, -(front[both] - rear) / base)
    dt = float(np.median(np.diff(t)))
    lp = butter(2, cutoff_hz, fs=1.0 / dt, output="sos")
    p_slow = sosfiltfilt(lp, p)
    lap.road.w[:] = w + p_slow[:, None] * lx[None, :]
    return float(np.sqrt(np.mean((p_slow[use] * lx[0]) ** 2)))
