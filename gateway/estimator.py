"""State estimation for the NMPC from the wheel speeds, suspension travels and torques.

Speed and acceleration come from the front-left (undriven) wheel, as on the paper's
experimental vehicle (Section 6.3): a two-state Kalman filter (speed, acceleration) with a
white-jerk process model, measuring v = omega_FL * R_front; the undriven wheel carries no
drive slip, so its speed is the vehicle's. The suspension travels are low-pass filtered
and differentiated for their rates. The motor torque state is the inverter's reported
actual torque; the motor speed and the rear wheels' mean speed are passed on for the
drivetrain twist observer. The NMPC's full state vector is built from this estimate by
`gateway.controller` (the unmeasured states at their quasi-static values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gateway.config import EstimatorConfig


@dataclass(frozen=True)
class Measurements:
    """One cycle's inputs (SI units; suspension travel in metres, compression positive)."""

    wheel_omega: tuple[float, float, float, float]
    travel_m: tuple[float, float, float, float]
    torque_actual: float
    motor_speed: float | None = None  # INV_Feedback.MotorSpeed, rad/s at the motor


@dataclass(frozen=True)
class Estimate:
    """What the controller needs to know about the vehicle now."""

    speed: float
    accel: float
    travel_m: tuple[float, ...]
    travel_rate: tuple[float, ...]
    motor_torque: float
    motor_speed: float | None = None  # rad/s at the motor (None: not on the bus)
    rear_omega: float | None = None  # mean of the rear wheels' speeds, rad/s


class Estimator:
    """Kalman filter on (speed, acceleration) plus filtered suspension travel and rate.

    Plain floats rather than numpy: the filter is 2x2, and small numpy arrays cost more in
    call overhead than the arithmetic (tens of times more on an emulated test machine).
    """

    def __init__(self, cfg: EstimatorConfig, r_front: float, dt: float) -> None:
        self.cfg, self.r_front, self.dt = cfg, r_front, dt
        q = cfg.process_noise
        self._q = (q * dt**3 / 3, q * dt**2 / 2, q * dt)  # white-jerk process noise
        self._r = cfg.speed_noise**2
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.accel_cutoff_hz * dt)
        self.reset()

    def reset(self) -> None:
        """Forget the history (after stale inputs)."""
        self._v: float | None = None
        self._a = 0.0
        self._p = [1.0, 0.0, 4.0]  # P00, P01, P11
        self._travel: list[float] = []
        self._rate = [0.0, 0.0, 0.0, 0.0]
        self._accel_lp = 0.0

    def update(self, m: Measurements) -> Estimate:
        """Fold in one cycle's measurements and return the estimate."""
        v_meas = m.wheel_omega[0] * self.r_front
        alpha, dt = self._alpha, self.dt
        if self._v is None:
            self._v, self._a = v_meas, 0.0
            self._travel = list(m.travel_m)
        else:
            p00, p01, p11 = self._p
            q0, q1, q2 = self._q
            # predict: x = F x, P = F P F' + Q with F = [[1, dt], [0, 1]]
            v, a = self._v + dt * self._a, self._a
            p00, p01, p11 = (p00 + 2 * dt * p01 + dt * dt * p11 + q0, p01 + dt * p11 + q1,
                             p11 + q2)
            # update with the speed measurement
            s = p00 + self._r
            k0, k1 = p00 / s, p01 / s
            innov = v_meas - v
            self._v, self._a = v + k0 * innov, a + k1 * innov
            self._p = [p00 - k0 * p00, p01 - k0 * p01, p11 - k1 * p01]
            prev = self._travel
            new = [p + alpha * (t - p) for p, t in zip(prev, m.travel_m, strict=True)]
            self._rate = [r + alpha * ((n - p) / dt - r)
                          for r, n, p in zip(self._rate, new, prev, strict=True)]
            self._travel = new
        self._accel_lp += alpha * (self._a - self._accel_lp)
        return Estimate(speed=self._v, accel=self._accel_lp, travel_m=tuple(self._travel),
                        travel_rate=tuple(self._rate), motor_torque=m.torque_actual,
                        motor_speed=m.motor_speed,
                        rear_omega=0.5 * (m.wheel_omega[2] + m.wheel_omega[3]))
