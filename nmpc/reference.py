"""The same OCP solved to convergence with ipopt: the yardstick for the real-time iteration.

Single shooting on the residual of `nmpc.ocp.build_ocp` (same model, grid, delay
handling and cost): minimise 0.5*|r(U, p)|^2 over the box of eq 38 with an exact
Hessian and a tight tolerance. For tests and benchmarks, not for the control loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nmpc.model import N_STATES, ModelParams
from nmpc.ocp import (
    NmpcSettings,
    Ocp,
    build_ocp,
    correction_bounds,
    make_grid,
    weight_vector,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ReferenceResult:
    """Converged optimum of one OCP."""

    sequence: FloatArray
    cost: float
    success: bool
    status: str
    iterations: int
    solve_time_ms: float


class ReferenceSolver:
    """ipopt on the single-shooting NLP of eq 34."""

    def __init__(self, settings: NmpcSettings | None = None,
                 params: ModelParams | None = None, ocp: Ocp | None = None,
                 tol: float = 1e-12, max_iter: int = 200) -> None:
        self.settings = settings or NmpcSettings()
        self.params = params or ModelParams()
        self.ocp = ocp or build_ocp(self.settings, self.params)
        if self.ocp.params != self.params or self.ocp.grid != make_grid(self.settings,
                                                                         self.params):
            raise ValueError("the OCP was built for other model parameters or another grid")
        o = self.ocp
        nlp = {"x": o.u, "p": o.p, "f": 0.5 * ca.sumsqr(o.residual)}
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter,
                          "acceptable_iter": 0, "nlp_scaling_method": "none"}}
        self._nlp = ca.nlpsol("quadgw_nmpc_reference", "ipopt", nlp, opts)

    def solve(self, x0: ArrayLike, preview: ArrayLike, pending: ArrayLike,
              torque_request: float, prev_correction: float = 0.0,
              guess: ArrayLike | None = None, speed_offset: float = 0.0) -> ReferenceResult:
        """Solve one OCP from `guess` (zero correction by default)."""
        lay = self.ocp.layout
        p = np.zeros(lay.size)
        p[lay.x0] = np.asarray(x0, dtype=np.float64).reshape(N_STATES)
        p[lay.preview] = np.asarray(preview, dtype=np.float64).reshape(-1)
        p[lay.pending] = np.asarray(pending, dtype=np.float64).reshape(-1)
        p[lay.torque_request] = torque_request
        p[lay.prev_correction] = prev_correction
        p[lay.weights] = weight_vector(self.settings)
        p[lay.speed_offset] = speed_offset
        p[lay.delay_h] = self.ocp.grid.delay_intervals(self.settings.delay(self.params))
        p[lay.motor_lag] = getattr(self.params, "motor_lag", 1.0)
        p[lay.mass] = getattr(self.params, "mass_total", 1.0)
        n = self.ocp.grid.n_controls
        lo, hi = correction_bounds(torque_request, self.settings, self.params)
        u0 = np.zeros(n) if guess is None else np.asarray(guess, dtype=np.float64)
        t0 = time.perf_counter()
        sol = self._nlp(x0=np.clip(u0, lo, hi), p=p, lbx=lo, ubx=hi)
        elapsed = (time.perf_counter() - t0) * 1e3
        stats = self._nlp.stats()
        seq = np.clip(np.array(sol["x"]).ravel(), lo, hi)
        return ReferenceResult(seq, float(sol["f"]), bool(stats.get("success", False)),
                               str(stats.get("return_status", "")),
                               int(stats.get("iter_count", 0)), elapsed)
