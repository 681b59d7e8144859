"""The command line and the outputs of `quadgw study robustness` (`gateway.tools.robustness`):
robustness.csv, the heatmap PNG, the JSON object and the table."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gateway.common.schema import ConfigError
from gateway.tools import kpi
from gateway.tools import runner as study
from gateway.tools.robustness import (
    HARM_PCT,
    JUDGED,
    SETS,
    CellResult,
    RobustSetup,
    default_matrix,
    list_matrices,
    load_matrix,
    run_matrix,
    summary,
)


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _kpis(d: dict[str, float] | None) -> dict[str, float | None] | None:
    return None if d is None else {k: _num(float(v)) for k, v in d.items()}


def to_json(results: Sequence[CellResult]) -> dict[str, Any]:
    """`cells`, `summary`, `harm_cells`, and the summary of each set on its own."""
    cells = []
    for r in results:
        entry: dict[str, Any] = {
            "scenario": r.cell.scenario, "plant": r.cell.plant, "set": r.cell.set,
            "passive": _kpis(r.passive.kpis), "nmpc": _kpis(r.nmpc.kpis),
            "reduction_pct": _kpis(r.reduction), "harmed": r.harmed,
            "entry_speed_kmh": {"passive": _num(r.passive.speed_event_kmh),
                                "nmpc": _num(r.nmpc.speed_event_kmh)},
            "nmpc_failures": r.nmpc.failures,
            "warnings": list(r.passive.warnings + r.nmpc.warnings)}
        if r.bound is not None:
            entry["bound"] = _kpis(r.bound)
            entry["reduction_pct_bound"] = _kpis(kpi.reduction_pct(r.passive.kpis, r.bound))
        cells.append(entry)
    whole = summary(results)
    out: dict[str, Any] = {"cells": cells, "summary": _clean(whole),
                           "harm_cells": whole["harm_cells"]}
    for name in SETS:
        out[name.replace("-", "_")] = _clean(summary([r for r in results if r.cell.set == name]))
    return out


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, float):
        return _num(obj)
    return obj


def write_csv(results: Sequence[CellResult], path: Path) -> None:
    """robustness.csv: one row per cell, the reductions first, then the KPIs behind them."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["scenario", "plant", "set", "harmed"]
                   + [f"red_pct.{k}" for k in kpi.KPI_KEYS]
                   + [f"passive.{k}" for k in kpi.KPI_KEYS] + [f"nmpc.{k}" for k in kpi.KPI_KEYS]
                   + ["passive_entry_kmh", "nmpc_entry_kmh", "nmpc_failures"])
        for r in results:
            red = r.reduction
            w.writerow([r.cell.scenario, r.cell.plant, r.cell.set, int(r.harmed)]
                       + [repr(red[k]) for k in kpi.KPI_KEYS]
                       + [repr(r.passive.kpis[k]) for k in kpi.KPI_KEYS]
                       + [repr(r.nmpc.kpis[k]) for k in kpi.KPI_KEYS]
                       + [repr(r.passive.speed_event_kmh), repr(r.nmpc.speed_event_kmh),
                          str(r.nmpc.failures)])


def heatmap(results: Sequence[CellResult], path: Path) -> None:
    """Scenarios x plants, colour the rms_acc_error reduction; harmed cells crossed, the
    training cells outlined."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    scen = list(dict.fromkeys(r.cell.scenario for r in results))
    plants = list(dict.fromkeys(r.cell.plant for r in results))
    grid = np.full((len(scen), len(plants)), np.nan)
    for r in results:
        grid[scen.index(r.cell.scenario), plants.index(r.cell.plant)] = r.reduction[JUDGED[0]]
    fig = Figure(figsize=(1.3 * len(plants) + 3.5, 0.32 * len(scen) + 1.6),
                 layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    lim = max(10.0, float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 10.0)
    im = ax.imshow(grid, cmap="RdYlGn", vmin=-lim, vmax=lim, aspect="auto")
    for r in results:
        i, j = scen.index(r.cell.scenario), plants.index(r.cell.plant)
        val = r.reduction[JUDGED[0]]
        ax.text(j, i, "X" if r.harmed else (f"{val:.0f}" if math.isfinite(val) else "?"),
                ha="center", va="center", fontsize=7,
                color="black", fontweight="bold" if r.harmed else "normal")
        if r.cell.set == "training":
            ax.add_patch(_outline(fig, j, i))
    ax.set_xticks(range(len(plants)), plants, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(scen)), scen, fontsize=7)
    ax.set_title("NMPC reduction of rms_acc_error against passive, % "
                 f"(X: harmed, > {HARM_PCT:g} % worse; outlined: training)", fontsize=9)
    fig.colorbar(im, ax=ax, label="reduction %")
    fig.savefig(path, dpi=110)


def _outline(fig: Any, x: int, y: int) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((x - 0.5, y - 0.5), 1, 1, fill=False, lw=1.2, ec="black")


def table(results: Sequence[CellResult]) -> str:
    """One line per cell, then the summary of each set."""
    lines = [f"{'scenario':24} {'plant':12} {'set':9} {'rms acc %':>9} {'vdv %':>7} "
             f"{'entry km/h':>10}"]
    for r in results:
        red = r.reduction
        lines.append(f"{r.cell.scenario:24} {r.cell.plant:12} {r.cell.set:9} "
                     f"{red['rms_acc_error']:9.1f} {red['vdv']:7.1f} "
                     f"{r.passive.speed_event_kmh:10.1f}{'  HARMED' if r.harmed else ''}")
    for name, subset in (("all", results), *((s, [r for r in results if r.cell.set == s])
                                             for s in SETS)):
        s = summary(subset)
        lines.append(f"{name}: {s['cells']} cells, harmed {s['harm_cells']}, min "
                     + ", ".join(f"{k} {s['min_reduction_pct'][k]:.1f} %" for k in JUDGED)
                     + "; median "
                     + ", ".join(f"{k} {s['median_reduction_pct'][k]:.1f} %" for k in JUDGED))
    return "\n".join(lines)


def add_parser(sub: Any) -> None:
    """Register `quadgw study robustness`."""
    p = sub.add_parser(
        "robustness", help="passive and NMPC over scenarios x plant variants (harmed cells)",
        description="Run passive and the NMPC in lockstep on every cell of a matrix of "
                    "scenarios (bumps of 2, 3 and 4 cm x 25 and 40 cm at 15, 30 and 40 km/h "
                    "with the comfort function on after the torque release, the step, the "
                    "asymmetric step, ISO 8608 class C, the tip-in) x plant variants the "
                    "controller does not know (pure delay 80/120 ms, lag 128/192 ms, mass "
                    "443/665 kg). Writes OUT/robustness.csv and OUT/robustness.png (the "
                    "heatmap) and prints the table, or one JSON object with --json. A cell "
                    f"is harmed when rms_acc_error or vdv is more than {HARM_PCT:g} % worse "
                    "than passive. Training and held-out cells are summarised apart.",
        epilog="Example: quadgw study robustness --jobs 2 --out out/robustness --json")
    p.add_argument("--matrix", metavar="FILE|NAME",
                   help="matrix YAML, or a shipped one by name: "
                        + ", ".join(list_matrices()) + " (default: the packaged one)")
    p.add_argument("--set", choices=("all", *SETS), default="all",
                   help="run only the training or the held-out cells (default: all)")
    p.add_argument("--bound", action="store_true",
                   help="add each cell's physical bound (an optimisation per cell, cached: "
                        "minutes per cell the first time)")
    p.add_argument("--count-lead-in", action="store_true",
                   help="with --bound: the bound counts the acceleration error from its "
                        "first corrected cycle, not only in the KPI window (no reduction "
                        "bought with a worse ride before the window)")
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed (default: 0)")
    study.add_study_arguments(p, "out/robustness")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_cli)


def run_cli(args: argparse.Namespace) -> int:
    """Handler of `quadgw study robustness`."""
    from dataclasses import replace

    from gateway.config import load_config
    from sim.params import load_params

    if args.scheduler:
        study.require_dask()  # before any work: a plain install has no Dask client
    matrix = load_matrix(args.matrix) if args.matrix else default_matrix()
    if args.set != "all":
        matrix = replace(matrix, cells=tuple(c for c in matrix.cells if c.set == args.set))
    if not matrix.cells:
        raise ConfigError(args.matrix or "matrix", "cells", "at least one cell")
    cfg = load_config(args.config)
    if cfg.controller.kind != "nmpc":
        raise ConfigError(args.config or "config", "controller.kind", "nmpc")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", "", f"a folder that can be created ({exc})") from None
    setup = RobustSetup(cfg, load_params(args.plant_params), matrix, args.seed, args.bound,
                        bound_lead_in=args.count_lead_in)

    def tick(done: int, total: int, elapsed: float) -> None:
        print(study.progress_line("robustness", done, total, elapsed), file=sys.stderr,
              flush=True)

    results = run_matrix(setup, jobs=args.jobs, scheduler=args.scheduler, progress=tick)
    write_csv(results, out / "robustness.csv")
    heatmap(results, out / "robustness.png")
    print(f"robustness: wrote {out / 'robustness.csv'} and {out / 'robustness.png'}",
          file=sys.stderr)
    if args.json:
        print(json.dumps(to_json(results), indent=2, allow_nan=False))
    else:
        print(table(results))
    return 0
