"""`quadgw tune --matrix`: NMPC settings chosen on the robustness matrix's training cells by
a robust eq 49.

Eq 49 sums w1 RMS + w2 VDV over the scenarios. On a matrix whose cells differ in their
passive figures by a factor of ten the sum follows the roughest road, and a comfort
function that makes any cell worse is a defect, not a trade-off. So every grid point is
ranked by

1. the number of harmed cells (rms_acc_error or vdv more than `HARM_PCT` worse than
   passive, as `quadgw study robustness` counts them), fewer first;
2. then the mean over the cells of the eq 49 reduction of the cell, in percent,
   ``100 * (1 - (w1 RMS / RMS_passive + w2 VDV / VDV_passive) / (w1 + w2))``, larger
   first (ties: the lower grid index).

Only the cells of the chosen set (`training` by default) are run for the choice. The best
point is then run on the held-out cells and reported on its own; those runs never take
part in the choice. Writes `tune.csv` (one row per point: settings, harm count, the
robust score, the summary and every cell's reductions) and `best.yaml`.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from gateway.common.schema import ConfigError
from gateway.tools import runner as study
from gateway.tools.robustness import (
    JUDGED,
    Cell,
    CellResult,
    Matrix,
    RobustSetup,
    cell_inputs,
    run_matrix,
    summary,
)
from gateway.tools.runner import TUNABLE_NAMES, RunOutcome


@dataclass(frozen=True)
class MatrixUnit:
    """One closed-loop run: a grid point on a cell, or (point -1) the cell's passive run."""

    point: int
    cell: Cell
    weights: tuple[tuple[str, float], ...] = ()


Evaluator = Callable[[RobustSetup, MatrixUnit], RunOutcome]


def evaluate_unit(setup: RobustSetup, unit: MatrixUnit) -> RunOutcome:
    """The default evaluator: the cell's lockstep closed loop (NaN KPIs if it fails)."""
    plant, scen = cell_inputs(setup, unit.cell)
    cfg = study.passive(setup.cfg) if unit.point < 0 else study.with_weights(
        setup.cfg, dict(unit.weights))
    try:
        return study.closed_loop(cfg, scen, plant, setup.seed)
    except Exception as exc:  # one bad point must not end the grid
        return RunOutcome.failed(exc)


def cell_score(r: CellResult, w1: float, w2: float) -> float:
    """The eq 49 reduction of one cell in percent, each KPI relative to its passive run
    (NaN when a run failed or the passive figure is zero)."""
    p, n = r.passive.kpis, r.nmpc.kpis
    try:
        rel = (w1 * n["rms_acc_error"] / p["rms_acc_error"] + w2 * n["vdv"] / p["vdv"])
    except ZeroDivisionError:
        return math.nan
    return 100.0 * (1.0 - rel / (w1 + w2))


@dataclass(frozen=True)
class MatrixPoint:
    """One grid point evaluated on every chosen cell."""

    index: int
    weights: dict[str, float]
    results: tuple[CellResult, ...]
    w1: float = 1.0
    w2: float = 1.0

    @property
    def harm_cells(self) -> int:
        return sum(r.harmed for r in self.results)

    @property
    def score(self) -> float:
        """Mean eq 49 reduction over the cells, percent (NaN if any cell is NaN)."""
        return float(np.mean([cell_score(r, self.w1, self.w2) for r in self.results]))

    @property
    def rank_key(self) -> tuple[int, float, int]:
        s = self.score
        return (self.harm_cells, -s if math.isfinite(s) else math.inf, self.index)


@dataclass(frozen=True)
class MatrixTuneResult:
    """The evaluated grid on the chosen cells; `held_out` is the best point's other cells."""

    cells: tuple[Cell, ...]
    points: tuple[MatrixPoint, ...]
    w1: float
    w2: float
    wall_s: float = 0.0
    warnings: tuple[str, ...] = ()
    held_out: tuple[CellResult, ...] = ()

    @property
    def best(self) -> MatrixPoint:
        return min(self.points, key=lambda p: p.rank_key)


def tune_matrix(setup: RobustSetup, grid_pts: Sequence[Mapping[str, float]], w1: float = 1.0,
                w2: float = 1.0, *, evaluate: Evaluator = evaluate_unit,
                jobs: int | None = None, scheduler: Any = None,
                progress: study.Progress | None = None) -> MatrixTuneResult:
    """Every grid point on every cell of `setup.matrix`, ranked by the robust eq 49."""
    if w1 < 0 or w2 < 0 or w1 + w2 == 0:
        raise ConfigError("--w1/--w2", "", "weights >= 0, not both zero", (w1, w2))
    cells = tuple(setup.matrix.cells)
    if not cells:
        raise ConfigError("matrix", "cells", "at least one cell")
    for p in grid_pts:  # every point must make valid settings before any run starts
        study.with_weights(setup.cfg, dict(p))
    units = [MatrixUnit(-1, c) for c in cells] + [
        MatrixUnit(i, c, tuple(p.items())) for i, p in enumerate(grid_pts) for c in cells]
    if evaluate is evaluate_unit:
        for c in cells:
            cell_inputs(setup, c)  # a bad scenario fails here, before the pool starts
    t0 = time.perf_counter()
    outs = study.parallel_map(evaluate, setup, units, jobs=jobs, scheduler=scheduler,
                              progress=progress)
    passive = {c: outs[j] for j, c in enumerate(cells)}
    points = []
    for i, p in enumerate(grid_pts):
        base = len(cells) * (i + 1)
        res = tuple(CellResult(c, passive[c], outs[base + j]) for j, c in enumerate(cells))
        points.append(MatrixPoint(i, study.weights_of(study.with_weights(setup.cfg, dict(p))),
                                  res, w1, w2))
    warnings = tuple(f"{'passive' if u.point < 0 else f'point {u.point}'} on "
                     f"{u.cell.scenario} / {u.cell.plant}: {w}"
                     for u, o in zip(units, outs, strict=True) for w in o.warnings)
    return MatrixTuneResult(cells, tuple(points), w1, w2, time.perf_counter() - t0, warnings)


def best_config(setup: RobustSetup, res: MatrixTuneResult) -> Any:
    """`setup.cfg` with the best point's settings."""
    return study.with_weights(setup.cfg, res.best.weights)


def run_held_out(setup: RobustSetup, res: MatrixTuneResult, full: Matrix, *,
                 jobs: int | None = None, scheduler: Any = None,
                 progress: study.Progress | None = None) -> MatrixTuneResult:
    """The best point on `full`'s cells outside the chosen ones (reported, never ranked)."""
    chosen = set(res.cells)
    rest = tuple(c for c in full.cells if c not in chosen)
    if not rest:
        return res
    other = replace(setup, cfg=best_config(setup, res), matrix=replace(full, cells=rest))
    return replace(res, held_out=tuple(run_matrix(other, jobs=jobs, scheduler=scheduler,
                                                  progress=progress)))


# Output ----------------------------------------------------------------------------------
def _cell_label(c: Cell) -> str:
    return f"{c.scenario}@{c.plant}"


def csv_header(cells: Sequence[Cell]) -> list[str]:
    """Columns of tune.csv in matrix mode."""
    cols = ["index", *TUNABLE_NAMES, "harm_cells", "score_pct", "nmpc_failures"]
    for name in ("min_reduction_pct", "median_reduction_pct"):
        cols += [f"{name}.{k}" for k in JUDGED]
    for c in cells:
        cols += [f"{_cell_label(c)}.red_pct.{k}" for k in JUDGED]
    return cols


def write_csv(res: MatrixTuneResult, path: Path) -> None:
    """tune.csv: header, then one row per grid point in grid order."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(csv_header(res.cells))
        for p in res.points:
            s = summary(p.results)
            row = [str(p.index), *(repr(p.weights.get(k, math.nan)) for k in TUNABLE_NAMES),
                   str(p.harm_cells), repr(p.score),
                   str(sum(r.nmpc.failures for r in p.results))]
            for name in ("min_reduction_pct", "median_reduction_pct"):
                row += [repr(s[name][k]) for k in JUDGED]
            for r in p.results:
                row += [repr(r.reduction[k]) for k in JUDGED]
            w.writerow(row)


def best_snippet(res: MatrixTuneResult) -> str:
    """best.yaml: the best point's settings as a `controller: nmpc:` config snippet."""
    b = res.best
    head = [f"# quadgw tune --matrix: best of {len(res.points)} grid points on "
            f"{len(res.cells)} cells by the robust eq 49 (harmed cells first, then the mean "
            f"reduction of {res.w1:g} RMS + {res.w2:g} VDV, each relative to passive)",
            f"# harm_cells {b.harm_cells}, mean reduction {b.score:.2f} %; grid index {b.index}",
            "# Merge into the gateway configuration (controller.nmpc); valid on its own too."]
    return "\n".join(head) + "\n" + study.settings_yaml(b.weights)


def _summary_line(what: str, results: Sequence[CellResult]) -> str:
    s = summary(results)
    mn, md = s["min_reduction_pct"], s["median_reduction_pct"]
    return (f"{what} ({len(results)} cells): harm_cells {s['harm_cells']}, min "
            f"{mn['rms_acc_error']:+.1f} / {mn['vdv']:+.1f} %, median "
            f"{md['rms_acc_error']:+.1f} / {md['vdv']:+.1f} % (rms_acc_error / vdv)")


def report(res: MatrixTuneResult) -> str:
    """The printed result: the best point, its chosen cells and its held-out cells."""
    b = res.best
    n_runs = len(res.cells) * (len(res.points) + 1)
    lines = [f"tune: {len(res.points)} grid points x {len(res.cells)} cells + passive = "
             f"{n_runs} runs in {res.wall_s:.1f} s",
             f"best (index {b.index}): " + ", ".join(f"{k}={v:g}" for k, v in b.weights.items()),
             f"robust eq 49: harm_cells {b.harm_cells}, mean reduction {b.score:.2f} % "
             f"(w1={res.w1:g}, w2={res.w2:g})",
             "  " + _summary_line("chosen on", b.results)]
    if res.held_out:
        lines.append("  " + _summary_line("held out, not used for the choice", res.held_out))
    for r in b.results + res.held_out:
        if r.harmed:
            red = r.reduction
            lines.append(f"  harmed: {_cell_label(r.cell)} ({r.cell.set}): rms_acc_error "
                         f"{red['rms_acc_error']:+.1f} %, vdv {red['vdv']:+.1f} %")
    return "\n".join(lines)

