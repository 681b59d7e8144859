"""Compact functions for the real-time iteration: eq 34's residual and its Gauss-Newton
matrices, with the horizon's substeps as calls of one compiled substep.

`nmpc.ocp.build_ocp` spells the residual out as one SX expression, so its compiled code
holds every RK4 substep (and, in the Jacobian, every substep's derivative) once for each
of the ~37 substeps: about 1.8 MB of machine code for the nominal model. A control cycle
that starts after 8 ms of sleep finds little of it in the cache, and loading it cost about
five times the solve itself on a busy host. Here the same residual is an MX graph that
calls one RK4 substep function (the states only, through the pure delay, where nothing
depends on the corrections) and one substep with forward sensitivities S = dx/dU
(x+ = F(x, u): S+ = F_x S + F_u du/dU, eq 34's single shooting differentiated exactly),
and the output of eq 35 with its sensitivity: each in the compiled code once. The
Jacobian is assembled from the sensitivities by the same rows as the residual
(`nmpc.ocp._rows`), so J'J and J'r are those of the SX form to rounding.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from nmpc.model import IX_TM
from nmpc.ocp import (
    Model,
    NmpcSettings,
    _model_of,
    _rk4,
    _rows,
    _Setup,
    _setup,
    lash_rate_row,
    lash_rows,
    lash_substeps,
)


def _substeps(st: _Setup, params: Model) -> tuple[ca.Function, ...]:
    """The RK4 substep, the substep with sensitivities, the output, and the output with
    its sensitivity, as SX functions of the packed parameters."""
    lay, m = st.layout, st.grid.n_controls
    n = lay.n_states
    x, s = ca.SX.sym("x", n), ca.SX.sym("s", n, m)
    cmd, dcmd, h = ca.SX.sym("cmd"), ca.SX.sym("dcmd", 1, m), ca.SX.sym("h")
    road0, road1, p = ca.SX.sym("road0", 8), ca.SX.sym("road1", 8), ca.SX.sym("p", lay.size)
    model = _model_of(params, p, lay)
    t_req = p[lay.torque_request]
    nxt = _rk4(x, cmd, road0, road1, h, model, t_req)
    step = ca.Function("quadgw_rk4", [x, cmd, road0, road1, h, p], [nxt])
    sens = ca.Function("quadgw_rk4_sens", [x, s, cmd, dcmd, road0, road1, h, p],
                       [nxt, ca.jtimes(nxt, ca.vertcat(x, cmd), ca.vertcat(s, dcmd))])
    acc = model.accel(x, t_req)
    out = ca.Function("quadgw_accel", [x, p], [acc])
    out_sens = ca.Function("quadgw_accel_sens", [x, s, p], [acc, ca.jtimes(acc, x, s)])
    return step, sens, out, out_sens


def _unit_row(k: int, m: int) -> ca.DM:
    """dcmd/dU of a control interval: e_k for the k-th correction, zero while pending."""
    row = ca.DM.zeros(1, m)
    if k >= 0:
        row[k] = 1.0
    return row


def _lash_jacobian(st: _Setup, nodes: list[tuple[Any, Any]]) -> list[Any]:
    """Rows of the Jacobian of `nmpc.ocp.lash_rows`: the chain rule through the motor
    torque's sensitivity and the command's (exact, like the SX form's)."""
    m, lag = st.grid.n_controls, st.p[st.layout.motor_lag]
    tm, cmd, lag_sym = ca.SX.sym("tm"), ca.SX.sym("cmd"), ca.SX.sym("lag")
    rows = []
    for j, k, h in lash_substeps(st):
        r = lash_rate_row(tm, cmd, lag_sym, h, st.settings)
        grad = ca.Function("g", [tm, cmd, lag_sym], [ca.jacobian(r, ca.vertcat(tm, cmd))])
        x, s = nodes[j]
        g = grad(x[IX_TM], st.inputs[k], lag)
        rows.append(g[0] * s[IX_TM, :] + g[1] * _unit_row(k - st.grid.n_pending, m))
    return rows


def _horizon(st: _Setup, params: Model, with_jacobian: bool) -> tuple[Any, Any]:
    """The residual (and its Jacobian, else None) as MX over U and P."""
    grid, lay, p = st.grid, st.layout, st.p
    m, first = grid.n_controls, grid.first_horizon_node
    step, sens, out, out_sens = _substeps(st, params)
    x = p[lay.x0]
    a_ref = st.model.reference(p[lay.torque_request], x[0])  # eq 37
    v_ref0 = x[0] + p[lay.speed_offset]
    s = ca.MX.zeros(lay.n_states, m)
    nodes = [(x, s)]
    for j, hj in enumerate(st.steps):
        k = grid.sub_input[j]
        args = (st.inputs[k], st.road[:, j], st.road[:, j + 1], hj, p)
        if j < first or not with_jacobian:  # through the delay nothing depends on U
            x = step(x, *args)
        else:
            x, s = sens(x, s, args[0], _unit_row(k - grid.n_pending, m), *args[1:])
        nodes.append((x, s))
    zero = ca.MX.zeros(1, m)
    speed = [xn[0] for xn, _ in nodes]
    accel: list[Any] = [0.0] * first  # the rows read the outputs from the horizon's start
    d_accel: list[Any] = [zero] * first
    for xn, sn in nodes[first:]:
        if with_jacobian:
            a, da = out_sens(xn, sn, p)
            accel.append(a)
            d_accel.append(da)
        else:
            accel.append(out(xn, p))
    res = _rows(st, speed, accel, st.u, p[lay.prev_correction], a_ref, v_ref0)
    res = ca.vertcat(res, *lash_rows(st, [xn for xn, _ in nodes]))
    if not with_jacobian:
        return res, None
    d_speed = [sn[0, :] for _, sn in nodes]
    jac = _rows(st, d_speed, d_accel, ca.MX.eye(m), zero, 0.0, 0.0)
    return res, ca.vertcat(jac, *_lash_jacobian(st, nodes))


def gauss_newton_function(settings: NmpcSettings, params: Model) -> ca.Function:
    """(U, P) -> (r, J'J, J'r) of eq 34, from the calls of the compact substeps."""
    st = _setup(settings, params, ca.MX)
    res, jac = _horizon(st, params, with_jacobian=True)
    return ca.Function("quadgw_nmpc_gn", [st.u, st.p],
                       [res, ca.densify(ca.mtimes(jac.T, jac)),
                        ca.densify(ca.mtimes(jac.T, res))])


def jacobian_function(settings: NmpcSettings, params: Model) -> ca.Function:
    """(U, P) -> (J'J, J) of eq 34: the Gauss-Newton matrices without the residual's
    gradient, for a step whose residual is evaluated later (`nmpc.solver`'s preparation)."""
    st = _setup(settings, params, ca.MX)
    _, jac = _horizon(st, params, with_jacobian=True)
    return ca.Function("quadgw_nmpc_jac", [st.u, st.p],
                       [ca.densify(ca.mtimes(jac.T, jac)), ca.densify(jac)])


def residual_function(settings: NmpcSettings, params: Model) -> ca.Function:
    """(U, P) -> r of eq 34, from the calls of the compact RK4 substep."""
    st = _setup(settings, params, ca.MX)
    res, _ = _horizon(st, params, with_jacobian=False)
    return ca.Function("quadgw_nmpc_res", [st.u, st.p], [res])


__all__ = ["gauss_newton_function", "jacobian_function", "residual_function"]
