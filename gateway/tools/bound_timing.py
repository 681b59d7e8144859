"""The timing bound: the best correction sequence when its timing is known only to +-N ms.

The physical bound (`gateway.tools.bound`) knows the plant's pure delay exactly. A
controller does not: the matrix's delay variants are 20 ms off, and on the step a bound
sequence applied 10 ms early or late loses half its reduction, 20 ms off it makes the ride
worse than passive. The timing bound is one sequence, optimised on the same plant and
road, for several timings at once: the mean of the bound's objective over the sequence
shifted by -N .. +N ms in whole gateway cycles (each shift is what a plant whose pure delay
is that much longer or shorter does to it). It is then replayed, as are the plain bound
and the NMPC, on plants whose pure delay is each of those values, and measured there.

Read a controller that must be right for all these delays against the timing bound, not
against the plain one: the plain bound is a figure for a controller that knows the delay
to the millisecond.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from gateway.config import GatewayConfig
from gateway.tools import bound as bnd
from gateway.tools import bound_opt as opt
from gateway.tools import kpi
from gateway.tools.bound_model import FloatArray, Shooting

if TYPE_CHECKING:
    from sim.params import PlantParams
    from sim.scenario import Scenario


def shifted(u: FloatArray, s: int) -> FloatArray:
    """`u` reaching the plant `s` cycles later (s < 0: earlier), zeros where it has none."""
    out = np.zeros_like(u)
    if s >= 0:
        out[s:] = u[:u.size - s]
    else:
        out[:s] = u[-s:]
    return out


def shifted_back(g: FloatArray, s: int) -> FloatArray:
    """The adjoint of `shifted(., s)`: a gradient with respect to the shifted sequence
    taken back to the sequence itself."""
    return shifted(g, -s)


class TimingObjective(opt.Objective):
    """The mean of the shooting objective over the shifts, plus the regulariser once."""

    def __init__(self, shoot: Shooting, shifts: tuple[int, ...]) -> None:
        super().__init__(shoot, None)
        self.shifts = shifts

    def __call__(self, u: FloatArray) -> tuple[float, FloatArray]:
        """Objective and gradient of `u`."""
        total, grad = 0.0, np.zeros_like(u)
        for s in self.shifts:
            j, g = self.shoot(shifted(u, s))
            total += j
            grad += shifted_back(g, s)
        total, grad = total / len(self.shifts), grad / len(self.shifts)
        r, gr = opt.regulariser(u)
        return total + r, grad + gr


@dataclass
class TimingBound:
    """Reductions of rms_acc_error and vdv against passive on each delay, per candidate."""

    scenario: str
    spread_ms: int
    delays_ms: list[float]
    reduction_pct: dict[str, dict[str, list[float]]]  # candidate -> KPI -> per delay
    objective: float
    seconds: float
    cached: bool = False

    def to_json(self) -> dict[str, Any]:
        """JSON-ready, with each candidate's least and mean reduction over the delays."""
        out: dict[str, Any] = {
            "scenario": self.scenario, "spread_ms": self.spread_ms,
            "delays_ms": self.delays_ms, "reduction_pct": self.reduction_pct,
            "objective": self.objective, "seconds": self.seconds, "cached": self.cached}
        out["min_reduction_pct"] = {c: {k: min(v) for k, v in r.items()}
                                    for c, r in self.reduction_pct.items()}
        out["mean_reduction_pct"] = {c: {k: float(np.mean(v)) for k, v in r.items()}
                                     for c, r in self.reduction_pct.items()}
        return out


KPIS = ("rms_acc_error", "vdv")


def timing_bound(cfg: GatewayConfig, scenario: Scenario, params: PlantParams,
                 spread_ms: int = 20, seed: int = 0, cache: bool = True,
                 progress: bnd.Progress | None = None) -> TimingBound:
    """The timing bound of `scenario` for pure delays within +-`spread_ms` of the plant's,
    beside the plain (lead-in) bound and the NMPC on the same delays; cached."""
    from gateway.tools.sweep import with_plant_value

    say = progress or (lambda _text: None)
    dt = params.integration.step_s
    n_shift = round(spread_ms / 1000.0 / dt)
    shifts = tuple(range(-n_shift, n_shift + 1))
    plain = bnd.compute_bounds(cfg, scenario, params, seed, lead_in=True, progress=say)
    key = f"{plain.key}-timing-{n_shift}"
    path = bnd.cache_dir() / f"{scenario.name}_{key}.json"
    if cache and path.exists():
        try:
            data = json.loads(path.read_text())
            return TimingBound(**{**data, "cached": True})
        except (OSError, ValueError, TypeError):
            pass
    passive = bnd._plain_run("passive", replace(cfg, controller=replace(
        cfg.controller, kind="passive")), scenario, params, seed)
    setup = bnd.build_problem(cfg, scenario, params, passive, lead_in=True)
    prob, k0 = setup.prob, setup.k0
    from sim.road import EffectiveRoad

    road = EffectiveRoad(scenario.road, params.envelope)
    vp = passive.result.signals.vp
    stages: list[opt.Objective] = [
        TimingObjective(Shooting(params, road, prob, vp, a, opt.SPEED_TOL_M_S,
                                 opt.SPEED_WEIGHT), shifts) for a in opt.SMOOTHING]
    u_plain = np.asarray(plain.bound.u, dtype=float)[k0:k0 + prob.n]
    starts = {"bound": u_plain, "bound-halved": 0.5 * u_plain, "zero": np.zeros(prob.n)}
    say(f"bound: timing bound over {len(shifts)} delays, {len(starts)} starts")
    res = opt.optimise(stages, starts, setup.lo, setup.hi,
                       say=lambda text: say(f"bound: timing: {text}"))
    best = min((r for r in res if not r.pruned), key=lambda r: r.objective)
    n_all = len(passive.run.records) + 1
    seqs = {"bound_timing": bnd._full(k0, np.round(best.u, 2), n_all),
            "bound": np.asarray(plain.bound.u, dtype=float)}
    pcfg = replace(cfg, safety=bnd.physical_safety(cfg.safety))
    delays = [params.inverter.delay_s + s * dt for s in shifts]
    red: dict[str, dict[str, list[float]]] = {
        c: {k: [] for k in KPIS} for c in ("nmpc", "bound", "bound_timing")}
    for d in delays:
        plant = with_plant_value(params, "inverter.delay_s", d)
        say(f"bound: timing: replays on a {d * 1000:.0f} ms delay")
        p_k = bnd._plain_run("passive", replace(cfg, controller=replace(
            cfg.controller, kind="passive")), scenario, plant, seed).result.kpis
        runs = {"nmpc": bnd._plain_run("nmpc", cfg, scenario, plant, seed).result.kpis}
        for c, u in seqs.items():
            runs[c] = bnd._replay(c, pcfg, scenario, plant, seed,
                                  bnd.Schedule(0.0, dt, u), None)[1].kpis
        for c, k in runs.items():
            r = kpi.reduction_pct(p_k, k)
            for name in KPIS:
                red[c][name].append(float(r[name]))
    out = TimingBound(scenario.name, spread_ms, [round(d * 1000, 1) for d in delays], red,
                      float(best.objective), round(sum(r.seconds for r in res), 2))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        data = out.to_json()
        tmp.write_text(json.dumps({k: data[k] for k in (
            "scenario", "spread_ms", "delays_ms", "reduction_pct", "objective", "seconds")}))
        tmp.replace(path)
    except OSError as exc:
        say(f"bound: timing bound not cached ({exc})")
    return out
