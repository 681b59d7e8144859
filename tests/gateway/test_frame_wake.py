"""The loop's wake on its input frame (`FrameWake` with `RateKeeper.wait`), on a clock that
only moves when the loop waits, so the timing is exact and no test depends on the host."""

from __future__ import annotations

import threading

import pytest

from gateway.common.clock import FrameWake, PhaseFollower, RateKeeper, ScaledClock

PERIOD = 0.01
WINDOW = 0.002


class StepClock(ScaledClock):
    """Scaled time that advances only in the loop's waits; the frame arrives at `arrival`
    (scaled s), stored through `wake` when the waiting clock passes it."""

    def __init__(self, wake: FrameWake) -> None:
        super().__init__(1.0)
        self.t = 0.0
        self.wake = wake
        self.arrival: float | None = None

    def now(self) -> float:
        return self.t

    def _advance(self, t: float) -> None:
        if self.arrival is not None and self.arrival <= t:
            self.t = max(self.t, self.arrival)
            self.wake.stored(self.arrival)
            self.arrival = None

    def sleep_until(self, t: float) -> None:
        self._advance(t)
        self.t = max(self.t, t)

    def wait_until(self, event: threading.Event, t: float) -> bool:
        if event.is_set():
            return True
        self._advance(t)
        if event.is_set():
            return True
        self.t = max(self.t, t)
        return False


def _keeper() -> tuple[RateKeeper, StepClock, FrameWake]:
    wake = FrameWake(WINDOW)
    clock = StepClock(wake)
    rate = RateKeeper(clock, PERIOD)
    rate.wait(wake)  # the first cycle (no frame: at the window's end), arms the wake
    return rate, clock, wake


@pytest.mark.parametrize(("offset", "starts"), [
    (-0.001, -0.001),          # on time, in the window: the cycle starts at the frame
    (-0.004, -WINDOW),         # early: at the window's start (the frame is there)
    (0.0015, 0.0015),          # late, within the window: still answered in its cycle
    (None, WINDOW),            # lost: at the window's end, on what the store has
    (0.003, WINDOW),           # later than the window: as lost
])
def test_a_cycle_starts_on_its_frame_within_the_window(offset: float | None,
                                                       starts: float) -> None:
    rate, clock, wake = _keeper()
    deadline = rate.next_t
    clock.arrival = None if offset is None else deadline + offset
    assert rate.wait(wake) == pytest.approx(deadline)
    assert clock.t - deadline == pytest.approx(starts)
    # lateness counts from the deadline; a start inside the window is never an overrun
    assert rate.stats.last_lateness == pytest.approx(max(starts, 0.0))
    assert rate.stats.overruns == 0


def test_a_frame_of_the_previous_period_does_not_start_the_next_cycle() -> None:
    rate, clock, wake = _keeper()
    deadline = rate.next_t
    clock.arrival = deadline + 0.003  # later than the window: its cycle ran without it
    rate.wait(wake)
    clock.wait_until(wake.event, clock.t + 0.001)  # it is stored during that cycle ...
    assert not wake.event.is_set()  # ... before the next cycle's frames count
    nxt = rate.next_t
    clock.arrival = nxt - 0.0005
    rate.wait(wake)
    assert clock.t == pytest.approx(nxt - 0.0005)  # the next cycle waited for its own frame


def test_without_a_wake_the_cycle_starts_on_the_deadline() -> None:
    wake = FrameWake(WINDOW)
    clock = StepClock(wake)
    rate = RateKeeper(clock, PERIOD)
    deadline = rate.next_t
    clock.arrival = deadline - 0.001
    rate.wait()
    assert clock.t == pytest.approx(deadline)


def test_frame_wake_counts_frames_from_where_it_is_armed() -> None:
    wake = FrameWake(WINDOW)
    wake.arm(1.0)
    wake.stored(0.999)
    assert not wake.event.is_set()
    wake.stored(1.0)
    assert wake.event.is_set()
    wake.arm(2.0)  # arming clears it
    assert not wake.event.is_set()


def _follow(follower: PhaseFollower, rate: RateKeeper, clock: StepClock,
            phase: float, cycles: int) -> list[float]:
    """`cycles` cycles with the frame read `phase` (s) after each period's start; the
    frame's phase before each deadline (s), as the loop sees it."""
    seen = []
    for _ in range(cycles):
        deadline = rate.wait()
        k = round((deadline - phase) / PERIOD)
        arrival = k * PERIOD + phase
        if arrival > clock.t:
            arrival -= PERIOD
        follower.follow(rate, arrival)
        seen.append((rate.next_t - arrival) % PERIOD)
    return seen


def test_phase_follower_locks_follows_and_relocks_after_a_step() -> None:
    clock = StepClock(FrameWake(WINDOW))
    rate = RateKeeper(clock, PERIOD)
    follower = PhaseFollower(PERIOD, 0.0005, WINDOW)
    seen = _follow(follower, rate, clock, 0.0031, 5)
    assert seen[0] == pytest.approx(0.0005, abs=1e-9)  # locked at once
    assert follower.relocks == 0
    # a step of half a period (the sensor node restarted): taken after three cycles
    seen = _follow(follower, rate, clock, 0.0081, 6)
    assert follower.relocks == 1
    assert all(abs(s - (0.0005)) > WINDOW for s in seen[:2])
    assert seen[2:] == pytest.approx([0.0005] * 4, abs=1e-9)
    # one frame off its phase moves the deadlines by at most 1 % of a period, no relock
    before = rate.next_t
    follower.follow(rate, rate.next_t - 0.0005 + 0.004)
    assert abs(rate.next_t - before) <= 0.01 * PERIOD + 1e-12 and follower.relocks == 1
    # a slow drift (1 us a cycle) is followed without a relock
    seen = _follow(follower, rate, clock, 0.0081, 3)
    for k in range(200):
        seen = _follow(follower, rate, clock, 0.0081 + 1e-6 * k, 1)
    assert follower.relocks == 1 and seen[0] == pytest.approx(0.0005, abs=2e-5)


def test_wait_passes_its_time_through_the_idle_hook() -> None:
    """With `idle` (the loop reading the bus itself), the keeper's waits go through it: to
    the window's start with no event, then to its end or the frame, as without."""
    wake = FrameWake(WINDOW)
    clock = StepClock(wake)
    rate = RateKeeper(clock, PERIOD)
    calls: list[tuple[float, bool]] = []

    def idle(t: float, event: threading.Event | None) -> None:
        calls.append((t, event is wake.event))
        if event is None:
            clock.sleep_until(t)
        else:
            clock.wait_until(event, t)

    first = rate.wait(wake, idle)
    clock.arrival = first + PERIOD - 0.0005  # the next cycle's frame, in its window
    second = rate.wait(wake, idle)
    assert calls == [(pytest.approx(first - WINDOW), False), (pytest.approx(first + WINDOW), True),
                     (pytest.approx(second - WINDOW), False),
                     (pytest.approx(second + WINDOW), True)]
    assert clock.t == pytest.approx(second - 0.0005)  # the cycle starts at its frame
