"""`quadgw bound`: both bounds of a scenario, replayed beside passive and the NMPC.

Runs passive and the NMPC in lockstep (their traces written), then `compute_bounds`
(cached; `--no-cache` recomputes), with progress lines on stderr; prints the KPI table,
the reductions, the entry speeds and, per bound, its objective, its starts with their
objectives, its iterations and the time it took (`--json`: one object). With
`--timing-spread MS` also the timing bound (`gateway.tools.bound_timing`): one sequence for
pure delays within +-MS of the plant's, and the NMPC, the bound and it on each of those
delays (`timing` in the JSON; its trace `bound_timing.log`).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from gateway.tools import kpi
from gateway.tools.bound import BoundError, compute_bounds, lead_in_rms


def add_subparser(sub: Any) -> None:
    """Register the `bound` subcommand."""
    from gateway.tools.runs import add_run_arguments

    p = sub.add_parser(
        "bound",
        description="Compute the bounds of a scenario offline, non-causally, on the plant "
                    "itself: `bound` within the actuator's limits (correction and motor "
                    "torque limits, delay, lag), `bound_gateway` within the gateway's whole "
                    "safety layer (rate and window limits too); replay both in lockstep, "
                    "write their traces and print their KPIs beside passive and the NMPC. "
                    "--timing-spread adds the timing bound, the best single sequence when "
                    "the pure delay is known only to within +-MS.")
    add_run_arguments(p, "out/bound")
    p.add_argument("--no-cache", action="store_true",
                   help="recompute the bounds even if cached")
    p.add_argument("--count-lead-in", action="store_true",
                   help="count the acceleration error from the first corrected cycle, not "
                        "only in the KPI window: bounds that may not buy their reduction "
                        "with a worse ride before the window (the lead-in's rms is printed "
                        "either way)")
    p.add_argument("--timing-spread", type=int, metavar="MS", default=0,
                   help="also the timing bound: one sequence optimised for pure delays "
                        "from MS below to MS above the plant's (whole 10 ms cycles), and "
                        "the NMPC, the bound and it replayed on each of those delays "
                        "(with the lead-in counted; 2-5 minutes more per scenario, more on a "
                        "long KPI window)")
    p.set_defaults(func=_run_cmd)


def _run_cmd(args: Any) -> int:
    from gateway.common import log as glog
    from gateway.config import load_config
    from gateway.tools.runs import run_and_analyze
    from sim.params import load_params
    from sim.scenario import load_scenario

    glog.setup("warning")
    cfg = load_config(args.config)
    params = load_params(args.plant_params)
    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    passive = run_and_analyze("passive", replace(cfg, controller=replace(
        cfg.controller, kind="passive")), scenario, params, args.seed, out)
    nmpc = run_and_analyze("nmpc", cfg, scenario, params, args.seed, out)
    try:
        bounds = compute_bounds(cfg, scenario, params, args.seed, cache=not args.no_cache,
                                progress=say, out=out, passive=passive, nmpc=nmpc,
                                lead_in=args.count_lead_in)
    except BoundError as exc:
        print(f"bound: {scenario.name}: {exc}", file=sys.stderr)
        return 2
    k = {"passive": passive.result.kpis, "nmpc": nmpc.result.kpis,
         "bound": bounds.bound.kpis, "bound_gateway": bounds.bound_gateway.kpis}
    red = {c: kpi.reduction_pct(k["passive"], k[c]) for c in ("nmpc", "bound", "bound_gateway")}
    runs = {"passive": passive, "nmpc": nmpc, **bounds.runs}
    lead = {c: lead_in_rms(r.result, bounds.first_knot_s) for c, r in runs.items()}
    timing = None
    if args.timing_spread > 0:
        from gateway.tools.bound_timing import timing_bound

        timing = timing_bound(cfg, scenario, params, args.timing_spread, args.seed,
                              cache=not args.no_cache, progress=say, out=out).to_json()
    if args.json:
        rep = bounds.to_json()
        if timing is not None:
            rep["timing"] = timing
        rep.update({"scenario": scenario.name, "kpis": k, "reduction_pct": red,
                    "count_lead_in": args.count_lead_in, "lead_in_rms_acc_error": lead,
                    "traces": [str(r.trace_path) for r in (passive, nmpc)]
                    + [str(out / f"{c}.log") for c in ("bound", "bound_gateway")]
                    + ([str(out / "bound_timing.log")] if timing is not None else [])})
        print(json.dumps(_clean(rep)))
        return 0
    cols = ("passive", "nmpc", "bound", "bound_gateway")
    print(f"scenario {scenario.name}: KPIs in the event window, reductions against passive")
    print(f"{'KPI':<22}" + "".join(f"{c:>14}" for c in cols)
          + "".join(f"{c + ' %':>16}" for c in cols[1:]))
    for key in kpi.KPI_KEYS:
        print(f"{key:<22}" + "".join(f"{k[c][key]:>14.4f}" for c in cols)
              + "".join(f"{red[c][key]:>15.1f}%" for c in cols[1:]))
    print("entry speed [km/h]: " + ", ".join(
        f"{c} {v:.2f}" for c, v in bounds.entry_speed_kmh.items()))
    print(f"rms_acc_error before the window, from {bounds.first_knot_s:.2f} s"
          + (" (counted in the bounds)" if args.count_lead_in else "") + ": "
          + ", ".join(f"{c} {v:.4f}" for c, v in lead.items()))
    for label, b in (("bound", bounds.bound), ("bound_gateway", bounds.bound_gateway)):
        starts = ", ".join(f"{s['name']} {s['objective']:.3f}"
                           + (" pruned after the first stage" if s["pruned"] else "")
                           for s in b.starts)
        print(f"{label}: objective {b.objective:.3f} (NMPC {bounds.nmpc_objective:.3f}), "
              f"kept: {b.source}; {len(b.starts)} starts ({starts}), {b.iterations} "
              f"iterations, {b.seconds:.1f} s" + (" (cached)" if bounds.cached else ""))
    if timing is not None:
        _print_timing(timing)
    return 0


def _print_timing(t: dict[str, Any]) -> None:
    """The reductions of each candidate on each pure delay, least and mean."""
    print(f"timing bound (pure delay known to +-{t['spread_ms']} ms; lead-in counted): "
          "reduction against passive on each delay")
    head = "".join(f"{d:>8.0f}" for d in t["delays_ms"])
    print(f"{'delay [ms]':<28}{head}{'least':>8}{'mean':>8}")
    for c, r in t["reduction_pct"].items():
        for key, vals in r.items():
            print(f"{c + ' ' + key + ' %':<28}" + "".join(f"{v:>8.1f}" for v in vals)
                  + f"{t['min_reduction_pct'][c][key]:>8.1f}"
                  + f"{t['mean_reduction_pct'][c][key]:>8.1f}")


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float):
        return round(obj, 6) if math.isfinite(obj) else None
    return obj
