"""`quadgw analyze`: the command line of the trace analysis (`gateway.tools.analyze`).

Kept apart from the analysis itself so that the plot (which draws analysed traces) and the
analysis import in one direction only: this module uses both.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from gateway.common.codec import Codec
from gateway.tools import event, kpi
from gateway.tools.analyze import (
    AnalysisError,
    TraceResult,
    analyze_trace,
    bad_text,
    csv_paths,
    format_table,
    read_trace,
    to_json,
    write_csv,
)
from gateway.tools.plot import plot_comparison


def add_subparser(sub: Any) -> None:
    """Register the `analyze` subcommand."""
    p = sub.add_parser(
        "analyze",
        description="Decode TRACE (any format python-can reads: candump .log, .asc, .blf, "
                    ".mf4, .csv, .trc) with the DBC, resample every signal onto a 10 ms grid, "
                    "rebuild speed, acceleration and travelled distance from the front-left "
                    "wheel and compute the KPIs of eqs 45-48 against the eq-37 reference in "
                    "the window from --window-before m ahead of the road event (front axle) "
                    "to --window-after m past the rear axle leaving it. The event is given "
                    "with --event-m, taken from the road heights of --route, or found in "
                    "the front suspension travels of TRACE. With TRACE2 (the controlled "
                    "run; TRACE is then the passive one) both are evaluated in that one "
                    "window (a detected event is placed on TRACE2 by its GPS track) and the "
                    "percent reduction of every KPI is printed too; without an event no "
                    "reduction is computed (exit 2).")
    p.add_argument("trace", metavar="TRACE", help="trace file (passive run if TRACE2 given)")
    p.add_argument("trace2", metavar="TRACE2", nargs="?", help="controlled run to compare")
    p.add_argument("--plot", metavar="FILE.png", help="write the Fig. 27 style plot")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--csv", metavar="FILE",
                   help="write the resampled signals (two traces: FILE_passive, "
                        "FILE_controlled)")
    p.add_argument("--event-m", metavar="A:B", type=_event_arg,
                   help="road event span in metres of travelled distance (front axle) "
                        "instead of detecting it")
    p.add_argument("--route", metavar="CSV",
                   help="route map whose road event (heights off the flat) sets the window; "
                        "placed on each trace by its GPS fixes")
    p.add_argument("--window-before", type=float, default=kpi.DEFAULT_WINDOW_BEFORE_M,
                   metavar="M", help="window start ahead of the event (default 1 m)")
    p.add_argument("--window-after", type=float, default=kpi.DEFAULT_WINDOW_AFTER_M,
                   metavar="M", help="window end past the rear axle (default 3 m)")
    p.add_argument("--accel-cutoff", type=float, default=kpi.DEFAULT_ACCEL_CUTOFF_HZ,
                   metavar="HZ", help="low-pass of the wheel-speed acceleration (default 10)")
    p.set_defaults(func=_run)


def _analyze_all(args: argparse.Namespace, paths: list[str], err: Any) -> list[TraceResult]:
    """Every trace analysed in one event window: --event-m, the route map's event, or the
    event detected on the first trace placed on the others by their GPS tracks."""
    codec = Codec()
    traces = [read_trace(p, codec, err) for p in paths]

    def one(i: int, ev: kpi.RoadEvent | None) -> TraceResult:
        return analyze_trace(traces[i], ev, args.window_before, args.window_after,
                             args.accel_cutoff)

    if args.event_m is not None:
        return [one(i, args.event_m) for i in range(len(traces))]
    if args.route is not None:
        from gateway.common.route import RouteMap
        from gateway.config import load_config

        route = RouteMap.load(args.route)
        s0, s1 = event.route_event(route, load_config().controller.model.cg_to_front)
        out = []
        for i in range(len(traces)):
            probe = one(i, kpi.RoadEvent(0.0, 0.0))
            off = event.station_offset(probe, route, s0)
            out.append(one(i, kpi.RoadEvent(s0 - off, s1 - off)))
        return out
    first = one(0, None)
    if first.event is None and len(traces) > 1:
        raise AnalysisError(f"{first.trace.path}: no road event found, so no window to "
                            "compare the traces in; give it with --event-m START:END or "
                            "--route CSV")
    results = [first]
    for i in range(1, len(traces)):
        if first.event is None:  # pragma: no cover (raised above for two traces)
            break
        placed, warning = event.place(first, one(i, first.event), first.event)
        r = one(i, placed)
        if warning:
            r.warnings.append(warning)
        results.append(r)
    return results


def _event_arg(text: str) -> kpi.RoadEvent:
    try:
        return kpi.RoadEvent.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _run(args: argparse.Namespace) -> int:
    def err(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    paths = [args.trace] + ([args.trace2] if args.trace2 else [])
    labels = ["passive", "controlled"] if len(paths) == 2 else [Path(args.trace).name]
    try:
        results = _analyze_all(args, paths, err)
    except (AnalysisError, ValueError) as exc:
        err(f"quadgw analyze: {exc}")
        return 2
    for label, r in zip(labels, results, strict=True):
        if r.trace.bad:
            err(f"analyze: {label}: {r.trace.bad_total} bad frames ({bad_text(r.trace.bad)})")
        for w in r.warnings:
            err(f"analyze: {label}: warning: {w}")
    try:
        if args.csv:
            for r, out in zip(results, csv_paths(args.csv, len(results)), strict=True):
                write_csv(r, out)
                err(f"analyze: wrote {out}")
        if args.plot:
            plot_comparison(results, args.plot, labels=["passive", "NMPC"][:len(results)]
                            if len(results) == 2 else labels)
            err(f"analyze: wrote {args.plot}")
    except OSError as exc:
        err(f"quadgw analyze: cannot write {exc.filename or 'the output'}: "
            f"{exc.strerror or exc}")
        return 2
    except ValueError as exc:  # matplotlib: an image format it does not write
        err(f"quadgw analyze: cannot write {args.plot}: {exc}")
        return 2
    if args.json:
        print(json.dumps(to_json(results), indent=2, allow_nan=False))
    else:
        print(format_table(results, labels))
    return 0
