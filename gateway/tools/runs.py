"""One lockstep run of a scenario, written as a trace and analysed: what demo, bound,
tune, sweep and the tests share (the road event and the KPI constants of a scenario, the
command-line options of the lockstep experiments, progress lines)."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gateway.common.codec import Codec
from gateway.config import GatewayConfig
from gateway.tools import kpi
from gateway.tools.analyze import TraceResult, analyze_trace, decode_frames
from gateway.tools.lockstep import LockstepResult, run_lockstep
from gateway.trace import TraceRecorder

if TYPE_CHECKING:
    from sim.params import PlantParams
    from sim.scenario import Scenario



@dataclass
class DemoRun:
    """One lockstep run and its analysis."""

    label: str
    run: LockstepResult
    trace_path: Path
    result: TraceResult


def scenario_event(scenario: Scenario, cfg: GatewayConfig) -> kpi.RoadEvent:
    """The road event in travelled distance of the front axle from the run's start."""
    road = scenario.spec.road
    a = cfg.controller.model.cg_to_front
    s0 = scenario.start_station_m
    if road.kind in ("bump", "step"):
        length = road.length_m if road.kind == "bump" else 0.05
        start = road.start_m - a - s0
        return kpi.RoadEvent(start, start + length)
    start = scenario.event_start_m - s0
    return kpi.RoadEvent(start, scenario.event_end_m - s0)


def vehicle_constants(cfg: GatewayConfig) -> kpi.VehicleConstants:
    """KPI constants from the controller's nominal vehicle (one definition of eq 37)."""
    m = cfg.controller.model
    return kpi.VehicleConstants(
        m_tot=m.mass_total, gear=m.gear_ratio, eff=m.efficiency, r_front=m.radius_front,
        r_rear=m.radius_rear, j_wheel_front=m.wheel_inertia_front,
        j_wheel_rear=m.wheel_inertia_rear, j_motor=m.motor_inertia, rho=m.air_density,
        cda=m.cda, f0=m.roll_f0, f2=m.roll_f2, g=m.gravity, wheelbase=m.wheelbase)


def run_and_analyze(label: str, cfg: GatewayConfig, scenario: Scenario, plant_params: PlantParams,
                    seed: int, out_dir: Path, controller: Any = None,
                    codec: Codec | None = None, hook: Any = None) -> DemoRun:
    """One lockstep run written to `out_dir/<label>.log` and analysed."""
    path = out_dir / f"{label}.log"
    rec = TraceRecorder(path)
    try:
        run = run_lockstep(cfg, scenario, plant_params, seed=seed, controller=controller,
                           record=rec.record, hook=hook,
                           progress=lambda t, end: progress(f"{label}: {t:.1f}/{end:.1f} s"))
    finally:
        rec.stop()
    trace = decode_frames(run.frames, path, codec)
    result = analyze_trace(trace, event=scenario_event(scenario, cfg),
                           vp=vehicle_constants(cfg))
    return DemoRun(label, run, path, result)


def progress(text: str, command: str = "demo") -> None:
    """One progress line on stderr, prefixed with the command's name."""
    print(f"{command}: {text}", file=sys.stderr, flush=True)


DEFAULT_SCENARIO = "zebra-bump-late-enable"  # passive and NMPC enter the bump at one speed


def add_run_arguments(p: Any, out_default: str) -> None:
    """The options shared by the lockstep experiment commands (demo, bound)."""
    from sim.scenario import list_scenarios

    p.add_argument("--scenario", default=DEFAULT_SCENARIO, metavar="NAME",
                   help="scenario: " + ", ".join(list_scenarios())
                        + f", or a YAML file (default: {DEFAULT_SCENARIO}, in which the "
                          "passive and the controlled car enter the bump at the same speed)")
    p.add_argument("--config", metavar="FILE", help="gateway configuration (default: packaged)")
    p.add_argument("--plant-params", metavar="FILE",
                   help="plant parameter file; keys it does not name keep the packaged "
                        "nominal values (default: packaged)")
    p.add_argument("--seed", type=int, default=0,
                   help="random seed of the plant's sensors (default: 0)")
    p.add_argument("--out", default=out_default, metavar="DIR",
                   help=f"output folder (default: {out_default})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
