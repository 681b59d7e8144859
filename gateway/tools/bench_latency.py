"""`quadgw bench latency`: input-to-frame latency of the daemon, beside a bare python-can echo.

The daemon runs in real time (time scale 1) in this process, as in the car; the plant, the
other nodes' own hardware in the car, runs in a process of its own at SCHED_FIFO 1 (above
any `--hog`, below the daemon) so that its work does not share the daemon's interpreter.
They meet on python-can's `udp_multicast` bus (loopback multicast, a group and port of this
run only): a kernel socket with a receive timestamp on each frame, as SocketCAN gives. Where
that bus cannot be opened the plant runs as a thread on a virtual bus instead (`plant`:
`thread` in the JSON), which shares the interpreter and so measures more than the daemon.

Latency: from the receive stamp of the last input frame a cycle used to its torque
frame sent (the cycle's first frame; a status frame follows every tenth cycle). On the
same bus, in the same run, the bare echo (a listener answering each wheel-speed frame
with one frame) measures the floor Python and the bus set from the same stamp
(`ratio_p99`: gateway p99 over echo p99). A cycle with no wheel-speed frame sent in the
period before it (the plant resets between laps) had no new input to answer: it is
counted in `stale_cycles`, not in `latency`. `cycle` is the part the gateway's own cycle
takes (from its wake to its torque frame sent); `input_wait` how long that last input
frame waited between its receive stamp and the gateway reading it (the kernel's delivery,
the wake of the reading thread, the frames read before it): `latency` is `input_wait`,
then the rest of the reading and the wake, then `cycle`. `--hog N` runs N CPU-bound
processes throughout and measures the daemon with its real-time settings on (`latency`)
and off (`latency_no_rt`); beside each of those runs, `host` (and `host_no_rt`) is the
host's own wake-up latency (`gateway.tools.host_probe`: a millisecond sleeper pinned to
each CPU): its `late_over_2ms` are stalls of a CPU that no setting of the daemon's can
prevent. Not in a run without `--hog`: there the probes' wakes cost the gateway's p99
about 0.4 ms (measured alternated), and the hogs' load is what makes a host stall.
"""

from __future__ import annotations

import logging
import os
import random
import select
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import can
import numpy as np

from gateway import realtime
from gateway.config import GatewayConfig, RealtimeConfig
from gateway.tools.host_probe import HostProbe

INPUTS = ("WheelSpeeds", "SuspensionTravel", "VCU_TorqueRequest", "INV_Feedback")
ECHO_ID = 0x7F0  # the echo's answer: an id outside the DBC (the gateway counts it as foreign)
# The real-time settings a `--hog` run measures as "on" when the config asks for none: the
# README's settings for the box (loop at FIFO 40, receive thread at 39, memory locked).
RT_ON = RealtimeConfig(policy="fifo", priority=40, lock_memory=True, switch_interval_ms=1.0)
PLANT_PRIORITY = 1  # the plant, in every run: FIFO 1, above the hogs, below the daemon
MULTICAST_GROUP = "239.74.163.2"
PLANT_START_S = 120.0  # the plant process's start-up (imports, compiled plant) at most


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms, dtype=float)
    if a.size == 0:
        nan = float("nan")
        return {"median_ms": nan, "p50_ms": nan, "p99_ms": nan, "max_ms": nan}
    p50 = float(np.median(a))
    return {"median_ms": p50, "p50_ms": p50, "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max())}


class _Echo(can.Listener):
    """The bare python-can echo: answers each wheel-speed frame with one frame and keeps
    the time from the frame's receive stamp to its answer sent (ms)."""

    def __init__(self, bus: can.BusABC, frame_id: int, rt: RealtimeConfig) -> None:
        self.bus, self.frame_id, self.rt = bus, frame_id, rt
        self.reply = can.Message(arbitration_id=ECHO_ID, data=bytes(8), is_extended_id=False)
        self.ms: list[float] = []
        self.sent: list[float] = []  # receive stamps of the wheel-speed frames (wall clock)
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


def _run_plant(scenario: str, bus: can.BusABC, stop: threading.Event,
               ready: Callable[[], None] = lambda: None) -> None:
    """The plant on `bus` at FIFO `PLANT_PRIORITY`, looping `scenario` until `stop`;
    `ready()` once its parameters and scenario are loaded."""
    from sim.params import load_params
    from sim.realtime import run_realtime
    from sim.scenario import load_scenario

    realtime.set_thread("fifo", PLANT_PRIORITY)
    try:
        params, sc = load_params(), load_scenario(scenario)
        ready()
        run_realtime(params, sc, bus, stop=stop, loop=True)
    finally:
        bus.shutdown()


def plant_main(port: int, scenario: str) -> None:
    """The plant process: on the run's multicast bus until SIGTERM; "ready" on stdout
    once the bus is open."""
    import signal

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    bus = can.Bus(interface="udp_multicast", channel=MULTICAST_GROUP, port=port)
    _run_plant(scenario, bus, stop, ready=lambda: print("ready", flush=True))


_PLANT = "from gateway.tools.bench_latency import plant_main; plant_main({port}, {scenario!r})"


class _Plant:
    """The plant beside the daemon: a process on a multicast bus, else a thread on a
    virtual one; `bus()` opens one more node on the same bus."""

    def __init__(self, scenario: str, gateway_ids: set[int]) -> None:
        self.scenario, self.gateway_ids = scenario, gateway_ids
        self.port = random.randint(40000, 49999)
        self.channel = f"quadgw-bench-latency-{time.monotonic_ns()}"
        self.kind = "process"
        self._stop: Any = None
        self._runner: Any = None

    def bus(self, gateway: bool = False) -> can.BusABC:
        """A node on the plant's bus; the gateway's does not read its own frames back (a
        multicast socket receives what it sent; SocketCAN does not by default)."""
        if self.kind == "thread":
            return can.Bus(interface="virtual", channel=self.channel)
        filters = None
        if gateway:
            filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False}
                       for i in sorted(self.gateway_ids)]
        return can.Bus(interface="udp_multicast", channel=MULTICAST_GROUP, port=self.port,
                       can_filters=filters)

    def __enter__(self) -> _Plant:
        try:
            self.bus().shutdown()
        except (OSError, ImportError, can.CanError):
            self.kind = "thread"
        if self.kind == "process":
            code = _PLANT.format(port=self.port, scenario=self.scenario)
            self._runner = subprocess.Popen([sys.executable, "-c", code], text=True,
                                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE)
            ready, _, _ = select.select([self._runner.stdout], [], [], PLANT_START_S)
            if not ready or self._runner.stdout.readline().strip() != "ready":
                self.__exit__()
                raise RuntimeError("the plant process did not start")
            return self
        self._stop = threading.Event()
        self._runner = threading.Thread(target=_run_plant, daemon=True,
                                        args=(self.scenario, self.bus(), self._stop))
        self._runner.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.kind == "thread":
            self._stop.set()
            self._runner.join(timeout=10)
            return
        self._runner.terminate()
        try:
            self._runner.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._runner.kill()
            self._runner.wait()
        self._runner.stdout.close()


def _latency_run(cfg: GatewayConfig, duration: float, scenario: str,
                 probe: bool = False) -> dict[str, Any]:
    """One daemon run against the real-time plant, the echo beside it; with `probe`, the
    host's own wake-up latency beside them (`host`)."""
    from gateway.assemble import build_core
    from gateway.common.clock import RateStats, ScaledClock
    from gateway.common.codec import Codec
    from gateway.daemon import CycleTiming, Daemon
    from gateway.plausibility import rx_checker
    from gateway.store import LatestValueStore
    from sim.scenario import load_scenario

    sc = load_scenario(scenario)
    cfg = replace(cfg, loop=replace(cfg.loop, time_scale=1.0))
    codec = Codec()
    store = LatestValueStore(rx_checker(cfg, codec))
    core = build_core(cfg, codec, store, sc.route)
    reads = {s.frame_id for s in codec.table.received_by("GW")}
    lateness: list[float] = []
    cycle_ms: list[float] = []
    last: list[CycleTiming] = []
    granted: dict[str, Any] = {}
    cycles: list[tuple[float, float, float]] = []  # (wall-clock deadline, latency, input wait ms)

    cpus = list(cfg.realtime.cpus) or sorted(os.sched_getaffinity(0))
    with _Plant(scenario, reads) as plant, HostProbe(cpus if probe else []) as host:
        echo_bus = plant.bus()
        echo = _Echo(echo_bus, codec.table.by_name["WheelSpeeds"].frame_id, cfg.realtime)
        echo_notifier = can.Notifier(echo_bus, [echo], timeout=0.05)
        gw_bus = plant.bus(gateway=True)

        def observe(t: CycleTiming) -> None:
            rx = [s for n in INPUTS if (s := store.get(n)) is not None]
            if len(rx) == len(INPUTS) and t.done > 1.0:
                used = max(rx, key=lambda s: s.rx_time)  # the last input frame it used
                cycles.append((time.time() - (t.done - t.deadline),
                               1e3 * (t.sent - used.rx_time),
                               1e3 * (used.read_time - used.rx_time)))
                lateness.append(1e3 * max(t.woke - t.deadline, 0.0))
                cycle_ms.append(1e3 * (t.sent - t.woke))
                if not granted:
                    granted.update(_granted(gw_bus, echo.tid))
            last[:] = [t]

        daemon = Daemon(cfg, core, gw_bus, ScaledClock(1.0), on_cycle=observe)
        try:
            daemon.run(duration)
        finally:
            echo_notifier.stop()
            echo_bus.shutdown()
    stats = last[0].stats if last else RateStats()
    fresh = _fresh(cycles, echo.sent, core.period)
    latency = [c[1] for c in fresh]
    return {"latency": _stats(latency), "echo": _stats(echo.ms[len(echo.ms) // 10:]),
            "input_wait": _stats([c[2] for c in fresh]),
            "stale_cycles": len(cycles) - len(latency), "plant": plant.kind,
            "receive": cfg.loop.receive, **({"host": host.summary()} if probe else {}),
            "cycle": _stats(cycle_ms), "lateness": _stats(lateness), "realtime": granted,
            "cycles": stats.cycles, "overruns": stats.overruns, "skipped": stats.skipped,
            "solver_failures": core.counters.solver_failures,
            "active_cycles": core.counters.active_cycles}


class _NotEcho(logging.Filter):
    """Drops the gateway's bad-frame lines about the echo's (foreign) answers."""

    def filter(self, record: logging.LogRecord) -> bool:
        return f"id=0x{ECHO_ID:X}" not in record.getMessage()


def _fresh(cycles: list[tuple[float, float, float]], sent: list[float],
           period: float) -> list[tuple[float, float, float]]:
    """The cycles `(deadline, latency ms, input wait ms)` that had a wheel-speed frame
    sent in the period before their deadline: a cycle without one (the plant resetting
    between laps) had no new input to answer, and is left out."""
    stamps = np.sort(np.asarray(sent, dtype=float))
    out = []
    for c in cycles:
        i = int(np.searchsorted(stamps, c[0], side="right"))
        if i and stamps[i - 1] > c[0] - period:
            out.append(c)
    return out


def _granted(gw_bus: can.BusABC, echo_tid: int) -> dict[str, Any]:
    """What the kernel gives the loop thread (the calling one) and the receive thread (the
    notifier's thread on the gateway's bus, not the echo's; the loop itself when it reads
    the bus, `loop.receive: inline`)."""
    out = realtime.current()
    out["listener_policy"], out["listener_priority"] = out["policy"], out["priority"]
    for t in threading.enumerate():
        if t.native_id not in (None, echo_tid) and f'bus "{gw_bus.channel_info}"' in t.name:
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
    """The daemon against the real-time plant, time scale 1, with the bare echo beside it;
    with `hog`, that many CPU-bound processes run, and the daemon is measured with
    real-time settings on and then off, in the same run."""
    quiet = _NotEcho()
    codec_log = logging.getLogger("quadgw.codec")
    codec_log.addFilter(quiet)  # the echo's answers are foreign frames to the gateway
    try:
        if not hog:
            out = _latency_run(cfg, duration, scenario)
        else:
            on = cfg.realtime if cfg.realtime.policy != "other" else RT_ON
            with _Hogs(hog):
                out = _latency_run(replace(cfg, realtime=on), duration, scenario, probe=True)
                off = _latency_run(replace(cfg, realtime=RealtimeConfig()), duration, scenario,
                                   probe=True)
            out.update({"latency_no_rt": off["latency"], "echo_no_rt": off["echo"],
                        "cycle_no_rt": off["cycle"], "input_wait_no_rt": off["input_wait"],
                        "lateness_no_rt": off["lateness"], "realtime_no_rt": off["realtime"],
                        "stale_cycles_no_rt": off["stale_cycles"],
                        "host_no_rt": off["host"],
                        "hog": hog})
    finally:
        codec_log.removeFilter(quiet)
    echo_p99 = out["echo"]["p99_ms"]
    out["ratio_p99"] = out["latency"]["p99_ms"] / echo_p99 if echo_p99 > 0 else float("nan")
    out.update({"duration_s": duration, "target_p99_latency_ms": 2.0, "target_ratio_p99": 3.0})
    return out
