"""Real-time iteration of the eq 34 OCP: condensed single-shooting Gauss-Newton SQP.

At construction the residual r(U, p) of `nmpc.ocp` (integration through the powertrain
delay, then the horizon) is built, together with H = J'J and g = J'r, as the compact MX
functions of `nmpc.sensitivity` (one RK4 substep, with forward sensitivities, called along
the horizon: a tenth of the machine code of the spelled-out SX form, which a cycle after a
sleep has to load from a cold cache), and compiled to C through
`gateway.common.casadi_build.compiled`; an OCP given by the caller is differentiated as
SX. The box QP of each Gauss-Newton step is a CasADi conic built once. All are evaluated
through CasADi function buffers over preallocated numpy arrays, so a call allocates no
DM. Each `solve` shifts the previous solution onto the new grid, runs `iterations`
Gauss-Newton steps (1 by default: the real-time iteration) and returns the first
correction.

QP plugin: daqp (dual active set, exact on a box QP, silent) is the default; osqp
(ADMM, inexact on near-zero costs), qpoases (prints a banner) and hpipm (stale through a
function buffer, so called the ordinary way) are accepted. The problem is nearly
linear-quadratic in the corrections, so one Gauss-Newton step lands close to the optimum.
`quadgw bench solver --json` measures the step against a full ipopt solve in the same run.

Failures never raise: a non-finite input or output, a QP failure, an exception or a solve
over `budget_ms` give correction 0 with ok False and a status naming the reason, reset
the warm start, count the reason in `failures` and log one line per reason per 5 s on
the "quadgw.nmpc" logger. The returned sequence is clipped to the box as a final guard.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple, cast

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.common.casadi_build import compiled
from gateway.common.envelope import ROAD_ROWS
from nmpc.model import ModelParams, steady_state
from nmpc.ocp import (
    NmpcSettings,
    Ocp,
    build_ocp,
    correction_bounds,
    make_grid,
    shift_index,
    weight_vector,
)
from nmpc.sensitivity import gauss_newton_function, residual_function

__all__ = ["NmpcSettings", "RtiController", "SolveResult"]

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger("quadgw.nmpc")
# hpipm (CasADi 3.8.2) keeps returning its first solution when evaluated through a
# function buffer, while reporting success: it goes through the ordinary call instead
_NO_BUFFER = frozenset({"hpipm"})
_H_REG = 1e-12  # added to the Gauss-Newton Hessian diagonal (typical entries 1e-5..1e-2)
LOG_INTERVAL_S = 5.0


class SolveResult(NamedTuple):
    """Outcome of one controller call; `correction` is the one to apply now [N m]."""

    correction: float
    sequence: FloatArray
    ok: bool
    status: str
    iterations: int
    solve_time_ms: float
    cost: float


def _clip(u: FloatArray, lo: float, hi: float) -> FloatArray:
    """`np.clip(u, lo, hi)` in place (lo <= hi), without its dispatch overhead."""
    np.maximum(u, lo, out=u)
    return np.minimum(u, hi, out=u)


class _Failure(Exception):
    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(detail or reason)
        self.reason = reason


class _Buffered:
    """A CasADi function bound to preallocated numpy inputs and outputs."""

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.buf, self.eval = fn.buffer()
        bind: Any = self.buf  # the stub asks for a size argument the binding refuses
        for i, a in enumerate(self.args):
            bind.set_arg(i, memoryview(cast(Any, a)))
        for i, r in enumerate(self.res):
            bind.set_res(i, memoryview(cast(Any, r)))

    def success(self) -> bool:
        return bool(self.buf.stats().get("success", False))


def qp_options(name: str, n: int) -> dict[str, Any]:
    """Quiet, exact-enough settings for the small dense box QP."""
    if name == "qpoases":
        return {"printLevel": "none", "sparse": False, "error_on_fail": False}
    if name == "osqp":
        return {"osqp": {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "polish": False},
                "error_on_fail": False}
    if name == "hpipm":  # one stage, every variable a 'state' with box bounds
        return {"N": 0, "nx": [n], "nu": [0], "ng": [0], "error_on_fail": False}
    return {"error_on_fail": False}


# Built problems per (structural settings, model): building the SX graph and hashing its
# C source costs seconds, so controllers of the same problem (tests, tuning, lockstep
# runs in one process) share the compiled functions; each keeps its own buffers and state.
_BUILT: dict[tuple[Any, ...], tuple[Ocp, ca.Function, ca.Function]] = {}


def _structure_key(s: NmpcSettings, p: ModelParams) -> tuple[Any, ...]:
    return (s.steps, s.substep, s.delay(p), s.n_pending(p), s.loop_dt, s.compile, s.cache_dir,
            p, s.lash_rate_weight, s.lash_band_nm)


def _build(s: NmpcSettings, p: ModelParams, ocp: Ocp | None
           ) -> tuple[Ocp, ca.Function, ca.Function]:
    key = _structure_key(s, p)
    if ocp is None and key in _BUILT:
        return _BUILT[key]
    o = ocp or build_ocp(s, p)
    if ocp is None:  # one compiled substep called along the horizon (nmpc.sensitivity)
        gn, res = gauss_newton_function(s, p), residual_function(s, p)
    else:
        jac = ca.jacobian(o.residual, o.u)
        gn = ca.Function("quadgw_nmpc_gn", [o.u, o.p],
                         [o.residual, ca.densify(ca.mtimes(jac.T, jac)),
                          ca.densify(ca.mtimes(jac.T, o.residual))])
        res = ca.Function("quadgw_nmpc_res", [o.u, o.p], [o.residual])
    cache = Path(s.cache_dir) if s.cache_dir else None
    built = (o, compiled(gn, cache, s.compile), compiled(res, cache, s.compile))
    if ocp is None:
        _BUILT[key] = built
    return built


class RtiController:
    """Road-preview NMPC torque correction (real-time iteration, warm started)."""

    def __init__(self, settings: NmpcSettings | None = None,
                 params: ModelParams | None = None, ocp: Ocp | None = None) -> None:
        self.settings = settings or NmpcSettings()
        self.params = params or ModelParams()
        if ocp is not None and (ocp.params != self.params or ocp.grid != make_grid(
                self.settings, self.params)):
            raise ValueError("the OCP was built for other model parameters or another grid")
        self.ocp, gn, res = _build(self.settings, self.params, ocp)
        o, s = self.ocp, self.settings
        n = o.grid.n_controls
        self._gn = _Buffered(gn)
        self._res = _Buffered(res)
        qp = ca.conic("quadgw_nmpc_qp", s.qp_solver,
                      {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity(0, n)},
                      qp_options(s.qp_solver, n))
        self._qp = _Buffered(qp)
        self._qp_step: Callable[[FloatArray, FloatArray, FloatArray, FloatArray],
                                tuple[FloatArray, bool]] = self._solve_qp
        self._delay = s.delay(self.params)
        self._delay_h = o.grid.delay_intervals(self._delay)
        self._lag = float(getattr(self.params, "motor_lag", 1.0))
        self._times = o.grid.node_times_for(self._delay)
        self._starts = np.array(o.grid.control_starts)
        self._shift = shift_index(self._starts, s.loop_dt)
        lay = o.layout
        self._slots = (lay.x0, lay.preview, lay.pending, lay.torque_request,
                       lay.prev_correction, lay.weights, lay.speed_offset, lay.delay_h,
                       lay.motor_lag)
        self._weights = weight_vector(s)
        self._budget_ms = s.budget_ms
        self._u = np.zeros(n)
        self.failures: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._warm_up()

    def _warm_up(self) -> None:
        """Untimed solves of `_warm_up_cases` before the first real one.

        The first evaluation of each function allocates (~1 ms), and the QP's code for
        active bounds runs first when a correction saturates; on a slow or emulated CPU a
        first run of code costs tens of milliseconds. Solving these once keeps that out of
        the first timed solves.
        """
        self._budget_ms = math.inf
        for x0, road, pending, request in self._warm_up_cases():
            self.solve(x0, road, pending, request, 0.0)
            self.reset()
        self._budget_ms = self.settings.budget_ms
        self.failures.clear()
        self._last_log.clear()

    def _warm_up_cases(self) -> list[tuple[FloatArray, FloatArray, FloatArray, float]]:
        """(x0, preview, pending, request): a flat road, a bump and a saturating step."""
        x0 = steady_state(8.0, 20.0, self.params)
        t, node = np.unique(self._times, return_inverse=True)  # zero-length delay intervals
        roads = [np.zeros(self.preview_shape)]
        for height, shape in ((0.02, "bump"), (0.05, "step")):
            road = np.zeros(self.preview_shape)
            for j, lag in enumerate((0.0, 0.0, 0.1, 0.1)):  # front, then rear wheels
                if shape == "bump":
                    w = height * np.exp(-((t - 0.1 - lag) / 0.03) ** 2)
                else:
                    w = np.where(t >= 0.05 + lag, height, 0.0)
                road[:, j] = w[node]
                road[:, 4 + j] = (np.gradient(w, t) / 8.0)[node]  # tan(beta) at 8 m/s
            roads.append(road)
        pending = np.full(self.n_pending, 20.0)
        return [(x0, road, pending, 20.0) for road in roads]

    # Shapes ---------------------------------------------------------------------------
    def preview_times(self) -> FloatArray:
        """Times [s] from now of the preview rows (every integration node)."""
        return self._times.copy()

    @property
    def delay(self) -> float:
        """The pure delay compensated now [s]."""
        return self._delay

    @property
    def lag(self) -> float:
        """The motor lag of the prediction model now [s] (eq 27)."""
        return self._lag

    def set_powertrain(self, delay: float, lag: float) -> None:
        """Compensate another pure delay (up to the compiled maximum) and motor lag from
        the next solve; the preview times change with the delay (`preview_times`)."""
        if not lag > 0.0:
            raise ValueError(f"motor lag must be positive, got {lag}")
        self._delay_h = self.ocp.grid.delay_intervals(delay)
        self._times = self.ocp.grid.node_times_for(delay)
        self._delay, self._lag = float(delay), float(lag)

    @property
    def preview_shape(self) -> tuple[int, int]:
        return (len(self._times), ROAD_ROWS)

    @property
    def n_pending(self) -> int:
        return self.ocp.grid.n_pending

    @property
    def n_controls(self) -> int:
        return self.ocp.grid.n_controls

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from a zero correction)."""
        self._u[:] = 0.0

    # Evaluation helpers ----------------------------------------------------------------
    def _pack(self, out: FloatArray, x0: ArrayLike, preview: ArrayLike, pending: ArrayLike,
              torque_request: float, prev_correction: float,
              speed_offset: float = 0.0) -> None:
        ix0, iroad, ipend, ireq, iprev, iw, ioff, idelay, ilag = self._slots
        x = np.asarray(x0, dtype=np.float64)
        road = np.asarray(preview, dtype=np.float64)
        pend = np.asarray(pending, dtype=np.float64)
        if x.shape != (ix0.stop,) or road.shape != self.preview_shape or (
                pend.shape != (self.n_pending,)):
            raise _Failure("bad_shape", f"x0 {x.shape}, preview {road.shape}, "
                                        f"pending {pend.shape}")
        out[ix0] = x
        out[iroad] = road.ravel()
        out[ipend] = pend
        out[ireq] = torque_request
        out[iprev] = prev_correction
        out[iw] = self._weights
        out[ioff] = speed_offset
        out[idelay] = self._delay_h
        out[ilag] = self._lag
        if not math.isfinite(out.sum()):
            raise _Failure("nan_input")

    def cost(self, sequence: ArrayLike, x0: ArrayLike, preview: ArrayLike, pending: ArrayLike,
             torque_request: float, prev_correction: float = 0.0) -> float:
        """J of eq 34 for a correction sequence (raises ValueError on bad shapes)."""
        p = np.zeros(self.ocp.layout.size)
        try:
            self._pack(p, x0, preview, pending, torque_request, prev_correction)
        except _Failure as exc:
            raise ValueError(str(exc)) from None
        self._res.args[0][:] = np.asarray(sequence, dtype=np.float64)
        self._res.args[1][:] = p
        self._res.eval()
        return 0.5 * float(self._res.res[0] @ self._res.res[0])

    def predict(self, sequence: ArrayLike, x0: ArrayLike, preview: ArrayLike, pending: ArrayLike,
                torque_request: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Predicted node times, states (n_nodes x 22) and body acceleration (n_nodes)."""
        p = np.zeros(self.ocp.layout.size)
        try:
            self._pack(p, x0, preview, pending, torque_request, 0.0)
        except _Failure as exc:
            raise ValueError(str(exc)) from None
        # the whole single-shooting graph: seconds, once per OCP (controllers share it)
        states, accel = self.ocp.prediction(np.asarray(sequence, dtype=np.float64), p)
        return self.preview_times(), np.array(states).T, np.array(accel).ravel()

    def bounds(self, torque_request: float) -> tuple[float, float]:
        """Box on every correction for this request (eq 38 and +-corr_max)."""
        return correction_bounds(torque_request, self.settings, self.params)

    def _solve_qp(self, h: FloatArray, g: FloatArray, lb: FloatArray, ub: FloatArray,
                  ) -> tuple[FloatArray, bool]:
        qp = self._qp
        if self.settings.qp_solver in _NO_BUFFER:
            n = len(g)
            sol = qp.fn.call({"h": h.reshape(n, n), "g": g, "lbx": lb, "ubx": ub})
            return np.array(sol["x"]).ravel(), bool(qp.fn.stats().get("success", False))
        qp.args[0][:] = h
        qp.args[1][:] = g
        qp.args[5][:] = lb
        qp.args[6][:] = ub
        qp.eval()
        return qp.res[0], qp.success()

    # The real-time iteration -----------------------------------------------------------
    def solve(self, x0: ArrayLike, preview: ArrayLike, pending: ArrayLike,
              torque_request: float, prev_correction: float = 0.0,
              speed_offset: float = 0.0) -> SolveResult:
        """One controller step; never raises (see the module docstring)."""
        t0 = time.perf_counter()
        done = 0
        try:
            gn = self._gn
            self._pack(gn.args[1], x0, preview, pending, torque_request, prev_correction,
                       speed_offset)
            lo, hi = self.bounds(float(torque_request))
            u = _clip(self._u[self._shift], lo, hi)
            for _ in range(self.settings.iterations):
                gn.args[0][:] = u
                gn.eval()
                gn.res[1][:: len(u) + 1] += _H_REG  # keeps the QP strictly convex
                if not (math.isfinite(gn.res[1].sum()) and math.isfinite(gn.res[2].sum())):
                    raise _Failure("nan_output", "non-finite Gauss-Newton matrices")
                du, success = self._qp_step(gn.res[1], gn.res[2], lo - u, hi - u)
                if not success:
                    raise _Failure("qp_failure")
                if not math.isfinite(du.sum()):
                    raise _Failure("nan_output", "non-finite QP step")
                u = _clip(u + du, lo, hi)
                done += 1
            self._res.args[0][:] = u
            self._res.args[1][:] = gn.args[1]
            self._res.eval()
            cost = 0.5 * float(self._res.res[0] @ self._res.res[0])
            if not np.isfinite(cost):
                raise _Failure("nan_output", "non-finite cost")
            elapsed = (time.perf_counter() - t0) * 1e3
            if elapsed > self._budget_ms:
                raise _Failure("budget", f"{elapsed:.3f} ms > {self._budget_ms} ms")
        except _Failure as exc:
            return self._fail(exc.reason, str(exc), done, t0)
        except Exception as exc:  # the control loop must survive anything
            return self._fail("exception", f"{type(exc).__name__}: {exc}", done, t0)
        self._u[:] = u
        seq = u.copy()
        seq.flags.writeable = False
        return SolveResult(float(seq[0]), seq, True, "ok", done,
                           (time.perf_counter() - t0) * 1e3, cost)

    def _fail(self, reason: str, detail: str, done: int, t0: float) -> SolveResult:
        self.reset()
        count = self.failures.get(reason, 0) + 1
        self.failures[reason] = count
        now = time.monotonic()
        last = self._last_log.get(reason)
        if last is None or now - last >= LOG_INTERVAL_S:
            self._last_log[reason] = now
            _LOG.warning("NMPC solve failed (%s: %s); correction 0, warm start reset "
                         "(%d times)", reason, detail, count)
        seq = np.zeros(self.n_controls)
        seq.flags.writeable = False
        return SolveResult(0.0, seq, False, reason, done, (time.perf_counter() - t0) * 1e3,
                           float("nan"))
