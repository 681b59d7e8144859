"""The compiled pieces of the real-time iteration (`nmpc.solver`): one Gauss-Newton step of
the eq 34 OCP as one CasADi function (the full step, the feedback step with prepared
matrices, the preparation), the numpy buffers they run in, and the problems built once
per (structural settings, model) and shared by the controllers of one process.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from gateway.common.casadi_build import compiled
from nmpc.model import ModelParams
from nmpc.ocp import NmpcSettings, Ocp, ParamLayout, build_ocp
from nmpc.sensitivity import gauss_newton_function, jacobian_function, residual_function

FloatArray = NDArray[np.float64]

_H_REG = 1e-12  # added to the Gauss-Newton Hessian diagonal (typical entries 1e-5..1e-2)
# The largest KKT residual of an accepted QP step [N m]: a hundredth of the torque
# frame's resolution (0.01 N m). Exact plugins (daqp, qpoases) give about 1e-14, osqp
# 1e-7 at most on the controller's problems.
QP_TOL_NM = 1e-4


def clip(u: FloatArray, lo: float, hi: float) -> FloatArray:
    """`np.clip(u, lo, hi)` in place (lo <= hi), without its dispatch overhead."""
    np.maximum(u, lo, out=u)
    return np.minimum(u, hi, out=u)




class Buffered:
    """A CasADi function bound to preallocated numpy inputs and outputs (`args` and `res`:
    arrays to bind instead of fresh ones, by position, so that functions share them)."""

    def __init__(self, fn: ca.Function, args: dict[int, FloatArray] | None = None,
                 res: dict[int, FloatArray] | None = None) -> None:
        self.fn = fn
        self.args = [(args or {}).get(i, np.zeros(fn.nnz_in(i))) for i in range(fn.n_in())]
        self.res = [(res or {}).get(i, np.zeros(fn.nnz_out(i))) for i in range(fn.n_out())]
        sizes = [fn.nnz_in(i) for i in range(fn.n_in())] + [
            fn.nnz_out(i) for i in range(fn.n_out())]
        if [a.size for a in self.args + self.res] != sizes:  # the buffer would overrun
            raise ValueError(f"{fn.name()}: arrays of sizes {sizes} needed")
        self.buf, self.eval = fn.buffer()
        bind: Any = self.buf  # the stub asks for a size argument the binding refuses
        for i, a in enumerate(self.args):
            bind.set_arg(i, memoryview(cast(Any, a)))
        for i, r in enumerate(self.res):
            bind.set_res(i, memoryview(cast(Any, r)))


def rti_step_function(gn: ca.Function, qp: ca.Function) -> ca.Function:
    """(U0, P, lo, hi) -> (U1, kkt, check): one Gauss-Newton step of eq 34 from U0 within
    the box lo <= U <= hi (eq 38).

    (r, H, g) = `gn`(U0, P); dU solves min 0.5 dU'H dU + g'dU on lo - U0 <= dU <= hi - U0
    with `qp`; U1 = clip(U0 + dU). `kkt` is the step's KKT residual in N m: the largest
    distance of each dU_i from its coordinate's optimum given the others, projected on its
    bounds (max |dU - clip(dU - (H dU + g) / diag H)|; zero at the QP's optimum). `check`
    sums r, H, g and dU: not finite when any of them is not."""
    u0 = ca.MX.sym("u0", gn.nnz_in(0))
    p = ca.MX.sym("p", gn.nnz_in(1))
    lo, hi = ca.MX.sym("lo"), ca.MX.sym("hi")
    r, h, g = gn(u0, p)
    return ca.Function("quadgw_nmpc_rti", [u0, p, lo, hi], _box_step(qp, u0, r, h, g, lo, hi))


def feedback_step_function(res: ca.Function, qp: ca.Function) -> ca.Function:
    """(U0, P, H, J, lo, hi) -> (U1, kkt, check): `rti_step_function`'s step with H = J'J
    and J prepared beforehand (`jacobian_function`, at another P): r = `res`(U0, P) and
    g = J'r, the rest as there."""
    n, m = res.nnz_in(0), res.nnz_out(0)
    u0 = ca.MX.sym("u0", n)
    p = ca.MX.sym("p", res.nnz_in(1))
    h, jac = ca.MX.sym("h", n, n), ca.MX.sym("j", m, n)
    lo, hi = ca.MX.sym("lo"), ca.MX.sym("hi")
    r = res(u0, p)
    g = ca.mtimes(jac.T, r)
    return ca.Function("quadgw_nmpc_feedback", [u0, p, h, jac, lo, hi],
                       _box_step(qp, u0, r, h, g, lo, hi))


def next_parameters(u: Any, p: Any, rows: Any, layout: ParamLayout) -> Any:
    """P one period on, as the preparation predicts it from a solve's sequence U and
    parameters P: the preview rows R (read one period further along their node times:
    eq 44 with the car moved on), the pending torques one on with the total just planned
    (request plus U[0]) last, U[0] as the previous correction; the rest as it is."""
    ireq, iprev = layout.torque_request, layout.prev_correction
    pend = p[layout.pending]
    if layout.n_pending:
        pend = ca.vertcat(pend[1:], p[ireq] + u[0])
    return ca.vertcat(p[:layout.preview.start], rows, pend, p[ireq], u[0], p[iprev + 1:])


def _prediction_inputs(n_u: int, layout: ParamLayout) -> tuple[Any, Any, Any]:
    """The symbols (U, P, R) of `next_parameters`."""
    return (ca.MX.sym("u", n_u), ca.MX.sym("p", layout.size),
            ca.MX.sym("r", layout.preview.stop - layout.preview.start))


def next_parameters_function(n_u: int, layout: ParamLayout) -> ca.Function:
    """(U, P, R) -> `next_parameters`: the problem the advanced steps solve."""
    u, p, rows = _prediction_inputs(n_u, layout)
    return ca.Function("quadgw_nmpc_next_p", [u, p, rows], [next_parameters(u, p, rows, layout)])


def preparation_function(jac: ca.Function, layout: ParamLayout,
                         shift: Sequence[int]) -> ca.Function:
    """(U, P, R) -> (J'J, J, check): the next solve's Gauss-Newton matrices of eq 34
    (`jac`: `jacobian_function`) at the point predicted from this solve's sequence U and
    parameters P: U shifted one period (the warm start: U[shift]), P one period on
    (`next_parameters`). `check` sums J'J: not finite when J is not."""
    u, p, rows = _prediction_inputs(jac.nnz_in(0), layout)
    jtj, j = jac(u[[int(i) for i in shift]], next_parameters(u, p, rows, layout))
    return ca.Function("quadgw_nmpc_prep", [u, p, rows], [jtj, j, ca.sum1(ca.vec(jtj))])


def _box_step(qp: ca.Function, u0: Any, r: Any, h: Any, g: Any, lo: Any, hi: Any
              ) -> list[Any]:
    """[U1, kkt, check] of the box QP step from U0 (see `rti_step_function`)."""
    h = h + _H_REG * ca.DM.eye(u0.numel())  # keeps the QP strictly convex
    lbx, ubx = lo - u0, hi - u0
    du = qp(h=h, g=g, lbx=lbx, ubx=ubx)["x"]
    grad = ca.mtimes(h, du) + g
    kkt = ca.mmax(ca.fabs(du - ca.fmin(ca.fmax(du - grad / ca.diag(h), lbx), ubx)))
    check = ca.sum1(r) + ca.sum1(ca.vec(h)) + ca.sum1(g) + ca.sum1(du)
    return [ca.fmin(ca.fmax(u0 + du, lo), hi), kkt, check]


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
_BUILT_PREP: dict[tuple[Any, ...], ca.Function] = {}
_BUILT_JAC: dict[tuple[Any, ...], ca.Function] = {}


def _structure_key(s: NmpcSettings, p: ModelParams) -> tuple[Any, ...]:
    return (s.steps, s.substep, s.delay(p), s.n_pending(p), s.loop_dt, s.compile, s.cache_dir,
            p, s.lash_rate_weight, s.lash_band_nm)


def build_problem(s: NmpcSettings, p: ModelParams, ocp: Ocp | None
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


def build_preparation(s: NmpcSettings, p: ModelParams, layout: ParamLayout,
                shift: Sequence[int]) -> ca.Function:
    """The preparation (`preparation_function`), compiled and shared like `build_problem`'s
    (always the compact form: an OCP given in SX has the same Jacobian to rounding)."""
    key = _structure_key(s, p)
    if key not in _BUILT_PREP:
        _BUILT_PREP[key] = compiled(preparation_function(jacobian_function(s, p), layout, shift),
                                   Path(s.cache_dir) if s.cache_dir else None, s.compile)
    return _BUILT_PREP[key]


def build_jacobian(s: NmpcSettings, p: ModelParams) -> ca.Function:
    """J'J and J (`jacobian_function`) for the advanced steps, compiled and shared."""
    key = _structure_key(s, p)
    if key not in _BUILT_JAC:
        _BUILT_JAC[key] = compiled(jacobian_function(s, p),
                                   Path(s.cache_dir) if s.cache_dir else None, s.compile)
    return _BUILT_JAC[key]
