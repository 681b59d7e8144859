"""`quadgw study robustness`: passive and NMPC over a matrix of scenarios x plant variants.

A controller is judged on cases it was not tuned on. The matrix crosses road events
(generated bumps of several heights and lengths, entered at several speeds with the
comfort function switched on after the driver's torque release, so that the passive and
the controlled car enter at the same speed; the shipped step, asymmetric step, random road
and tip-in) with plant variants the controller does not know (pure delay, motor lag and
mass off their nominal values). Every cell belongs to the `training` set (the only cells
weights may be tuned on) or the `held-out` set (reported on its own).

A cell is harmed when the NMPC makes rms_acc_error or vdv more than `HARM_PCT` worse than
passive. The runs are the lockstep closed loop of `gateway.tools.runner`, in parallel on
local processes or on a Dask cluster.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import sim
from gateway.common.schema import ConfigError, read_yaml, shipped_names, shipped_or_file
from gateway.config import GatewayConfig
from gateway.tools import kpi
from gateway.tools import runner as study
from gateway.tools.runner import RunOutcome

if TYPE_CHECKING:
    from sim.params import PlantParams
    from sim.scenario import Scenario


MATRIX_DIR = Path(sim.__file__).parent / "matrices"  # the shipped matrices
HARM_PCT = 1.0  # a KPI this much worse than passive marks the cell harmed
JUDGED = ("rms_acc_error", "vdv")
SETS = ("training", "held-out")

# Plant parameter shorthands of the matrix file (any dotted sim.params path works too).
PLANT_KEYS = {"pure_delay_s": "inverter.delay_s", "lag_s": "inverter.lag_s",
              "mass_kg": "mass.total_kg"}

ACCEL_M_S2 = 2.8       # the generated bumps' drive-up: full torque to the target speed
RELEASE_S = 1.8        # then the torque release settles (ramp, pure delay, lag) this long
ENABLE_LEAD_S = 0.7    # comfort function on this long before the KPI window
WINDOW_AFTER_S = 1.2   # the window ends this long after the rear wheels leave the bump
CG_TO_REAR_M = 0.726   # nominal vehicle: where the rear wheels are behind the CG


@dataclass(frozen=True)
class BumpSpec:
    """A generated speed bump crossed at a target speed (late comfort enable)."""

    height_m: float
    length_m: float
    speed_kmh: float


@dataclass(frozen=True)
class Cell:
    """One scenario on one plant variant, in the training or the held-out set."""

    scenario: str
    plant: str
    set: str = "held-out"


@dataclass(frozen=True)
class Matrix:
    """Named scenarios (a shipped name / file, or a `BumpSpec`), named plant variants
    (dotted parameter path -> value) and the cells that cross them."""

    scenarios: Mapping[str, str | BumpSpec]
    plants: Mapping[str, Mapping[str, float]]
    cells: tuple[Cell, ...]


def check_matrix(m: Matrix, src: str) -> Matrix:
    """`m`, after checking that every cell names a scenario, a plant and a set of it."""
    for i, c in enumerate(m.cells):
        if c.scenario not in m.scenarios:
            raise ConfigError(src, f"cells[{i}].scenario", "a scenario of the matrix", c.scenario)
        if c.plant not in m.plants:
            raise ConfigError(src, f"cells[{i}].plant", "a plant of the matrix", c.plant)
        if c.set not in SETS:
            raise ConfigError(src, f"cells[{i}].set", " or ".join(SETS), c.set)
    return m


@dataclass(frozen=True)
class CellResult:
    """The passive and the NMPC run of one cell (and the bound's KPIs, when asked)."""

    cell: Cell
    passive: RunOutcome
    nmpc: RunOutcome
    bound: dict[str, float] | None = None

    @property
    def reduction(self) -> dict[str, float]:
        """Percent reduction of each KPI by the NMPC against passive."""
        return kpi.reduction_pct(self.passive.kpis, self.nmpc.kpis)

    @property
    def harmed(self) -> bool:
        """rms_acc_error or vdv more than HARM_PCT worse than passive (or not finite)."""
        red = self.reduction
        return any(not math.isfinite(red[k]) or red[k] < -HARM_PCT for k in JUDGED)


def bump_name(b: BumpSpec) -> str:
    """`bump-3x25cm-30kmh`."""
    return f"bump-{b.height_m * 100:g}x{b.length_m * 100:g}cm-{b.speed_kmh:g}kmh"


def default_matrix() -> Matrix:
    """The packaged matrix (46 cells; the README lists it and its split).

    Training: the 25 cm bumps on the nominal plant at every height and speed, the step,
    and the 3 cm x 25 cm bump at 30 km/h on four plant variants (pure delay 80 and 120 ms,
    lag 192 ms, mass 665 kg). Held out: the 40 cm bumps, the asymmetric step, the random
    road, the tip-in, and every other plant-variant cell (lag 128 ms and mass 443 kg
    entirely, and the other variants on the 4 cm x 40 cm bump at 15 km/h, the step and
    the random road).
    """
    scenarios: dict[str, str | BumpSpec] = {}
    bumps = [BumpSpec(h, length, v) for h in (0.02, 0.03, 0.04) for length in (0.25, 0.40)
             for v in (15.0, 30.0, 40.0)]
    for b in bumps:
        scenarios[bump_name(b)] = b
    for name in ("step", "step-asym", "iso8608-c", "tip-in"):
        scenarios[name] = name
    plants: dict[str, dict[str, float]] = {
        "nominal": {}, "delay-80ms": {"inverter.delay_s": 0.08},
        "delay-120ms": {"inverter.delay_s": 0.12}, "lag-128ms": {"inverter.lag_s": 0.128},
        "lag-192ms": {"inverter.lag_s": 0.192}, "mass-443kg": {"mass.total_kg": 443.0},
        "mass-665kg": {"mass.total_kg": 665.0}}
    cells = [Cell(bump_name(b), "nominal", "training" if b.length_m == 0.25 else "held-out")
             for b in bumps]
    cells += [Cell("step", "nominal", "training")]
    cells += [Cell(n, "nominal", "held-out") for n in ("step-asym", "iso8608-c", "tip-in")]
    trained_variants = ("delay-80ms", "delay-120ms", "lag-192ms", "mass-665kg")
    for plant in plants:
        if plant == "nominal":
            continue
        for scen in ("bump-3x25cm-30kmh", "bump-4x40cm-15kmh", "step", "iso8608-c"):
            train = plant in trained_variants and scen == "bump-3x25cm-30kmh"
            cells.append(Cell(scen, plant, "training" if train else "held-out"))
    return Matrix(scenarios, plants, tuple(cells))


def list_matrices() -> list[str]:
    """Names of the shipped matrices (`sim/matrices`)."""
    return shipped_names(MATRIX_DIR)


def load_matrix(name_or_path: str | Path) -> Matrix:
    """A matrix YAML, by path or shipped name (`list_matrices`): `scenarios` (name: shipped
    name / file, a relative file beside the matrix first, or {bump: {height_m, length_m,
    speed_kmh}}), `plants` (name: {dotted path or shorthand: value}), `cells` (a list of
    {scenario, plant, set}; default: every scenario on every plant, held out)."""
    path = shipped_or_file(name_or_path, MATRIX_DIR, "matrix")
    src = str(path)
    doc = read_yaml(path)
    if not isinstance(doc, dict):
        raise ConfigError(src, "", "a mapping with scenarios, plants and cells")
    unknown = sorted(set(doc) - {"scenarios", "plants", "cells"})
    if unknown:
        raise ConfigError(src, unknown[0], "one of scenarios, plants, cells")
    scenarios: dict[str, str | BumpSpec] = {}
    for name, value in _mapping(doc.get("scenarios"), src, "scenarios").items():
        scen = _scenario_entry(value, src, f"scenarios.{name}")
        if isinstance(scen, str) and Path(scen).suffix and not Path(scen).is_absolute() and (
                path.parent / scen).exists():
            scen = str(path.parent / scen)  # a file beside the matrix
        scenarios[str(name)] = scen
    plants: dict[str, dict[str, float]] = {"nominal": {}}
    raw_plants = doc.get("plants")
    for name, value in (_mapping(raw_plants, src, "plants") if raw_plants is not None
                        else {}).items():
        entry = _mapping(value or {}, src, f"plants.{name}")
        try:
            plants[str(name)] = {PLANT_KEYS.get(str(k), str(k)): float(v)
                                 for k, v in entry.items()}
        except (TypeError, ValueError):
            raise ConfigError(src, f"plants.{name}", "numeric parameter values") from None
    raw_cells = doc.get("cells")
    if raw_cells is None:
        cells = tuple(Cell(s, p) for p in plants for s in scenarios)
    elif isinstance(raw_cells, list):
        cells = tuple(_cell(c, src, i) for i, c in enumerate(raw_cells))
    else:
        raise ConfigError(src, "cells", "a list of {scenario, plant, set}")
    return check_matrix(Matrix(scenarios, plants, cells), src)


def _mapping(value: Any, src: str, key: str) -> Mapping[str, Any]:
    if not isinstance(value, dict) or not value:
        raise ConfigError(src, key, "a non-empty mapping")
    return value


def _scenario_entry(value: Any, src: str, key: str) -> str | BumpSpec:
    if isinstance(value, str):
        return value
    bump = value.get("bump") if isinstance(value, dict) else None
    if not isinstance(bump, dict) or set(bump) != {"height_m", "length_m", "speed_kmh"}:
        raise ConfigError(src, key, "a scenario name or file, or {bump: {height_m, "
                          "length_m, speed_kmh}}")
    try:
        spec = BumpSpec(*(float(bump[k]) for k in ("height_m", "length_m", "speed_kmh")))
    except (TypeError, ValueError):
        raise ConfigError(src, key, "numbers for height_m, length_m, speed_kmh") from None
    if not (0.0 < spec.height_m <= 0.2 and 0.05 <= spec.length_m <= 5.0
            and 5.0 <= spec.speed_kmh <= 60.0):
        raise ConfigError(src, key, "height_m in (0, 0.2], length_m in [0.05, 5], "
                          "speed_kmh in [5, 60]")
    return spec


def _cell(value: Any, src: str, i: int) -> Cell:
    if not isinstance(value, dict) or not {"scenario", "plant"} <= set(value):
        raise ConfigError(src, f"cells[{i}]", "{scenario, plant, set}")
    return Cell(str(value["scenario"]), str(value["plant"]), str(value.get("set", "held-out")))


def bump_scenario(b: BumpSpec) -> Scenario:
    """A generated scenario: full torque to the target speed from rest, the torque released
    to -1.5 N m, the comfort function on once the release has settled, then the bump; the
    KPI window as in zebra-bump-late-enable (equal entry speed for passive and NMPC)."""
    from sim.scenario import (
        DriverPhase,
        RoadSpec,
        ScenarioSpec,
        build_scenario,
        load_scenario,
    )

    v = b.speed_kmh / 3.6
    start = 10.0
    release_end = start + v * v / (2 * ACCEL_M_S2) + v * RELEASE_S
    bump = release_end + v * ENABLE_LEAD_S + 1.5
    event_end = bump + b.length_m + CG_TO_REAR_M + v * WINDOW_AFTER_S
    duration = v / ACCEL_M_S2 * 1.3 + (event_end - start) / v + 0.5
    base = load_scenario("zebra-bump-late-enable").spec
    spec = ScenarioSpec(
        name=bump_name(b), duration_s=round(duration, 2),
        event_start_m=bump - 1.5, event_end_m=event_end,
        description=f"{b.height_m * 100:g} cm x {b.length_m * 100:g} cm bump at "
                    f"{b.speed_kmh:g} km/h, comfort function on after the torque release",
        initial_speed_kmh=0.0, start_station_m=start,
        road=RoadSpec(kind="bump", start_m=bump, height_m=b.height_m, length_m=b.length_m,
                      ramp_m=min(0.075, 0.3 * b.length_m), sides="both"),
        route=replace(base.route, length_m=max(120.0, event_end + 30.0,
                                               start + v * duration + 10.0)),
        driver=(DriverPhase(57.0, until_speed_kmh=b.speed_kmh, comfort_enable=False),
                DriverPhase(-1.5, ramp_s=0.1, until_station_m=release_end,
                            comfort_enable=False),
                DriverPhase(-1.5, comfort_enable=True)))
    return build_scenario(spec, bump_name(b))


@dataclass(frozen=True)
class RobustSetup:
    """What every cell's run shares (pickled to the workers)."""

    cfg: GatewayConfig
    plant: PlantParams
    matrix: Matrix
    seed: int = 0
    with_bound: bool = False
    bound_lead_in: bool = False  # the bound counts the ride before the window too
    passive_cache: Mapping[tuple[str, str], RunOutcome] = field(default_factory=dict)


def cell_inputs(setup: RobustSetup, cell: Cell) -> tuple[PlantParams, Scenario]:
    """(plant parameters, scenario) of a cell."""
    from gateway.tools.sweep import with_plant_value

    plant = setup.plant
    for path, value in setup.matrix.plants[cell.plant].items():
        plant = with_plant_value(plant, path, value)
    ref = setup.matrix.scenarios[cell.scenario]
    scen = bump_scenario(ref) if isinstance(ref, BumpSpec) else study.scenario(ref)
    return plant, scen


def evaluate_cell(setup: RobustSetup, cell: Cell) -> CellResult:
    """Passive and NMPC closed loop of one cell (NaN KPIs for a run that fails)."""
    plant, scen = cell_inputs(setup, cell)
    outs: list[RunOutcome] = []
    cached = setup.passive_cache.get((cell.scenario, cell.plant))
    for cfg in (study.passive(setup.cfg), setup.cfg):
        if cfg.controller.kind == "passive" and cached is not None:
            outs.append(cached)
            continue
        try:
            outs.append(study.closed_loop(cfg, scen, plant, setup.seed))
        except Exception as exc:  # report the cell as failed, keep the study going
            outs.append(RunOutcome.failed(exc))
    return CellResult(cell, outs[0], outs[1], _bound(setup, scen, plant) if setup.with_bound
                      else None)


def _bound(setup: RobustSetup, scen: Scenario, plant: PlantParams) -> dict[str, float] | None:
    """The cell's physical bound's KPIs (None where the scenario has none, e.g. tip-in)."""
    from gateway.tools.bound import BoundError, compute_bounds

    try:
        return dict(compute_bounds(setup.cfg, scen, plant, setup.seed,
                                   lead_in=setup.bound_lead_in).bound.kpis)
    except BoundError:
        return None


def run_matrix(setup: RobustSetup, *, jobs: int | None = None, scheduler: Any = None,
               progress: study.Progress | None = None) -> list[CellResult]:
    """Every cell of the matrix, in matrix order."""
    study.prepare(setup.cfg)
    return study.parallel_map(evaluate_cell, setup, list(setup.matrix.cells), jobs=jobs,
                              scheduler=scheduler, progress=progress)


def summary(results: Sequence[CellResult]) -> dict[str, Any]:
    """`min_reduction_pct` and `median_reduction_pct` of the judged KPIs, and `harm_cells`."""
    out: dict[str, Any] = {"cells": len(results)}
    for name, fn in (("min_reduction_pct", np.min), ("median_reduction_pct", np.median)):
        out[name] = {k: (float(fn([r.reduction[k] for r in results])) if results
                         else math.nan) for k in JUDGED}
    out["harm_cells"] = sum(r.harmed for r in results)
    return out
