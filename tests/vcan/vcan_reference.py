"""The lockstep reference of the vcan0 comparison, computed in the pytest process."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from vcan_frames import SCENARIO, BenchError


@dataclass
class Reference:
    """The lockstep runs of the scenario (plant and gateway in one process), analysed."""

    kpis: dict[str, dict[str, float]]
    reduction: dict[str, float]
    active_t: list[float]  # NMPC run: the times of the cycles the gateway was ACTIVE in
    cycles: int
    event: Any
    vp: Any
    cpu_s: float  # CPU time the two runs and their analysis took in this process

    def active_until(self, t: float) -> int:
        return sum(a <= t + 1e-9 for a in self.active_t)


def compute_reference(gate: Callable[[], None] = lambda: None) -> Reference:
    """passive and NMPC lockstep runs of the scenario, analysed with `gateway.tools.analyze` (the
    code behind `quadgw analyze`) over the scenario's event (front axle at the bump).

    `gate()` is called every cycle and every 200 decoded frames; it may block (pause).
    """
    from dataclasses import replace

    import can

    from gateway.config import load_config
    from gateway.safety import GwState
    from gateway.tools import kpi
    from gateway.tools.analyze import analyze_trace, decode_frames
    from gateway.tools.lockstep import run_lockstep
    from gateway.tools.runs import scenario_event, vehicle_constants
    from sim.params import load_params
    from sim.scenario import load_scenario

    def hook(t: float, core: Any, plant: Any) -> None:
        gate()

    def gated(frames: list[can.Message]) -> Iterator[can.Message]:
        for i, msg in enumerate(frames):
            if i % 200 == 0:
                gate()
            yield msg

    cpu0 = time.thread_time()
    cfg, params, scenario = load_config(), load_params(), load_scenario(SCENARIO)
    event, vp = scenario_event(scenario, cfg), vehicle_constants(cfg)
    kpis: dict[str, dict[str, float]] = {}
    active: list[float] = []
    cycles = 0
    for kind in ("passive", "nmpc"):
        run = run_lockstep(replace(cfg, controller=replace(cfg.controller, kind=kind)),
                           scenario, params, seed=0, hook=hook)
        res = analyze_trace(decode_frames(gated(run.frames), f"lockstep-{kind}.log"),
                            event=event, vp=vp)
        kpis[kind] = dict(res.kpis)
        if kind == "nmpc":
            cycles = len(run.records)
            active = [r.t for r in run.records if r.state is GwState.ACTIVE]
    return Reference(kpis, kpi.reduction_pct(kpis["passive"], kpis["nmpc"]), active, cycles,
                     event, vp, time.thread_time() - cpu0)


class ReferenceRun(threading.Thread):
    """`compute_reference` in a thread of the pytest process, running only while allowed.

    The bench allows it while a daemon imports (about a minute in the VM, no daemon loop
    running then) and while `quadgw analyze` runs, and pauses it otherwise, so that the
    lockstep's CPU time never competes with a daemon's loop or a recorded lap.
    """

    def __init__(self) -> None:
        super().__init__(name="lockstep-reference", daemon=True)
        self.allowed = threading.Event()
        self.result: Reference | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self.result = compute_reference(self._gate)
        except BaseException as exc:  # handed to the test that needs the result
            self.error = exc

    def _gate(self) -> None:
        self.allowed.wait()

    def get(self) -> Reference:
        """The result (computing the rest now, unpaused)."""
        self.allowed.set()
        self.join()
        if self.error is not None:
            raise BenchError(f"the lockstep reference failed: {self.error!r}") from self.error
        assert self.result is not None
        return self.result

    @contextlib.contextmanager
    def running(self) -> Iterator[None]:
        """Let it run inside the block."""
        self.allowed.set()
        try:
            yield
        finally:
            self.allowed.clear()


def measure_cycle_ms() -> float:
    """The gateway's mean cycle (NMPC, receive checks included) in this process, ms: a
    lockstep run of zebra-bump's first 1.5 s (the NMPC solves from about 0.1 s on)."""
    from gateway.config import load_config
    from gateway.tools.lockstep import run_lockstep
    from sim.params import load_params
    from sim.scenario import load_scenario

    run = run_lockstep(load_config(), load_scenario(SCENARIO), load_params(), duration=1.5)
    return float(run.gateway_wall_s) / max(len(run.records), 1) * 1e3
