"""`quadgw log`: record every frame of a CAN channel to a trace file.

Runs until SIGINT / SIGTERM (exit 0, the file flushed and closed) or `--duration`. A link
that goes down (python-can `recv` raising `CanOperationError`, e.g. ENETDOWN "Network is
down") does not end the recording: it is logged once, the bus is shut down and reopened
with exponential backoff, and frames keep going to the same recorder and file.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType
from typing import Any

import can

from gateway.common.log import kv
from gateway.trace import DEFAULT_QUEUE_SIZE, TraceRecorder, check_trace_target

_LOG = logging.getLogger("quadgw.logcmd")

RECV_TIMEOUT_S = 0.2


@dataclass(frozen=True)
class Backoff:
    """Reopen delays: `initial_s`, doubling up to `max_s`."""

    initial_s: float = 0.1
    max_s: float = 5.0

    def delays(self) -> Iterator[float]:
        """The successive waits of one outage."""
        delay = self.initial_s
        while True:
            yield delay
            delay = min(delay * 2.0, self.max_s)


@dataclass
class RecordStats:
    """What `record_bus` did."""

    received: int = 0
    outages: int = 0
    reopen_attempts: int = 0
    elapsed_s: float = 0.0


def record_bus(open_bus: Callable[[], can.BusABC], recorder: TraceRecorder,
               stop: threading.Event, duration_s: float | None = None,
               progress: Callable[[str], None] | None = None,
               progress_interval_s: float = 5.0, backoff: Backoff = Backoff(),
               clock: Callable[[], float] = time.monotonic,
               bus: can.BusABC | None = None) -> RecordStats:
    """Receive from the bus into `recorder` until `stop` is set or `duration_s` passes.

    `bus` is the bus already open, else `open_bus()` opens it and a failure is raised (a
    wrong channel is a configuration error). After that, receive and reopen failures are
    outages: logged once each, retried with `backoff`, never fatal. `progress` gets a
    status line every `progress_interval_s`. The bus is shut down on return.
    """
    stats = RecordStats()
    t0 = clock()
    deadline = None if duration_s is None else t0 + duration_s
    if bus is None:
        bus = open_bus()
    last_report, last_count = t0, 0
    delays: Iterator[float] | None = None
    try:
        while not stop.is_set() and (deadline is None or clock() < deadline):
            now = clock()
            if progress is not None and now - last_report >= progress_interval_s:
                rate = (stats.received - last_count) / (now - last_report)
                progress(kv("log", frames=stats.received, rate_hz=round(rate, 1),
                            written=recorder.written, dropped=recorder.dropped,
                            link="down" if delays is not None else "up"))
                last_report, last_count = now, stats.received
            if bus is None:
                stats.reopen_attempts += 1
                try:
                    bus = open_bus()
                except (can.CanError, OSError) as exc:
                    _LOG.debug(kv("reopen failed", error=repr(exc)))
                    _wait(stop, next(delays) if delays else backoff.initial_s, deadline, clock)
                    continue
            try:
                msg = bus.recv(timeout=RECV_TIMEOUT_S)
            except (can.CanOperationError, OSError) as exc:
                if delays is None:
                    stats.outages += 1
                    _LOG.warning(kv("link down, reopening with backoff", error=str(exc)))
                    delays = backoff.delays()
                _shutdown(bus)
                bus = None
                _wait(stop, next(delays), deadline, clock)
                continue
            if delays is not None:  # a receive without error: the link is back
                _LOG.warning(kv("link up again", outage=stats.outages))
                delays = None
            if msg is None:
                continue
            recorder.record(msg)
            stats.received += 1
    finally:
        if bus is not None:
            _shutdown(bus)
        stats.elapsed_s = clock() - t0
    return stats


def _wait(stop: threading.Event, delay: float, deadline: float | None,
          clock: Callable[[], float]) -> None:
    if deadline is not None:
        delay = max(0.0, min(delay, deadline - clock()))
    stop.wait(delay)


def _shutdown(bus: can.BusABC) -> None:
    try:
        bus.shutdown()
    except Exception as exc:  # a dead link may fail to close; nothing left to do
        _LOG.debug(kv("bus shutdown failed", error=repr(exc)))


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """Set `stop` on SIGINT / SIGTERM inside the block (main thread only); restore after."""
    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def add_subparser(sub: Any) -> None:
    """Register the `log` subcommand."""
    p = sub.add_parser(
        "log",
        description="Record every frame of CHANNEL to FILE (format from the extension: .log "
                    "candump, .asc, .blf, .mf4, .csv, .trc) until SIGINT/SIGTERM or "
                    "--duration; exit 0 with the file flushed and closed. Progress goes to "
                    "stderr. A link that goes down is reopened with backoff and the recording "
                    "continues in the same file.")
    p.add_argument("--channel", required=True, help="CAN channel, e.g. can0 or vcan0")
    p.add_argument("--interface", default="socketcan",
                   help="python-can interface (default socketcan; virtual for tests)")
    p.add_argument("--out", required=True, metavar="FILE", help="trace file to write")
    p.add_argument("--max-bytes", type=int, default=0, metavar="N",
                   help="rotate the file at N bytes (.log/.asc/.blf/.csv; 0 = never)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds")
    p.add_argument("--progress-interval", type=float, default=5.0, metavar="S",
                   help="seconds between progress lines on stderr (default 5)")
    p.add_argument("--queue-size", type=int, default=DEFAULT_QUEUE_SIZE, metavar="N",
                   help=f"frames buffered before dropping (default {DEFAULT_QUEUE_SIZE})")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    def err(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    if not logging.getLogger().handlers:
        from gateway.common.log import setup
        setup("info")
    try:
        check_trace_target(args.out, args.max_bytes)
    except ValueError as exc:
        err(f"quadgw log: {exc}")
        return 2

    def open_bus() -> can.BusABC:
        return can.Bus(interface=args.interface, channel=args.channel)

    try:  # the bus first: no empty trace file is left behind when it cannot be opened
        bus = open_bus()
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        from gateway.daemon import bus_failure

        err(f"quadgw log: {bus_failure(args.interface, args.channel, exc, '--channel')}")
        return 2
    try:
        recorder = TraceRecorder(args.out, max_bytes=args.max_bytes, queue_size=args.queue_size)
    except (ValueError, OSError) as exc:
        _shutdown(bus)
        err(f"quadgw log: {exc}")
        return 2
    stop = threading.Event()
    try:
        with stop_on_signals(stop):
            stats = record_bus(open_bus, recorder, stop, duration_s=args.duration,
                               progress=err, progress_interval_s=args.progress_interval,
                               bus=bus)
    finally:
        recorder.stop()
    err(kv("log done", out=args.out, frames=stats.received, written=recorder.written,
           dropped=recorder.dropped, outages=stats.outages, seconds=round(stats.elapsed_s, 1)))
    return 0
