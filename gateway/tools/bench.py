"""`quadgw bench solver|sim|latency|identify [--json]`: speed figures, and the identification.

- solver: the RTI step against a full ipopt solve of the same OCPs, on the states,
  previews and torque histories of a closed-loop zebra-bump run (nmpc.bench).
- sim: real-time factors of the plant alone and of the lockstep closed loop (passive and
  NMPC), each timed in the same run, and their ratio.
- survey: route maps surveyed from simulated passive laps against the true roads
  (gateway.tools.survey_bench).
- latency: the daemon in real time on the virtual bus against the real-time plant in a
  thread: time from the last input frame a cycle used to its torque frame on the bus,
  and the loop's deadline lateness; beside it on the same bus, in the same run, a bare
  python-can echo (a listener answering each wheel-speed frame with one frame), the floor
  Python and the bus set (`ratio_p99`: gateway p99 over echo p99). A cycle with no
  wheel-speed frame sent in the period before it (the plant resets between laps) has no
  new input to answer: it is counted in `stale_cycles`, not in `latency`. `--hog N` runs N
  CPU-bound processes throughout and measures the daemon with its real-time settings on
  (`latency`) and off (`latency_no_rt`).
- identify: the powertrain identification on plants of known delay and lag
  (`gateway.tools.bench_identify`).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import threading
import time
from dataclasses import replace
from typing import Any

import can
import numpy as np

from gateway import realtime
from gateway.config import GatewayConfig, RealtimeConfig, load_config

INPUTS = ("WheelSpeeds", "SuspensionTravel", "VCU_TorqueRequest", "INV_Feedback")


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms, dtype=float)
    if a.size == 0:
        nan = float("nan")
        return {"median_ms": nan, "p50_ms": nan, "p99_ms": nan, "max_ms": nan}
    p50 = float(np.median(a))
    return {"median_ms": p50, "p50_ms": p50, "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max())}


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


def bench_sim(cfg: GatewayConfig, scenario: str = "zebra-bump") -> dict[str, Any]:
    """Real-time factors: plant alone, lockstep passive, lockstep NMPC (same run)."""
    from gateway.tools.lockstep import run_lockstep
    from sim.bench import bench_plant
    from sim.params import load_params
    from sim.scenario import load_scenario

    plant = bench_plant(scenario)
    sc, params = load_scenario(scenario), load_params()
    out: dict[str, Any] = {"scenario": scenario, "plant": plant}
    for kind in ("passive", "nmpc"):
        c = replace(cfg, controller=replace(cfg.controller, kind=kind))
        run_lockstep(c, sc, params, duration=0.5)  # warm-up: build and load the solver
        run = run_lockstep(c, sc, params)
        out[f"lockstep_{kind}"] = {
            "realtime_factor": run.realtime_factor, "sim_s": run.sim_s, "wall_s": run.wall_s,
            "gateway_ms_per_cycle": 1e3 * run.gateway_wall_s / max(len(run.records), 1)}
    out["realtime_factor"] = out["lockstep_nmpc"]["realtime_factor"]
    out["target_realtime_factor"] = 20.0
    rtf_plant = plant.get("real_time_factor")
    if isinstance(rtf_plant, int | float) and rtf_plant > 0:
        out["ratio_lockstep_to_plant"] = out["realtime_factor"] / rtf_plant
    return out


ECHO_ID = 0x7F0  # the echo's answer: an id outside the DBC (the gateway counts it as foreign)
# The real-time settings a `--hog` run measures as "on" when the config asks for none: the
# README's settings for the box (loop at FIFO 40, receive thread at 39, memory locked).
RT_ON = RealtimeConfig(policy="fifo", priority=40, lock_memory=True, switch_interval_ms=1.0)
PLANT_PRIORITY = 1  # the plant thread, in every run: FIFO 1, above the hogs, below the daemon


class _Echo(can.Listener):
    """The bare python-can echo: answers each wheel-speed frame with one frame and keeps
    the time from the frame's send stamp to its answer sent (ms)."""

    def __init__(self, bus: can.BusABC, frame_id: int, rt: RealtimeConfig) -> None:
        self.bus, self.frame_id, self.rt = bus, frame_id, rt
        self.reply = can.Message(arbitration_id=ECHO_ID, data=bytes(8), is_extended_id=False)
        self.ms: list[float] = []
        self.sent: list[float] = []  # send stamps of the wheel-speed frames (wall clock)
        self.tid = 0

    def on_message_received(self, msg: can.Message) -> None:
        if not self.tid:  # its receive thread at the gateway's receive thread's settings
            self.tid = threading.get_native_id()
            if self.rt.policy != "other":
                realtime.set_thread(self.rt.policy, self.rt.priority - 1)
        if msg.arbitration_id == self.frame_id:
            self.bus.send(self.reply)
            self.ms.append(1e3 * (time.time() - msg.timestamp))
            self.sent.append(msg.timestamp)


def _latency_run(cfg: GatewayConfig, duration: float, scenario: str) -> dict[str, Any]:
    """One daemon run against the real-time plant (thread), the echo beside it."""
    from gateway.assemble import build_core
    from gateway.common.clock import RateStats, ScaledClock
    from gateway.common.codec import Codec
    from gateway.daemon import CycleTiming, Daemon
    from gateway.plausibility import rx_checker
    from gateway.store import LatestValueStore
    from sim.params import load_params
    from sim.realtime import run_realtime
    from sim.scenario import load_scenario

    sc, params = load_scenario(scenario), load_params()
    channel = f"quadgw-bench-latency-{time.monotonic_ns()}"
    cfg = replace(cfg, bus=replace(cfg.bus, interface="virtual", channel=channel),
                  loop=replace(cfg.loop, time_scale=1.0))
    codec = Codec()
    store = LatestValueStore(rx_checker(cfg, codec))
    core = build_core(cfg, codec, store, sc.route)
    stop = threading.Event()
    plant_bus = can.Bus(interface="virtual", channel=channel)

    def run_plant() -> None:  # the other nodes: their own hardware in the car, so their
        realtime.set_thread("fifo", PLANT_PRIORITY)  # timing is not this box's load
        run_realtime(params, sc, plant_bus, stop=stop, loop=True)

    plant = threading.Thread(target=run_plant, daemon=True)
    echo_bus = can.Bus(interface="virtual", channel=channel)
    echo = _Echo(echo_bus, codec.table.by_name["WheelSpeeds"].frame_id, cfg.realtime)
    echo_notifier = can.Notifier(echo_bus, [echo], timeout=0.05)
    lateness: list[float] = []
    last: list[CycleTiming] = []
    granted: dict[str, Any] = {}

    cycles: list[tuple[float, float]] = []  # (deadline on the wall clock, latency ms)

    def observe(t: CycleTiming) -> None:
        rx = [s.rx_time for n in INPUTS if (s := store.get(n)) is not None]
        if len(rx) == len(INPUTS) and t.done > 1.0:
            cycles.append((time.time() - (t.done - t.deadline), 1e3 * (t.done - max(rx))))
            lateness.append(1e3 * max(t.woke - t.deadline, 0.0))
            if not granted:
                granted.update(_granted(channel, echo.tid))
        last[:] = [t]

    daemon = Daemon(cfg, core, can.Bus(interface="virtual", channel=channel), ScaledClock(1.0),
                    on_cycle=observe)
    plant.start()
    try:
        daemon.run(duration)
    finally:
        stop.set()
        echo_notifier.stop()
        plant.join(timeout=5)
        plant_bus.shutdown()
        echo_bus.shutdown()
    stats = last[0].stats if last else RateStats()
    latency = _answered(cycles, echo.sent, core.period)
    return {"latency": _stats(latency), "echo": _stats(echo.ms[len(echo.ms) // 10:]),
            "stale_cycles": len(cycles) - len(latency),
            "lateness": _stats(lateness), "realtime": granted,
            "cycles": stats.cycles, "overruns": stats.overruns, "skipped": stats.skipped,
            "solver_failures": core.counters.solver_failures,
            "active_cycles": core.counters.active_cycles}


class _NotEcho(logging.Filter):
    """Drops the gateway's bad-frame lines about the echo's (foreign) answers."""

    def filter(self, record: logging.LogRecord) -> bool:
        return f"id=0x{ECHO_ID:X}" not in record.getMessage()


def _answered(cycles: list[tuple[float, float]], sent: list[float],
              period: float) -> list[float]:
    """The latencies (ms) of the cycles `(deadline, latency)` that had a wheel-speed frame
    sent in the period before their deadline: a cycle without one (the plant resetting
    between laps) had no new input to answer, and is left out."""
    stamps = np.sort(np.asarray(sent, dtype=float))
    out = []
    for deadline, ms in cycles:
        i = int(np.searchsorted(stamps, deadline, side="right"))
        if i and stamps[i - 1] > deadline - period:
            out.append(ms)
    return out


def _granted(channel: str, echo_tid: int) -> dict[str, Any]:
    """What the kernel gives the loop thread (the calling one) and the receive thread."""
    out = realtime.current()
    for t in threading.enumerate():
        if channel in t.name and t.native_id not in (None, echo_tid):
            rx = realtime.current(t.native_id)
            out["listener_policy"], out["listener_priority"] = rx["policy"], rx["priority"]
    return out


# A CPU-bound process at normal scheduling, whatever the bench itself runs at.
_HOG = "import os\nos.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\nwhile True: pass"


class _Hogs:
    """`n` CPU-bound processes at normal priority while the context is open."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> _Hogs:
        for _ in range(self.n):
            self.procs.append(subprocess.Popen([sys.executable, "-c", _HOG],
                                               stdin=subprocess.DEVNULL))
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            p.kill()
            p.wait()


def bench_latency(cfg: GatewayConfig, duration: float = 10.0, scenario: str = "zebra-bump",
                  hog: int = 0) -> dict[str, Any]:
    """The daemon against the real-time plant (thread) on one virtual bus, time scale 1,
    with the bare echo beside it; with `hog`, that many CPU-bound processes run, and the
    daemon is measured with real-time settings on and then off, in the same run."""
    quiet = _NotEcho()
    codec_log = logging.getLogger("quadgw.codec")
    codec_log.addFilter(quiet)  # the echo's answers are foreign frames to the gateway
    try:
        if not hog:
            out = _latency_run(cfg, duration, scenario)
        else:
            on = cfg.realtime if cfg.realtime.policy != "other" else RT_ON
            with _Hogs(hog):
                out = _latency_run(replace(cfg, realtime=on), duration, scenario)
                off = _latency_run(replace(cfg, realtime=RealtimeConfig()), duration, scenario)
            out.update({"latency_no_rt": off["latency"], "echo_no_rt": off["echo"],
                        "lateness_no_rt": off["lateness"], "realtime_no_rt": off["realtime"],
                        "stale_cycles_no_rt": off["stale_cycles"],
                        "hog": hog})
    finally:
        codec_log.removeFilter(quiet)
    echo_p99 = out["echo"]["p99_ms"]
    out["ratio_p99"] = out["latency"]["p99_ms"] / echo_p99 if echo_p99 > 0 else float("nan")
    out.update({"duration_s": duration, "target_p99_latency_ms": 2.0, "target_ratio_p99": 3.0})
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
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.common import log as glog

    glog.setup("warning")
    cfg = load_config(args.config)
    if args.what == "solver":
        out = bench_solver(cfg, max_cases=args.max_cases)
    elif args.what == "sim":
        out = bench_sim(cfg)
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
        out = bench_latency(cfg, duration=args.duration, hog=args.hog)
    if args.json:
        print(json.dumps(out, default=float))
    else:
        json.dump(out, sys.stdout, indent=2, default=float)
        print()
    return 0
