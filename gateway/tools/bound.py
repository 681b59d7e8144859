"""The physical bound: the best correction any controller with this actuator could give.

With a 100 ms pure delay and a 160 ms lag, part of the bump response cannot be cancelled
by any controller. The bound is what a non-causal controller with perfect knowledge of
plant and road reaches: the whole correction sequence (one value per gateway cycle, from
the first active cycle to the end of the KPI window) optimised offline for the scenario.
Two bounds: `bound`, within the actuator's limits only (the absolute correction limit,
the motor torque limits, the plant's delay and lag: the physical bound), and
`bound_gateway`, within the gateway's whole safety layer (its per-frame rate and
per-window change limits too), so that the cost of the safety limits is visible.

Method (`bound_model`, `bound_opt`): single shooting on the plant's own compiled step with
the exact reverse-mode gradient, L-BFGS-B, continuation on the backlash smoothing, several
starts (the NMPC's corrections, zero, and for the gateway's bound the physical bound
passed through the limiter), the speed at the window's entry held to the passive run's.
The best sequence is replayed through the lockstep plant and scored by the same analysis
as `quadgw analyze`: the reported KPIs are measured. The NMPC's own sequence is a
candidate of both bounds and the gateway's sequence one of the physical bound, so a bound
is never worse than the NMPC on its objective and `bound_gateway` never better than
`bound`. Results are cached in the user cache folder, keyed by all they depend on.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gateway.config import GatewayConfig, SafetyConfig
from gateway.core import ControlOutput, GatewayCore
from gateway.estimator import Estimate
from gateway.safety import GwState, correction_bounds
from gateway.tools import bound_opt as opt
from gateway.tools import kpi
from gateway.tools.analyze import SIG_TORQUE_REQ, TraceResult, analyze_trace, decode_frames
from gateway.tools.bound_model import FloatArray, Problem, Shooting
from gateway.tools.lockstep import run_lockstep

if TYPE_CHECKING:
    from sim.params import PlantParams
    from sim.scenario import Scenario


LEAD_S = 1.0  # the optimised interval starts at most this long before the KPI window
ENTRY_TOL_KMH = 0.2  # measured entry speed held within this of the passive run's
ENTRY_HALF = 3  # entry speed averaged over this many samples either side (model)
TAIL = 40  # cycles after the last knot in the schedule (the limiter's ramp to zero)
Progress = Callable[[str], None]


class BoundError(ValueError):
    """A scenario without a bound (e.g. the gateway never becomes active in it)."""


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
class BoundOutcome:
    """One bound: its measured KPIs, how it was found and the sequence (index k: t = k dt)."""

    kpis: dict[str, float]
    entry_speed_kmh: float
    objective: float  # measured: squared error over the window + regulariser + penalty
    source: str  # the candidate kept: "optimised", "nmpc" or "bound_gateway"
    starts: list[dict[str, Any]]
    seconds: float
    iterations: int
    u: list[float]
    dt: float = 0.01
    passes_safety: bool = True  # the replay's applied corrections are the sequence's

    @property
    def schedule(self) -> Schedule:
        """The sequence as a schedule from t = 0."""
        return Schedule(0.0, self.dt, np.asarray(self.u, dtype=float))


@dataclass
class Bounds:
    """Both bounds of a scenario, and the NMPC's and passive's figures they are read against."""

    bound: BoundOutcome
    bound_gateway: BoundOutcome
    nmpc_objective: float
    entry_speed_kmh: dict[str, float]
    knots: int
    first_knot_s: float
    compile_s: float
    key: str
    cached: bool = False
    runs: dict[str, Any] = field(default_factory=dict)  # label -> DemoRun (traces written)

    def to_json(self) -> dict[str, Any]:
        """The object cached and printed by `quadgw bound --json` (without the sequences)."""
        def one(b: BoundOutcome) -> dict[str, Any]:
            d = asdict(b)
            d.pop("u")
            return d
        return {"bound": one(self.bound), "bound_gateway": one(self.bound_gateway),
                "nmpc_objective": self.nmpc_objective, "entry_speed_kmh": self.entry_speed_kmh,
                "knots": self.knots, "first_knot_s": self.first_knot_s,
                "compile_s": self.compile_s, "key": self.key, "cached": self.cached}


def physical_safety(cfg: SafetyConfig) -> SafetyConfig:
    """The safety layer without its rate and window limits: the actuator's limits only."""
    return replace(cfg, rate_up_nm_per_s=1e9, rate_down_nm_per_s=1e9,
                   window_max_delta_nm=1e9, window_s=cfg.window_s)


def cache_dir() -> Path:
    """The bounds' cache folder (beside the compiled functions' cache)."""
    from gateway.common.casadi_build import default_cache_dir

    return default_cache_dir().parent / "bound"


def cache_key(cfg: GatewayConfig, scenario: Scenario, params: PlantParams, seed: int,
              nmpc_corrections: Sequence[float] | None, lead_in: bool = False) -> str:
    """Hash of everything a bound depends on: scenario, plant, configuration, code."""
    h = hashlib.sha256()
    for part in (repr(scenario.spec), repr(params), repr(cfg), str(seed),
                 "lead-in" if lead_in else ""):
        h.update(part.encode())
    road = scenario.road
    for arr in (road.station, road.left, road.right):
        h.update(np.ascontiguousarray(arr).tobytes())
    if nmpc_corrections is not None:
        h.update(np.asarray(nmpc_corrections, dtype=float).tobytes())
    here = Path(__file__).resolve().parent
    for name in ("bound.py", "bound_model.py", "bound_opt.py"):
        h.update((here / name).read_bytes())
    from sim import vehicle

    h.update(Path(vehicle.__file__).read_bytes())
    return h.hexdigest()[:20]


def entry_speed_kmh(res: TraceResult) -> float:
    """The speed at the KPI window's entry, from the front-left wheel as the analysis has it."""
    s = kpi.window_slice(res.distance, res.window)
    return float(res.speed[s.start]) * 3.6


def _lead_in_error(res: TraceResult, t_from: float) -> FloatArray:
    """The body acceleration error from scaled time `t_from` to the KPI window's start."""
    s = kpi.window_slice(res.distance, res.window)
    i = int(np.searchsorted(res.grid.t + res.grid.t0, t_from))
    return np.asarray((res.signals.accel_body - res.accel_ref)[i:s.start], dtype=float)


def lead_in_rms(res: TraceResult, t_from: float) -> float:
    """rms of the body acceleration error from scaled time `t_from` (a bound's first knot)
    to the KPI window's start: what a run did to the ride before the window [m/s^2]."""
    err = _lead_in_error(res, t_from)
    return float(np.sqrt(np.mean(err * err))) if err.size else math.nan


def _entry_time(res: TraceResult) -> float:
    return float(res.grid.t[kpi.window_slice(res.distance, res.window).start] + res.grid.t0)


def measured_objective(res: TraceResult, u: FloatArray, v_ref_kmh: float,
                       lead_from: float | None = None) -> float:
    """The bound's objective on a replayed run: sum of squared errors in the window (from
    the measured rms_acc_error, eq 45), and with `lead_from` those from that time to the
    window too, the regulariser, the entry-speed penalty."""
    s = kpi.window_slice(res.distance, res.window)
    j = res.kpis["rms_acc_error"] ** 2 * (s.stop - s.start)
    if lead_from is not None:
        err = _lead_in_error(res, lead_from)
        j += float(err @ err)
    over = abs(entry_speed_kmh(res) - v_ref_kmh) / 3.6 - ENTRY_TOL_KMH / 3.6
    pen = opt.SPEED_WEIGHT * over * over if over > 0.0 else 0.0
    return float(j + opt.regulariser(u)[0] + pen)


@dataclass
class _Setup:
    prob: Problem
    k0: int  # gateway cycle (t = k0 dt) of the first knot
    lo: FloatArray
    hi: FloatArray
    request: float


def build_problem(cfg: GatewayConfig, scenario: Scenario, params: PlantParams, passive: Any,
                  lead_s: float = LEAD_S, lead_in: bool = False) -> _Setup:
    """The rollout's data from the passive run (a DemoRun): start state, window, limits.

    The first knot is the first active cycle after the driver's last phase change (so the
    request no longer depends on the motion), at most `lead_s` before the KPI window.
    With `lead_in` the acceleration error counts from the first step the correction
    reaches, not only in the KPI window: a bound that may not buy its reduction with a
    worse ride before the window.
    """
    from sim.scenario import driver_start, driver_step

    res, run = passive.result, passive.run
    truth = run.truth
    dt = params.integration.step_s
    delay = round(params.inverter.delay_s / dt)
    s_win = kpi.window_slice(res.distance, res.window)
    g_off = round(res.grid.t0 / dt)
    g0, g1 = s_win.start + g_off, s_win.stop + g_off  # grid sample g is at t = g dt
    active = [j + 1 for j, r in enumerate(run.records) if r.state is GwState.ACTIVE]
    if not active:
        raise BoundError("the gateway never becomes active in this scenario")
    phases = scenario.driver
    state = driver_start(phases, scenario.initial_speed_m_s)
    last_phase = 0
    for r in range(truth.time.size):
        state, _, _ = driver_step(phases, state, float(truth.time[r]), float(truth.speed[r]),
                                  float(truth.station[r]))
        if state.phase == len(phases) - 1:
            last_phase = r + 2
            break
    k0 = max(active[0], last_phase, g0 - round(lead_s / dt))
    s0 = k0 + delay
    n = g1 - 1 - s0
    if n < 2 * ENTRY_HALF + 2 or g0 - ENTRY_HALF - 1 - s0 < 0:
        raise BoundError("the KPI window begins too soon after the first active cycle")
    steps = np.arange(n)
    request = truth.torque_request[s0 - delay + steps]
    req_grid = res.column(SIG_TORQUE_REQ)[steps + s0 + 1 - g_off]
    vp = res.signals.vp
    drive_ref = req_grid * vp.gear * vp.eff / vp.r_rear / vp.m_equiv
    g = steps + s0 + 1
    weight = ((g >= (s0 if lead_in else g0)) & (g < g1)).astype(float)
    entry = (np.abs(g - g0) <= ENTRY_HALF).astype(float)
    entry /= entry.sum()
    consts_lx = params.geometry
    st_lo = float(truth.station[s0 - 1]) - consts_lx.cg_to_rear_m - 3.0
    st_hi = float(truth.station[min(g1, truth.station.size - 1)]) + consts_lx.cg_to_front_m + 3.0
    prob = Problem(np.array(truth.state[s0 - 1]), request, drive_ref, weight, entry,
                   st_lo, st_hi)
    pairs = [correction_bounds(float(r), cfg.safety) for r in request]
    lo = np.array([p[0] for p in pairs])
    hi = np.array([p[1] for p in pairs])
    return _Setup(prob, k0, lo, hi, float(request[-1]))


def _replay(label: str, cfg: GatewayConfig, scenario: Scenario, params: PlantParams, seed: int,
            schedule: Schedule, out: Path | None, codec: Any = None) -> tuple[Any, TraceResult]:
    """One lockstep run of `schedule`: (DemoRun or LockstepResult, analysis)."""
    from gateway.tools.runs import run_and_analyze, scenario_event, vehicle_constants

    ctrl = BoundController(schedule)
    if out is not None:
        run = run_and_analyze(label, cfg, scenario, params, seed, out, controller=ctrl,
                              codec=codec, hook=ctrl.hook)
        return run, run.result
    lock = run_lockstep(cfg, scenario, params, seed=seed, controller=ctrl, hook=ctrl.hook)
    res = analyze_trace(decode_frames(lock.frames, f"{label}.log", codec),
                        event=scenario_event(scenario, cfg), vp=vehicle_constants(cfg))
    return lock, res


def _full(k0: int, u: FloatArray, n_all: int) -> FloatArray:
    full = np.zeros(n_all)
    m = min(u.size, n_all - k0)
    full[k0:k0 + m] = u[:m]
    return full


def _outcome(res: TraceResult, full: FloatArray, objective: float, source: str,
             starts: list[opt.StartResult], seconds: float) -> BoundOutcome:
    return BoundOutcome(
        kpis=dict(res.kpis), entry_speed_kmh=entry_speed_kmh(res),
        objective=objective, source=source,
        starts=[{"name": s.name, "objective": s.objective, "iterations": s.iterations,
                 "evaluations": s.evaluations, "seconds": round(s.seconds, 2),
                 "stages": s.history, "pruned": s.pruned} for s in starts],
        seconds=round(seconds, 2), iterations=sum(s.iterations for s in starts),
        u=[float(x) for x in full])


def sent_corrections(records: Sequence[Any]) -> list[float]:
    """Each cycle's correction as GW_TorqueCorrection carries it (the DBC signal's scale,
    `Codec.carried`): what the plant applied, and a start of the searches that does not
    move with the last bits of the controller's arithmetic."""
    from gateway.tools.runner import codec

    c = codec()
    return [c.carried("GW_TorqueCorrection", "TorqueCorrection", r.correction)
            for r in records]


def compute_bounds(cfg: GatewayConfig, scenario: Scenario, plant_params: PlantParams, seed: int = 0,
                   nmpc_corrections: Sequence[float] | None = None, cache: bool = True,
                   progress: Progress | None = None, out: Path | None = None,
                   passive: Any = None, nmpc: Any = None, lead_in: bool = False) -> Bounds:
    """Both bounds of `scenario` (`bound`, `bound_gateway`), replayed and measured.

    `nmpc_corrections`: the NMPC's correction of every gateway cycle as sent
    (`sent_corrections`; index k at t = (k + 1) dt, as `LockstepResult.records`); None
    runs the NMPC. `passive` / `nmpc`:
    the demo's runs (DemoRun) when already made. `out`: write the bounds' traces there
    (`bound.log`, `bound_gateway.log`; the runs are in `Bounds.runs`). `cache`: use a
    result cached in the user cache folder (`cache_dir`); False recomputes. A computed
    result is cached either way. A study calls this once per cell. `lead_in`: count the
    acceleration error before the KPI window too (`build_problem`).
    """
    say = progress or (lambda _text: None)
    if nmpc is not None and nmpc_corrections is None:
        nmpc_corrections = sent_corrections(nmpc.run.records)
    key = cache_key(cfg, scenario, plant_params, seed, nmpc_corrections, lead_in)
    path = cache_dir() / f"{scenario.name}_{key}.json"
    if cache and path.exists():
        bounds = _load(path, key)
        if bounds is not None:
            say(f"bound: cached ({path})")
            if out is not None:
                for label, b in (("bound", bounds.bound), ("bound_gateway", bounds.bound_gateway)):
                    rcfg = cfg if label == "bound_gateway" else replace(
                        cfg, safety=physical_safety(cfg.safety))
                    bounds.runs[label] = _replay(label, rcfg, scenario, plant_params, seed,
                                                 b.schedule, out)[0]
            return bounds
    bounds = _compute(cfg, scenario, plant_params, seed, nmpc_corrections, say, out,
                      passive, nmpc, key, lead_in)
    data = bounds.to_json()
    data["u"] = {"bound": bounds.bound.u, "bound_gateway": bounds.bound_gateway.u}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(data))
        tmp.replace(path)
    except OSError as exc:
        say(f"bound: result not cached ({exc})")
    return bounds


def _load(path: Path, key: str) -> Bounds | None:
    try:
        data = json.loads(path.read_text())
        outs = {}
        for label in ("bound", "bound_gateway"):
            d = dict(data[label])
            d["u"] = data["u"][label]
            outs[label] = BoundOutcome(**d)
        return Bounds(outs["bound"], outs["bound_gateway"], data["nmpc_objective"],
                      data["entry_speed_kmh"], data["knots"], data["first_knot_s"],
                      data["compile_s"], key, cached=True)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _plain_run(label: str, cfg: GatewayConfig, scenario: Scenario, params: PlantParams,
               seed: int) -> Any:
    """A lockstep run analysed, no trace written (a DemoRun)."""
    from gateway.tools.runs import DemoRun, scenario_event, vehicle_constants

    lock = run_lockstep(cfg, scenario, params, seed=seed)
    res = analyze_trace(decode_frames(lock.frames, f"{label}.log"),
                        event=scenario_event(scenario, cfg), vp=vehicle_constants(cfg))
    return DemoRun(label, lock, Path(f"{label}.log"), res)


def _compute(cfg: GatewayConfig, scenario: Scenario, params: PlantParams, seed: int,
             nmpc_corr: Sequence[float] | None, say: Progress, out: Path | None,
             passive: Any, nmpc: Any, key: str, lead_in: bool = False) -> Bounds:
    from sim.road import EffectiveRoad

    if passive is None:
        say("bound: passive run")
        passive = _plain_run("passive", replace(cfg, controller=replace(
            cfg.controller, kind="passive")), scenario, params, seed)
    if nmpc_corr is None:
        say("bound: NMPC run")
        nmpc = _plain_run("nmpc", cfg, scenario, params, seed)
        nmpc_corr = sent_corrections(nmpc.run.records)
    dt = passive.run.core.period
    n_all = len(passive.run.records) + 1
    nmpc_full = np.concatenate(([0.0], np.asarray(nmpc_corr, dtype=float)))[:n_all]
    if nmpc is None:
        say("bound: replaying the NMPC's corrections")
        nmpc_lock, nmpc_res = _replay("nmpc", cfg, scenario, params, seed,
                                      Schedule(0.0, dt, nmpc_full), None)
    else:
        nmpc_lock, nmpc_res = nmpc, nmpc.result
    v_ref = entry_speed_kmh(passive.result)
    setup = build_problem(cfg, scenario, params, passive, lead_in=lead_in)
    prob, k0, lo, hi = setup.prob, setup.k0, setup.lo, setup.hi
    lead_from = k0 * dt if lead_in else None

    def measured(res: TraceResult, u: FloatArray) -> float:
        return measured_objective(res, u, v_ref, lead_from)

    nmpc_obj = measured(nmpc_res, nmpc_full)
    say(f"bound: {prob.n} knots from t = {k0 * dt:.2f} s; compiling the shooting "
        f"gradient ({len(opt.SMOOTHING)} backlash smoothings)")
    t0 = time.perf_counter()
    road = EffectiveRoad(scenario.road, params.envelope)
    vp = passive.result.signals.vp
    shots = [Shooting(params, road, prob, vp, a, opt.SPEED_TOL_M_S, opt.SPEED_WEIGHT)
             for a in opt.SMOOTHING]
    compile_s = time.perf_counter() - t0
    zero = np.zeros(prob.n)
    u_nmpc = nmpc_full[k0:k0 + prob.n]
    starts = {"nmpc": u_nmpc, "zero": zero}
    # The NMPC's corrections shifted to where the passive car meets the window (a slower
    # NMPC run meets it later): the same corrections at the same place on the road.
    shift = round((_entry_time(nmpc_res) - _entry_time(passive.result)) / dt)
    if shift:
        starts["nmpc-aligned"] = _full(0, nmpc_full, n_all + abs(shift))[
            max(0, k0 + shift):max(0, k0 + shift) + prob.n]

    def stages(limits: opt.Limits | None) -> list[opt.Objective]:
        return [opt.Objective(s, limits) for s in shots]

    def tell(text: str) -> None:
        say(f"bound: {text}")

    say(f"bound: compiled in {compile_s:.1f} s")

    t1 = time.perf_counter()
    phys = stages(None)
    starts_p = opt.optimise(phys, starts, lo, hi, say=tell)
    best_p = min((s for s in starts_p if not s.pruned), key=lambda s: s.objective)
    full_p = _full(k0, np.round(best_p.u, 2), n_all)
    pcfg = replace(cfg, safety=physical_safety(cfg.safety))
    run_p, res_p = _replay("bound", pcfg, scenario, params, seed, Schedule(0.0, dt, full_p), out)
    sec_p = time.perf_counter() - t1

    t2 = time.perf_counter()
    limits = opt.Limits.of(cfg.safety, dt)
    gw = stages(limits)

    def proj(u: FloatArray) -> FloatArray:
        return opt.project(u, limits.lags, cfg.safety, setup.request, dt)

    starts_g = opt.optimise(gw, {"bound": proj(opt.fit_window(best_p.u, limits)),
                                 **{k: v for k, v in starts.items() if k != "zero"}},
                            lo, hi, say=tell)
    best_g = min((s for s in starts_g if not s.pruned), key=lambda s: s.objective)
    seq_g = proj(np.concatenate((best_g.u, np.zeros(TAIL))))
    full_g = _full(k0, seq_g, n_all)
    run_g, res_g = _replay("bound_gateway", cfg, scenario, params, seed,
                           Schedule(0.0, dt, full_g), out)
    sec_g = time.perf_counter() - t2
    obj_g = measured(res_g, full_g)
    nmpc_c = (nmpc_obj, "nmpc", nmpc_res, nmpc_full, nmpc_lock)
    win_g = min([(obj_g, "optimised", res_g, full_g, run_g), nmpc_c], key=lambda c: c[0])
    win_p = min([(measured(res_p, full_p), "optimised", res_p, full_p, run_p),
                 (obj_g, "bound_gateway", res_g, full_g, run_g), nmpc_c], key=lambda c: c[0])
    runs = {}
    for label, win, rcfg in (("bound", win_p, pcfg), ("bound_gateway", win_g, cfg)):
        run = win[4]
        if out is not None and getattr(run, "label", None) != label:
            run = _replay(label, rcfg, scenario, params, seed, Schedule(0.0, dt, win[3]), out)[0]
        runs[label] = run
    b = _outcome(win_p[2], win_p[3], win_p[0], win_p[1], starts_p, sec_p)
    bg = _outcome(win_g[2], win_g[3], win_g[0], win_g[1], starts_g, sec_g)
    bg.passes_safety = _passes(win_g[4], win_g[3])
    entry = {"passive": v_ref, "nmpc": entry_speed_kmh(nmpc_res),
             "bound": b.entry_speed_kmh, "bound_gateway": bg.entry_speed_kmh}
    say(f"bound: objective passive {measured(passive.result, zero):.3f}, "
        f"NMPC {nmpc_obj:.3f}, bound {b.objective:.3f} ({b.source}), "
        f"bound_gateway {bg.objective:.3f} ({bg.source})")
    return Bounds(b, bg, nmpc_obj, entry, prob.n, k0 * dt, round(compile_s, 2), key,
                  runs=runs)


def _passes(run: Any, full: FloatArray) -> bool:
    """Whether the gateway applied every value of `full` unchanged in the run."""
    records = run.records if hasattr(run, "records") else run.run.records
    applied = np.array([0.0] + [r.correction for r in records])
    m = min(applied.size, full.size)
    return bool(np.all(np.abs(applied[:m] - full[:m]) < 1e-9)) and not np.any(full[m:])
