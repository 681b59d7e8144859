"""Localisation on the surveyed route: GPS fixes projected onto the map, wheel odometry between.

The station (distance along the route, of the vehicle's reference point, the centre of
gravity, where the logger's antenna position is referred to) is dead-reckoned with the
estimated speed every cycle and pulled towards each GPS fix by a complementary-filter gain.
A fix is first moved forward by its age at the cycle that folds it in: the logger's
latency plus the time since its frame arrived (a fix that arrives just after a cycle
started is folded in one period later, and at 30 km/h that period is 8 cm against a 25 cm
bump). Localisation is valid only while
the fix quality is good enough (solution type, satellites), the fix is fresh, lies close
to the route (lateral offset) and agrees with the dead-reckoned station (innovation), and
the preview ahead is covered by the map. A fix that lies off the route near the
dead-reckoned station is projected on the whole route before it is rejected, so that the
localiser finds the vehicle again after a jump (a restarted run, a tow).
"""

from __future__ import annotations

from dataclasses import dataclass

from gateway.common.route import RouteMap, fix_to_enu
from gateway.config import RouteConfig

# A fix is searched for this far along the route around the dead-reckoned station (it is
# rejected beyond route.max_innovation_m anyway), then on the whole route (RouteMap.project)
NEAR_WINDOW_M = 5.0


@dataclass(frozen=True)
class GpsFix:
    """A GPS position fix as received (latitude/longitude in minutes)."""

    rx_time: float
    lat_min: float
    lon_min: float
    solution_type: int
    satellites: int


@dataclass(frozen=True)
class Localisation:
    """Station along the route and whether it may be used for preview."""

    station: float
    valid: bool
    reason: str


class Localiser:
    """Complementary filter of GPS fixes and wheel odometry on the route map."""

    def __init__(self, route: RouteMap | None, cfg: RouteConfig, lookahead_m: float,
                 lookbehind_m: float, gps_timeout_s: float) -> None:
        self.route, self.cfg = route, cfg
        self.lookahead, self.lookbehind = lookahead_m, lookbehind_m
        self.gps_timeout = gps_timeout_s
        self.station: float | None = None
        self.last_fix_t = -1e9
        self.rejected = 0
        self._reason = "no fix yet" if route is not None else "no route map"

    def reset(self) -> None:
        """Forget the position (wait for the next good fix)."""
        self.station = None
        self._reason = "reset"

    def update(self, now: float, dt: float, speed: float, fix: GpsFix | None) -> Localisation:
        """Dead-reckon by `speed * dt`, fold in `fix` if there is one, judge validity.

        Without a route map (the passive controller may run without one) never valid."""
        if self.route is None:
            return Localisation(0.0, False, "no route map")
        if self.station is not None:
            self.station += speed * dt
        if fix is not None:
            self._fold(now, fix, speed)
        if self.station is None:
            return Localisation(0.0, False, self._reason)
        reason = self._reason
        if now - self.last_fix_t > self.gps_timeout:
            reason = "gps stale"
        elif not (self.route.station[0] + self.lookbehind <= self.station
                  <= self.route.station[-1] - self.lookahead):
            reason = "outside map"
        return Localisation(self.station, reason == "ok", reason)

    def _fold(self, now: float, fix: GpsFix, speed: float) -> None:
        cfg, route = self.cfg, self.route
        if route is None:
            return
        if fix.solution_type < cfg.min_solution_type or fix.satellites < cfg.min_satellites:
            self._reject(f"fix quality {fix.solution_type}/{fix.satellites} sats")
            return
        east, north = fix_to_enu(fix.lat_min, fix.lon_min, route.base_lat_deg,
                                 route.base_lon_deg)
        if self.station is None:
            s_fix, lateral = route.project(east, north)
        else:
            s_fix, lateral = route.project_near(east, north, self.station, NEAR_WINDOW_M)
        if abs(lateral) > cfg.max_lateral_m and self.station is not None:
            # lost (the vehicle moved far from the dead-reckoned station, e.g. a lap
            # restart): search the whole route, re-acquire below through the innovation
            s_fix, lateral = route.project(float(east), float(north))
        if abs(lateral) > cfg.max_lateral_m:
            self._reject(f"off route {lateral:.2f} m")
            return
        since_rx = min(max(now - fix.rx_time, 0.0), self.gps_timeout)
        s_now = s_fix + speed * (cfg.gps_latency_s + since_rx)
        self.last_fix_t = fix.rx_time
        if self.station is None:
            self.station, self._reason = s_now, "ok"
            return
        innovation = s_now - self.station
        if abs(innovation) > cfg.max_innovation_m:
            self.station = s_now  # re-acquire; valid again from the next consistent fix
            self._reject(f"innovation {innovation:.2f} m")
            return
        self.station += cfg.gps_gain * innovation
        self._reason = "ok"

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self._reason = reason
