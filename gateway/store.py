"""Receive side: a python-can listener that checks every frame into a latest-value store.

The store keeps, per message name, the last good value with its receive time (when the
frame reached the gateway's socket: a frame that waited in the kernel's receive queue
behind a backlog is that much older, and may be stale when it is read), and whether
a bad frame of that message (wrong DLC, bad CRC, wrong counter, value out of range) has
arrived since the control loop last looked. Freshness comes from the message table's
timeouts. Thread safe: the listener runs in python-can's Notifier thread (real time) or
is fed directly by the lockstep harness.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import NamedTuple

import can

from gateway.common.codec import BadFrame, Decoded, FrameError, RxChecker
from gateway.common.log import RateLimitedLog

_LOG = logging.getLogger("quadgw.rx")


class Sample(NamedTuple):
    """The last good value of a message, when it arrived and when the listener stored it
    (scaled time; the two differ by the time the frame waited in the receive queue)."""

    decoded: Decoded
    rx_time: float
    read_time: float


class LatestValueStore:
    """Latest good value per message, plus bad-frame flags since the last `take_bad()`."""

    def __init__(self, checker: RxChecker) -> None:
        self.checker = checker
        self._lock = threading.Lock()
        self._latest: dict[str, Sample] = {}
        self._bad: dict[str, FrameError] = {}
        self._seq: dict[str, int] = {}
        self._timeout = {spec.name: spec.timeout_s for spec in checker.codec.table}

    def put(self, msg: can.Message, now: float, waited: float = 0.0) -> Decoded | BadFrame:
        """Check `msg`, read at `now` after `waited` in the receive queue, and store it as
        received at `now - waited`; never raises."""
        rx_time = now - waited
        with self._lock:
            result = self.checker.check(msg, rx_time)
            if isinstance(result, Decoded):
                self._latest[result.name] = Sample(result, rx_time, now)
                self._seq[result.name] = self._seq.get(result.name, 0) + 1
            elif result.name is not None and result.kind is not FrameError.UNCONFIRMED:
                self._bad[result.name] = result.kind
            return result

    def get(self, name: str) -> Sample | None:
        """The last good sample of `name`, or None."""
        with self._lock:
            return self._latest.get(name)

    def seq(self, name: str) -> int:
        """How many good frames of `name` arrived so far (to notice new ones)."""
        with self._lock:
            return self._seq.get(name, 0)

    def fresh(self, name: str, now: float) -> bool:
        """True when a good frame of `name` arrived within its table timeout."""
        sample = self.get(name)
        return sample is not None and now - sample.rx_time <= self._timeout[name]

    def stale(self, names: Iterable[str], now: float) -> list[str]:
        """The messages among `names` that are not `fresh` at `now` (one lock for all)."""
        with self._lock:
            latest, timeout = self._latest, self._timeout
            return [n for n in names if (sample := latest.get(n)) is None
                    or not now - sample.rx_time <= timeout[n]]

    def take_bad(self) -> dict[str, FrameError]:
        """Messages with a bad frame since the previous call (and clear the flags)."""
        with self._lock:
            bad, self._bad = self._bad, {}
            return bad


class RxListener(can.Listener):
    """Feeds the store from a python-can Notifier; survives errors in its thread.

    `waited(msg)`, when given, is how long the frame waited in the receive queue before
    the Notifier read it (scaled s; see `gateway.rxqueue.queue_wait`); `good(dec, now)`
    is called with each frame stored (the loop's wake on its input frame)."""

    def __init__(self, store: LatestValueStore, now: Callable[[], float],
                 tap: Callable[[can.Message], None] | None = None,
                 waited: Callable[[can.Message], float] | None = None,
                 good: Callable[[Decoded, float], None] | None = None) -> None:
        self.store, self.now, self.tap, self.waited = store, now, tap, waited
        self.good = good
        self.errors = 0
        self._rlog = RateLimitedLog(_LOG)

    def on_message_received(self, msg: can.Message) -> None:
        """Store the frame (and hand it to the trace tap)."""
        try:
            if self.tap is not None:
                self.tap(msg)
            now = self.now()
            res = self.store.put(msg, now, self.waited(msg) if self.waited else 0.0)
            if self.good is not None and isinstance(res, Decoded):
                self.good(res, now)
        except Exception as exc:  # never let the Notifier thread die
            self.errors += 1
            self._rlog.warning("listener", "receive error", error=exc, count=self.errors)

    def on_error(self, exc: Exception) -> None:
        """python-can calls this when `recv` raises (e.g. the link went down)."""
        self.bus_error(exc)
        time.sleep(0.01)  # a bus that keeps raising must not spin the receive thread

    def bus_error(self, exc: Exception) -> None:
        """Count and log (rate limited) a receive error of the bus."""
        self.errors += 1
        self._rlog.warning("bus", "bus receive error", error=exc, count=self.errors)
