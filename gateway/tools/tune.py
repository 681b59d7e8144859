"""`quadgw tune`: brute-force tuning of the NMPC cost weights (paper Section 4.4, eq 49).

Every point of a grid of cost weights (q_acc, q_terminal, r_du, r_u of eq 34; the ones
the grid leaves out keep the configured values) is evaluated in closed loop on each
chosen scenario, and scored with eq 49 summed over the scenarios:

    J = sum over scenarios of  w1 * RMS(acceleration error) + w2 * VDV(acceleration error)

The passive vehicle runs once per scenario, for the reductions. The work units (one
closed-loop run each) go to a local process pool or a Dask cluster (`gateway.tools.runner`);
every run uses the same sensor seed, so the table is the same whichever way it ran.
Writes `tune.csv` (one row per grid point) and `best.yaml` (a `controller: nmpc:`
snippet with the weights of the smallest J, loadable by `gateway.config.load_config`).
With `--matrix`, the units are the cells of a robustness matrix and the ranking is the
robust eq 49 of `gateway.tools.tune_matrix`.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gateway.common.schema import ConfigError
from gateway.config import GatewayConfig
from gateway.tools import kpi
from gateway.tools import runner as study
from gateway.tools.runner import TUNABLE_NAMES, RunOutcome


@dataclass(frozen=True)
class TuneSetup:
    """What every unit shares (pickled to the workers)."""

    cfg: GatewayConfig
    plant: Any
    seed: int = 0


@dataclass(frozen=True)
class TuneUnit:
    """One closed-loop run: a grid point on a scenario, or (point -1) the passive run."""

    point: int
    scenario: str
    weights: tuple[tuple[str, float], ...] = ()


Evaluator = Callable[[TuneSetup, TuneUnit], RunOutcome]


@dataclass(frozen=True)
class TunePoint:
    """One evaluated grid point."""

    index: int
    weights: dict[str, float]
    kpis: dict[str, dict[str, float]]  # scenario -> KPI -> value
    cost: float  # J of eq 49 summed over scenarios
    failures: int = 0


@dataclass(frozen=True)
class TuneResult:
    """The evaluated grid, the passive baseline and the best point."""

    scenarios: tuple[str, ...]
    w1: float
    w2: float
    points: tuple[TunePoint, ...]
    passive: dict[str, dict[str, float]]
    passive_cost: float
    wall_s: float = 0.0
    warnings: tuple[str, ...] = field(default=())

    @property
    def best(self) -> TunePoint:
        """Smallest J (a NaN J never wins; ties go to the lower grid index)."""
        return min(self.points, key=lambda p: (_finite_or_inf(p.cost), p.index))


def _finite_or_inf(x: float) -> float:
    return x if math.isfinite(x) else math.inf


def cost_eq49(kpis: Mapping[str, Mapping[str, float]], w1: float, w2: float) -> float:
    """Eq 49 summed over scenarios: sum of w1 * rms_acc_error + w2 * vdv."""
    return float(sum(w1 * k["rms_acc_error"] + w2 * k["vdv"] for k in kpis.values()))


def parse_grid(text: str) -> dict[str, tuple[float, ...]]:
    """`"q_acc=1,10;r_du=1e-4:1e-2:3"` -> {name: values}; ConfigError on bad syntax."""
    grid: dict[str, tuple[float, ...]] = {}
    for part in (p.strip() for p in text.split(";")):
        if not part:
            continue
        name, eq, values = (s.strip() for s in part.partition("="))
        if not eq or not name:
            raise ConfigError("--grid", "", "NAME=V1,V2,...;NAME=LO:HI:N;...", part)
        if name not in TUNABLE_NAMES:
            raise ConfigError("--grid", name, "one of " + ", ".join(TUNABLE_NAMES))
        if name in grid:
            raise ConfigError("--grid", name, "each weight once")
        vals = study.parse_floats(values, f"--grid {name}")
        if any(v < 0 for v in vals):
            raise ConfigError("--grid", name, "weights >= 0", values)
        grid[name] = vals
    if not grid:
        raise ConfigError("--grid", "", "at least one NAME=VALUES", text)
    return grid


def grid_points(grid: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """The Cartesian product in the order given (the last name varies fastest)."""
    names = list(grid)
    return [dict(zip(names, combo, strict=True))
            for combo in itertools.product(*(grid[n] for n in names))]


def evaluate_unit(setup: TuneSetup, unit: TuneUnit) -> RunOutcome:
    """The default evaluator: one closed-loop lockstep run (a failed run gives NaN KPIs)."""
    cfg = study.passive(setup.cfg) if unit.point < 0 else study.with_weights(
        setup.cfg, dict(unit.weights))
    try:
        return study.closed_loop(cfg, study.scenario(unit.scenario), setup.plant, setup.seed)
    except Exception as exc:  # one bad point must not end a grid of thousands
        return RunOutcome.failed(exc)


def tune(setup: TuneSetup, grid: Mapping[str, Sequence[float]], scenarios: Sequence[str],
         w1: float = 1.0, w2: float = 1.0, *, evaluate: Evaluator = evaluate_unit,
         jobs: int | None = None, scheduler: Any = None,
         progress: study.Progress | None = None) -> TuneResult:
    """Evaluate the whole grid on `scenarios` and score it with eq 49."""
    if not scenarios:
        raise ConfigError("--scenario", "", "at least one scenario")
    if w1 < 0 or w2 < 0 or w1 + w2 == 0:
        raise ConfigError("--w1/--w2", "", "weights >= 0, not both zero", (w1, w2))
    points = grid_points(grid)
    for p in points:  # every point must make valid settings before any run starts
        study.with_weights(setup.cfg, p)
    scen = tuple(scenarios)
    units = [TuneUnit(-1, s) for s in scen] + [
        TuneUnit(i, s, tuple(p.items())) for i, p in enumerate(points) for s in scen]
    if evaluate is evaluate_unit:
        for s in scen:
            study.scenario(s)  # a bad name fails here, with exit code 2
        study.prepare(setup.cfg)
    t0 = time.perf_counter()
    outs = study.parallel_map(evaluate, setup, units, jobs=jobs, scheduler=scheduler,
                              progress=progress)
    by_unit = dict(zip(((u.point, u.scenario) for u in units), outs, strict=True))
    passive = {s: by_unit[(-1, s)].kpis for s in scen}
    rows = []
    for i, p in enumerate(points):
        k = {s: by_unit[(i, s)].kpis for s in scen}
        fails = sum(by_unit[(i, s)].failures for s in scen)
        rows.append(TunePoint(i, study.weights_of(study.with_weights(setup.cfg, p)), k,
                              cost_eq49(k, w1, w2), fails))
    warnings = tuple(f"{'passive' if u.point < 0 else f'point {u.point}'} on {u.scenario}: {w}"
                     for u, o in zip(units, outs, strict=True) for w in o.warnings)
    return TuneResult(scen, w1, w2, tuple(rows), passive, cost_eq49(passive, w1, w2),
                      time.perf_counter() - t0, warnings)


# Output ----------------------------------------------------------------------------------
def csv_header(scenarios: Sequence[str]) -> list[str]:
    """Columns of tune.csv."""
    cols = ["index", *TUNABLE_NAMES, "J", "J_reduction_pct", "nmpc_failures"]
    for s in scenarios:
        cols += [f"{s}.{k}" for k in kpi.KPI_KEYS]
        cols += [f"{s}.red_pct.{k}" for k in kpi.KPI_KEYS]
    return cols


def csv_rows(res: TuneResult) -> list[list[str]]:
    """One row per grid point, numbers in full precision (`repr`)."""
    out = []
    for p in res.points:
        row = [str(p.index), *(repr(p.weights.get(w, math.nan)) for w in TUNABLE_NAMES),
               repr(p.cost), repr(_pct(res.passive_cost, p.cost)), str(p.failures)]
        for s in res.scenarios:
            red = kpi.reduction_pct(res.passive[s], p.kpis[s])
            row += [repr(p.kpis[s][k]) for k in kpi.KPI_KEYS]
            row += [repr(red[k]) for k in kpi.KPI_KEYS]
        out.append(row)
    return out


def _pct(ref: float, value: float) -> float:
    return 100.0 * (ref - value) / ref if ref and math.isfinite(ref) else math.nan


def write_csv(res: TuneResult, path: Path) -> None:
    """tune.csv: header, then one row per grid point in grid order."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(csv_header(res.scenarios))
        w.writerows(csv_rows(res))


def best_snippet(res: TuneResult) -> str:
    """best.yaml: the best weights as a `controller: nmpc:` config snippet."""
    b = res.best
    head = [f"# quadgw tune: best of {len(res.points)} grid points by eq 49, "
            f"J = {res.w1:g} RMS + {res.w2:g} VDV summed over: {', '.join(res.scenarios)}",
            f"# J = {b.cost:.6g} (passive {res.passive_cost:.6g}, "
            f"{_pct(res.passive_cost, b.cost):.1f} % lower); grid index {b.index}",
            "# Merge into the gateway configuration (controller.nmpc); valid on its own too."]
    return "\n".join(head) + "\n" + study.settings_yaml(b.weights)


def merge(base: Mapping[str, Any], snippet: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of a config snippet into a config mapping (the snippet wins)."""
    out = dict(base)
    for k, v in snippet.items():
        old = out.get(k)
        out[k] = merge(old, v) if isinstance(old, Mapping) and isinstance(v, Mapping) else v
    return out


def summary(res: TuneResult) -> str:
    """The printed result: the best point, J against passive and its KPI reductions."""
    b = res.best
    n_runs = len(res.points) * len(res.scenarios) + len(res.scenarios)
    lines = [f"tune: {len(res.points)} grid points x {len(res.scenarios)} scenario(s) "
             f"+ passive = {n_runs} runs in {res.wall_s:.1f} s "
             f"({res.wall_s / max(len(res.points), 1):.2f} s per point)",
             f"best (index {b.index}): " + ", ".join(f"{k}={v:g}" for k, v in b.weights.items()),
             f"J (eq 49, w1={res.w1:g}, w2={res.w2:g}) = {b.cost:.5g}; passive "
             f"{res.passive_cost:.5g} ({_pct(res.passive_cost, b.cost):.1f} % lower)"]
    for s in res.scenarios:
        red = kpi.reduction_pct(res.passive[s], b.kpis[s])
        lines.append(f"  {s}: " + ", ".join(f"{k} {red[k]:+.1f}%" for k in kpi.KPI_KEYS))
    if b.failures:
        lines.append(f"  NMPC solve failures in the best point's runs: {b.failures}")
    return "\n".join(lines)


# CLI -------------------------------------------------------------------------------------
def add_subparser(sub: Any) -> None:
    """Register the `tune` subcommand."""
    p = sub.add_parser(
        "tune",
        description="Evaluate every point of a grid of NMPC cost weights in closed loop on "
                    "the chosen scenarios (lockstep, virtual bus) and rank the points by "
                    "eq 49, J = w1 RMS(acc. error) + w2 VDV summed over the scenarios; or, "
                    "with --matrix, on the training cells of a robustness matrix, ranked by "
                    "the robust eq 49 (harmed cells first, then the mean of each cell's "
                    "reduction), the best point then reported on the held-out cells. "
                    "Writes OUT/tune.csv and OUT/best.yaml, prints the best point.",
        epilog="Example: quadgw tune --matrix --grid 'r_du=1e-4:1e-3:3;lash_rate_weight="
               "1e-4,3e-4' --jobs 2 --out out/tune-robust")
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help="scenario name or YAML file; repeat for several (default zebra-bump)")
    p.add_argument("--grid", required=True, metavar="SPEC",
                   help="weights to vary: 'q_acc=1,10;r_du=1e-4:1e-2:3;r_u=1e-6' "
                        "(LO:HI:N = N log-spaced values); names: " + ", ".join(TUNABLE_NAMES))
    p.add_argument("--matrix", nargs="?", const="", metavar="FILE|NAME",
                   help="tune on the cells of a robustness matrix instead of --scenario "
                        "(no FILE: the packaged one; a NAME: a shipped one, see quadgw "
                        "study robustness --help), ranked "
                        "by the robust eq 49: harmed cells first, then the mean reduction; "
                        "the best point is then run on the cells outside --set")
    p.add_argument("--set", choices=("training", "all"), default="training",
                   help="with --matrix: the cells the choice is made on (default: training)")
    p.add_argument("--w1", type=float, default=1.0, help="eq 49 weight of RMS (default 1)")
    p.add_argument("--w2", type=float, default=1.0, help="eq 49 weight of VDV (default 1)")
    p.add_argument("--seed", type=int, default=0, help="sensor seed of every run (default 0)")
    study.add_study_arguments(p, "out/tune")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.common import log as glog
    from gateway.config import load_config
    from sim.params import load_params

    glog.setup("warning")
    if args.scheduler:
        study.require_dask()  # before any work: a plain install has no Dask client
    grid = parse_grid(args.grid)
    cfg = load_config(args.config)
    if cfg.controller.kind != "nmpc":
        raise ConfigError(args.config or "config", "controller.kind", "'nmpc' to tune", "passive")
    if args.matrix is not None:
        if args.scenario:
            raise ConfigError("--scenario", "", "not with --matrix (the matrix names the cells)")
        return _run_matrix(args, cfg, grid)
    setup = TuneSetup(cfg, load_params(args.plant_params), args.seed)
    scenarios = args.scenario or ["zebra-bump"]
    total = math.prod(len(v) for v in grid.values())
    where = (f"Dask at {args.scheduler}" if args.scheduler
             else f"{args.jobs or os.cpu_count() or 1} local process(es)")
    _err(f"tune: {total} grid points x {len(scenarios)} scenario(s) on {where}")
    res = tune(setup, grid, scenarios, args.w1, args.w2, jobs=args.jobs,
               scheduler=args.scheduler,
               progress=lambda d, n, e: _err(study.progress_line("tune", d, n, e)))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(res, out / "tune.csv")
    (out / "best.yaml").write_text(best_snippet(res), encoding="utf-8")
    for w in res.warnings:
        _err(f"tune: warning: {w}")
    print(summary(res))
    print(f"table: {out / 'tune.csv'}\nbest weights: {out / 'best.yaml'}")
    return 0


def _err(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _run_matrix(args: argparse.Namespace, cfg: GatewayConfig,
                grid: Mapping[str, Sequence[float]]) -> int:
    """`quadgw tune --matrix`: the robust eq 49 on the matrix's cells (`tune_matrix`)."""
    from dataclasses import replace

    from gateway.tools import tune_matrix as tm
    from gateway.tools.robustness import RobustSetup, default_matrix, load_matrix
    from sim.params import load_params

    full = load_matrix(args.matrix) if args.matrix else default_matrix()
    matrix = full if args.set == "all" else replace(
        full, cells=tuple(c for c in full.cells if c.set == args.set))
    if not matrix.cells:
        raise ConfigError(args.matrix or "matrix", "cells", f"at least one {args.set} cell")
    setup = RobustSetup(cfg, load_params(args.plant_params), matrix, args.seed)
    pts = grid_points(grid)
    where = (f"Dask at {args.scheduler}" if args.scheduler
             else f"{args.jobs or os.cpu_count() or 1} local process(es)")
    _err(f"tune: {len(pts)} grid points x {len(matrix.cells)} {args.set} cells on {where}")
    study.prepare(cfg)
    res = tm.tune_matrix(setup, pts, args.w1, args.w2, jobs=args.jobs, scheduler=args.scheduler,
                         progress=lambda d, n, e: _err(study.progress_line("tune", d, n, e)))
    res = tm.run_held_out(setup, res, full, jobs=args.jobs, scheduler=args.scheduler,
                          progress=lambda d, n, e: _err(study.progress_line("held out", d, n, e)))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tm.write_csv(res, out / "tune.csv")
    (out / "best.yaml").write_text(tm.best_snippet(res), encoding="utf-8")
    for w in res.warnings:
        _err(f"tune: warning: {w}")
    print(tm.report(res))
    print(f"table: {out / 'tune.csv'}\nbest settings: {out / 'best.yaml'}")
    return 0
