"""Online estimate of the car's total mass, for the NMPC's prediction model.

A passenger more or less changes the quadricycle's mass by 15 %, and a prediction model
of the wrong mass makes the comfort function harm a light car on a smooth road (README,
"Robust comfort control"). The mass is measured where the longitudinal balance says most
about it, while the driver pulls away. On a flat road (the model's eqs 14, 15 and 37):

    F_drive(T) - F_drag(v) = m (a + g (f0 + f2 v^2)) + m_rot a

with T the motor torque the inverter reports (INV_Feedback `TorqueActual`), v and a the
estimator's speed and acceleration (from the undriven front wheels), and m_rot the
rotating inertias reflected to the road. With y = F_drive - F_drag - m_rot a and
phi = a + g (f0 + f2 v^2), y = m phi: a scalar least squares, with exponential forgetting
(`forgetting_s`). A sample counts only while the torque is at least `min_torque_nm` and
has stayed within `steady_nm` for `settle_s` (the filtered acceleration has caught up),
so coasting, bumps and the gateway's own corrections stay out. The controller follows the
estimate once `min_samples` samples are in, in steps of at least `step_pct`, within
`min_kg` .. `max_kg`. A grade adds g sin(grade) to phi that the balance does not know: a
1 % grade on a 3 m/s^2 pull-away is 3 % of mass.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from gateway.common.schema import rng
from nmpc.model import ModelParams, drag


@dataclass(frozen=True)
class MassSettings:
    """The `mass_estimation` section of the configuration."""

    enabled: bool = False
    min_kg: float = field(default=400.0, metadata=rng(1.0, 10000.0))
    max_kg: float = field(default=800.0, metadata=rng(1.0, 10000.0))
    min_torque_nm: float = field(default=20.0, metadata=rng(0.1, 1000.0))
    steady_nm: float = field(default=2.0, metadata=rng(0.0, 100.0))
    settle_s: float = field(default=0.3, metadata=rng(0.0, 5.0))
    min_speed_m_s: float = field(default=1.0, metadata=rng(0.0, 50.0))
    min_samples: int = field(default=100, metadata=rng(1, 100000))
    forgetting_s: float = field(default=60.0, metadata=rng(0.1, 1e6))
    step_pct: float = field(default=3.0, metadata=rng(0.0, 50.0))
    cautious: bool = True


class MassEstimator:
    """The least squares above, one sample per control period."""

    def __init__(self, cfg: MassSettings, params: ModelParams, period: float) -> None:
        self.cfg, self.params = cfg, params
        self._m_rot = params.mass_equivalent - params.mass_total
        self._decay = math.exp(-period / cfg.forgetting_s)
        self._window = max(1, round(cfg.settle_s / period)) + 1
        self._torques: deque[float] = deque(maxlen=self._window)
        self._sxx = self._sxy = 0.0
        self.samples = 0
        self.estimate: float | None = None  # the last least-squares figure, kg
        self.applied = params.mass_total  # what the controller predicts with, kg

    def observe(self, torque: float, speed: float, accel: float) -> float | None:
        """Add one period's measurements; the new mass for the controller, or None."""
        cfg, p = self.cfg, self.params
        hist = self._torques
        hist.append(torque)
        if (len(hist) < self._window or torque < cfg.min_torque_nm or speed < cfg.min_speed_m_s
                or max(hist) - min(hist) > cfg.steady_nm
                or not (math.isfinite(speed) and math.isfinite(accel) and math.isfinite(torque))):
            return None
        phi = accel + p.gravity * (p.roll_f0 + p.roll_f2 * speed * speed)
        y = p.drive_force(torque) - drag(speed, p) - self._m_rot * accel
        self._sxx = self._decay * self._sxx + phi * phi
        self._sxy = self._decay * self._sxy + phi * y
        self.samples += 1
        if self.samples < cfg.min_samples or self._sxx <= 0.0:
            return None
        est = min(max(self._sxy / self._sxx, cfg.min_kg), cfg.max_kg)
        self.estimate = est
        if cfg.cautious:
            est = min(est, self.params.mass_total)
        if abs(est - self.applied) < 0.01 * cfg.step_pct * self.applied:
            return None
        self.applied = est
        return est

    def gap(self) -> None:
        """Inputs missing or stale: the steadiness test starts again."""
        self._torques.clear()
