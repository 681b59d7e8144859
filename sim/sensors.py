"""Plant sensors: wheel-speed encoders, suspension wires, accelerometer, RTK GPS.

All randomness comes from the one seeded numpy Generator the node passes in, drawn in a
fixed order, so a run is reproducible.

Wheel speed: a toothed ring (`teeth` per revolution) whose edges are time-stamped by a
free-running capture timer (`timer_resolution_s`, plus edge jitter and a fixed per-tooth
pitch error); each 10 ms window reports (edges since the last reported edge) x pitch /
(time between those edges), the usual period-measurement scheme of ABS sensors, so the
quantisation is in time and the tooth count, not in a fixed-window count. Without an edge
for `timeout_s` the speed reads zero; between edges it decays as pitch / elapsed.

GPS: the VBOX 3i reports the position `latency_s` after the fix epoch; the position error
is a first-order Gauss-Markov process per axis (centimetre level, RTK fixed).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gateway.common.route import RouteMap, point_to_latlon_min
from sim.params import GpsParams, ImuParams, WheelSpeedSensorParams

FloatArray = NDArray[np.float64]

KNOT_M_S = 1852.0 / 3600.0
SECONDS_PER_DAY = 86400.0


class WheelSpeedSensors:
    """Four toothed-wheel encoders with edge timing.

    With `omegas` (the wheels' speeds at `now`) the encoders have been running before
    `now`: their last edge is placed at constant speed and they read `omegas` (a wheel
    too slow to pass a tooth within `timeout_s` reads zero), instead of reading zero
    until two edges of the run have been timed."""

    def __init__(self, params: WheelSpeedSensorParams, rng: np.random.Generator,
                 angles: FloatArray, now: float, omegas: FloatArray | None = None) -> None:
        self.p = params
        self.rng = rng
        self.pitch = 2.0 * math.pi / params.teeth
        err = rng.normal(0.0, params.tooth_pitch_error_rel * self.pitch, (4, params.teeth))
        self.tooth_error = err - err.mean(axis=1, keepdims=True)  # the ring closes
        self._tooth_error: list[list[float]] = self.tooth_error.tolist()
        self.last_index = [math.floor(a / self.pitch) for a in np.asarray(angles).tolist()]
        self.last_time = [-math.inf] * 4
        self.speed = [0.0] * 4
        self._started = now
        if omegas is not None:
            for k, (a, w) in enumerate(zip(np.asarray(angles).tolist(),
                                           np.asarray(omegas).tolist(), strict=True)):
                if w * params.timeout_s > self.pitch:  # slower: it would read zero anyway
                    self.last_time[k] = now - (a - self.last_index[k] * self.pitch) / w
                    self.speed[k] = w

    def update(self, times: FloatArray, angles: FloatArray) -> list[float]:
        """New speeds (rad/s; FL, FR, RL, RR) from wheel angles (4, m) at increasing
        `times` (m,)."""
        p, pitch = self.p, self.pitch
        tl = times.tolist()
        now, span_t = tl[-1], tl[-1] - tl[0]
        jitter = (p.edge_jitter_s * self.rng.standard_normal(4)).tolist()
        res = p.timer_resolution_s
        for k, th in enumerate(angles.tolist()):
            n1 = math.floor(th[-1] / pitch)
            last = self.last_index[k]
            if n1 > last:
                target = n1 * pitch
                j = len(th) - 2
                while j > 0 and th[j] >= target:  # the substep where the angle passes it
                    j -= 1
                rise = th[j + 1] - th[j]
                frac = min(max((target - th[j]) / rise, 0.0), 1.0) if rise > 0.0 else 1.0
                t_cross = tl[j] + frac * (tl[j + 1] - tl[j])
                omega = max(abs(th[-1] - th[0]) / span_t, 1e-6)
                t_edge = t_cross + self._tooth_error[k][n1 % p.teeth] / omega + jitter[k]
                t_edge = math.floor(t_edge / res) * res
                span = t_edge - self.last_time[k]
                if math.isfinite(span) and span > 0.0:
                    self.speed[k] = (n1 - last) * pitch / span
                self.last_index[k], self.last_time[k] = n1, t_edge
            else:
                idle = now - self.last_time[k]
                if idle > p.timeout_s:
                    self.speed[k] = 0.0
                elif idle > 0.0:
                    self.speed[k] = min(self.speed[k], pitch / idle)
        return list(self.speed)


def suspension_travel_mm(travel_m: list[float], noise_mm: float,
                         rng: np.random.Generator) -> list[float]:
    """Wire sensor readings (mm, compression positive), FL, FR, RL, RR (in floats: four
    values, where numpy's per-call cost is most of the work)."""
    noise = rng.standard_normal(4).tolist()
    return [t * 1000.0 + noise_mm * n for t, n in zip(travel_m, noise, strict=True)]


def imu_accel(ax: float, az: float, pitch: float, params: ImuParams, gravity: float,
              rng: np.random.Generator) -> tuple[float, float, float]:
    """Specific force along the body axes (longitudinal, lateral, vertical), m/s^2.

    Pitch is nose-up positive; with `pitch_gravity` the body-fixed sensor sees gravity
    through the pitch angle, as a real one does.
    """
    n = params.noise_m_s2 * rng.standard_normal(3)
    if params.pitch_gravity:
        s, c = math.sin(pitch), math.cos(pitch)
        fx = ax * c + (az + gravity) * s
        fz = -ax * s + (az + gravity) * c
    else:
        fx, fz = ax, az + gravity
    return fx + float(n[0]), float(n[1]), fz + float(n[2])


@dataclass(frozen=True)
class GpsSample:
    """One GPS epoch as the logger reports it."""

    lat_min: float
    lon_min: float
    speed_kn: float
    heading_deg: float
    time_of_week_s: float
    time_since_midnight_s: float
    satellites: int
    solution_type: int
    position_quality: int
    gps_week: int


class Gps:
    """RTK GPS logger: delayed, noisy fixes of the true position on the route."""

    def __init__(self, params: GpsParams, route: RouteMap, rng: np.random.Generator,
                 period_s: float, history_s: float = 1.0) -> None:
        self.p = params
        self.route = route
        self.rng = rng
        self.phi = math.exp(-period_s / params.position_correlation_s)
        e0 = params.position_noise_m * rng.standard_normal(2)
        self.err = (float(e0[0]), float(e0[1]))
        self._hist: deque[tuple[float, float, float]] = deque(
            maxlen=max(int(history_s / period_s * 10), 16))

    def record(self, t: float, station: float, speed: float) -> None:
        """Store the true station and speed at `t` (called every plant step)."""
        self._hist.append((t, station, speed))

    def _truth_at(self, epoch: float) -> tuple[float, float]:
        """Station and speed at `epoch`, interpolated in the history (held at its ends)."""
        hist = self._hist
        later = hist[-1]
        for rec in reversed(hist):
            if rec[0] <= epoch:
                if later[0] <= rec[0]:
                    return rec[1], rec[2]
                f = (epoch - rec[0]) / (later[0] - rec[0])
                return rec[1] + f * (later[1] - rec[1]), rec[2] + f * (later[2] - rec[2])
            later = rec
        return hist[0][1], hist[0][2]

    def sample(self, now: float) -> GpsSample:
        """The fix reported at `now` (epoch `now - latency`)."""
        p = self.p
        epoch = now - p.latency_s
        station, speed = self._truth_at(epoch)
        noise = self.rng.standard_normal(4).tolist()
        drive = math.sqrt(1.0 - self.phi**2) * p.position_noise_m
        self.err = (self.phi * self.err[0] + drive * noise[0],
                    self.phi * self.err[1] + drive * noise[1])
        east, north = self.route.point_at(station)
        lat, lon = point_to_latlon_min(east + self.err[0], north + self.err[1],
                                       self.route.base_lat_deg, self.route.base_lon_deg)
        heading = (self.route.heading_deg(station) + p.heading_noise_deg * noise[2]) % 360.0
        speed_kn = max(speed + p.speed_noise_m_s * noise[3], 0.0)
        tow = (p.start_time_of_week_s + epoch) % (7 * SECONDS_PER_DAY)
        utc = (tow - p.leap_seconds) % SECONDS_PER_DAY
        return GpsSample(float(lat), float(lon), speed_kn / KNOT_M_S, heading, tow, utc,
                         p.satellites, p.solution_type, p.position_quality, p.gps_week)
