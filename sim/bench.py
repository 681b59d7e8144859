"""Plant-alone speed: the real-time factor of the plant without a gateway.

Two figures: `real_time_factor`, the whole `PlantNode` (rx drain, driver, inverter,
integration, sensors, frame encoding and sending on a python-can virtual bus that nobody
reads), and `dynamics_real_time_factor`, the vehicle model alone (road sampling plus the
compiled RK4 step). Both use wall-clock time (`time.perf_counter`); `cpu_real_time_factor`
uses process CPU time and `median_real_time_factor` the median step, the fairer figures
on a shared machine.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import can
import numpy as np

from sim.node import PlantNode
from sim.params import PlantParams, load_params
from sim.scenario import load_scenario

_CHANNELS = itertools.count()


def bench_plant(scenario: str = "zebra-bump", duration: float | None = None,
                params: PlantParams | None = None, seed: int = 0) -> dict[str, Any]:
    """Run `scenario` with the plant alone; return timing figures (JSON-ready)."""
    p = params or load_params()
    sc = load_scenario(scenario)
    end = sc.duration_s if duration is None else duration
    bus = can.Bus(interface="virtual", channel=f"quadgw-bench-{next(_CHANNELS)}")
    try:
        t_build = time.perf_counter()
        node = PlantNode(p, sc, bus, seed=seed)
        build_s = time.perf_counter() - t_build
        dt = p.integration.step_s
        n = round(end / dt)
        steps = np.empty(n)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        node.step_to(0.0)
        for k in range(1, n + 1):
            t0 = time.perf_counter()
            node.step_to(k * dt)
            steps[k - 1] = time.perf_counter() - t0
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        dyn = _dynamics(node, n)
    finally:
        bus.shutdown()
    sim_s = n * dt
    return {
        "scenario": sc.name,
        "sim_s": sim_s,
        "steps": n,
        "wall_s": wall,
        "cpu_s": cpu,
        "real_time_factor": sim_s / wall,
        "cpu_real_time_factor": sim_s / cpu if cpu > 0 else float("inf"),
        "step_us_median": float(np.median(steps) * 1e6),
        "median_real_time_factor": dt / float(np.median(steps)),
        "step_us_p99": float(np.percentile(steps, 99) * 1e6),
        "dynamics_real_time_factor": sim_s / dyn,
        "dynamics_step_us": dyn / n * 1e6,
        "frames_sent": node.frames_sent,
        "compiled": p.integration.compile,
        "build_s": build_s,
    }


def _dynamics(node: PlantNode, n: int) -> float:
    """Wall time of `n` vehicle steps alone (from the scenario's start, same command)."""
    veh = node.vehicle
    node.reset()
    command = np.full(node.params.integration.substeps, node.request)
    t0 = time.perf_counter()
    for _ in range(n):
        veh.step(command)
    return time.perf_counter() - t0
