"""Shared machinery of the offline studies (`quadgw tune`, `quadgw sweep`).

A study is a list of independent work units (closed-loop lockstep runs, see
`gateway.tools.lockstep`) evaluated by one module-level function `fn(setup, unit)`; the same
units run serially, on a local process pool (spawn) or on a Dask cluster, and the
results come back in unit order, so the three ways give identical tables.

Each worker process (or Dask worker thread) builds the NMPC once and reuses it: the
cost weights are parameters of the compiled functions (`nmpc.ocp.ParamLayout`), so
`retune` only writes them and resets the solver to its just-constructed state. The
parent builds the controller once before the pool starts (`prepare`), so that a new
structure is compiled once and the workers load it from the cache.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from functools import lru_cache
from multiprocessing import get_context
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import yaml

from gateway.common.codec import Codec
from gateway.common.schema import ConfigError
from gateway.config import GatewayConfig
from gateway.controller import NmpcController
from nmpc.ocp import NmpcSettings

if TYPE_CHECKING:
    from sim.params import PlantParams
    from sim.scenario import Scenario


S = TypeVar("S")
U = TypeVar("U")
R = TypeVar("R")

Progress = Callable[[int, int, float], None]
"""progress(done, total, elapsed_s) after each finished unit."""

WEIGHT_NAMES = ("q_acc", "q_terminal", "r_du", "r_u", "q_speed")  # nmpc.ocp.weight_vector order
# What a tuning grid may vary: the weights (run-time parameters of the compiled NMPC), then
# settings that change its structure (a new build per value, compiled once and cached).
TUNABLE_NAMES = (*WEIGHT_NAMES, "lash_rate_weight", "lash_band_nm", "delay_s", "corr_max")
TORQUE_STEADY_NM = 0.5  # a larger change of the driver's request in the KPI window is flagged
_LOCAL = threading.local()


@dataclass(frozen=True)
class RunOutcome:
    """KPIs of one closed-loop run and what else a study reports about it."""

    kpis: dict[str, float]
    failures: int = 0
    speed_event_kmh: float = math.nan
    warnings: tuple[str, ...] = ()
    wall_s: float = 0.0

    @classmethod
    def failed(cls, exc: Exception) -> RunOutcome:
        """A run that raised: NaN KPIs and the error as its warning (a study goes on)."""
        from gateway.tools import kpi

        return cls(dict.fromkeys(kpi.KPI_KEYS, math.nan),
                   warnings=(f"{type(exc).__name__}: {exc}",))


def passive(cfg: GatewayConfig) -> GatewayConfig:
    """The same configuration with the passive controller (correction zero)."""
    return replace(cfg, controller=replace(cfg.controller, kind="passive"))


def with_weights(cfg: GatewayConfig, weights: dict[str, float]) -> GatewayConfig:
    """`cfg` with NMPC settings of `TUNABLE_NAMES` replaced; ConfigError when not valid."""
    unknown = sorted(set(weights) - set(TUNABLE_NAMES))
    if unknown:
        raise ConfigError("--grid", unknown[0], "one of " + ", ".join(TUNABLE_NAMES))
    if weights.get("corr_max", 0.0) > cfg.safety.corr_max_nm:
        raise ConfigError("--grid", "corr_max", f"at most safety.corr_max_nm "
                          f"({cfg.safety.corr_max_nm:g} N m)", weights["corr_max"])
    try:
        nmpc = _set_weights(cfg.controller.nmpc, weights)
    except ValueError as exc:
        raise ConfigError("--grid", "", f"valid NMPC weights ({exc})") from exc
    return replace(cfg, controller=replace(cfg.controller, nmpc=nmpc))


def _set_weights(nmpc: NmpcSettings, w: Mapping[str, float]) -> NmpcSettings:
    values: dict[str, Any] = {k: float(w[k]) for k in TUNABLE_NAMES if k in w}
    return replace(nmpc, **values)


def settings_yaml(weights: Mapping[str, float]) -> str:
    """Tuned NMPC settings as a `controller: nmpc:` config snippet (YAML)."""
    return yaml.safe_dump({"controller": {"nmpc": {k: float(v) for k, v in weights.items()}}},
                          sort_keys=False)


def weights_of(cfg: GatewayConfig) -> dict[str, float]:
    """The tunable settings of `cfg`'s NMPC (`TUNABLE_NAMES`; a delay_s of None, the
    model's own delay, is left out)."""
    nmpc = cfg.controller.nmpc
    return {k: float(getattr(nmpc, k)) for k in TUNABLE_NAMES if getattr(nmpc, k) is not None}


# Controllers, scenarios and codecs cached per worker thread ------------------------------
def _lifted(cfg: GatewayConfig) -> GatewayConfig:
    """No wall-clock budget: a study run must depend on its inputs only (as lockstep)."""
    from gateway.tools.lockstep import LOCKSTEP_BUDGET_MS

    return replace(cfg, controller=replace(cfg.controller, nmpc=replace(
        cfg.controller.nmpc, budget_ms=LOCKSTEP_BUDGET_MS)))


def _structure_key(cfg: GatewayConfig) -> tuple[Any, ...]:
    """Everything the built controller depends on, except the weights."""
    unit = dict.fromkeys(WEIGHT_NAMES, 0.0) | {"q_acc": 1.0}
    c = cfg.controller
    return (replace(c, nmpc=_set_weights(c.nmpc, unit)), cfg.safety)


def _period() -> float:
    return float(codec().table.by_name["GW_TorqueCorrection"].period_s)


def nmpc_for(cfg: GatewayConfig) -> NmpcController:
    """This thread's NMPC for `cfg`'s structure, retuned to `cfg`'s weights and reset."""
    from gateway.assemble import make_controller

    cache: dict[tuple[Any, ...], NmpcController] = _LOCAL.__dict__.setdefault("ctrl", {})
    key = _structure_key(cfg)
    ctrl = cache.get(key)
    if ctrl is None:
        built = make_controller(_lifted(cfg), _period())
        if not isinstance(built, NmpcController):
            raise TypeError("the configured controller is not the NMPC")
        ctrl = cache[key] = built
    retune(ctrl, weights_of(cfg))
    return ctrl


def retune(ctrl: NmpcController, weights: dict[str, float]) -> None:
    """Write new cost weights into a built NMPC and return it to its constructed state.

    Touches internals (there is no public setter yet): the weight vector that the solver
    packs into the parameter vector, the delay history and the prediction's mass (back to
    the model's, after a run with `mass_estimation`); then the constructor's
    warm-up solve (which clears the warm start and the failure counters) and the public
    `reset` (reference speed). `tests/test_tune.py` checks that a retuned controller
    reproduces a freshly built one exactly.
    """
    from nmpc.ocp import weight_vector

    solver: Any = ctrl.solver
    settings = _set_weights(ctrl.settings, {k: weights[k] for k in WEIGHT_NAMES if k in weights})
    ctrl.settings = solver.settings = settings
    solver._weights[:] = weight_vector(settings)
    ctrl.set_mass(ctrl.params.mass_total)  # not a mass estimate of the previous run
    ctrl._apply_mass()
    solver._warm_up()
    ctrl.reset()
    ctrl._pending.clear()


def codec() -> Codec:
    """This thread's codec (the message table and the DBC are read once)."""
    c: Codec | None = getattr(_LOCAL, "codec", None)
    if c is None:
        c = _LOCAL.codec = Codec()
    return c


@lru_cache(maxsize=32)
def scenario(ref: str) -> Scenario:
    """A scenario by name or path, loaded once per process (scenarios are immutable)."""
    from sim.scenario import load_scenario

    return load_scenario(ref)


def closed_loop(cfg: GatewayConfig, scen: Scenario, plant: PlantParams, seed: int) -> RunOutcome:
    """One lockstep run (passive or NMPC as `cfg` says), analysed like `quadgw demo`.

    Same parts as `gateway.tools.demo.run_and_analyze`, without a trace file on disk and
    without progress lines (a study runs thousands of these).
    """
    from gateway.tools import kpi
    from gateway.tools.analyze import SIG_TORQUE_REQ, analyze_trace, decode_frames
    from gateway.tools.lockstep import run_lockstep
    from gateway.tools.runs import scenario_event, vehicle_constants

    ctrl = nmpc_for(cfg) if cfg.controller.kind == "nmpc" else None
    t0 = time.perf_counter()
    run = run_lockstep(cfg, scen, plant, seed=seed, controller=ctrl)
    trace = decode_frames(run.frames, f"{scen.name}.log", codec())
    res = analyze_trace(trace, event=scenario_event(scen, cfg), vp=vehicle_constants(cfg))
    warnings = list(res.warnings)
    speed = math.nan
    if len(res.distance):
        speed = float(np.interp(res.window[0], res.distance, res.speed)) * 3.6
        req = res.column(SIG_TORQUE_REQ)[kpi.window_slice(res.distance, res.window)]
        if req.size and float(req.max() - req.min()) > TORQUE_STEADY_NM:
            warnings.append(f"the driver's torque request changes inside the KPI window "
                            f"({req.min():.1f} to {req.max():.1f} N m): not the scenario's "
                            "test any more (e.g. the target speed is reached too late)")
    failures = sum(ctrl.solver.failures.values()) if ctrl is not None else 0
    return RunOutcome(dict(res.kpis), failures, speed, tuple(warnings),
                      time.perf_counter() - t0)


def prepare(cfg: GatewayConfig) -> None:
    """Build (and, for a new structure, compile) the NMPC here, before any worker starts."""
    if cfg.controller.kind == "nmpc":
        nmpc_for(cfg)


# Running the units ---------------------------------------------------------------------
def parallel_map(fn: Callable[[S, U], R], setup: S, units: Sequence[U], *,
                 jobs: int | None = None, scheduler: str | None = None,
                 progress: Progress | None = None) -> list[R]:
    """`[fn(setup, u) for u in units]` serially, on `jobs` processes or on Dask.

    `fn` must be a module-level function (it is pickled by reference). `jobs` None means
    all cores; 1 runs in this process. `scheduler` is a Dask scheduler address
    (`tcp://host:8786`) or a `dask.distributed.Client`; then `jobs` is ignored.
    """
    if scheduler is not None:
        return _dask_map(fn, setup, units, scheduler, progress)
    n_jobs = jobs if jobs is not None else (os.cpu_count() or 1)
    if n_jobs < 1:
        raise ConfigError("--jobs", "", "a number of processes >= 1", n_jobs)
    t0 = time.perf_counter()
    if n_jobs == 1 or len(units) <= 1:
        out: list[R] = []
        for u in units:
            out.append(fn(setup, u))
            _tick(progress, len(out), len(units), t0)
        return out
    results: dict[int, R] = {}
    with ProcessPoolExecutor(max_workers=min(n_jobs, len(units)),
                             mp_context=get_context("spawn")) as pool:
        pending: dict[Future[R], int] = {pool.submit(fn, setup, u): i
                                         for i, u in enumerate(units)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    results[pending.pop(fut)] = fut.result()
                    _tick(progress, len(results), len(units), t0)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return [results[i] for i in range(len(units))]


def add_study_arguments(p: Any, out_default: str) -> None:
    """The options every parallel study shares (tune, sweep, study robustness)."""
    p.add_argument("--jobs", type=int, metavar="N", help="local processes (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the units on a Dask cluster (e.g. tcp://host:8786) instead "
                        "(needs the quadgw[cluster] extra)")
    p.add_argument("--out", default=out_default, metavar="DIR",
                   help=f"output folder (default: {out_default})")
    p.add_argument("--config", metavar="FILE", help="gateway configuration (default: packaged)")
    p.add_argument("--plant-params", metavar="FILE",
                   help="plant parameter file; keys it does not name keep the packaged "
                        "nominal values (default: packaged)")


def require_dask() -> Any:
    """The `dask.distributed` module, or a ConfigError naming the extra that installs it."""
    try:
        import dask.distributed
    except ImportError as exc:
        raise ConfigError("--scheduler", "", "the Dask client, which a plain install lacks: "
                          "pip install 'quadgw[cluster]'") from exc
    return dask.distributed


def _dask_map(fn: Callable[[S, U], R], setup: S, units: Sequence[U], scheduler: Any,
              progress: Progress | None) -> list[R]:
    dd: Any = require_dask()  # untyped
    own = isinstance(scheduler, str)
    try:
        client = dd.Client(scheduler, timeout="20s") if own else scheduler
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError("--scheduler", "", f"a reachable Dask scheduler ({exc})",
                          scheduler) from exc
    t0 = time.perf_counter()
    try:
        futures = [client.submit(fn, setup, u, pure=False) for u in units]
        index = {f.key: i for i, f in enumerate(futures)}
        results: dict[int, R] = {}
        for fut in dd.as_completed(futures):
            results[index[fut.key]] = fut.result()
            _tick(progress, len(results), len(units), t0)
        return [results[i] for i in range(len(units))]
    finally:
        if own:
            client.close()


def _tick(progress: Progress | None, done: int, total: int, t0: float) -> None:
    if progress is not None:
        progress(done, total, time.perf_counter() - t0)


def progress_line(what: str, done: int, total: int, elapsed: float) -> str:
    """`tune: 12/48 done, 35.1 s elapsed, ETA 105 s` (for the CLI handlers)."""
    eta = elapsed / done * (total - done) if done else math.nan
    return f"{what}: {done}/{total} done, {elapsed:.1f} s elapsed, ETA {eta:.0f} s"


def parse_floats(text: str, source: str) -> tuple[float, ...]:
    """`1,10,100` or `1e-4:1e-2:5` (five log-spaced values) -> floats; ConfigError if bad."""
    text = text.strip()
    if text.count(":") == 2:
        parts = text.split(":")
        try:
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise ConfigError(source, "", "LO:HI:N with numbers LO, HI > 0 and N >= 2",
                              text) from None
        if not (lo > 0 and hi > 0 and n >= 2 and math.isfinite(lo) and math.isfinite(hi)):
            raise ConfigError(source, "", "LO:HI:N with numbers LO, HI > 0 and N >= 2", text)
        return tuple(float(v) for v in np.geomspace(lo, hi, n))
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(source, "", "comma-separated numbers", text) from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ConfigError(source, "", "comma-separated finite numbers", text)
    return values
