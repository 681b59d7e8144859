"""Real-time iteration of the eq 34 OCP: condensed single-shooting Gauss-Newton SQP.

At construction the residual r(U, p) of `nmpc.ocp` (integration through the powertrain
delay, then the horizon) is built, together with H = J'J and g = J'r, as the compact MX
functions of `nmpc.sensitivity` (one RK4 substep, with forward sensitivities, called along
the horizon: a tenth of the machine code of the spelled-out SX form, which a cycle after a
sleep has to load from a cold cache), and compiled to C through
`gateway.common.casadi_build.compiled`; an OCP given by the caller is differentiated as
SX. One Gauss-Newton step is one CasADi function (`rti_step_function`): the compiled
H and g, the box QP (a CasADi conic built once), the clipped new sequence and the QP's
own optimality check, so a step crosses from Python into CasADi once. It is evaluated
through a function buffer over preallocated numpy arrays, so a call allocates no DM.
Each `solve` shifts the previous solution onto the new grid, runs `iterations`
Gauss-Newton steps (1 by default: the real-time iteration) and returns the first
correction; the cost J of the result is evaluated only when asked (`solution_cost`).

With `settings.prepare` (the default) the real-time iteration is split as Diehl's is, into
a preparation and a feedback phase: `prepare()`, called once the correction is on the bus,
computes J'J and J at the shifted sequence and the parameters of the solve just done
predicted one period on (the preview read one period further, one BLAS product; the
pending torques with the total just planned: `preparation_function`, compiled); the next
solve's first step then only evaluates the residual r at the new measurements and solves
the QP with g = J'r (`feedback_step_function`: a fifth of the full step's work).
A solve that finds no preparation makes it itself first, from the same stored sequence
and parameters, so the corrections do not depend on whether or when `prepare` was
called: only the time from the measurements to the correction does.

With `settings.prepare_iterations` k > 0 the preparation first takes k full Gauss-Newton
steps on that predicted problem, from the shifted sequence, and computes J'J and J at their
result, from which the next solve then starts (the advanced-step real-time iteration:
k + `iterations` steps a cycle, only `iterations` of them after the measurements). A step
that is not finite or not optimal drops them for the plain preparation.

QP plugin: daqp (dual active set, exact on a box QP, silent) is the default; osqp
(ADMM, inexact on near-zero costs), qpoases (prints a banner) and hpipm are accepted.
A QP step is accepted when it meets the box QP's optimality (KKT) conditions to within
`QP_TOL_NM`, whatever the plugin reports: the check is part of the step's function.
The problem is nearly linear-quadratic in the corrections, so one Gauss-Newton step lands
close to the optimum. `quadgw bench solver --json` measures the step against a full
ipopt solve in the same run.

Failures never raise: a non-finite input or output, a QP step that is not optimal, an
exception or a solve over `budget_ms` give correction 0 with ok False and a status naming
the reason, reset the warm start, count the reason in `failures` and log one line per
reason per 5 s on the "quadgw.nmpc" logger. The returned sequence is clipped to the box
as a final guard.
"""

from __future__ import annotations

import logging
import math
import time
from typing import NamedTuple

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.common.envelope import ROAD_ROWS
from nmpc.model import ModelParams, steady_state
from nmpc.ocp import NmpcSettings, Ocp, correction_bounds, make_grid, shift_index, weight_vector
from nmpc.steps import (
    QP_TOL_NM,
    Buffered,
    build_jacobian,
    build_preparation,
    build_problem,
    clip,
    feedback_step_function,
    next_parameters_function,
    qp_options,
    rti_step_function,
)

__all__ = ["NmpcSettings", "RtiController", "SolveResult"]

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger("quadgw.nmpc")
LOG_INTERVAL_S = 5.0


class SolveResult(NamedTuple):
    """Outcome of one controller call; `correction` is the one to apply now [N m].

    `params` is the solve's parameter vector (None on failure), kept so that
    `RtiController.solution_cost` can evaluate J when somebody asks: the loop does not."""

    correction: float
    sequence: FloatArray
    ok: bool
    status: str
    iterations: int
    solve_time_ms: float
    params: FloatArray | None


class _Failure(Exception):
    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(detail or reason)
        self.reason = reason


class RtiController:
    """Road-preview NMPC torque correction (real-time iteration, warm started)."""

    def __init__(self, settings: NmpcSettings | None = None,
                 params: ModelParams | None = None, ocp: Ocp | None = None) -> None:
        self.settings = settings or NmpcSettings()
        self.params = params or ModelParams()
        if ocp is not None and (ocp.params != self.params or ocp.grid != make_grid(
                self.settings, self.params)):
            raise ValueError("the OCP was built for other model parameters or another grid")
        self.ocp, gn, res = build_problem(self.settings, self.params, ocp)
        o, s = self.ocp, self.settings
        n = o.grid.n_controls
        self._res = Buffered(res)
        qp = ca.conic("quadgw_nmpc_qp", s.qp_solver,
                      {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity(0, n)},
                      qp_options(s.qp_solver, n))
        self._rti = Buffered(rti_step_function(gn, qp))
        self._prepared = False  # the next solve's matrices are ready
        self._solved = False  # a solve's sequence and parameters to prepare from
        self._delay = s.delay(self.params)
        self._delay_h = o.grid.delay_intervals(self._delay)
        self._lag = float(getattr(self.params, "motor_lag", 1.0))
        self._mass = float(getattr(self.params, "mass_total", 1.0))
        self._times = o.grid.node_times_for(self._delay)
        self._starts = np.array(o.grid.control_starts)
        self._shift = shift_index(self._starts, s.loop_dt)
        self._u = np.zeros(n)
        # the preparation (J'J, J at the last solve's sequence and parameters predicted
        # one period on: it reads them where the solve leaves them) and the feedback step
        # (over the full step's parameters and box; the preparation's matrices its input)
        self._prep: Buffered | None = None
        self._fb: Buffered | None = None
        if s.prepare:
            rti_args = self._rti.args
            self._fb = Buffered(feedback_step_function(res, qp),
                                args={1: rti_args[1], 4: rti_args[2], 5: rti_args[3]})
            self._prep = Buffered(build_preparation(s, self.params, o.layout,
                                                    self._shift.tolist()),
                                  args={0: self._u, 1: rti_args[1]},
                                  res={0: self._fb.args[2], 1: self._fb.args[3]})
        # the advanced steps (`prepare_iterations`): full steps on the predicted problem,
        # then J'J and J at their result
        self._p_ahead = np.zeros(o.layout.size)
        self._u_ahead = np.zeros(n)
        self._advanced = False  # the next solve starts from `_u_ahead`, not the shift
        self._adv: Buffered | None = None
        self._jac: Buffered | None = None
        self._next_p: Buffered | None = None
        if self._fb is not None and self._prep is not None and s.prepare_iterations > 0:
            self._next_p = Buffered(next_parameters_function(n, o.layout),
                                    args={0: self._u, 1: self._rti.args[1],
                                          2: self._prep.args[2]}, res={0: self._p_ahead})
            self._adv = Buffered(self._rti.fn, args={1: self._p_ahead})
            self._jac = Buffered(build_jacobian(s, self.params),
                                 args={0: self._u_ahead, 1: self._p_ahead},
                                 res={0: self._fb.args[2], 1: self._fb.args[3]})
        shape = self.preview_shape
        # views: the last solve's preview rows, and the preparation's input of them ahead
        self._rows = self._rti.args[1][o.layout.preview].reshape(shape)
        self._rows_ahead = (self._prep.args[2] if self._prep is not None
                            else np.zeros(shape[0] * shape[1])).reshape(shape)
        self._set_ahead()
        lay = o.layout
        self._slots = (lay.x0, lay.preview, lay.pending, lay.torque_request,
                       lay.prev_correction, lay.weights, lay.speed_offset, lay.delay_h,
                       lay.motor_lag, lay.mass)
        self._weights = weight_vector(s)
        self._budget_ms = s.budget_ms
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
            for _ in range(2 if self._prep is not None else 1):  # full, then prepared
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
        self._prepared = self._solved = False  # matrices of the former powertrain
        self._set_ahead()

    @property
    def mass(self) -> float:
        """The total mass of the prediction model now [kg]."""
        return self._mass

    def set_mass(self, mass: float) -> None:
        """Predict with another total mass from the next solve (the quadricycle's model;
        the paper's SUV models ignore it)."""
        if not mass > 2.0 * (getattr(self.params, "mass_unsprung_front", 0.0)
                             + getattr(self.params, "mass_unsprung_rear", 0.0)):
            raise ValueError(f"total mass must exceed the unsprung masses, got {mass}")
        self._mass = float(mass)
        self._prepared = self._solved = False  # matrices of the former mass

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
        """Forget the warm start (the next solve starts from a zero correction) and any
        preparation."""
        self._u[:] = 0.0
        self._prepared = self._solved = self._advanced = False

    def prepare(self) -> None:
        """The preparation phase of the next solve (with `settings.prepare`; else nothing):
        J'J and J at the shifted sequence and the last solve's parameters one period on
        (`preparation_function`). Call it once the correction is sent; never raises (a failed
        preparation is made again, and fails the same way, in the next solve)."""
        prep = self._prep
        if prep is None or self._prepared or not self._solved:
            return
        try:  # the preview rows one period on: one BLAS product, the rest compiled
            np.matmul(self._ahead, self._rows, out=self._rows_ahead)
            if self._adv is not None and self._advance():
                return
            prep.eval()
            self._prepared = math.isfinite(prep.res[2][0])
        except Exception:  # the next solve takes the full step instead
            self._prepared = False

    def _advance(self) -> bool:
        """`prepare_iterations` Gauss-Newton steps on the next solve's problem as the
        preparation predicts it (`next_parameters`), from the shifted sequence within the
        last box; then J'J and J at their result, from which the next solve starts. False
        (nothing kept) when a step is not finite or not optimal: the plain preparation is
        made instead."""
        adv, jac, next_p = self._adv, self._jac, self._next_p
        assert adv is not None and jac is not None and next_p is not None
        next_p.eval()  # into `_p_ahead`, the advanced steps' parameters
        adv.args[2][0], adv.args[3][0] = lo, hi = self._rti.args[2][0], self._rti.args[3][0]
        step = clip(self._u[self._shift], lo, hi)
        for _ in range(self.settings.prepare_iterations):
            adv.args[0][:] = step
            adv.eval()
            step = adv.res[0]
            if not (math.isfinite(adv.res[2][0]) and math.isfinite(step.sum())
                    and adv.res[1][0] <= QP_TOL_NM):
                return False
        self._u_ahead[:] = step
        jac.eval()
        self._prepared = self._advanced = math.isfinite(float(jac.res[0].sum()))
        return self._prepared

    # Evaluation helpers ----------------------------------------------------------------
    def _pack(self, out: FloatArray, x0: ArrayLike, preview: ArrayLike, pending: ArrayLike,
              torque_request: float, prev_correction: float,
              speed_offset: float = 0.0) -> None:
        ix0, iroad, ipend, ireq, iprev, iw, ioff, idelay, ilag, imass = self._slots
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
        out[imass] = self._mass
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
        return self._cost_at(np.asarray(sequence, dtype=np.float64), p)

    def _cost_at(self, sequence: FloatArray, p: FloatArray) -> float:
        self._res.args[0][:] = sequence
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

    def _set_ahead(self) -> None:
        """The preparation's interpolation of the preview rows one period on, for the
        node times of the delay compensated now."""
        self._ahead = self._ahead_matrix() if self._prep is not None else np.zeros((0, 0))

    def _ahead_matrix(self) -> FloatArray:
        """The linear interpolation, held beyond the last node, of preview rows at their
        node times onto those times plus one period (`prepare` multiplies the rows by it;
        `preparation_function` takes the product)."""
        t = self._times
        tu, first = np.unique(t, return_index=True)
        out = np.zeros((t.size, t.size))
        for i, ti in enumerate(t + self.settings.loop_dt):
            k = int(np.searchsorted(tu, ti, side="right")) - 1
            if k >= tu.size - 1:
                out[i, first[-1]] = 1.0
                continue
            f = (ti - tu[k]) / (tu[k + 1] - tu[k])
            out[i, first[k]] += 1.0 - f
            out[i, first[k + 1]] += f
        return out

    def _iterate(self, u: FloatArray) -> tuple[FloatArray, float, float]:
        """One Gauss-Newton step from `u` (`rti_step_function`, or with the preparation's
        matrices `feedback_step_function`, once; the parameters and the box are already
        in the buffers): (new sequence, KKT residual, check sum)."""
        step = self._rti
        if self._prepared and self._fb is not None:
            self._prepared = False
            step = self._fb
        step.args[0][:] = u
        step.eval()
        return step.res[0], float(step.res[1][0]), float(step.res[2][0])

    # The real-time iteration -----------------------------------------------------------
    def solve(self, x0: ArrayLike, preview: ArrayLike, pending: ArrayLike,
              torque_request: float, prev_correction: float = 0.0,
              speed_offset: float = 0.0) -> SolveResult:
        """One controller step; never raises (see the module docstring)."""
        t0 = time.perf_counter()
        done = 0
        try:
            if not self._prepared:  # from the stored sequence and parameters: the same
                self.prepare()      # matrices as a preparation right after the last solve
            rti = self._rti
            p = rti.args[1]
            self._pack(p, x0, preview, pending, torque_request, prev_correction, speed_offset)
            lo, hi = self.bounds(float(torque_request))
            rti.args[2][0], rti.args[3][0] = lo, hi
            u = clip(self._u_ahead.copy() if self._advanced else self._u[self._shift], lo, hi)
            self._advanced = False
            for _ in range(self.settings.iterations):
                u, kkt, check = self._iterate(u)
                if not (math.isfinite(check) and math.isfinite(u.sum())):
                    raise _Failure("nan_output", "non-finite Gauss-Newton step")
                if not kkt <= QP_TOL_NM:
                    raise _Failure("qp_failure", f"KKT residual {kkt:.3g} N m")
                done += 1
            elapsed = (time.perf_counter() - t0) * 1e3
            if elapsed > self._budget_ms:
                raise _Failure("budget", f"{elapsed:.3f} ms > {self._budget_ms} ms")
        except _Failure as exc:
            return self._fail(exc.reason, str(exc), done, t0)
        except Exception as exc:  # the control loop must survive anything
            return self._fail("exception", f"{type(exc).__name__}: {exc}", done, t0)
        self._u[:] = u
        self._solved = True
        seq = u.copy()
        seq.flags.writeable = False
        return SolveResult(float(seq[0]), seq, True, "ok", done,
                           (time.perf_counter() - t0) * 1e3, p.copy())

    def solution_cost(self, result: SolveResult) -> float:
        """J of eq 34 at a solve's returned sequence (nan for a failed solve)."""
        if result.params is None:
            return float("nan")
        return self._cost_at(result.sequence, result.params)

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
                           None)
