"""Real-time runner: the plant as its own process on a CAN bus, on wall-clock deadlines.

Step k is due at `start + k * step_s * time_scale` on the monotonic clock (deadlines are
computed from the start, so the schedule does not drift); simulated time is wall elapsed
divided by `time_scale`. A late step is run at once and counted, the next deadlines stay
where they were, so the plant catches up instead of slipping. Between laps (`loop`) the
node's reset is not counted as lateness: a reset that overran the next lap's first
deadline moves the schedule on by the overrun. Send errors (ENOBUFS, ENETDOWN) are
counted and logged rate-limited by the node; `stop` ends the run cleanly.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from gateway.common.clock import freeze_heap
from gateway.common.codec import Codec
from gateway.common.log import RateLimitedLog
from sim.node import PlantNode
from sim.params import PlantParams
from sim.scenario import Scenario

_LOG = logging.getLogger("quadgw.plant")


@dataclass
class RunStats:
    """What a real-time run did."""

    laps: int = 0
    steps: int = 0
    sim_s: float = 0.0
    wall_s: float = 0.0
    late_steps: int = 0
    max_lag_s: float = 0.0
    frames_sent: int = 0
    send_errors: int = 0


def run_realtime(params: PlantParams, scenario: Scenario, bus: can.BusABC, *, seed: int = 0,
                 time_scale: float = 1.0, duration: float | None = None, loop: bool = False,
                 stop: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 cache_dir: Path | None = None) -> RunStats:
    """Run `scenario` against `bus` in (scaled) real time; returns the run's statistics.

    Without `loop` the run ends after `duration` simulated seconds (default: the
    scenario's); with `loop` the scenario restarts from its beginning at its end (the
    alive counters continue), until `duration` of simulated time in total or `stop`.
    """
    if not time_scale > 0.0:
        raise ValueError(f"time_scale must be positive, got {time_scale}")
    stop = stop or threading.Event()
    codec = Codec()
    stats = RunStats()
    total = duration if duration is not None else (None if loop else scenario.duration_s)
    late_log = RateLimitedLog(_LOG)
    dt = params.integration.step_s
    node = PlantNode(params, scenario, bus, seed=seed, codec=codec, cache_dir=cache_dir)
    node.warm_up(seed=seed)
    freeze_heap()
    start = began = clock()
    offset = 0.0  # simulated time at the start of the lap
    while not stop.is_set():
        if stats.laps:
            node.reset(seed)
            # The reset (a new initial equilibrium: ~15 ms here, most of a second on a slow
            # machine) is not simulated time: if it overran the next lap's first deadline,
            # the schedule restarts after it instead of counting the lap's first steps late
            # and sending them in a catch-up burst.
            overrun = clock() - (start + offset * time_scale)
            if overrun > 0.0:
                start += overrun
        sent, errors = node.frames_sent, node.send_errors
        lap_end = scenario.duration_s
        if total is not None:
            lap_end = min(lap_end, total - offset)
        k = 0
        while not stop.is_set():
            sim_t = k * dt
            deadline = start + (offset + sim_t) * time_scale
            wait = deadline - clock()
            if wait > 0.0:
                if stop.wait(wait):
                    break
            else:
                lag = -wait
                if lag > dt * time_scale:
                    stats.late_steps += 1
                    late_log.warning("late", "plant step late", lag_s=lag,
                                     late_steps=stats.late_steps)
                stats.max_lag_s = max(stats.max_lag_s, lag)
            node.step_to(sim_t)
            stats.steps += 1
            if sim_t >= lap_end - 1e-9:
                break
            k += 1
        stats.laps += 1
        stats.sim_s = offset + node.t
        stats.frames_sent += node.frames_sent - sent
        stats.send_errors += node.send_errors - errors
        offset = stats.sim_s + dt  # the next lap's t = 0 falls one step later
        if not loop or (total is not None and stats.sim_s >= total - 1e-9):
            break
    stats.wall_s = clock() - began
    return stats
