"""Benchmark core: real-time iteration against the converged ipopt solution.

`bench_solver` runs the RTI over a sequence of OCP cases as the closed loop would (one
call per loop period, warm started, each call's previous correction being the one it
returned before) and solves the same OCPs with ipopt in the same run. `bump_cases`
makes such cases without the plant: the prediction model itself, integrated finely,
drives over a raised-cosine bump (3 cm high, 25 cm long, full width) at 30 km/h in
closed loop with the controller, the road sampled at the wheels (no enveloping).
"""

from __future__ import annotations

import functools
import gc
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nmpc.model import (
    N_STATES,
    ModelParams,
    body_accel,
    dynamics,
    reference_accel,
    steady_state,
)
from nmpc.reference import ReferenceSolver
from nmpc.solver import NmpcSettings, RtiController

FloatArray = NDArray[np.float64]
Case = tuple[ArrayLike, ArrayLike, ArrayLike, float]  # x0, preview, pending, T_req
ArrayCase = tuple[FloatArray, FloatArray, FloatArray, float]


def _stats(ms: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(ms, dtype=np.float64)
    return {"median_ms": float(np.median(arr)), "p99_ms": float(np.percentile(arr, 99)),
            "max_ms": float(arr.max())}


def bench_solver(cases: Sequence[Case], settings: NmpcSettings | None = None,
                 params: ModelParams | None = None, controller: RtiController | None = None,
                 reference: ReferenceSolver | None = None,
                 cost_floor: float = 1e-12) -> dict[str, object]:
    """Timings of RTI and ipopt over `cases` (x0, preview, pending, torque_request); with
    `settings.prepare` the preparation after each step is timed apart (`prepare`).

    cost_gap_pct is the mean over cases of (J_rti - J_ref) / max(J_ref, cost_floor) * 100,
    both costs evaluated with the same function on each solution; a failed RTI step
    counts with its zero sequence.
    """
    if not cases:
        raise ValueError("bench_solver needs at least one case")
    ctrl = controller or RtiController(settings, params)
    ref = reference or ReferenceSolver(ctrl.settings, ctrl.params, ocp=ctrl.ocp)
    x, pv, pend, treq = cases[0]
    ctrl.solve(x, pv, pend, treq, 0.0)  # first-call warm-up, not timed
    ctrl.reset()
    gc.collect()
    rti_ms: list[float] = []
    seqs: list[FloatArray] = []
    prevs: list[float] = []
    prev = 0.0
    prep_ms: list[float] = []
    for x, pv, pend, treq in cases:
        t0 = time.perf_counter()
        res = ctrl.solve(x, pv, pend, treq, prev)
        rti_ms.append((time.perf_counter() - t0) * 1e3)
        seqs.append(np.array(res.sequence))
        prevs.append(prev)
        prev = res.correction
        t0 = time.perf_counter()
        ctrl.prepare()  # with settings.prepare: the next step's matrices, as the gateway does
        prep_ms.append((time.perf_counter() - t0) * 1e3)
    ref_ms: list[float] = []
    gaps: list[float] = []
    for (x, pv, pend, treq), seq, u_prev in zip(cases, seqs, prevs, strict=True):
        sol = ref.solve(x, pv, pend, treq, u_prev)
        ref_ms.append(sol.solve_time_ms)
        j_rti = ctrl.cost(seq, x, pv, pend, treq, u_prev)
        j_ref = ctrl.cost(sol.sequence, x, pv, pend, treq, u_prev)
        gaps.append((j_rti - j_ref) / max(j_ref, cost_floor) * 100.0)
    rti = _stats(rti_ms)
    reference_stats = _stats(ref_ms)
    out: dict[str, object] = {
        "rti": rti,
        "reference": {"median_ms": reference_stats["median_ms"],
                      "p99_ms": reference_stats["p99_ms"]},
        "speedup": reference_stats["median_ms"] / rti["median_ms"],
        "cost_gap_pct": float(np.mean(gaps)),
    }
    if ctrl.settings.prepare:  # `rti` is then the feedback step, this the preparation
        out["prepare"] = _stats(prep_ms)
    return out


def bump_profile(s: FloatArray, height: float = 0.03, length: float = 0.25,
                 ) -> tuple[FloatArray, FloatArray]:
    """Raised-cosine bump starting at s = 0: height [m] and slope tan(beta)."""
    inside = (s > 0.0) & (s < length)
    arg = 2.0 * math.pi * s / length
    z = np.where(inside, 0.5 * height * (1.0 - np.cos(arg)), 0.0)
    slope = np.where(inside, 0.5 * height * 2.0 * math.pi / length * np.sin(arg), 0.0)
    return z, slope


def sample_preview(times: FloatArray, s_front: float, v: float, params: ModelParams,
                   height: float = 0.03, length: float = 0.25) -> FloatArray:
    """Preview rows at `times`: the front axle at s_front, wheels advancing at v."""
    s_f = s_front + v * np.asarray(times, dtype=np.float64)
    z_f, b_f = bump_profile(s_f, height, length)
    z_r, b_r = bump_profile(s_f - params.wheelbase, height, length)
    return np.column_stack([z_f, z_f, z_r, z_r, b_f, b_f, b_r, b_r])


@dataclass(frozen=True)
class BumpRun:
    """A closed-loop run of the prediction model over the bump."""

    time: FloatArray
    accel: FloatArray  # sprung-mass longitudinal acceleration, at the loop instants
    accel_ref: FloatArray
    correction: FloatArray
    cases: list[ArrayCase]

    def rms_error(self) -> float:
        return float(np.sqrt(np.mean((self.accel - self.accel_ref) ** 2)))


@functools.lru_cache(maxsize=4)
def _plant(params: ModelParams, dt: float, n_sub: int) -> tuple[ca.Function, ca.Function]:
    """One loop period of the model (RK4, n_sub substeps) and its acceleration output."""
    x0 = ca.SX.sym("x0", N_STATES)
    cmd = ca.SX.sym("cmd")
    road = ca.SX.sym("road", 8, n_sub + 1)
    h = dt / n_sub
    x = x0
    for k in range(n_sub):
        r0, r1 = road[:, k], road[:, k + 1]
        mid = 0.5 * (r0 + r1)
        k1 = dynamics(x, cmd, r0[0:4], r0[4:8], params)
        k2 = dynamics(x + 0.5 * h * k1, cmd, mid[0:4], mid[4:8], params)
        k3 = dynamics(x + 0.5 * h * k2, cmd, mid[0:4], mid[4:8], params)
        k4 = dynamics(x + h * k3, cmd, r1[0:4], r1[4:8], params)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("bench_plant_step", [x0, cmd, road], [x])
    accel = ca.Function("bench_plant_accel", [x0], [body_accel(x0, params)])
    return step, accel


def bump_cases(controller: RtiController | None, speed: float = 30.0 / 3.6,
               torque_request: float = -2.0, start: float = -2.0, duration: float = 1.2,
               height: float = 0.03, length: float = 0.25) -> BumpRun:
    """Drive the model over the bump for `duration` s, the front axle `start` m from it.

    `controller` None gives the passive run; otherwise one case per loop period, the
    pending commands being the totals actually sent (request plus correction).
    """
    params = controller.params if controller else ModelParams()
    settings = controller.settings if controller else NmpcSettings()
    dt = settings.loop_dt
    n_pend = controller.n_pending if controller else settings.n_pending(params)
    times = controller.preview_times() if controller else np.zeros(1)
    sub = 10
    step, accel = _plant(params, dt, sub)
    x = steady_state(speed, torque_request, params)
    queue = [torque_request] * n_pend
    s = start
    prev = 0.0
    rows: dict[str, list[float]] = {"t": [], "a": [], "ar": [], "u": []}
    cases: list[ArrayCase] = []
    if controller:
        controller.reset()
    for k in range(round(duration / dt)):
        v = float(x[0])
        a_now = float(accel(x))
        corr = 0.0
        if controller:
            pv = sample_preview(times, s, v, params, height, length)
            case = (x.copy(), pv, np.array(queue), torque_request)
            cases.append(case)
            res = controller.solve(x, pv, np.array(queue), torque_request, prev)
            corr = res.correction
        prev = corr
        rows["t"].append(k * dt)
        rows["a"].append(a_now)
        rows["ar"].append(reference_accel(torque_request, v, params))
        rows["u"].append(corr)
        queue.append(torque_request + corr)
        applied = queue.pop(0) if n_pend else queue.pop()
        road = sample_preview(np.linspace(0.0, dt, sub + 1), s, v, params, height, length).T
        x = np.array(step(x, applied, road)).ravel()
        s += 0.5 * (v + float(x[0])) * dt
    arr = {key: np.asarray(val) for key, val in rows.items()}
    return BumpRun(arr["t"], arr["a"], arr["ar"], arr["u"], cases)
