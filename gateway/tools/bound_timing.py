"""The timing bound: the best correction sequence when the pure delay is known only to +-N ms.

The physical bound (`gateway.tools.bound`) knows the plant's pure delay exactly. A
controller does not: the matrix's delay variants are 20 ms off, and on the step a bound
sequence applied 10 ms early or late loses a third of its reduction, and 20 ms off it
makes the ride worse than passive. The timing bound is one sequence of gateway-cycle
corrections, optimised for the plants whose pure delay is each of -N .. +N ms around the
plant's (whole 10 ms cycles) at once: the mean of their bound objectives (lead-in
counted), each plant on its own passive run, its own start state and its own delay, the
sequence shared. A plant with another delay is not the same plant with the sequence
shifted: the driver's torque release before the event passes the same delay, so the car
meets the event in another state. The sequence is then replayed, as are the plain bound
and the NMPC (closed loop), on each of those plants and measured there.

Read a controller that must be right for all these delays against the timing bound, not
against the plain one: the plain bound is a figure for a controller that knows the delay
to the millisecond. Both are open-loop sequences and local optima, so the NMPC, which
answers what it measures, can beat the timing bound on a plant of the set.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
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


class TimingObjective(opt.Objective):
    """The mean of the plants' shooting objectives, each on its own slice of one sequence,
    plus the regulariser once.

    `parts`: (offset, shooting) per plant: the plant's knots are `u[offset:offset + n]`
    (its first knot is its own first active cycle; a plant with a longer delay meets the
    same gateway cycle's correction later, which its own shooting problem carries).
    """

    def __init__(self, parts: list[tuple[int, Shooting]]) -> None:
        super().__init__(parts[0][1], None)
        self.parts = parts

    def __call__(self, u: FloatArray) -> tuple[float, FloatArray]:
        """Objective and gradient of `u`."""
        total, grad = 0.0, np.zeros_like(u)
        for off, shoot in self.parts:
            j, g = shoot(u[off:off + shoot.n])
            total += j
            grad[off:off + shoot.n] += g
        total, grad = total / len(self.parts), grad / len(self.parts)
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
    starts: dict[str, float]  # start -> the model objective it reached (mean over delays)
    u: list[float]  # the timing bound's sequence, one value per gateway cycle from t = 0
    cached: bool = False

    def to_json(self) -> dict[str, Any]:
        """JSON-ready, with each candidate's least and mean reduction over the delays."""
        out: dict[str, Any] = {
            "scenario": self.scenario, "spread_ms": self.spread_ms,
            "delays_ms": self.delays_ms, "reduction_pct": self.reduction_pct,
            "objective": self.objective, "seconds": self.seconds, "starts": self.starts,
            "u": self.u, "cached": self.cached}
        out["min_reduction_pct"] = {c: {k: min(v) for k, v in r.items()}
                                    for c, r in self.reduction_pct.items()}
        out["mean_reduction_pct"] = {c: {k: float(np.mean(v)) for k, v in r.items()}
                                     for c, r in self.reduction_pct.items()}
        return out


KPIS = ("rms_acc_error", "vdv")


def _window(u: FloatArray, k_lo: int, k_hi: int) -> FloatArray:
    """`u[k_lo:k_hi]`, zeros where `u` is shorter."""
    out = np.zeros(k_hi - k_lo)
    part = u[k_lo:k_hi]
    out[:part.size] = part
    return out


def timing_bound(cfg: GatewayConfig, scenario: Scenario, params: PlantParams,
                 spread_ms: int = 20, seed: int = 0, cache: bool = True,
                 progress: bnd.Progress | None = None, out: Path | None = None) -> TimingBound:
    """The timing bound of `scenario` for pure delays within +-`spread_ms` of the plant's,
    beside the plain (lead-in) bound and the NMPC on the same delays; cached. `out`: write
    the timing bound's trace on the plant itself there (`bound_timing.log`)."""
    tb = _timing_bound(cfg, scenario, params, spread_ms, seed, cache, progress)
    if out is not None:
        bnd._replay("bound_timing", replace(cfg, safety=bnd.physical_safety(cfg.safety)),
                    scenario, params, seed,
                    bnd.Schedule(0.0, params.integration.step_s, np.asarray(tb.u)), out)
    return tb


def _timing_bound(cfg: GatewayConfig, scenario: Scenario, params: PlantParams,
                  spread_ms: int, seed: int, cache: bool,
                  progress: bnd.Progress | None) -> TimingBound:
    from gateway.tools.sweep import with_plant_value

    say = progress or (lambda _text: None)
    dt = params.integration.step_s
    n_shift = round(spread_ms / 1000.0 / dt)
    shifts = tuple(range(-n_shift, n_shift + 1))
    pas_cfg = replace(cfg, controller=replace(cfg.controller, kind="passive"))
    passive = bnd._plain_run("passive", pas_cfg, scenario, params, seed)
    nmpc = bnd._plain_run("nmpc", cfg, scenario, params, seed)
    # the same runs as `quadgw bound --count-lead-in`, so the same cached plain bound
    plain = bnd.compute_bounds(cfg, scenario, params, seed, lead_in=True, progress=say,
                               passive=passive, nmpc=nmpc)
    code = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:8]
    key = f"{plain.key}-timing-{n_shift}-{code}"
    path = bnd.cache_dir() / f"{scenario.name}_{key}.json"
    if cache and path.exists():
        try:
            data = json.loads(path.read_text())
            return TimingBound(**{**data, "cached": True})
        except (OSError, ValueError, TypeError):
            pass
    from sim.road import EffectiveRoad

    delays = [params.inverter.delay_s + s * dt for s in shifts]
    plants = [params if s == 0 else with_plant_value(params, "inverter.delay_s", d)
              for s, d in zip(shifts, delays, strict=True)]
    passives = [passive if s == 0 else bnd._plain_run("passive", pas_cfg, scenario, p, seed)
                for s, p in zip(shifts, plants, strict=True)]
    nmpcs = [nmpc if s == 0 else bnd._plain_run("nmpc", cfg, scenario, p, seed)
             for s, p in zip(shifts, plants, strict=True)]
    setups = [bnd.build_problem(cfg, scenario, p, r, lead_in=True)
              for p, r in zip(plants, passives, strict=True)]
    k_lo = min(st.k0 for st in setups)
    k_hi = max(st.k0 + st.prob.n for st in setups)
    lo, hi = np.full(k_hi - k_lo, -np.inf), np.full(k_hi - k_lo, np.inf)
    for st in setups:  # each knot within every plant's limits there
        sl = slice(st.k0 - k_lo, st.k0 - k_lo + st.prob.n)
        lo[sl], hi[sl] = np.maximum(lo[sl], st.lo), np.minimum(hi[sl], st.hi)
    lo, hi = np.where(np.isfinite(lo), lo, 0.0), np.where(np.isfinite(hi), hi, 0.0)
    road = EffectiveRoad(scenario.road, params.envelope)
    say(f"bound: timing: compiling {len(plants)} x {len(opt.SMOOTHING)} shooting gradients")
    stages: list[opt.Objective] = [TimingObjective([
        (st.k0 - k_lo, Shooting(p, road, st.prob, r.result.signals.vp, a, opt.SPEED_TOL_M_S,
                                opt.SPEED_WEIGHT))
        for p, r, st in zip(plants, passives, setups, strict=True)]) for a in opt.SMOOTHING]
    u_plain = np.asarray(plain.bound.u, dtype=float)
    u_nmpc = np.array([0.0, *bnd.sent_corrections(nmpc.run.records)])
    starts = {"nmpc": _window(u_nmpc, k_lo, k_hi), "bound": _window(u_plain, k_lo, k_hi),
              "bound-halved": 0.5 * _window(u_plain, k_lo, k_hi),
              "zero": np.zeros(k_hi - k_lo)}
    say(f"bound: timing bound over {len(shifts)} delays, {len(starts)} starts")
    res = opt.optimise(stages, starts, lo, hi, say=lambda text: say(f"bound: timing: {text}"))
    best = min((r for r in res if not r.pruned), key=lambda r: r.objective)
    n_all = len(passive.run.records) + 1
    seqs = {"bound_timing": bnd._full(k_lo, np.round(best.u, 2), n_all),
            "bound": np.asarray(plain.bound.u, dtype=float)}
    pcfg = replace(cfg, safety=bnd.physical_safety(cfg.safety))
    red: dict[str, dict[str, list[float]]] = {
        c: {k: [] for k in KPIS} for c in ("nmpc", "bound", "bound_timing")}
    for d, plant, pas, nm in zip(delays, plants, passives, nmpcs, strict=True):
        say(f"bound: timing: replays on a {d * 1000:.0f} ms delay")
        p_k = pas.result.kpis
        runs = {"nmpc": nm.result.kpis}
        for c, u in seqs.items():
            runs[c] = bnd._replay(c, pcfg, scenario, plant, seed,
                                  bnd.Schedule(0.0, dt, u), None)[1].kpis
        for c, k in runs.items():
            r = kpi.reduction_pct(p_k, k)
            for name in KPIS:
                red[c][name].append(float(r[name]))
    out = TimingBound(scenario.name, spread_ms, [round(d * 1000, 1) for d in delays], red,
                      float(best.objective), round(sum(r.seconds for r in res), 2),
                      {r.name: float(r.objective) for r in res},
                      [float(x) for x in seqs["bound_timing"]])
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        data = out.to_json()
        tmp.write_text(json.dumps({k: data[k] for k in (
            "scenario", "spread_ms", "delays_ms", "reduction_pct", "objective", "seconds",
            "starts", "u")}))
        tmp.replace(path)
    except OSError as exc:
        say(f"bound: timing bound not cached ({exc})")
    return out
