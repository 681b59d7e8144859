"""`quadgw run`: the gateway daemon on a real bus (socketcan can0 / vcan0, or virtual).

The control loop runs on monotonic deadlines (scaled by `loop.time_scale`), calls
`GatewayCore.cycle` and sends its frames right after the solve. Between cycles it reads
the bus itself into the latest-value store (`loop.receive: inline`,
`gateway.rxqueue.InlineReceiver`: a frame and the cycle it starts in one thread), or
python-can's Notifier thread does (`thread`). With `loop.phase_align` the deadlines are
placed `phase_margin_ms` after the wheel-speed frames' arrival and follow that phase
slowly (at most 1 % of a period per cycle), so the inputs are fresh when the cycle starts
and the sensor node's clock may drift against ours without a cycle slip; a step of the
phase (the sensor node restarted) is taken at once after three cycles
(`gateway.common.clock.PhaseFollower`; `phase_relocks` in the stop line). A cycle starts
on its wheel-speed frame's arrival itself, within `loop.wake_window_ms` of the deadline
(`gateway.common.clock.FrameWake`), so a frame that comes a little late is still
answered in its own cycle and one on time is answered at once. Send errors
(ENOBUFS, ENETDOWN) are counted and reported as the TX fault; the loop keeps going. On
SocketCAN the kernel receive queue is enlarged to `bus.rx_buffer_bytes`, and frames the
kernel still drops from it (reception fell behind) are counted every cycle and logged;
a frame is stored as received when its kernel timestamp says, so one read late behind a
backlog is as stale as it is (the phase alignment follows the time it was read).
SIGTERM / SIGINT: a final zero
correction frame, traces flushed, bus closed, exit 0. Under systemd it notifies READY and
pings the watchdog every half interval. The `realtime` settings (gateway/realtime.py:
scheduling policy and priority, CPU pinning, memory locking) are applied before the loop:
a receive thread one priority below the loop thread; what the kernel refuses is logged
in one warning line and the daemon runs on with what it was granted.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import can

from gateway import realtime
from gateway.common import log as glog
from gateway.common.clock import (
    FrameWake,
    GcWatch,
    PhaseFollower,
    RateKeeper,
    RateStats,
    ScaledClock,
    freeze_heap,
)
from gateway.common.codec import Codec, FrameError
from gateway.common.route import RouteMap
from gateway.common.schema import ConfigError
from gateway.config import GatewayConfig
from gateway.core import GatewayCore
from gateway.rxqueue import DropWatch, InlineReceiver, enlarge, queue_wait, raw_socket
from gateway.safety import FaultBit
from gateway.sdnotify import Notifier
from gateway.store import LatestValueStore, RxListener

_LOG = logging.getLogger("quadgw.daemon")
WAKE_ON = "WheelSpeeds"  # the input frame a cycle starts on (the phase alignment follows it)


def open_bus(cfg: GatewayConfig) -> can.BusABC:
    """The configured python-can bus."""
    if cfg.bus.interface == "virtual":
        return can.Bus(interface="virtual", channel=cfg.bus.channel)
    return can.Bus(interface="socketcan", channel=cfg.bus.channel)


def time_scaled(cfg: GatewayConfig) -> GatewayConfig:
    """`cfg` with the NMPC's wall-clock solve budget stretched by `loop.time_scale`.

    Periods, timeouts and rate limits run on the scaled clock, so they stretch by
    themselves; the solver compares its wall-clock solve time with `budget_ms`, so that
    budget has to be stretched by the same factor. Without it a time-scaled run (a slow
    test machine, the vcan0 VM) fails every solve on a budget meant for real time.
    """
    scale = cfg.loop.time_scale
    nmpc = cfg.controller.nmpc
    if scale == 1.0:
        return cfg
    return replace(cfg, controller=replace(
        cfg.controller, nmpc=replace(nmpc, budget_ms=nmpc.budget_ms * scale)))


@dataclass(frozen=True)
class CycleTiming:
    """What an observer of the loop (a benchmark) is told after each cycle (scaled s):
    `sent` when its torque-correction frame (the cycle's first) was sent, `done` when all
    of its frames were."""

    deadline: float
    woke: float
    sent: float
    done: float
    stats: RateStats


class Daemon:
    """The real-time gateway: bus, listener, loop, safety, notifications, trace."""

    def __init__(self, cfg: GatewayConfig, core: GatewayCore, bus: can.BusABC,
                 clock: ScaledClock, recorder: Any = None,
                 on_cycle: Callable[[CycleTiming], None] | None = None) -> None:
        self.cfg, self.core, self.bus, self.clock = cfg, core, bus, clock
        self.recorder = recorder
        self.on_cycle = on_cycle
        self.stop_event = threading.Event()
        self.tx_errors = 0
        self._tx_failed = False
        sock = raw_socket(bus)
        self.rx_buffer = (enlarge(sock, cfg.bus.rx_buffer_bytes)
                          if sock is not None and cfg.bus.rx_buffer_bytes else None)
        self.drops = DropWatch(sock)
        self._rlog = glog.RateLimitedLog(_LOG, cfg.logging.rate_limit_s)

    def request_stop(self, *_: object) -> None:
        """Signal handler: finish the current cycle and shut down."""
        self.stop_event.set()

    def send(self, msg: can.Message) -> bool:
        """Send one frame; count and report failures instead of raising."""
        try:
            self.bus.send(msg, timeout=0.002)
        except (can.CanError, OSError) as exc:
            self.tx_errors += 1
            self._tx_failed = True
            self._rlog.warning("tx", "send failed", error=exc, count=self.tx_errors)
            return False
        if self.recorder is not None:
            self.recorder.record(_stamped(msg))
        return True

    def _watch_drops(self) -> None:
        """Log frames the kernel dropped from the full receive queue (rate limited)."""
        if self.drops.poll():
            self._rlog.warning("rx_dropped", "receive queue overflow: frames dropped by the "
                               "kernel before the gateway read them",
                               total=self.drops.total)

    def _frame_wake(self) -> FrameWake | None:
        """The wake on the wheel-speed frame (`loop.wake_window_ms`), with phase_align."""
        loop = self.cfg.loop
        if not loop.phase_align or loop.wake_window_ms <= 0.0:
            return None
        return FrameWake(loop.wake_window_ms / 1000.0)

    def run(self, duration: float | None = None) -> int:
        """Run until stopped (or `duration` scaled seconds); return the exit code."""
        store = self.core.store
        scale = self.clock.scale
        wake = self._frame_wake()
        listener = RxListener(store, self.clock.now,
                              tap=self.recorder.record if self.recorder is not None else None,
                              waited=lambda msg: queue_wait(msg, scale),
                              good=None if wake is None else
                              lambda dec, now: wake.stored(now) if dec.name == WAKE_ON else None)
        rt = realtime.apply(self.cfg.realtime)  # a receive thread inherits these ...
        notifier, idle = None, None
        if self.cfg.loop.receive == "inline":  # ... or the loop reads the bus itself
            idle = InlineReceiver(self.bus, listener, self.clock.remaining).idle
        else:
            notifier = can.Notifier(self.bus, [listener], timeout=0.05)
        rt.raise_to_loop(self.cfg.realtime, receive_thread=notifier is not None)
        if rt.refused:
            _LOG.warning(glog.kv("realtime settings not granted", refused=rt.refusal()))
        notify = Notifier()
        rate = RateKeeper(self.clock, self.core.period, self.cfg.loop.max_lag_periods)
        loop = self.cfg.loop
        phase = (PhaseFollower(self.core.period, loop.phase_margin_ms / 1000.0,
                               max(loop.wake_window_ms / 1000.0, 0.1 * self.core.period))
                 if loop.phase_align else None)
        watchdog_every = notify.watchdog_s / 2 if notify.watchdog_s else None
        frozen = freeze_heap()
        gc_watch = GcWatch()
        last_ping = time.monotonic()
        notify.ready()
        _LOG.info(glog.kv("started", interface=self.cfg.bus.interface,
                          channel=self.cfg.bus.channel, time_scale=self.clock.scale,
                          controller=self.cfg.controller.kind, receive=self.cfg.loop.receive,
                          frozen_objects=frozen,
                          rx_buffer_bytes=self.rx_buffer,
                          rx_drop_count=self.drops.available, **rt.fields()))
        try:
            with gc_watch:
                while not self.stop_event.is_set():
                    deadline = rate.wait(wake, idle)
                    woke = self.clock.now()
                    extra = FaultBit.OVERRUN if rate.lagging else FaultBit.NONE
                    if self._tx_failed:
                        extra |= FaultBit.TX
                        self._tx_failed = False
                    frames = self.core.cycle(self.clock.now(), extra)
                    self.send(frames[0])  # the torque correction, then the others
                    sent = self.clock.now()
                    for msg in frames[1:]:
                        self.send(msg)
                    self.core.prepare()  # the next cycle's preparation, off the latency path
                    self._watch_drops()
                    if phase is not None and (sample := store.get(WAKE_ON)) is not None:
                        phase.follow(rate, sample.read_time)
                    if self.on_cycle is not None:
                        self.on_cycle(CycleTiming(deadline, woke, sent, self.clock.now(),
                                                  rate.stats))
                    if watchdog_every and time.monotonic() - last_ping >= watchdog_every:
                        notify.watchdog()
                        last_ping = time.monotonic()
                    if duration is not None and self.clock.now() >= duration:
                        break
        finally:
            notify.stopping()
            self.send(self.core.zero_frame(self.clock.now()))
            if notifier is not None:
                notifier.stop()
            self._watch_drops()
            if self.recorder is not None:
                self.recorder.stop()
            self.bus.shutdown()
            notify.close()
            rt.restore()
            s, c = rate.stats, self.core.counters
            _LOG.info(glog.kv("stopped", cycles=s.cycles, overruns=s.overruns,
                              skipped=s.skipped, max_lateness_ms=s.max_lateness * 1e3,
                              active_cycles=c.active_cycles, fault_cycles=c.fault_cycles,
                              solver_failures=c.solver_failures, held_cycles=c.held_cycles,
                              tx_errors=self.tx_errors,
                              bad_frames=store.checker.stats.bad_total,
                              implausible=store.checker.stats.bad[FrameError.IMPLAUSIBLE],
                              unconfirmed=store.checker.stats.unconfirmed,
                              rx_dropped=self.drops.total,
                              listener_errors=listener.errors,
                              phase_relocks=phase.relocks if phase is not None else 0,
                              gc_pauses=gc_watch.pauses,
                              gc_max_ms=gc_watch.max_s * 1e3))
        return 0


def _stamped(msg: can.Message) -> can.Message:
    """A copy of a sent frame stamped with wall-clock time, as candump would record it,
    and marked as transmitted (`T` in a candump .log trace, received frames are `R`)."""
    return can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                       is_extended_id=msg.is_extended_id, dlc=msg.dlc,
                       timestamp=time.time(), channel=msg.channel, is_rx=False)


def add_subparser(sub: Any) -> None:
    """Register the `run` subcommand."""
    p = sub.add_parser(
        "run",
        description="Run the comfort gateway: receive wheel-speed, suspension, GPS, torque "
                    "request and inverter frames, estimate, localise on the route map, "
                    "preview the road, solve the NMPC and send the torque correction at the "
                    "DBC's 100 Hz, with the status frame at 10 Hz. Stops cleanly on "
                    "SIGTERM/SIGINT (a final zero correction is sent). The NMPC needs a "
                    "surveyed route map (route.map or --route; `quadgw plant --write-route "
                    "FILE` writes a scenario's); controller.kind passive runs without one. "
                    "Every input is checked first (as `quadgw check-config`), then the bus "
                    "is opened, then the NMPC is built (compiled to C the first time: run "
                    "`quadgw compile` ahead).")
    p.add_argument("--config", metavar="FILE", help="YAML configuration (default: packaged)")
    p.add_argument("--interface", choices=("virtual", "socketcan"),
                   help="override bus.interface")
    p.add_argument("--channel", help="override bus.channel (e.g. can0, vcan0)")
    p.add_argument("--route", metavar="CSV",
                   help="override route.map: the route map CSV (needed by the NMPC)")
    p.add_argument("--time-scale", type=float, metavar="S",
                   help="override loop.time_scale (stretch every period by S)")
    p.add_argument("--trace", metavar="FILE", help="override logging.trace (record frames)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="stop after S (scaled) seconds instead of running until signalled")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.preflight import Overrides, preflight

    # 1. every input checked (the same checks as `quadgw check-config`)
    prep = preflight(args.config, Overrides(args.interface, args.channel, args.route,
                                            args.time_scale, args.trace))
    cfg, source = time_scaled(prep.cfg), prep.source
    glog.setup(cfg.logging.level)
    # 2. the bus: a missing channel is reported before anything slow starts
    bus = open_checked(cfg, source)
    try:
        recorder = None
        if cfg.logging.trace:
            from gateway.trace import TraceError, TraceRecorder

            try:
                recorder = TraceRecorder(cfg.logging.trace,
                                         max_bytes=cfg.logging.trace_max_bytes)
            except TraceError as exc:
                raise ConfigError(source, "logging.trace", f"a writable trace ({exc})") from exc
        # 3. the controller (the NMPC compiles to C the first time: `quadgw compile`)
        core = _build(cfg, prep.route)
    except BaseException:
        bus.shutdown()
        raise
    daemon = Daemon(cfg, core, bus, ScaledClock(cfg.loop.time_scale), recorder)
    signal.signal(signal.SIGTERM, daemon.request_stop)
    signal.signal(signal.SIGINT, daemon.request_stop)
    return daemon.run(args.duration)


class BusError(ConfigError):
    """The configured CAN channel cannot be opened; the message says how to fix it."""

    kind = "bus error"

    def __init__(self, text: str) -> None:
        ValueError.__init__(self, text)
        self.source, self.key, self.expected = "", "bus.channel", text


def open_checked(cfg: GatewayConfig, source: str) -> can.BusABC:
    """`open_bus`, a failure turned into one BusError that names the channel and the fix."""
    try:
        return open_bus(cfg)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(bus_failure(cfg.bus.interface, cfg.bus.channel, exc,
                                   f"bus.channel in {source}, or --channel")) from exc


def bus_failure(interface: str, channel: str, exc: BaseException, where: str) -> str:
    """Why a bus did not open: a missing SocketCAN interface is named with its fix."""
    if interface == "socketcan" and not Path("/sys/class/net", channel).exists():
        vcan = "sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && " \
               "sudo ip link set up vcan0"
        fix = (f"create it with: {vcan.replace('vcan0', channel)}" if channel.startswith("vcan")
               else f"check the CAN adapter and its driver, or on a bench use vcan0: {vcan}")
        return f"no CAN interface '{channel}' on this machine ({where}); {fix}"
    return f"cannot open {interface} channel '{channel}' ({where}): {exc}"


def _build(cfg: GatewayConfig, route: RouteMap | None) -> GatewayCore:
    """The gateway core, with a log line around the controller build (a compile is slow)."""
    from gateway.assemble import build_core
    from gateway.plausibility import rx_checker

    codec = Codec()
    store = LatestValueStore(rx_checker(cfg, codec))
    t0 = time.monotonic()
    if cfg.controller.kind == "nmpc":
        _LOG.info(glog.kv("building the NMPC", compile=cfg.controller.nmpc.compile))
    core = build_core(cfg, codec, store, route)
    if cfg.controller.kind == "nmpc":
        _LOG.info(glog.kv("NMPC ready", seconds=round(time.monotonic() - t0, 1)))
    return core
