"""`quadgw study paper-step`: the paper's symmetric road step on its SUV, three layouts.

Scenario 1 of Stano et al. 2024 (Sections 4.2, 5.2): a 20 mm positive step under both
tracks, from 40 km/h, zero torque demand. For each SUV layout of Table 1 the plant preset
(`sim/presets/`, plant `sim.suv`) runs passive and with the road-preview NMPC of its model
preset (`nmpc/presets/`, models `nmpc.suv`: one controller per corner, eqs 28-33, or per
axle, eqs 5-27; OCP eq 34 with the box of eq 38). The KPIs of eqs 45-48 and their
reductions are printed beside the paper's Table 2.

The loop runs in this process, with state feedback from the plant (no estimator, no CAN,
no delays: the paper's simulation set-up, Section 4.1). The road is symmetric, so the
left controllers stand for the right ones (they would compute the same corrections).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import nmpc
from gateway.common.schema import ConfigError, load_dataclass, read_yaml, rng, shipped_names
from gateway.tools import kpi, robustness_report
from nmpc.ocp import NmpcSettings

FloatArray = NDArray[np.float64]
MODEL_PRESET_DIR = Path(nmpc.__file__).parent / "presets"
CONFIGS = ("in-wheel", "4-on-board", "2-on-board")
KPIS = ("rms_acc_error", "vdv", "rms_jerk", "max_acc_error")  # eqs 45, 46, 47, 48
STEP_HEIGHT_M = 0.02  # Section 4.2, scenario 1
STEP_SPEED_KMH = 40.0  # Section 5.2
STEP_STATION_M = 40.0
LEAD_S = 0.15  # simulated before the front wheels reach the step
WINDOW_BEFORE_S, WINDOW_AFTER_S = 0.05, 1.0  # KPI window: front contact - 0.05 s ..
#                                              rear contact + 1.0 s (T1, T2 of eqs 45-48)
SUBSTEP_S = 0.001  # the plant's RK4 substep; KPIs on this grid

# The paper's Table 2, initial speed 40 km/h, T_w,req = 0 N m, columns RMS acc error
# [m/s^2], VDV [m/s^1.75], RMS jerk [m/s^3], max acc error [m/s^2]. Rows: Passive,
# NMPC(w/o prev), NMPC(prev) (simulation settings); 'rt' rows: the real-time settings
# of Section 6.1 (bold in the paper).
TABLE2: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "in-wheel": {
        "passive": (0.419, 0.581, 44.6, 1.547),
        "nmpc_no_preview": (0.316, 0.504, 44.6, 1.375),
        "nmpc_preview": (0.099, 0.135, 16.4, 0.345),
        "rt_nmpc_no_preview": (0.344, 0.540, 46.5, 1.453),
        "rt_nmpc_preview": (0.142, 0.173, 22.9, 0.421),
    },
    "4-on-board": {
        "passive": (0.370, 0.561, 47.0, 1.612),
        "nmpc_no_preview": (0.331, 0.574, 49.1, 1.650),
        "nmpc_preview": (0.045, 0.063, 8.1, 0.178),
        "rt_nmpc_no_preview": (0.343, 0.597, 49.5, 1.698),
        "rt_nmpc_preview": (0.124, 0.201, 21.9, 0.602),
    },
    "2-on-board": {
        "passive": (0.382, 0.574, 48.8, 1.684),
        "nmpc_no_preview": (0.399, 0.627, 52.6, 1.751),
        "nmpc_preview": (0.293, 0.440, 42.6, 1.231),
        "rt_nmpc_no_preview": (0.421, 0.631, 53.8, 1.751),
        "rt_nmpc_preview": (0.369, 0.533, 51.7, 1.371),
    },
}


def paper_reduction(config: str, row: str) -> dict[str, float]:
    """Percent reduction of each KPI of a Table 2 row against the paper's passive row."""
    t = TABLE2[config]
    return kpi.reduction_pct(dict(zip(KPIS, t["passive"], strict=True)),
                             dict(zip(KPIS, t[row], strict=True)))


@dataclass(frozen=True)
class ControllerPreset:
    """A model preset file: plant preset, NMPC settings, preview and model shape factor."""

    plant: str
    preview_s: float = field(default=0.025, metadata=rng(0.0, 1.0))
    backlash_shape_per_rad: float = field(default=1000.0, metadata=rng(1.0, 1e6))
    nmpc: NmpcSettings = field(default_factory=NmpcSettings)


def load_controller_preset(name_or_path: str) -> ControllerPreset:
    """`suv-in-wheel` etc. (nmpc/presets/) or a YAML file of the same keys."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = MODEL_PRESET_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            names = ", ".join(shipped_names(MODEL_PRESET_DIR))
            raise ConfigError("--config", "", f"one of {names} or a YAML file", name_or_path)
    return load_dataclass(ControllerPreset, read_yaml(path), str(path))


@dataclass
class StepRun:
    """One closed-loop run: body acceleration error on the 1 ms grid and the KPIs."""

    time: FloatArray
    accel_error: FloatArray
    corrections: FloatArray  # per control period, one column per axle controller
    kpis: dict[str, float]
    failures: int
    wall_s: float


def step_kpis(accel: FloatArray, error: FloatArray, dt: float = SUBSTEP_S) -> dict[str, float]:
    """Eqs 45-48 on the window: RMS and VDV of the error, RMS jerk, maximum error."""
    return {"rms_acc_error": kpi.rms(error), "vdv": kpi.vdv(error, dt),
            "rms_jerk": kpi.rms_jerk(accel, dt), "max_acc_error": kpi.max_abs(error)}


def run_step(preset: ControllerPreset, controlled: bool, preview: bool = True,
             speed_kmh: float = STEP_SPEED_KMH, height_m: float = STEP_HEIGHT_M,
             plant_file: str | None = None) -> StepRun:
    """The symmetric step test of one layout, passive or with the NMPC."""
    from gateway.tools.suv_bridge import model_from_plant, state_from_plant
    from nmpc.suv import SuvController
    from sim import road as roads
    from sim import suv
    from sim import vehicle as veh
    from sim.params import load_preset
    from sim.road import EffectiveRoad

    s = preset.nmpc
    n_sub = round(s.loop_dt / SUBSTEP_S)
    if abs(n_sub * SUBSTEP_S - s.loop_dt) > 1e-9:
        raise ConfigError("--config", "nmpc.loop_dt", "a multiple of 1 ms", s.loop_dt)
    p = load_preset(plant_file or preset.plant)
    p = replace(p, integration=replace(p.integration, step_s=s.loop_dt, substeps=n_sub))
    lay = suv.layout_of(p)
    road = EffectiveRoad(roads.step(STEP_STATION_M + 40.0, 0.005, STEP_STATION_M, height_m,
                                    "both", 0.0), p.envelope)
    v0 = speed_kmh / 3.6
    a, b = p.geometry.cg_to_front_m, p.geometry.cg_to_rear_m
    station0 = STEP_STATION_M - a - LEAD_S * v0
    car = suv.SuvVehicle(p, road, suv.initial_state(p, station0, v0, 0.0))
    t_front = LEAD_S
    t_rear = LEAD_S + (a + b) / v0
    n_steps = math.ceil((t_rear + WINDOW_AFTER_S + 0.05) / s.loop_dt)
    models = [model_from_plant(p, axle, preset.backlash_shape_per_rad) for axle in (0, 1)]
    ctrls = [SuvController(replace(s, budget_ms=1e4), m) for m in models] if controlled else []
    nodes = ctrls[0].preview_times() if ctrls else np.zeros(1)
    hold = np.minimum(nodes, preset.preview_s if preview else 0.0)  # eq 44
    corr = np.zeros(2)
    corr_log = np.zeros((n_steps, 2))
    speed = np.empty(n_steps * n_sub + 1)
    speed[0] = car.x[veh.VXB]
    failures = 0
    t0 = time.perf_counter()
    for k in range(n_steps):
        if ctrls:
            x = car.x
            stations = car.wheel_stations()[:, None] + x[veh.VXB] * hold[None, :]
            w, tb = road.sample(stations)
            prev = np.vstack((w, tb)).T
            for axle, (ctrl, model) in enumerate(zip(ctrls, models, strict=True)):
                res = ctrl.solve(state_from_plant(model, x, p), prev, np.zeros(0), 0.0,
                                 float(corr[axle]))
                corr[axle] = res.correction
                failures += not res.ok
            corr_log[k] = corr
        car.step(np.array([corr[m if lay.n_motors == 2 else m // 2]
                           for m in range(lay.n_motors)]))
        speed[k * n_sub + 1:(k + 1) * n_sub + 1] = car.traj[veh.VXB]
    wall = time.perf_counter() - t0
    accel = np.diff(speed) / SUBSTEP_S
    t: FloatArray = (np.arange(accel.size, dtype=np.float64) + 0.5) * SUBSTEP_S
    err = accel - suv.reference_accel(p, 0.0, 0.5 * (speed[1:] + speed[:-1]))
    win = (t >= t_front - WINDOW_BEFORE_S) & (t <= t_rear + WINDOW_AFTER_S)
    return StepRun(t, err, corr_log, step_kpis(accel[win], err[win]), failures, wall)


def paper_step(configs: tuple[str, ...] = CONFIGS, preview: bool = True,
               speed_kmh: float = STEP_SPEED_KMH,
               progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run passive and NMPC for each configuration; the table rows and the raw KPIs."""
    rows: list[dict[str, Any]] = []
    runs: dict[str, Any] = {}
    t_start = time.perf_counter()
    for i, name in enumerate(configs):
        preset = load_controller_preset(name if Path(name).suffix else f"suv-{name}")
        config = name if name in CONFIGS else preset.plant.removeprefix("suv-")
        out = {}
        for j, mode in enumerate(("passive", "nmpc")):
            if progress is not None:
                progress(f"paper-step: {config} {mode} ({2 * i + j + 1}/{2 * len(configs)}), "
                         f"{time.perf_counter() - t_start:.1f} s elapsed")
            out[mode] = run_step(preset, mode == "nmpc", preview, speed_kmh)
        row_key = "nmpc_preview" if preview else "nmpc_no_preview"
        paper = paper_reduction(config, row_key) if config in TABLE2 else {}
        paper_rt = paper_reduction(config, "rt_" + row_key) if config in TABLE2 else {}
        ours = kpi.reduction_pct(out["passive"].kpis, out["nmpc"].kpis)
        for k in KPIS:
            pas, ctl = out["passive"].kpis[k], out["nmpc"].kpis[k]
            rows.append({"configuration": config, "kpi": k, "passive": pas, "nmpc": ctl,
                         "reduction_pct": ours[k],
                         "paper_reduction_pct": paper.get(k, math.nan),
                         "paper_rt_reduction_pct": paper_rt.get(k, math.nan),
                         "paper_passive": TABLE2[config]["passive"][KPIS.index(k)]
                         if config in TABLE2 else math.nan})
        runs[config] = {m: {"kpis": r.kpis, "failures": r.failures, "wall_s": r.wall_s}
                        for m, r in out.items()}
    return {"test": {"step_height_m": STEP_HEIGHT_M, "speed_kmh": speed_kmh,
                     "torque_request_nm": 0.0, "symmetric": True, "preview": preview},
            "rows": rows, "runs": runs}


def format_table(result: dict[str, Any]) -> str:
    """The comparison as aligned text."""
    head = (f"{'configuration':<13} {'KPI':<14} {'passive':>8} {'NMPC':>8} {'ours %':>7} "
            f"{'paper %':>8} {'paper rt %':>10} {'paper passive':>13}")
    lines = [head, "-" * len(head)]
    for r in result["rows"]:
        lines.append(f"{r['configuration']:<13} {r['kpi']:<14} {r['passive']:8.3f} "
                     f"{r['nmpc']:8.3f} {r['reduction_pct']:7.1f} "
                     f"{r['paper_reduction_pct']:8.1f} {r['paper_rt_reduction_pct']:10.1f} "
                     f"{r['paper_passive']:13.3f}")
    return "\n".join(lines)


def add_subparser(subparsers: Any) -> None:
    """Register `study` with its `paper-step` subcommand."""
    study = subparsers.add_parser(
        "study",
        description="Offline studies that reproduce the paper's simulations in this process "
                    "(no CAN bus): see `quadgw study paper-step --help` and "
                    "`quadgw study robustness --help`.")
    sub = study.add_subparsers(dest="study", metavar="STUDY", required=True)
    p = sub.add_parser(
        "paper-step", help="the symmetric 20 mm road step on the paper's SUV, three layouts",
        description="Run the paper's scenario 1 (a 20 mm positive step under both tracks, "
                    "from 40 km/h, zero torque demand, Sections 4.2 and 5.2) on the SUV of "
                    "Table 1 in its In-wheel, 4 on-board and 2 on-board layouts (plant "
                    "presets sim/presets/suv-*.yaml), passive and with the road-preview "
                    "NMPC (model presets nmpc/presets/suv-*.yaml, the real-time settings of "
                    "Section 6.1). Prints each KPI of eqs 45-48 passive and controlled, our "
                    "reduction, and the paper's Table 2 reductions with its simulation "
                    "settings ('paper %') and its real-time settings ('paper rt %'). KPI "
                    "window: 0.05 s before the front wheels reach the step to 1 s after the "
                    "rear wheels do; acceleration on a 1 ms grid. Progress lines go to "
                    "stderr.",
        epilog="Example: quadgw study paper-step --json > paper_step.json")
    p.add_argument("--config", action="append", metavar="NAME|FILE",
                   help=f"configuration ({', '.join(CONFIGS)}) or a model preset YAML; "
                        "repeat for several (default: all three)")
    p.add_argument("--speed-kmh", type=float, default=STEP_SPEED_KMH,
                   help="initial speed (default: %(default)s; Table 2 is for 40)")
    p.add_argument("--no-preview", action="store_true",
                   help="the reactive NMPC(w/o prev): the road held at the wheels (compared "
                        "with the paper's NMPC(w/o prev) rows)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_cli)
    robustness_report.add_parser(sub)


def run_cli(args: argparse.Namespace) -> int:
    """Handler of `quadgw study paper-step`."""
    if not 5.0 <= args.speed_kmh <= 150.0:
        raise ConfigError("--speed-kmh", "", "a speed in [5, 150] km/h", args.speed_kmh)
    configs = tuple(args.config or CONFIGS)
    result = paper_step(configs, not args.no_preview, args.speed_kmh,
                        progress=lambda line: print(line, file=sys.stderr, flush=True))
    if args.json:
        print(json.dumps(result, indent=2, allow_nan=True))
    else:
        print(format_table(result))
    return 0
