"""`quadgw bench solver|sim|latency|identify [--json]`: speed figures, and the identification.

- solver: the RTI step against a full ipopt solve of the same OCPs, on the states,
  previews and torque histories of a closed-loop zebra-bump run (nmpc.bench).
- sim: real-time factors of the plant alone and of the lockstep closed loop (passive and
  NMPC, in turn, the median of `--repeat` runs each), timed in the same run, and their
  ratio; per lockstep cycle the gateway's, the plant's and the NMPC's share of the wall
  time.
- survey: route maps surveyed from simulated passive laps against the true roads
  (gateway.tools.survey_bench).
- latency: the daemon in real time against the real-time plant in a process of its own:
  time from the last input frame a cycle used to its torque frame on the bus, beside a
  bare python-can echo, `--hog N` with the real-time settings on and off
  (`gateway.tools.bench_latency`).
- identify: the powertrain identification on plants of known delay and lag
  (`gateway.tools.bench_identify`).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from gateway.config import GatewayConfig, load_config


class _Recorder:
    """Wraps the NMPC controller and keeps every solver input of the run."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.node_times = inner, inner.node_times
        self.cases: list[tuple[Any, ...]] = []

    def step(self, est: Any, preview: Any, torque_request: float, prev: float) -> Any:
        x0 = self.inner.state_from(est, torque_request)
        self.cases.append((x0, preview.copy(), self.inner.pending(torque_request),
                           torque_request))
        return self.inner.step(est, preview, torque_request, prev)

    def commanded(self, total: float) -> None:
        self.inner.commanded(total)

    def reset(self) -> None:
        self.inner.reset()


def bench_solver(cfg: GatewayConfig, scenario: str = "zebra-bump",
                 max_cases: int = 400) -> dict[str, Any]:
    """RTI vs ipopt on the solver inputs of a closed-loop run (nmpc.bench.bench_solver)."""
    from gateway.assemble import make_controller
    from gateway.tools.lockstep import LOCKSTEP_BUDGET_MS, run_lockstep
    from nmpc.bench import bench_solver as core_bench
    from sim.params import load_params
    from sim.scenario import load_scenario

    sc = load_scenario(scenario)
    # the states come from the closed loop as lockstep runs it: no wall-clock budget there
    run_cfg = replace(cfg, controller=replace(cfg.controller, nmpc=replace(
        cfg.controller.nmpc, budget_ms=LOCKSTEP_BUDGET_MS)))
    ctrl = make_controller(run_cfg, 0.01)
    rec = _Recorder(ctrl)
    run_lockstep(cfg, sc, load_params(), controller=rec)
    cases = _around_event(rec.cases, max_cases)
    solver = getattr(ctrl, "solver", None)
    out = core_bench(cases, controller=solver)
    out["cases"] = len(cases)
    return out


def _around_event(cases: list[tuple[Any, ...]], n: int) -> list[tuple[Any, ...]]:
    """The `n` consecutive cases with the most road in the preview (the bump crossing)."""
    if len(cases) <= n:
        return cases
    energy = np.array([float(np.abs(c[1][:, 4:]).sum()) for c in cases])
    start = int(np.argmax(np.convolve(energy, np.ones(n), mode="valid")))
    return cases[start:start + n]


def bench_sim(cfg: GatewayConfig, scenario: str = "zebra-bump",
              repeat: int = 3) -> dict[str, Any]:
    """Real-time factors: plant alone, lockstep passive, lockstep NMPC (same run), with
    each lockstep run's ms per cycle in the gateway (receive checks and cycle), in the
    plant (its step and the bus: the rest of the wall time) and in the NMPC's solve.

    The lockstep runs are repeated `repeat` times, passive and NMPC in turn, and the run
    of median wall time of each kind is reported (with every run's real-time factor): on
    a shared host one run's figure moves by a tenth from one minute to the next."""
    from gateway.tools.lockstep import LockstepResult, run_lockstep
    from sim.bench import bench_plant
    from sim.params import load_params
    from sim.scenario import load_scenario

    if repeat < 1:
        raise ValueError(f"repeat must be at least 1, got {repeat}")
    plant = bench_plant(scenario)
    sc, params = load_scenario(scenario), load_params()
    out: dict[str, Any] = {"scenario": scenario, "plant": plant, "repeat": repeat}
    kinds = {kind: replace(cfg, controller=replace(cfg.controller, kind=kind))
             for kind in ("passive", "nmpc")}
    for c in kinds.values():
        run_lockstep(c, sc, params, duration=0.5)  # warm-up: build and load the solver
    runs: dict[str, list[LockstepResult]] = {kind: [] for kind in kinds}
    for _ in range(repeat):
        for kind, c in kinds.items():
            runs[kind].append(run_lockstep(c, sc, params))
    for kind, done in runs.items():
        run = sorted(done, key=lambda r: r.wall_s)[(len(done) - 1) // 2]
        n = max(len(run.records), 1)
        out[f"lockstep_{kind}"] = {
            "realtime_factor": run.realtime_factor, "sim_s": run.sim_s, "wall_s": run.wall_s,
            "realtime_factor_runs": [r.realtime_factor for r in done],
            # the gateway: its receive checks and its cycle; the rest of the wall time is
            # the plant's step and the lockstep bus; the NMPC's part of the gateway's
            "gateway_ms_per_cycle": 1e3 * run.gateway_wall_s / n,
            "plant_ms_per_cycle": 1e3 * (run.wall_s - run.gateway_wall_s) / n,
            "solve_ms_per_cycle": sum(r.solve_ms for r in run.records) / n}
    out["realtime_factor"] = out["lockstep_nmpc"]["realtime_factor"]
    out["target_realtime_factor"] = 20.0
    rtf_plant = plant.get("real_time_factor")
    if isinstance(rtf_plant, int | float) and rtf_plant > 0:
        out["ratio_lockstep_to_plant"] = out["realtime_factor"] / rtf_plant
    return out


def add_subparser(sub: Any) -> None:
    """Register the `bench` subcommand."""
    p = sub.add_parser(
        "bench",
        description="Measure on this host: `solver` (RTI step vs full ipopt on the states "
                    "of a closed-loop zebra-bump run), `sim` (real-time factor of the "
                    "lockstep run and of the plant alone), `latency` (last input frame "
                    "to torque frame, and loop lateness, in real time on the virtual bus, "
                    "beside a bare python-can echo; --hog N: beside N CPU-bound processes, "
                    "real-time settings on and off), `survey` (route maps surveyed from "
                    "passive laps against the true roads, and the NMPC's reduction kept "
                    "with a surveyed map), `identify` (delay and lag identified from "
                    "lockstep traces of plants with known figures).")
    p.add_argument("what", choices=("solver", "sim", "latency", "survey", "identify"))
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--config", metavar="FILE", help="gateway configuration")
    p.add_argument("--duration", type=float, default=10.0,
                   help="latency: seconds of real-time operation (default 10)")
    p.add_argument("--hog", type=int, default=0, metavar="N",
                   help="latency: run N CPU-bound processes and measure with the real-time "
                        "settings on and off")
    p.add_argument("--max-cases", type=int, default=400,
                   help="solver: closed-loop cases to time (default 400)")
    p.add_argument("--online", action="store_true",
                   help="identify: the online identification on a looped zebra-bump run "
                        "of a 120 ms plant, against the NMPC with the right delay")
    p.add_argument("--laps", type=int, default=4, help="identify --online: laps (default 4)")
    p.add_argument("--repeat", type=int, default=3, metavar="N",
                   help="sim: lockstep runs of each kind, passive and NMPC in turn; the "
                        "median is reported (default 3)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.common import log as glog

    glog.setup("warning")
    cfg = load_config(args.config)
    if args.what == "solver":
        out = bench_solver(cfg, max_cases=args.max_cases)
    elif args.what == "sim":
        if args.repeat < 1:
            print("quadgw bench: --repeat needs N >= 1", file=sys.stderr)
            return 2
        out = bench_sim(cfg, repeat=args.repeat)
    elif args.what == "survey":
        from gateway.tools.survey_bench import bench_survey

        out = bench_survey(cfg)
    elif args.what == "identify":
        from gateway.tools.bench_identify import bench_identify, bench_online

        out = bench_online(cfg, laps=args.laps) if args.online else bench_identify(cfg)
    else:
        if args.hog < 0 or args.duration <= 1.0:
            print("quadgw bench: --hog needs N >= 0 and --duration more than 1 s",
                  file=sys.stderr)
            return 2
        from gateway.tools.bench_latency import bench_latency

        out = bench_latency(cfg, duration=args.duration, hog=args.hog)
    if args.json:
        print(json.dumps(out, default=float))
    else:
        json.dump(out, sys.stdout, indent=2, default=float)
        print()
    return 0
