"""The physical bound: the best correction any controller with this actuator could give.

With a 100 ms pure delay and a 160 ms lag, part of the bump response cannot be cancelled
by any controller. The bound is what a non-causal controller with perfect knowledge of
plant and road reaches: the whole correction sequence (one value per gateway period) is
optimised offline for the scenario, within the same limits as the safety layer
(absolute, motor torque, per-frame rate and per-window change), and every candidate is
checked on the plant itself, through the bus and the gateway's limiter, in lockstep.

Method: Gauss-Newton on the plant. The objective is eq 49 with w1 = w2 = 1 (RMS
acceleration error, eq 45, plus VDV, eq 46) over the KPI window, measured by the same
analysis as `quadgw analyze`. The response of the window's acceleration error (body
acceleration minus the eq-37 reference, sampled at fixed distances so that a small speed
change does not shift the bump) to the correction is linearised as a convolution with the
plant's measured pulse response (two lockstep runs, differenced). Each iteration solves
the constrained quadratic model of the objective for the update (CasADi conic, OSQP),
runs the plant with it, and accepts it only if the measured objective falls (a trust
region on the update, widened after a success and narrowed after a failure, keeps the
linear model honest across the drivetrain lash). Started from a controller's applied
corrections (the demo starts from the NMPC's), the bound is never worse than that
controller on the objective; on the other KPIs it is what it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from gateway.config import GatewayConfig
from gateway.core import ControlOutput, GatewayCore
from gateway.estimator import Estimate
from gateway.safety import correction_bounds
from gateway.tools.analyze import analyze_trace, decode_frames
from gateway.tools.lockstep import run_lockstep

FloatArray = np.ndarray
PROBE_LEAD_S = 0.5


@dataclass
class Schedule:
    """A correction sequence: value `u[k]` commanded at time `t0 + k * dt`, zero outside."""

    t0: float
    dt: float
    u: FloatArray

    def at(self, t: float) -> float:
        """The correction commanded at time `t`."""
        k = round((t - self.t0) / self.dt)
        return float(self.u[k]) if 0 <= k < self.u.size else 0.0


class BoundController:
    """Replays a schedule through the gateway (its limiter and the bus still apply)."""

    def __init__(self, schedule: Schedule) -> None:
        self.schedule = schedule
        self.node_times = np.zeros(1)
        self.t = 0.0

    def hook(self, t: float, core: GatewayCore, plant: Any) -> None:
        """Lockstep hook: learn the cycle's time."""
        self.t = t

    def step(self, est: Estimate, preview: FloatArray, torque_request: float,
             prev_correction: float) -> ControlOutput:
        """The scheduled correction."""
        return ControlOutput(self.schedule.at(self.t), True, "schedule")

    def commanded(self, total_torque: float) -> None:
        """Nothing to remember."""

    def reset(self) -> None:
        """Nothing to reset."""


@dataclass
class BoundResult:
    """The optimised schedule and how it was found."""

    schedule: Schedule
    rms_history: list[float] = field(default_factory=list)  # objective (eq 49) per iterate

    @property
    def objective(self) -> float:
        """The best measured objective, RMS acceleration error plus VDV."""
        return min(self.rms_history)


@dataclass
class _Eval:
    rms: float  # the KPI (eq 45) over the KPI window, as `analyze` computes it
    err: FloatArray  # acceleration error at the window's distance samples
    t: FloatArray  # time of each distance sample in this run
    request: FloatArray  # torque request on the knots


def _run(cfg: GatewayConfig, scenario: Any, params: Any, seed: int, sched: Schedule,
         event: Any, vp: Any) -> Any:
    ctrl = BoundController(sched)
    run = run_lockstep(cfg, scenario, params, seed=seed, controller=ctrl, hook=ctrl.hook)
    return analyze_trace(decode_frames(run.frames, "bound.log"), event=event, vp=vp)


def _evaluate(res: Any, d_w: FloatArray, knots: FloatArray) -> _Eval:
    """Error at fixed distances (so a small speed change does not shift the bump)."""
    t = res.grid.t + res.grid.t0
    err = res.signals.accel_body - res.accel_ref
    d = np.maximum.accumulate(res.distance)
    t_w = np.interp(d_w, d, t)
    req = np.interp(knots, t, res.column("VCU_TorqueRequest.TorqueRequest"))
    return _Eval(res.kpis["rms_acc_error"], np.interp(t_w, t, err), t_w, req)


def optimise_bound(cfg: GatewayConfig, scenario: Any, params: Any, seed: int = 0,
                   init: Schedule | None = None, iterations: int = 8, lead_s: float = 0.8,
                   progress: Callable[[str], None] | None = None) -> Schedule:
    """Optimise the correction sequence for `scenario`; return the best schedule."""
    return optimise_bound_result(cfg, scenario, params, seed, init, iterations, lead_s,
                                 progress=progress).schedule


def _objective(kpis: dict[str, float]) -> float:
    """Eq 49 with w1 = w2 = 1: RMS acceleration error plus VDV."""
    return kpis["rms_acc_error"] + kpis["vdv"]


def optimise_bound_result(cfg: GatewayConfig, scenario: Any, params: Any, seed: int = 0,
                          init: Schedule | None = None, iterations: int = 8,
                          lead_s: float = 0.8, probe_nm: float = 5.0,
                          progress: Callable[[str], None] | None = None) -> BoundResult:
    """As `optimise_bound`, with the objective of every accepted iterate.

    `init` (e.g. the corrections a controller actually applied) is the starting sequence
    and is kept outside the optimised interval, so the bound is never worse than it. The
    objective is eq 49 with w1 = w2 = 1 (RMS acceleration error plus VDV), measured by
    the same analysis as `quadgw analyze`.
    """
    from gateway.tools.runs import scenario_event, vehicle_constants

    say = progress or (lambda _text: None)
    event, vp = scenario_event(scenario, cfg), vehicle_constants(cfg)
    dt = 0.01
    n_all = round(scenario.duration_s / dt) + 1
    full = np.zeros(n_all) if init is None else np.array(
        [init.at(k * dt) for k in range(n_all)], dtype=float)

    def run(u_full: FloatArray) -> Any:
        return _run(cfg, scenario, params, seed, Schedule(0.0, dt, u_full), event, vp)

    base_res = run(full)
    t_all = base_res.grid.t + base_res.grid.t0
    in_w = (base_res.distance >= base_res.window[0]) & (base_res.distance <= base_res.window[1])
    w0, w1 = float(t_all[in_w][0]), float(t_all[in_w][-1])
    d_w = base_res.distance[in_w]
    i0, i1 = round((w0 - lead_s) / dt), round(w1 / dt) + 1
    knots = np.arange(i0, i1) * dt
    n = knots.size
    # The actuator's pulse response, measured on the plant around the starting sequence,
    # while coasting just before the event (earlier, the torque release is still crossing
    # the drivetrain lash and the response is another one); kept up to the event.
    i_probe = round((w0 - PROBE_LEAD_S) / dt)
    lags = np.arange(n) * dt
    t_probe = i_probe * dt
    resp = []
    for sign in (1.0, -1.0):  # central difference: the drivetrain lash is not symmetric
        probed = full.copy()
        probed[i_probe:i_probe + 5] += sign * probe_nm
        pr = run(probed)
        resp.append(np.interp(t_probe + lags, pr.grid.t + pr.grid.t0,
                              pr.signals.accel_body - pr.accel_ref))
    h = (resp[0] - resp[1]) / (2 * 5 * probe_nm)
    h[lags > PROBE_LEAD_S - 0.05 + 1e-9] = 0.0
    cur = _evaluate(base_res, d_w, knots)
    j_cur = _objective(base_res.kpis)
    say(f"bound: start J {j_cur:.4f} (RMS {base_res.kpis['rms_acc_error']:.4f}, VDV "
        f"{base_res.kpis['vdv']:.4f}), {n} knots")
    u = full[i0:i1].copy()
    best = BoundResult(Schedule(0.0, dt, full.copy()), [j_cur])
    lo, hi = _bounds(cfg, cur.request)
    qp = _Qp(cfg, n, dt)
    kp = base_res.kpis
    radius = 3.0  # trust region of the update, N m per knot
    for it in range(iterations):
        lag = cur.t[:, None] - knots[None, :]
        G = np.where(lag >= -1e-9, np.interp(lag, lags, h, right=0.0), 0.0)
        # local quadratic model of RMS + VDV: d RMS = d RMS^2 / (2 RMS), d VDV likewise
        a = math.sqrt(1.0 / (2.0 * kp["rms_acc_error"] * cur.err.size))
        b = math.sqrt(dt / (4.0 * kp["vdv"] ** 3))
        g_stack = np.vstack([a * G, b * 2.0 * cur.err[:, None] * G])
        r_stack = np.concatenate([a * cur.err, b * cur.err ** 2])
        accepted = False
        for _ in range(4):
            delta = qp.solve(g_stack, r_stack, u, np.maximum(lo, u - radius),
                             np.minimum(hi, u + radius))
            cand = np.clip(u + delta, lo, hi)
            trial_full = full.copy()
            trial_full[i0:i1] = cand
            res = run(trial_full)
            if _objective(res.kpis) < j_cur:
                u, full, kp = cand, trial_full, res.kpis
                cur, j_cur = _evaluate(res, d_w, knots), _objective(res.kpis)
                accepted = True
                radius *= 1.5
                break
            radius /= 3.0
        if not accepted:
            say(f"bound: iteration {it + 1}: no improvement, stopping")
            break
        best = BoundResult(Schedule(0.0, dt, full.copy()), [*best.rms_history, j_cur])
        say(f"bound: iteration {it + 1}: J {j_cur:.4f} (RMS {kp['rms_acc_error']:.4f}, "
            f"VDV {kp['vdv']:.4f}, trust radius {radius:.2g} N m)")
        if best.rms_history[-2] - j_cur < 2e-3 * j_cur:
            break
    return best


def _bounds(cfg: GatewayConfig, request: FloatArray) -> tuple[FloatArray, FloatArray]:
    pairs = [correction_bounds(float(r), cfg.safety) for r in request]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


class _Qp:
    """min |r + G d|^2 + eps |u + d|^2 s.t. box, per-frame rate and per-window limits."""

    def __init__(self, cfg: GatewayConfig, n: int, dt: float) -> None:
        s = cfg.safety
        rate = min(s.rate_up_nm_per_s, s.rate_down_nm_per_s) * dt
        w = max(1, round(s.window_s / dt) - 1)
        rows: list[tuple[int, int, float]] = []
        self.lim: list[float] = []
        for i in range(n):
            for j in range(i + 1, min(n, i + w + 1)):
                rows.append((i, j, rate if j == i + 1 else s.window_max_delta_nm))
        self.rows = rows
        a = np.zeros((len(rows), n))
        for r, (i, j, _) in enumerate(rows):
            a[r, i], a[r, j] = -1.0, 1.0
        self.a = a
        self.lim_vec = np.array([lim for _, _, lim in rows])
        self.n = n
        self.solver = ca.conic("quadgw_bound_qp", "osqp",
                               {"h": ca.Sparsity.dense(n, n), "a": ca.DM(a).sparsity()},
                               {"error_on_fail": False, "osqp": {"verbose": False,
                                "eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000,
                                "polish": True}})

    def solve(self, G: FloatArray, r: FloatArray, u: FloatArray, lo: FloatArray,
              hi: FloatArray) -> FloatArray:
        """The update d of the sequence `u` (Gauss-Newton step of the QP above)."""
        eps = 1e-5
        h = G.T @ G + eps * np.eye(self.n)
        g = G.T @ r + eps * u
        au = self.a @ u
        sol = self.solver(h=h, g=g, a=self.a, lba=-self.lim_vec - au, uba=self.lim_vec - au,
                          lbx=lo - u, ubx=hi - u)
        return np.asarray(sol["x"]).ravel()


def bound_run(cfg: GatewayConfig, scenario: Any, params: Any, seed: int, out: Any,
              nmpc: Any, codec: Any = None) -> Any:
    """The bound started from an NMPC run's corrections, replayed and analysed (a DemoRun)."""
    from gateway.tools.runs import progress, run_and_analyze

    progress("bound: optimising the whole correction sequence on the plant")
    start = Schedule(0.0, 0.01, np.array([0.0] + [r.correction for r in nmpc.run.records]))
    sched = optimise_bound(cfg, scenario, params, seed, init=start, progress=progress)
    ctrl = BoundController(sched)
    return run_and_analyze("bound", cfg, scenario, params, seed, out, controller=ctrl,
                           codec=codec, hook=ctrl.hook)


def add_subparser(sub: Any) -> None:
    """Register the `bound` subcommand."""
    from gateway.tools.runs import add_run_arguments

    p = sub.add_parser(
        "bound",
        description="Optimise the whole correction sequence offline, non-causally, on the "
                    "plant itself for a scenario (same delay, lag, torque, rate and window "
                    "limits as the gateway), starting from the NMPC's corrections; write "
                    "its trace and print its KPIs beside passive.")
    add_run_arguments(p, "out/bound")
    p.set_defaults(func=_run_cmd)


def _run_cmd(args: Any) -> int:
    import json
    from dataclasses import replace
    from pathlib import Path

    from gateway.common import log as glog
    from gateway.config import load_config
    from gateway.tools import kpi
    from gateway.tools.runs import run_and_analyze
    from sim.params import load_params
    from sim.scenario import load_scenario

    glog.setup("warning")
    cfg = load_config(args.config)
    params = load_params(args.plant_params)
    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    passive = run_and_analyze("passive", replace(cfg, controller=replace(
        cfg.controller, kind="passive")), scenario, params, args.seed, out)
    nmpc = run_and_analyze("nmpc", cfg, scenario, params, args.seed, out)
    bound = bound_run(cfg, scenario, params, args.seed, out, nmpc)
    red = kpi.reduction_pct(passive.result.kpis, bound.result.kpis)
    if args.json:
        print(json.dumps({"scenario": scenario.name, "passive": passive.result.kpis,
                          "bound": bound.result.kpis, "reduction_pct": red,
                          "trace": str(bound.trace_path)}))
    else:
        for key in kpi.KPI_KEYS:
            print(f"{key:<22}{passive.result.kpis[key]:>11.4f}{bound.result.kpis[key]:>11.4f}"
                  f"{red[key]:>9.1f}%")
        print(f"trace: {bound.trace_path}")
    return 0
