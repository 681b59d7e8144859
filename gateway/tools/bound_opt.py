"""The bound's optimisation: L-BFGS-B on the shooting objective, continuation on the lash.

Objective of a correction sequence u (one value per gateway cycle over the optimised
interval): the sum of squared body acceleration errors against the eq-37 reference over
the KPI window (`bound_model.Shooting`), plus `REG` times the squared corrections and
their changes, plus a penalty holding the speed at the window's entry to the reference
run's (no bound may gain by slowing the car), plus, for the gateway's bound, a penalty on
the safety layer's per-frame rate and per-window change limits. The absolute limits (the
correction limit and the motor torque limits, eq 38) are the box of L-BFGS-B. Each start
runs through the continuation of the backlash smoothing (`SMOOTHING`); the gateway's
sequence is finally passed through the safety layer's own limiter, so that it replays
unchanged.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from gateway.config import SafetyConfig
from gateway.safety import LimiterState, limit_correction
from gateway.tools.bound_model import FloatArray, Shooting

SMOOTHING = (200.0, 600.0, 2000.0)  # eq 22's a_d per continuation stage, 1/rad
ITERATIONS = (40, 40, 80)  # L-BFGS-B iterations per stage
REG = 1e-7  # weight of the squared correction and of its change, per N m^2
SPEED_TOL_M_S = 0.1 / 3.6  # entry speed held within this of the reference run's (model)
SPEED_WEIGHT = 1e5  # penalty per (m/s)^2 beyond the tolerance
LIMIT_WEIGHT = 10.0  # penalty per N m^2 beyond the gateway's rate and window limits
WINDOW_MARGIN_NM = 0.25  # the window limit is aimed this far inside
PRUNE = 1.3  # after the first stage, starts worse than this times the best one are left


@dataclass(frozen=True)
class Limits:
    """The gateway's per-frame rate and per-window limits on the sequence (`gateway.safety`)."""

    up: float  # growing magnitude, N m per frame
    down: float  # shrinking magnitude, N m per frame
    lags: int  # frames back within the window
    delta: float  # largest change within the window, N m

    @classmethod
    def of(cls, cfg: SafetyConfig, dt: float) -> Limits:
        """The limits of `cfg` for frames every `dt`."""
        return cls(cfg.rate_up_nm_per_s * dt, cfg.rate_down_nm_per_s * dt,
                   max(1, math.ceil(cfg.window_s / dt - 1e-6) - 1),
                   cfg.window_max_delta_nm - WINDOW_MARGIN_NM)

    def penalty(self, u: FloatArray) -> tuple[float, FloatArray]:
        """Sum of squared violations (the sequence starts from zeros) and its gradient."""
        ext = np.concatenate((np.zeros(self.lags), u))
        grad = np.zeros_like(ext)
        total = 0.0
        for d in range(1, self.lags + 1):
            diff = ext[d:] - ext[:-d]
            over = np.maximum(np.abs(diff) - self.delta, 0.0)
            total += float(over @ over)
            g = 2.0 * over * np.sign(diff)
            grad[d:] += g
            grad[:-d] -= g
        a, b = ext[self.lags - 1:-1], ext[self.lags:]
        hi = np.where(a >= 0.0, a + self.up, np.minimum(a + self.down, self.up))
        dhi = np.where(a >= 0.0, 1.0, (a + self.down < self.up).astype(float))
        lo = np.where(a <= 0.0, a - self.up, np.maximum(a - self.down, -self.up))
        dlo = np.where(a <= 0.0, 1.0, (a - self.down > -self.up).astype(float))
        over_hi = np.maximum(b - hi, 0.0)
        over_lo = np.maximum(lo - b, 0.0)
        total += float(over_hi @ over_hi + over_lo @ over_lo)
        gb = 2.0 * (over_hi - over_lo)
        grad[self.lags:] += gb
        grad[self.lags - 1:-1] += 2.0 * (-over_hi * dhi + over_lo * dlo)
        return total, grad[self.lags:]


def regulariser(u: FloatArray) -> tuple[float, FloatArray]:
    """REG (|u|^2 + |du|^2), the change counted from zero before the first knot."""
    du = np.diff(u, prepend=0.0)
    g = 2.0 * u + 2.0 * du
    g[:-1] -= 2.0 * du[1:]
    return REG * float(u @ u + du @ du), REG * g


@dataclass
class StartResult:
    """One start: its name, the sequence reached, the model objective, the work done."""

    name: str
    u: FloatArray
    objective: float
    iterations: int
    evaluations: int
    seconds: float
    history: list[float] = field(default_factory=list)  # objective after each stage
    pruned: bool = False  # left after the first stage (far behind the best start)


class Objective:
    """The penalised objective at one smoothing stage, with its gradient."""

    def __init__(self, shoot: Shooting, limits: Limits | None) -> None:
        self.shoot, self.limits = shoot, limits

    def __call__(self, u: FloatArray) -> tuple[float, FloatArray]:
        """Objective and gradient of `u`."""
        total, grad = self.shoot(u)
        r, gr = regulariser(u)
        total, grad = total + r, grad + gr
        if self.limits is not None:
            q, gq = self.limits.penalty(u)
            total += LIMIT_WEIGHT * q
            grad = grad + LIMIT_WEIGHT * gq
        return total, grad


def _stage(stage: Objective, r: StartResult, lo: FloatArray, hi: FloatArray, n_it: int,
           say: Callable[[str], None] | None) -> None:
    t0 = time.perf_counter()
    res = minimize(stage, r.u, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True)),
                   options={"maxiter": n_it, "maxcor": 20, "ftol": 1e-10, "gtol": 1e-8})
    r.u = np.clip(res.x, lo, hi)
    r.iterations += int(res.nit)
    r.evaluations += int(res.nfev)
    r.objective = float(res.fun)
    r.history.append(float(res.fun))
    r.seconds += time.perf_counter() - t0
    if say is not None:
        say(f"start {r.name}: a_d {stage.shoot.a_d:.0f}/rad: objective {res.fun:.4f} after "
            f"{res.nit} iterations")


def optimise(stages: list[Objective], starts: dict[str, FloatArray], lo: FloatArray,
             hi: FloatArray, iterations: tuple[int, ...] | None = None,
             say: Callable[[str], None] | None = None) -> list[StartResult]:
    """Every start through the first continuation stage; those within `PRUNE` of the best
    on through the others (the objective of the last stage they reached is theirs).
    `iterations`: per stage (default `ITERATIONS`)."""
    iterations = ITERATIONS if iterations is None else iterations
    out = [StartResult(name, np.clip(u0, lo, hi), math.inf, 0, 0, 0.0)
           for name, u0 in starts.items()]
    for r in out:
        _stage(stages[0], r, lo, hi, iterations[0], say)
    best = min(r.objective for r in out)
    for r in out:
        if r.objective > PRUNE * best:
            r.pruned = True
            if say is not None:
                say(f"start {r.name}: pruned (objective {r.objective:.4f} against {best:.4f})")
            continue
        for stage, n_it in zip(stages[1:], iterations[1:], strict=True):
            _stage(stage, r, lo, hi, n_it, say)
    return out


def fit_window(u: FloatArray, limits: Limits) -> FloatArray:
    """`u` scaled so that its largest change within a window is within the window limit."""
    ext = np.concatenate((np.zeros(limits.lags), u))
    swing = max(float(np.max(np.abs(ext[d:] - ext[:-d]))) for d in range(1, limits.lags + 1))
    return u * min(1.0, limits.delta / swing) if swing > 0.0 else u


def project(u: FloatArray, lead: int, cfg: SafetyConfig, request: float,
            dt: float) -> FloatArray:
    """`u` (with `lead` zero cycles before it and zeros after) through the gateway's limiter.

    The output is what the safety layer lets through; the safety layer passes it unchanged.
    """
    state = LimiterState()
    out = np.empty(lead + u.size)
    src = np.concatenate((np.zeros(lead), np.round(u, 2)))
    for k, value in enumerate(src):
        out[k], state = limit_correction(float(value), True, request, k * dt, dt, state, cfg)
    return np.round(out[lead:], 2)


def passes_limiter(u: FloatArray, lead: int, cfg: SafetyConfig, request: float,
                   dt: float) -> bool:
    """Whether the safety layer's limiter passes the sequence `u` unchanged (1e-9 N m)."""
    state = LimiterState()
    src = np.concatenate((np.zeros(lead), u))
    for k, value in enumerate(src):
        out, state = limit_correction(float(value), True, request, k * dt, dt, state, cfg)
        if abs(out - value) > 1e-9:
            return False
    return True
