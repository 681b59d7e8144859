"""Time: a scaled monotonic clock and a rate keeper on non-drifting deadlines.

All gateway logic runs in *scaled* time: `ScaledClock.now()` is wall-clock monotonic time
since start divided by the time scale, so a time scale of 10 stretches every period,
timeout and rate limit tenfold in wall time while the code sees nominal values.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass


def freeze_heap() -> int:
    """Collect once and move every surviving object out of later collections (gc.freeze).

    Call it when start-up is over, before a real-time loop: a full collection of the
    start-up objects (modules, the DBC, compiled functions) takes about 20 ms on a desktop
    CPU, four solver budgets, and the loop's own short-lived objects are then collected
    without rescanning them. Returns the number of objects frozen.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class GcWatch:
    """Counts and times the garbage collector's pauses while installed (gc.callbacks).

    A real-time loop reports them beside its overruns: a pause inside a cycle is time
    the cycle did not have.
    """

    def __init__(self) -> None:
        self.pauses = 0
        self.max_s = 0.0
        self.total_s = 0.0
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        pause = time.perf_counter() - self._t0
        self.pauses += 1
        self.total_s += pause
        self.max_s = max(self.max_s, pause)

    def __enter__(self) -> GcWatch:
        gc.callbacks.append(self)
        return self

    def __exit__(self, *exc: object) -> None:
        if self in gc.callbacks:
            gc.callbacks.remove(self)


class ScaledClock:
    """Monotonic time since construction, divided by `scale`."""

    def __init__(self, scale: float = 1.0, wall: Callable[[], float] = time.monotonic) -> None:
        if scale <= 0:
            raise ValueError("time scale must be positive")
        self.scale = scale
        self._wall = wall
        self._t0 = wall()

    def now(self) -> float:
        """Scaled seconds since start."""
        return (self._wall() - self._t0) / self.scale

    def remaining(self, t: float) -> float:
        """Wall seconds left until scaled time `t` (negative once it has passed)."""
        return t * self.scale - (self._wall() - self._t0)

    def sleep_until(self, t: float) -> None:
        """Sleep until scaled time `t` (returns at once if it has passed)."""
        delay = self.remaining(t)
        if delay > 0:
            time.sleep(delay)

    def wait_until(self, event: threading.Event, t: float) -> bool:
        """Wait until `event` is set or scaled time `t`; True when the event was set."""
        delay = self.remaining(t)
        return event.wait(delay) if delay > 0 else event.is_set()


@dataclass
class RateStats:
    """Loop timing figures: cycles, overruns, skipped cycles, lateness (scaled s)."""

    cycles: int = 0
    overruns: int = 0
    skipped: int = 0
    last_lateness: float = 0.0
    max_lateness: float = 0.0


class FrameWake:
    """Starts a cycle on the arrival of its input frame instead of on the deadline.

    The receive thread calls `stored(t)` when the frame is stored; a frame counts for the
    cycle whose deadline is less than half a period after it. `RateKeeper.wait` then
    starts the cycle at that frame, no earlier than `window` before the deadline (the
    frame came early: at the window's start) and, while it is late, no later than
    `window` after it (it did not come: the cycle runs on what the store has).
    """

    def __init__(self, window: float) -> None:
        self.window = window
        self.event = threading.Event()
        self._open_at = -math.inf
        self._lock = threading.Lock()

    def arm(self, open_at: float) -> None:
        """Count only frames stored from scaled time `open_at` on."""
        with self._lock:
            self._open_at = open_at
            self.event.clear()

    def stored(self, t: float) -> None:
        """The input frame was stored at scaled time `t` (receive thread)."""
        with self._lock:
            if t >= self._open_at:
                self.event.set()


Idle = Callable[[float, "threading.Event | None"], None]


class RateKeeper:
    """Wake at t0 + k * period (never drifting); count overruns and notice lagging.

    A cycle that starts more than one period late is an overrun; one more than
    `max_lag_periods` late is lagging, and the missed deadlines are skipped, so the loop
    re-synchronises instead of bursting.
    """

    def __init__(self, clock: ScaledClock, period: float, max_lag_periods: float = 5.0) -> None:
        self.clock, self.period, self.max_lag = clock, period, max_lag_periods
        self.next_t = clock.now() + period
        self.stats = RateStats()

    def wait(self, wake: FrameWake | None = None, idle: Idle | None = None) -> float:
        """Sleep to the next deadline (with `wake`: to its frame, see `FrameWake`); return
        the deadline (the cycle's nominal time). `idle(t, event)`, when given, is how the
        loop passes the time: until scaled `t`, or until `event` is set (the loop reads
        the bus itself meanwhile: `gateway.rxqueue.InlineReceiver`)."""
        if idle is None:
            idle = self._sleep
        if wake is None:
            idle(self.next_t, None)
        else:
            idle(self.next_t - wake.window, None)
            idle(self.next_t + wake.window, wake.event)
        deadline = self.next_t
        late = self.clock.now() - deadline
        s = self.stats
        s.cycles += 1
        s.last_lateness = max(late, 0.0)
        s.max_lateness = max(s.max_lateness, s.last_lateness)
        if late > self.period:
            s.overruns += 1
        if late > self.max_lag * self.period:
            missed = int(late // self.period)
            s.skipped += missed
            self.next_t += missed * self.period
        self.next_t += self.period
        if wake is not None:
            wake.arm(self.next_t - self.period / 2)
        return deadline

    def _sleep(self, t: float, event: threading.Event | None) -> None:
        if event is None:
            self.clock.sleep_until(t)
        else:
            self.clock.wait_until(event, t)

    def shift(self, delta: float, limit: float) -> float:
        """Move the next deadlines by `delta` (clamped to +-`limit`); return the shift."""
        step = max(-limit, min(limit, delta))
        self.next_t += step
        return step

    @property
    def lagging(self) -> bool:
        """True when the last cycle started more than one period late."""
        return self.stats.last_lateness > self.period


class PhaseFollower:
    """Keeps a loop's deadlines `margin` (scaled s) after its input frame's arrival.

    The first frame sets the phase at once; then the deadlines follow slowly, a tenth of
    the error and at most 1 % of a period per cycle (a sensor clock drifting against ours,
    and one late frame, move them little); a phase step (the error beyond `step` for
    `RELOCK_CYCLES` cycles in a row: the sensor node restarted, the bus was interrupted)
    is taken at once, instead of at 1 % a period per cycle (50 cycles of answers up to
    5 ms late for a step of half a period).
    """

    RELOCK_CYCLES = 3

    def __init__(self, period: float, margin: float, step: float) -> None:
        self.period, self.margin, self.step = period, margin, step
        self.aligned = False
        self.relocks = 0
        self._off = 0

    def follow(self, rate: RateKeeper, arrival: float) -> float:
        """Steer `rate`'s next deadlines towards `margin` after `arrival` (the scaled time
        the frame was read); return the shift."""
        period = self.period
        offset = (rate.next_t - arrival) % period  # the frame's phase before the deadline
        error = (offset - self.margin + period / 2) % period - period / 2
        self._off = self._off + 1 if abs(error) > self.step else 0
        if not self.aligned or self._off >= self.RELOCK_CYCLES:
            self.relocks += self.aligned
            self.aligned, self._off = True, 0
            return rate.shift(-error, period)
        return rate.shift(-error * 0.1, 0.01 * period)
