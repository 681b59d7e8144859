"""State estimation for the NMPC from the wheel speeds, suspension travels and torques.

Speed and acceleration come from the front-left (undriven) wheel, as on the paper's
experimental vehicle (Section 6.3): a two-state Kalman filter (speed, acceleration) with a
white-jerk process model, measuring v = omega_FL * R_front; the undriven wheel carries no
drive slip, so its speed is the vehicle's. The suspension travels are low-pass filtered
and differentiated for their rates. The motor torque state is the inverter's reported
actual torque. The NMPC's full state vector is built from this estimate by
`gateway.controller` (the unmeasured states at their quasi-static values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.config import EstimatorConfig


@dataclass(frozen=True)
class Measurements:
    """One cycle's inputs (SI units; suspension travel in metres, compression positive)."""

    wheel_omega: tuple[float, float, float, float]
    travel_m: tuple[float, float, float, float]
    torque_actual: float


@dataclass(frozen=True)
class Estimate:
    """What the controller needs to know about the vehicle now."""

    speed: float
    accel: float
    travel_m: tuple[float, ...]
    travel_rate: tuple[float, ...]
    motor_torque: float


class Estimator:
    """Kalman filter on (speed, acceleration) plus filtered suspension travel and rate."""

    def __init__(self, cfg: EstimatorConfig, r_front: float, dt: float) -> None:
        self.cfg, self.r_front, self.dt = cfg, r_front, dt
        q = cfg.process_noise
        self._F = np.array([[1.0, dt], [0.0, 1.0]])
        self._Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        self._R = cfg.speed_noise**2
        alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.accel_cutoff_hz * dt)
        self._alpha = alpha
        self.reset()

    def reset(self) -> None:
        """Forget the history (after stale inputs)."""
        self._x: np.ndarray | None = None
        self._P = np.diag([1.0, 4.0])
        self._travel: np.ndarray | None = None
        self._rate = np.zeros(4)
        self._accel_lp = 0.0

    def update(self, m: Measurements) -> Estimate:
        """Fold in one cycle's measurements and return the estimate."""
        v_meas = m.wheel_omega[0] * self.r_front
        travel = np.asarray(m.travel_m, dtype=float)
        if self._x is None or self._travel is None:
            self._x = np.array([v_meas, 0.0])
            self._travel = travel.copy()
        else:
            x = self._F @ self._x
            P = self._F @ self._P @ self._F.T + self._Q
            s = P[0, 0] + self._R
            k = P[:, 0] / s
            x = x + k * (v_meas - x[0])
            self._P = P - np.outer(k, P[0, :])
            self._x = x
            prev = self._travel
            self._travel = prev + self._alpha * (travel - prev)
            self._rate = self._rate + self._alpha * ((self._travel - prev) / self.dt - self._rate)
        self._accel_lp += self._alpha * (float(self._x[1]) - self._accel_lp)
        return Estimate(speed=float(self._x[0]), accel=self._accel_lp,
                        travel_m=tuple(float(v) for v in self._travel),
                        travel_rate=tuple(float(v) for v in self._rate),
                        motor_torque=m.torque_actual)
