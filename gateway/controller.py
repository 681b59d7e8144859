"""Controllers behind the gateway's `Controller` interface: the NMPC and a passive zero.

`NmpcController` adapts the RTI solver (nmpc.solver) to the gateway: it builds the full
prediction-model state from the estimate (the measured speed, suspension travels and
motor torque; the unmeasured bushing and tyre states at their quasi-static values, eq 39
style state order in nmpc.model; the drivetrain's twist, lash included, from
`TwistObserver`), keeps the history of the total torque commanded over
the pure delay, which the solver propagates before its horizon starts, and integrates
the driver's reference speed (eq 37 from the request), pulled towards the measured speed
with time constant `speed_ref_tau_s`, so the solver knows how much speed a bump took.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np

from gateway.core import ControlOutput
from gateway.estimator import Estimate
from gateway.flank import FlankHold, FlankHoldConfig
from nmpc.model import (
    IX_TW,
    IX_TW_DOT,
    ModelParams,
    StateBuilder,
    advance_twist,
    reference_accel,
)
from nmpc.ocp import NmpcSettings
from nmpc.solver import RtiController


class TwistObserver:
    """The drivetrain's twist and twist rate (eqs 19-26, lash included) for the NMPC.

    The lash/twist model (`advance_twist`) is driven by the measured motor torque and the
    wheels' acceleration, and corrected by the measured twist rate: INV_Feedback's motor
    speed over the gear ratio minus the rear wheels' mean speed (a Luenberger observer,
    gains `gain_rate` [1/s] on the rate and `gain_twist` [-] on the twist). Without a
    motor speed it runs open loop.
    """

    def __init__(self, params: ModelParams, dt: float, gain_rate: float,
                 gain_twist: float) -> None:
        self.p, self.dt = params, dt
        self.gain_rate, self.gain_twist = gain_rate, gain_twist
        self.state: tuple[float, float] | None = None

    def measured_rate(self, est: Estimate) -> float | None:
        """Twist rate from the bus: motor speed / gear ratio - mean rear wheel speed."""
        if est.motor_speed is None or est.rear_omega is None:
            return None
        return est.motor_speed / self.p.gear_ratio - est.rear_omega

    def update(self, est: Estimate, static_twist: float) -> tuple[float, float]:
        """Advance one period with the measurement; start at `static_twist`."""
        y = self.measured_rate(est)
        if self.state is None:
            self.state = (static_twist, 0.0 if y is None else y)
        else:
            self.state = advance_twist(*self.state, est.motor_torque, est.accel, self.dt,
                                       self.p, measured_rate=y, gain_twist=self.gain_twist,
                                       gain_rate=self.gain_rate)
        return self.state

    def reset(self) -> None:
        """Start again from the static twist."""
        self.state = None


class NmpcController:
    """The road-preview NMPC (paper Sections 3 and 6.2) behind the gateway interface."""

    def __init__(self, settings: NmpcSettings, params: ModelParams,
                 speed_ref_tau_s: float = 2.0, twist_gain_rate: float = 20.0,
                 twist_gain: float = 0.5, flank_hold: FlankHoldConfig | None = None) -> None:
        self.settings, self.params = settings, params
        self.tau = speed_ref_tau_s
        self.v_ref: float | None = None
        self.solver = RtiController(settings, params)
        self.node_times = np.asarray(self.solver.preview_times(), dtype=float)
        self._pending: deque[float] = deque(maxlen=self.solver.n_pending)
        self.twist = TwistObserver(params, settings.loop_dt, twist_gain_rate, twist_gain)
        self._states = StateBuilder(params)
        self._model = params  # at the mass predicted with now (`set_mass`)
        self._next_mass: float | None = None
        self.flank = (FlankHold(flank_hold, settings.loop_dt)
                      if flank_hold is not None and flank_hold.enabled else None)

    def state_from(self, est: Estimate, torque_request: float) -> np.ndarray:
        """Full model state from the estimate (quasi-static where unmeasured; the static
        twist only to start the drivetrain observer)."""
        x = self._states.state(max(est.speed, 0.0), est.motor_torque, est.travel_m,
                               est.travel_rate, twist=self.twist.state is None)
        if self.params.compliant:
            x[IX_TW], x[IX_TW_DOT] = self.twist.update(est, float(x[IX_TW]))
        return x

    def pending(self, torque_request: float) -> np.ndarray:
        """Total torque commanded over the last pure delay, oldest first."""
        hist = self._pending
        if len(hist) == hist.maxlen:
            return np.fromiter(hist, dtype=float, count=len(hist))
        fill = hist[0] if hist else torque_request
        return np.array([fill] * (self.solver.n_pending - len(hist)) + list(hist), dtype=float)

    def step(self, est: Estimate, preview: np.ndarray, torque_request: float,
             prev_correction: float) -> ControlOutput:
        """One RTI step; a failure comes back as ok=False with zero correction."""
        if self._next_mass is not None:  # not applied by a preparation since `set_mass`
            self._apply_mass()
        x0 = self.state_from(est, torque_request)
        res = self.solver.solve(x0, preview, self.pending(torque_request), torque_request,
                                prev_correction, self.speed_offset(est.speed, torque_request))
        corr, held = (res.correction if res.ok else 0.0), False
        if self.flank is not None:
            if res.ok:
                corr = self.flank.apply(res.correction, torque_request, est.speed)
                held = corr != res.correction
            else:
                self.flank.reset()
        return ControlOutput(corr, res.ok, res.status, res.solve_time_ms, res.iterations, held)

    def speed_offset(self, speed: float, torque_request: float) -> float:
        """Advance the reference speed by one period; return reference minus measured."""
        dt = self.settings.loop_dt
        if self.v_ref is None:
            self.v_ref = speed
        else:
            a_ref = reference_accel(torque_request, self.v_ref, self._model)
            self.v_ref += a_ref * dt + (speed - self.v_ref) * min(dt / self.tau, 1.0)
        return self.v_ref - speed

    def commanded(self, total_torque: float) -> None:
        """Record this cycle's total torque command (request + applied correction)."""
        self._pending.append(total_torque)

    def prepare(self) -> None:
        """The RTI's preparation of the next step (`RtiController.prepare`), after a new
        mass is applied (`set_mass`)."""
        if self._next_mass is not None:
            self._apply_mass()
        self.solver.prepare()

    def reset(self) -> None:
        """Drop the warm start, the reference speed, the drivetrain observer and a flank
        hold (the torque history is kept)."""
        self.solver.reset()
        self.v_ref = None
        self.twist.reset()
        if self.flank is not None:
            self.flank.reset()

    @property
    def delay_s(self) -> float:
        """The pure delay compensated now."""
        return self.solver.delay

    @property
    def lag_s(self) -> float:
        """The motor lag of the prediction model now."""
        return self.solver.lag

    def set_powertrain(self, delay_s: float, lag_s: float) -> None:
        """Compensate another delay and lag from the next step (`node_times` follow)."""
        self.solver.set_powertrain(delay_s, lag_s)
        self.node_times = np.asarray(self.solver.preview_times(), dtype=float)

    @property
    def mass_kg(self) -> float:
        """The total mass the prediction model carries now."""
        return self.solver.mass

    def set_mass(self, mass_kg: float) -> None:
        """Predict with another total mass from the next step. The work (the solver's
        parameter, and the quasi-static states and the reference built for that mass: about
        7 ms) is done in the next `prepare`, off the path from the inputs to the frame."""
        if not mass_kg > 0.0:
            raise ValueError(f"mass must be positive, got {mass_kg}")
        self._next_mass = float(mass_kg)

    def _apply_mass(self) -> None:
        mass, self._next_mass = self._next_mass, None
        if mass is None or mass == self.solver.mass:
            return
        self.solver.set_mass(mass)
        self._model = replace(self.params, mass_total=mass)
        self._states = StateBuilder(self._model)


class ZeroController:
    """Passive vehicle: never corrects (same frames on the bus, correction zero)."""

    def __init__(self, node_times: np.ndarray) -> None:
        self.node_times = node_times

    def step(self, est: Estimate, preview: np.ndarray, torque_request: float,
             prev_correction: float) -> ControlOutput:
        """Always zero."""
        return ControlOutput(0.0, True, "passive")

    def commanded(self, total_torque: float) -> None:
        """Nothing to remember."""

    def reset(self) -> None:
        """Nothing to reset."""
