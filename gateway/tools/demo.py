"""`quadgw demo`: the closed-loop experiment in lockstep on the virtual bus.

Runs a scenario (zebra-bump by default, the paper's Section 6.3 test) with the same plant
and seed: passive (the gateway on the bus, correction zero), with the NMPC, and the two
bounds (`gateway.tools.bound`: the best correction sequence within the actuator's limits,
and within the gateway's whole safety layer, found offline and cached), each replayed.
Each run's frames are written as a candump .log trace and analysed by the same code as
`quadgw analyze`; the KPI table, the reductions, the NMPC's share of each bound's
reduction and the speeds at the KPI window's entry are printed, and the Fig. 27 plot is
written.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

from gateway.common.codec import Codec
from gateway.common.schema import ConfigError
from gateway.config import load_config
from gateway.tools import kpi
from gateway.tools.bound import entry_speed_kmh
from gateway.tools.runs import add_run_arguments, run_and_analyze


def share_of_bound(passive: dict[str, float], nmpc: dict[str, float],
                   bound: dict[str, float]) -> dict[str, float]:
    """The NMPC's reduction as a percent of the bound's, per KPI."""
    red_n, red_b = kpi.reduction_pct(passive, nmpc), kpi.reduction_pct(passive, bound)
    return {k: (100.0 * red_n[k] / red_b[k] if red_b[k] and math.isfinite(red_b[k])
                else math.nan) for k in red_n}


def add_subparser(sub: Any) -> None:
    """Register the `demo` subcommand."""
    p = sub.add_parser(
        "demo",
        description="Run a scenario in lockstep on the virtual bus (passive, NMPC, and the "
                    "replays of the two bounds), write the traces and the Fig. 27 plot to "
                    "the output folder, and print the KPI table (paper eqs 45-48) with the "
                    "percent reductions and the NMPC's share of each bound's reduction.")
    add_run_arguments(p, "out/demo")
    p.add_argument("--no-bound", action="store_true", help="skip the bounds (faster)")
    p.add_argument("--no-cache", action="store_true",
                   help="recompute the bounds even if cached")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.common import log as glog
    from gateway.tools.plot import plot_comparison
    from sim.params import load_params
    from sim.scenario import load_scenario

    glog.setup("warning")
    cfg = load_config(args.config)
    params = load_params(args.plant_params)
    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", "", f"a folder that can be created ({exc.strerror})",
                          str(out)) from exc
    if not os.access(out, os.W_OK | os.X_OK):
        raise ConfigError("--out", "", "a writable folder", str(out))
    codec = Codec()
    passive_cfg = replace(cfg, controller=replace(cfg.controller, kind="passive"))
    runs = [run_and_analyze("passive", passive_cfg, scenario, params, args.seed, out,
                            codec=codec),
            run_and_analyze("nmpc", cfg, scenario, params, args.seed, out, codec=codec)]
    entry = {r.label: entry_speed_kmh(r.result) for r in runs}
    if not args.no_bound:
        from gateway.tools.bound import BoundError, compute_bounds
        from gateway.tools.runs import progress

        try:
            bounds = compute_bounds(cfg, scenario, params, args.seed, cache=not args.no_cache,
                                    progress=progress, out=out, passive=runs[0], nmpc=runs[1])
        except BoundError as exc:
            progress(f"bound: none for {scenario.name}: {exc}")
        else:
            for label in ("bound", "bound_gateway"):
                runs.append(bounds.runs[label])
                entry[label] = entry_speed_kmh(bounds.runs[label].result)
    plot = out / "demo.png"
    plot_comparison([r.result for r in runs], plot, [r.label for r in runs],
                    title=f"scenario {scenario.name}")
    k = {r.label: r.result.kpis for r in runs}
    report: dict[str, Any] = {
        "scenario": scenario.name,
        "passive": k["passive"], "nmpc": k["nmpc"], "bound": k.get("bound"),
        "bound_gateway": k.get("bound_gateway"),
        "reduction_pct": {c: (kpi.reduction_pct(k["passive"], k[c]) if c in k else None)
                          for c in ("nmpc", "bound", "bound_gateway")},
        "of_bound_pct": (share_of_bound(k["passive"], k["nmpc"], k["bound"])
                         if "bound" in k else None),
        "of_bound_gateway_pct": (share_of_bound(k["passive"], k["nmpc"], k["bound_gateway"])
                                 if "bound_gateway" in k else None),
        "entry_speed_kmh": entry,
        "realtime_factor": runs[1].run.realtime_factor,
        "traces": [str(r.trace_path) for r in runs],
        "plot": str(plot),
    }
    if args.json:
        print(json.dumps(_clean(report), indent=None))
    else:
        print(_table(report))
    return 0


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, float):
        return round(obj, 6) if math.isfinite(obj) else None
    return obj


def _table(rep: dict[str, Any]) -> str:
    cols = [c for c in ("passive", "nmpc", "bound", "bound_gateway") if rep.get(c) is not None]
    bounds = [c for c in ("bound", "bound_gateway") if c in cols]
    short = {"bound": "bound", "bound_gateway": "gw bound"}
    names = {key: f"{key} [{kpi.KPI_UNITS[key]}]" for key in kpi.KPI_KEYS}
    w = max(len(n) for n in names.values()) + 1
    head = f"{'KPI':<{w}}" + "".join(f"{short.get(c, c):>11}" for c in cols) + f"{'NMPC red.':>11}"
    for c in bounds:
        head += f"{short[c] + ' red.':>15}{'NMPC of it':>11}"
    lines = [f"scenario {rep['scenario']}: KPIs in the event window (paper eqs 45-48)", head]
    for key in kpi.KPI_KEYS:
        row = f"{names[key]:<{w}}"
        row += "".join(f"{rep[c][key]:>11.4f}" for c in cols)
        row += f"{rep['reduction_pct']['nmpc'][key]:>10.1f}%"
        for c in bounds:
            share = rep["of_bound_pct" if c == "bound" else "of_bound_gateway_pct"][key]
            row += f"{rep['reduction_pct'][c][key]:>14.1f}%{share:>10.1f}%"
        lines.append(row)
    lines.append("speed at the KPI window's entry [km/h]: " + ", ".join(
        f"{c} {v:.2f}" for c, v in rep["entry_speed_kmh"].items()))
    lines.append(f"lockstep real-time factor (NMPC run): {rep['realtime_factor']:.1f}x")
    lines.append("traces: " + ", ".join(rep["traces"]))
    lines.append(f"plot: {rep['plot']}")
    return "\n".join(lines)
