"""RTI controller: optimality against ipopt, sign and timing, delay handling, bounds, failures."""

from __future__ import annotations

import dataclasses
import logging
import time

import casadi as ca
import numpy as np
import pytest
from nmpc_cases import SPEED, TORQUE, balance_torque, bump_preview, steady_case

from nmpc import solver as solver_mod
from nmpc import steps
from nmpc.model import IX_TM, IX_V, N_STATES, steady_state
from nmpc.reference import ReferenceSolver
from nmpc.solver import RtiController


def variant(ctrl: RtiController, **changes: object) -> RtiController:
    """Same grid and compiled functions, other weights/solver/iterations."""
    return RtiController(dataclasses.replace(ctrl.settings, **changes), ctrl.params,  # type: ignore[arg-type]
                         ocp=ctrl.ocp)


def in_box(ctrl: RtiController, seq: np.ndarray, torque_request: float) -> bool:
    lo, hi = ctrl.bounds(torque_request)
    c = ctrl.settings.corr_max
    return bool(np.all(seq >= lo) and np.all(seq <= hi) and np.all(np.abs(seq) <= c))


def test_shapes(ctrl: RtiController) -> None:
    assert ctrl.preview_shape == (35, 8) and ctrl.n_pending == 10
    np.testing.assert_allclose(ctrl.preview_times(), np.arange(35) * 0.01, atol=1e-12)


def test_flat_road_gives_no_correction(ctrl: RtiController) -> None:
    ctrl.reset()
    res = ctrl.solve(*steady_case(ctrl), 0.0)
    assert res.ok and res.status == "ok" and res.iterations == 1
    assert np.abs(res.sequence).max() < 0.1  # only the slow speed drift of a_ref
    t_bal = balance_torque(SPEED, ctrl.params)
    ctrl.reset()
    res = ctrl.solve(*steady_case(ctrl, torque=t_bal), 0.0)
    assert np.abs(res.sequence).max() < 1e-3 and ctrl.solution_cost(res) < 1e-10


@pytest.mark.parametrize("rear", [False, True])
def test_bump_ahead_sign_and_timing(ctrl: RtiController, rear: bool) -> None:
    """The bump decelerates the car: the torque must rise before the hit (lag)."""
    hit = 0.1 + 0.1  # 100 ms into the horizon, which starts after the 100 ms delay
    ctrl.reset()
    res = ctrl.solve(*steady_case(ctrl, bump_preview(ctrl, hit, rear=rear)), 0.0)
    assert res.ok
    seq = res.sequence
    k = int(np.argmax(np.abs(seq)))
    assert seq[k] > 2.0
    start = 0.1 + ctrl.ocp.grid.control_starts[k]  # when that step reaches the motor
    assert start < hit
    far = ctrl.solve(*steady_case(ctrl, bump_preview(ctrl, 1.0, rear=rear)), 0.0)
    assert np.abs(far.sequence).max() < 0.1  # beyond the preview: nothing to do


@pytest.mark.parametrize(("hit", "rear", "torque"), [
    (0.15, False, TORQUE), (0.22, False, 10.0), (0.3, True, TORQUE), (0.12, True, 45.0),
    (0.05, False, TORQUE)])
def test_rti_iterates_converge_to_ipopt(ctrl: RtiController, ref: ReferenceSolver,
                                        hit: float, rear: bool, torque: float) -> None:
    case = steady_case(ctrl, bump_preview(ctrl, hit, rear=rear), torque=torque)
    best = ref.solve(*case, 1.0)
    assert best.success
    j_ref = ctrl.cost(best.sequence, *case, 1.0)
    for iters in (1, 3):  # nearly linear-quadratic: one Gauss-Newton step converges
        rti = variant(ctrl, iterations=iters)
        res = rti.solve(*case, 1.0)
        assert res.ok and res.iterations == iters
        cost = rti.solution_cost(res)
        assert cost == pytest.approx(ctrl.cost(res.sequence, *case, 1.0))
        assert (cost - j_ref) / j_ref < 1e-6
        np.testing.assert_allclose(res.sequence, best.sequence, atol=1e-3)


def test_bounds_never_violated(ctrl: RtiController) -> None:
    rng = np.random.default_rng(7)
    wild = [variant(ctrl), variant(ctrl, q_acc=1e6, q_terminal=1e6, r_du=0.0, r_u=0.0),
            variant(ctrl, corr_max=3.0, iterations=3)]
    for c in wild:
        for _ in range(15):
            torque = float(rng.uniform(-45.0, 75.0))
            x0 = steady_state(float(rng.uniform(0.0, 25.0)), float(rng.uniform(-30, 57)),
                              ctrl.params)
            x0 += rng.normal(size=N_STATES) * np.r_[1.0, [0.02] * 20, 20.0, [0.0] * (N_STATES - 22)]
            preview = rng.normal(size=ctrl.preview_shape) * 0.05
            pending = rng.uniform(-30.0, 57.0, size=ctrl.n_pending)
            res = c.solve(x0, preview, pending, torque, float(rng.uniform(-20, 20)))
            assert in_box(c, np.asarray(res.sequence), torque), res
            assert res.correction == res.sequence[0]


def test_pending_step_shows_only_after_the_delay(ctrl: RtiController) -> None:
    t0 = balance_torque(SPEED, ctrl.params)
    x0, road, pending, _ = steady_case(ctrl, torque=t0)
    times, _, base = ctrl.predict(np.zeros(8), x0, road, pending, t0)
    assert np.abs(base - base[0]).max() < 1e-9
    step = pending.copy()
    step[5:] += 20.0  # commanded 50 ms ago: reaches the motor 50 ms from now
    _, states, acc = ctrl.predict(np.zeros(8), x0, road, step, t0)
    assert np.abs(acc[times <= 0.05 + 1e-9] - base[0]).max() < 1e-9
    assert acc[times > 0.07].min() > base[0] + 1e-3
    assert states[5, IX_TM] == pytest.approx(t0)  # the lag input switches at t = 50 ms
    assert states[6, IX_TM] > t0 + 1.0
    _, _, acc = ctrl.predict(np.full(8, 20.0), x0, road, pending, t0)  # correction now
    assert np.abs(acc[times <= 0.1 + 1e-9] - base[0]).max() < 1e-9
    assert acc[-1] > base[0] + 0.1


def test_delay_shifts_the_optimal_correction(ctrl: RtiController, ref: ReferenceSolver) -> None:
    """Bump at T with the delay == bump at T - D without it, and differs from bump at T."""
    nodelay_settings = dataclasses.replace(ctrl.settings, delay_s=0.0, compile=False)
    nodelay = RtiController(nodelay_settings, ctrl.params)
    ref0 = ReferenceSolver(nodelay_settings, ctrl.params, ocp=nodelay.ocp)
    t0 = balance_torque(SPEED, ctrl.params)
    delay = ctrl.settings.delay(ctrl.params)
    hit = delay + 0.12
    with_delay = steady_case(ctrl, bump_preview(ctrl, hit), torque=t0)
    shifted = steady_case(nodelay, bump_preview(nodelay, hit - delay), torque=t0)
    same_time = steady_case(nodelay, bump_preview(nodelay, hit), torque=t0)
    a = ref.solve(*with_delay, 0.0).sequence
    b = ref0.solve(*shifted, 0.0).sequence
    c = ref0.solve(*same_time, 0.0).sequence
    assert np.abs(a).max() > 2.0
    np.testing.assert_allclose(a, b, atol=1e-4)
    assert np.abs(a - c).max() > 1.0
    # no torque pending without a delay: the preparation predicts the preview alone
    assert nodelay.n_pending == 0 and nodelay.solve(*shifted, 0.0).ok
    nodelay.prepare()
    assert nodelay._prepared
    ctrl.reset()
    nodelay.reset()
    np.testing.assert_allclose(ctrl.solve(*with_delay, 0.0).sequence,
                               nodelay.solve(*shifted, 0.0).sequence, atol=1e-4)


@pytest.mark.parametrize("name", ["daqp", "qpoases", "osqp", "hpipm"])
def test_qp_plugins_agree(ctrl: RtiController, name: str) -> None:
    case = steady_case(ctrl, bump_preview(ctrl, 0.2))
    base = variant(ctrl).solve(*case, 0.0)
    res = variant(ctrl, qp_solver=name).solve(*case, 0.0)
    assert res.ok, res.status
    np.testing.assert_allclose(res.sequence, base.sequence, atol=2e-2)


def _fails(res: solver_mod.SolveResult, status: str) -> None:
    assert not res.ok and res.status == status
    assert res.correction == 0.0 and np.all(res.sequence == 0.0)


def test_failures_return_zero_reset_and_count(ctrl: RtiController,
                                              caplog: pytest.LogCaptureFixture) -> None:
    c = variant(ctrl)
    good = steady_case(c, bump_preview(c, 0.2))
    fresh = c.solve(*good, 0.0)
    c.solve(*good, 0.0)  # now warm started
    x_nan = good[0].copy()
    x_nan[IX_V] = np.nan
    with caplog.at_level(logging.WARNING, logger="quadgw.nmpc"):
        _fails(c.solve(x_nan, *good[1:], 0.0), "nan_input")
        _fails(c.solve(good[0], good[1], good[2], float("inf"), 0.0), "nan_input")
    assert c.failures == {"nan_input": 2}
    assert len([r for r in caplog.records if "nan_input" in r.getMessage()]) == 1  # rate limit
    again = c.solve(*good, 0.0)
    np.testing.assert_allclose(again.sequence, fresh.sequence)  # the warm start was reset
    _fails(c.solve(good[0][:5], *good[1:], 0.0), "bad_shape")


def test_qp_error_and_exception(ctrl: RtiController, monkeypatch: pytest.MonkeyPatch) -> None:
    c = variant(ctrl)
    case = steady_case(c, bump_preview(c, 0.2))
    n = c.n_controls
    ok = c._iterate
    # a step off the QP's optimum by more than the tolerance: refused
    monkeypatch.setattr(c, "_iterate", lambda u: (ok(u)[0], 10 * steps.QP_TOL_NM, 0.0))
    _fails(c.solve(*case, 0.0), "qp_failure")
    monkeypatch.setattr(c, "_iterate", lambda u: (ok(u)[0], float("nan"), 0.0))
    _fails(c.solve(*case, 0.0), "qp_failure")
    monkeypatch.setattr(c, "_iterate", lambda u: (ok(u)[0], 0.0, float("inf")))
    _fails(c.solve(*case, 0.0), "nan_output")
    monkeypatch.setattr(c, "_iterate", lambda u: (np.full(n, np.nan), 0.0, 0.0))
    _fails(c.solve(*case, 0.0), "nan_output")

    def boom(u: np.ndarray) -> tuple[np.ndarray, float, float]:
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(c, "_iterate", boom)
    _fails(c.solve(*case, 0.0), "exception")
    assert c.failures == {"qp_failure": 2, "nan_output": 2, "exception": 1}
    assert np.isnan(c.solution_cost(c.solve(*case, 0.0)))  # a failed solve has no cost


def _toy_gn(n: int) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """A Gauss-Newton function of a linear residual r = A u + b (H = A'A, g = A'r)."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(n + 2, n)), rng.normal(size=n + 2)
    u, p = ca.MX.sym("u", n), ca.MX.sym("p", 1)
    r = ca.mtimes(a, u) + b + p
    return (ca.Function("gn", [u, p], [r, ca.DM(a.T @ a), ca.mtimes(a.T, r)]), a.T @ a,
            a.T @ b)


def test_step_function_checks_the_qp() -> None:
    """One step lands on the box QP's optimum with a KKT residual of about zero; a QP that
    answers off its optimum gives a large residual, and a non-finite parameter a
    non-finite check sum, whatever the QP plugin would report."""
    n = 6
    gn, h, g = _toy_gn(n)
    qp = ca.conic("qp", "daqp", {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity(0, n)},
                  steps.qp_options("daqp", n))
    u0, lo, hi = np.zeros(n), -0.3, 0.4
    u1, kkt, check = (np.array(x).ravel() for x in
                      steps.rti_step_function(gn, qp)(u0, 0.0, lo, hi))
    free = np.linalg.solve(h, -g)
    assert np.any(free < lo) or np.any(free > hi)  # some bounds are active
    assert float(kkt[0]) < 1e-12 and np.isfinite(check[0])
    assert np.all(u1 >= lo) and np.all(u1 <= hi)
    rng = np.random.default_rng(4)
    for _ in range(50):  # no point of the box has a lower cost
        v = rng.uniform(lo, hi, n)
        assert 0.5 * v @ h @ v + g @ v >= 0.5 * u1 @ h @ u1 + g @ u1 - 1e-12

    hs, gs, lbx, ubx = (ca.MX.sym(k, *shape) for k, shape in
                        (("h", (n, n)), ("g", (n, 1)), ("lbx", (n, 1)), ("ubx", (n, 1))))
    half = ca.Function("half", [hs, gs, lbx, ubx],
                       [0.5 * qp(h=hs, g=gs, lbx=lbx, ubx=ubx)["x"]],
                       ["h", "g", "lbx", "ubx"], ["x"])
    _, kkt, _ = steps.rti_step_function(gn, half)(u0, 0.0, lo, hi)
    assert float(kkt) > 100 * steps.QP_TOL_NM
    _, _, check = steps.rti_step_function(gn, qp)(u0, float("nan"), lo, hi)
    assert not np.isfinite(float(check))


def test_budget_overrun(ctrl: RtiController, monkeypatch: pytest.MonkeyPatch,
                        caplog: pytest.LogCaptureFixture) -> None:
    c = variant(ctrl, budget_ms=1e-6)
    case = steady_case(c, bump_preview(c, 0.2))
    with caplog.at_level(logging.WARNING, logger="quadgw.nmpc"):
        _fails(c.solve(*case, 0.0), "budget")
        _fails(c.solve(*case, 0.0), "budget")
        later = time.monotonic() + solver_mod.LOG_INTERVAL_S + 1.0
        monkeypatch.setattr(time, "monotonic", lambda: later)
        _fails(c.solve(*case, 0.0), "budget")
    assert c.failures == {"budget": 3}
    assert len([r for r in caplog.records if "budget" in r.getMessage()]) == 2


def test_rti_step_is_fast(ctrl: RtiController) -> None:
    """Loose guard (the benchmark measures the real figures): well under the 10 ms loop."""
    x0, _, pending, torque = steady_case(ctrl)
    cases = [bump_preview(ctrl, hit) for hit in np.linspace(0.4, -0.2, 60)]
    ctrl.reset()
    times = []
    for pv in cases:
        t = time.perf_counter()
        ctrl.solve(x0, pv, pending, torque, 0.0)
        times.append(time.perf_counter() - t)
    assert np.median(times) < 1.5e-3


def test_shared_ocp_must_match(ctrl: RtiController) -> None:
    with pytest.raises(ValueError):
        variant(ctrl, steps=(0.01,) * 8)
    with pytest.raises(ValueError):
        RtiController(ctrl.settings, dataclasses.replace(ctrl.params, cda=0.5), ocp=ctrl.ocp)


Case = tuple[np.ndarray, np.ndarray, np.ndarray, float]


def solved_on_a_bump(ctrl: RtiController, *controllers: RtiController
                     ) -> tuple[Case, list[bool]]:
    """Each controller reset and then solved once on a bump 0.2 s ahead: the case, and
    whether each solve was ok."""
    case = steady_case(ctrl, bump_preview(ctrl, 0.2))
    oks = []
    for c in controllers:
        c.reset()
        oks.append(c.solve(*case, 0.0).ok)
    return case, oks


def test_prepared_step_is_the_full_step_at_the_predicted_parameters(ctrl: RtiController
                                                                   ) -> None:
    """The preparation predicts the next solve's parameters (the preview one period on,
    the pending torques with the total just planned): a solve given exactly those takes
    the full Gauss-Newton step (to rounding) in the prepared one's two phases."""
    full, split = variant(ctrl, prepare=False), variant(ctrl, prepare=True)
    (x0, preview, pending, request), oks = solved_on_a_bump(ctrl, full, split)
    assert all(oks)
    split.prepare()
    assert split._prepared and full._prep is None
    u0 = float(split._u[0])
    # the grid's rows are 10 ms apart (test_shapes): one period on is one row on
    ahead = np.vstack([preview[1:], preview[-1:]])
    nxt = (x0, ahead, np.append(pending[1:], request + u0), request, u0)
    a, b = full.solve(*nxt), split.solve(*nxt)
    assert b.ok and not split._prepared  # used once
    np.testing.assert_allclose(b.sequence, a.sequence, rtol=0.0, atol=1e-9)


def test_corrections_do_not_depend_on_when_the_preparation_ran(ctrl: RtiController) -> None:
    """Prepared after each solve (as the gateway does, once its frame is sent) or by the
    next solve itself: the same corrections, bit for bit; not the full step's, since the
    Jacobian is the previous parameters'."""
    after, inside = variant(ctrl, prepare=True), variant(ctrl, prepare=True)
    full = variant(ctrl, prepare=False)
    cases = [steady_case(ctrl, bump_preview(ctrl, hit)) for hit in (0.3, 0.29, 0.28, 0.27)]
    seqs: dict[str, list[np.ndarray]] = {"after": [], "inside": [], "full": []}
    for c in (after, inside, full):
        c.reset()
        c.prepare()  # nothing solved yet: nothing to prepare
        assert not c._prepared
    for case in cases:
        seqs["after"].append(after.solve(*case, 0.0).sequence)
        after.prepare()
        seqs["inside"].append(inside.solve(*case, 0.0).sequence)
        seqs["full"].append(full.solve(*case, 0.0).sequence)
    assert all(np.array_equal(a, b) for a, b in zip(seqs["after"], seqs["inside"], strict=True))
    assert np.array_equal(seqs["after"][0], seqs["full"][0])  # the first solve: a full step
    late = [float(np.abs(a - b).max()) for a, b in zip(seqs["after"][1:], seqs["full"][1:],
                                                        strict=True)]
    assert 0.0 < max(late) < 0.5  # matrices of the previous cycle: close to the full step


def test_a_failed_preparation_leaves_the_full_step(ctrl: RtiController,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    split, full = variant(ctrl, prepare=True), variant(ctrl, prepare=False)
    case, _ = solved_on_a_bump(ctrl, split, full)
    prep = split._prep
    assert prep is not None
    x0 = split._rti.args[1][0]
    split._rti.args[1][0] = np.nan  # the stored parameters not finite: nor is J
    split.prepare()
    assert not split._prepared
    split._rti.args[1][0] = x0

    def non_finite() -> None:
        prep.res[0].fill(np.nan)
        prep.res[2].fill(np.nan)

    monkeypatch.setattr(prep, "eval", non_finite)
    split.prepare()
    assert not split._prepared
    np.testing.assert_allclose(split.solve(*case, 0.0).sequence, full.solve(*case, 0.0).sequence,
                               rtol=0.0, atol=1e-12)

    def boom() -> None:
        raise RuntimeError("preparation crashed")

    monkeypatch.setattr(prep, "eval", boom)
    split.prepare()  # never raises
    res = split.solve(*case, 0.0)
    assert res.ok and not split._prepared and split.failures == {}


def test_a_new_powertrain_drops_the_preparation(ctrl: RtiController) -> None:
    c = variant(ctrl, prepare=True)
    c.reset()
    c.solve(*steady_case(ctrl, bump_preview(ctrl, 0.2)), 0.0)
    c.prepare()
    assert c._prepared
    c.set_powertrain(c.delay, c.lag)
    assert not c._prepared
    c.prepare()  # and nothing to prepare from until the next solve
    assert not c._prepared


def test_the_preparation_reads_and_writes_the_solve_buffers_in_place(ctrl: RtiController
                                                                     ) -> None:
    """The preparation's inputs are views of what the solve leaves (no copies to go
    stale): its sequence, its parameters and the preview rows in them."""
    c = variant(ctrl, prepare=True)
    prep = c._prep
    assert prep is not None
    assert np.shares_memory(prep.args[0], c._u)
    assert np.shares_memory(prep.args[1], c._rti.args[1])
    assert np.shares_memory(c._rows, c._rti.args[1])
    assert np.shares_memory(c._rows_ahead, prep.args[2])


def test_buffers_of_the_wrong_size_are_refused() -> None:
    u = ca.MX.sym("u", 3)
    fn = ca.Function("f", [u], [2 * u])
    with pytest.raises(ValueError, match="sizes"):
        steps.Buffered(fn, res={0: np.zeros(2)})


def _next_problem(ctrl: RtiController, case: Case
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """The parameters the preparation predicts after solving `case` (as in
    `test_prepared_step_is_the_full_step_at_the_predicted_parameters`)."""
    x0, preview, pending, request = case
    u0 = float(ctrl._u[0])
    return (x0, np.vstack([preview[1:], preview[-1:]]), np.append(pending[1:], request + u0),
            request, u0)


def test_advanced_steps_are_full_steps_on_the_predicted_problem(ctrl: RtiController) -> None:
    """`prepare_iterations` k: k full Gauss-Newton steps on the predicted problem in the
    preparation, one in the feedback; on exactly that problem, the same as k + 1 full steps
    of a controller without a preparation (to rounding)."""
    adv = variant(ctrl, prepare=True, prepare_iterations=2)
    full = variant(ctrl, prepare=False)
    case, oks = solved_on_a_bump(ctrl, adv, full)
    assert all(oks)
    adv.prepare()
    assert adv._prepared and adv._advanced
    nxt = _next_problem(adv, case)
    three = variant(ctrl, prepare=False, iterations=3)
    three.reset()
    three._u[:] = full._u
    three._solved = True
    a, b = three.solve(*nxt), adv.solve(*nxt)
    assert b.ok and b.iterations == 1 and not (adv._prepared or adv._advanced)
    np.testing.assert_allclose(b.sequence, a.sequence, rtol=0.0, atol=1e-9)
    one = full.solve(*nxt)  # one step from the warm start alone lands elsewhere
    assert float(np.abs(one.sequence - a.sequence).max()) > 1e-6


def test_advanced_corrections_do_not_depend_on_when_the_preparation_ran(
        ctrl: RtiController) -> None:
    after, inside = (variant(ctrl, prepare=True, prepare_iterations=2) for _ in range(2))
    plain = variant(ctrl, prepare=True)
    cases = [steady_case(ctrl, bump_preview(ctrl, hit)) for hit in (0.3, 0.29, 0.28, 0.27)]
    got: dict[str, list[np.ndarray]] = {"after": [], "inside": [], "plain": []}
    for c in (after, inside, plain):
        c.reset()
    for case in cases:
        got["after"].append(after.solve(*case, 0.0).sequence)
        after.prepare()
        got["inside"].append(inside.solve(*case, 0.0).sequence)
        got["plain"].append(plain.solve(*case, 0.0).sequence)
        plain.prepare()
    assert all(np.array_equal(a, b) for a, b in zip(got["after"], got["inside"], strict=True))
    assert max(float(np.abs(a - b).max())
               for a, b in zip(got["after"][1:], got["plain"][1:], strict=True)) > 1e-6


def test_a_failed_advanced_step_leaves_the_plain_preparation(
        ctrl: RtiController, monkeypatch: pytest.MonkeyPatch) -> None:
    adv, plain = variant(ctrl, prepare=True, prepare_iterations=2), variant(ctrl, prepare=True)
    case, _ = solved_on_a_bump(ctrl, adv, plain)
    stepper = adv._adv
    assert stepper is not None

    def non_finite() -> None:
        stepper.res[0].fill(np.nan)

    monkeypatch.setattr(stepper, "eval", non_finite)
    adv.prepare()
    plain.prepare()
    assert adv._prepared and not adv._advanced
    nxt = _next_problem(adv, case)
    np.testing.assert_array_equal(adv.solve(*nxt).sequence, plain.solve(*nxt).sequence)
    adv.prepare()
    adv.reset()
    assert not (adv._prepared or adv._advanced)


def test_advanced_steps_need_the_preparation(ctrl: RtiController) -> None:
    c = variant(ctrl, prepare=False, prepare_iterations=2)
    assert c._adv is None and c._jac is None
    with pytest.raises(ValueError):
        variant(ctrl, prepare_iterations=-1)
