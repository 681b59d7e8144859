"""`quadgw sweep`: sensitivity of the KPI reductions to plant parameters (paper Section 5).

As in the paper's Sections 5.4-5.5 (Figs 14-15), one plant parameter is varied at a time
and the NMPC's percent reduction of each KPI against the passive vehicle is reported per
value. Here the controller stays as configured (weights and prediction model nominal, as
the paper keeps the weights across the backlash sweep of Fig. 15): the sweep measures
robustness to a plant that differs from the model. For each value the passive and the
NMPC closed loop run on the changed plant with the same sensor seed.

Named parameters map to `sim.params.PlantParams` paths (any other dotted path works
too); `speed` changes the scenario instead: its target speed (the driver phases'
`until_speed_kmh`) and, when it starts moving, its initial speed. Writes `sweep.csv`
(one row per value) and `sweep.png` (reduction vs value, one panel per parameter).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gateway.common.schema import ConfigError
from gateway.config import GatewayConfig
from gateway.tools import kpi
from gateway.tools import runner as study
from gateway.tools.runner import RunOutcome

if TYPE_CHECKING:
    from sim.params import PlantParams
    from sim.scenario import Scenario


SPEED = "speed"


@dataclass(frozen=True)
class SweepParam:
    """A named sweep parameter: where it lives, its unit, default values (x nominal)."""

    name: str
    path: str  # dotted PlantParams path, or "speed" for the scenario's speed
    unit: str
    label: str
    factors: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0)


# The swept parameters, in order (paper Section 5.4: tau_m, J_eq, k_hs, 2 alpha; plus the
# pure delay, the mass and the speed of Section 5.3).
PARAMS: dict[str, SweepParam] = {p.name: p for p in (
    SweepParam("motor_lag", "inverter.lag_s", "s", "motor lag tau_m",
               (0.25, 0.5, 1.0, 1.5, 2.0)),
    SweepParam("pure_delay", "inverter.delay_s", "s", "powertrain pure delay",
               (0.0, 0.5, 1.0, 1.5, 2.0)),
    SweepParam("mass", "mass.total_kg", "kg", "total mass", (0.85, 1.0, 1.15, 1.3)),
    SweepParam("drivetrain_inertia", "drivetrain.motor_inertia_kgm2", "kg m^2",
               "motor rotor inertia J_m"),
    SweepParam("halfshaft_stiffness", "drivetrain.halfshaft_stiffness_nm_rad", "N m/rad",
               "half-shaft stiffness k_hs", (2 / 3, 1.0, 4 / 3, 5 / 3)),
    SweepParam("backlash", "drivetrain.backlash_total_deg", "deg", "drivetrain backlash 2 alpha",
               (0.5, 1.0, 2.0, 3.0, 5.0)),
    SweepParam(SPEED, SPEED, "km/h", "scenario speed", (0.5, 2 / 3, 1.0, 4 / 3)),
)}


@dataclass(frozen=True)
class SweepSetup:
    """What every unit shares (pickled to the workers)."""

    cfg: GatewayConfig
    plant: PlantParams
    scenario: str = "zebra-bump"
    seed: int = 0


@dataclass(frozen=True)
class SweepUnit:
    """One value of one parameter: a passive and an NMPC run on the changed plant."""

    param: str
    path: str
    value: float


@dataclass(frozen=True)
class SweepRow:
    """One row of the table."""

    param: str
    path: str
    value: float
    unit: str
    passive: RunOutcome
    nmpc: RunOutcome

    @property
    def reduction(self) -> dict[str, float]:
        """Percent reduction of each KPI by the NMPC against passive."""
        return kpi.reduction_pct(self.passive.kpis, self.nmpc.kpis)


def resolve(name: str) -> SweepParam:
    """A named parameter or a dotted PlantParams path; ConfigError if neither."""
    if name in PARAMS:
        return PARAMS[name]
    if "." in name:
        return SweepParam(name, name, "", name)
    raise ConfigError("--param", name, "one of " + ", ".join(PARAMS)
                      + " or a dotted plant parameter path (e.g. inverter.lag_s)")


def nominal(param: SweepParam, plant: PlantParams, scenario: Scenario) -> float:
    """The parameter's value in the unchanged plant (or scenario)."""
    if param.path == SPEED:
        return scenario_speed(scenario)
    obj = plant
    for part in param.path.split("."):
        if not dataclasses.is_dataclass(obj) or not hasattr(obj, part):
            raise ConfigError("--param", param.path, "a path of sim.params.PlantParams")
        obj = getattr(obj, part)
    if isinstance(obj, bool) or not isinstance(obj, int | float):
        raise ConfigError("--param", param.path, "a numeric plant parameter",
                          type(obj).__name__)
    return float(obj)


def with_plant_value(plant: PlantParams, path: str, value: float) -> PlantParams:
    """`plant` with the parameter at `path` set to `value`, range-checked like the YAML."""
    from gateway.common.schema import load_dataclass
    from sim.params import PlantParams

    def set_in(obj: Any, parts: list[str]) -> Any:
        head = parts[0]
        new = value if len(parts) == 1 else set_in(getattr(obj, head), parts[1:])
        if len(parts) == 1 and isinstance(getattr(obj, head), int):
            new = int(value) if float(value).is_integer() else value
        return replace(obj, **{head: new})

    changed = set_in(plant, path.split("."))
    checked = load_dataclass(PlantParams, dataclasses.asdict(changed), f"--param {path}")
    if checked.sprung_kg <= 0.0:
        raise ConfigError(f"--param {path}", "mass.total_kg", "more than the unsprung masses",
                          value)
    return checked


def scenario_speed(scen: Scenario) -> float:
    """The scenario's speed [km/h]: the driver's target, else the initial speed."""
    for ph in scen.driver:
        if ph.until_speed_kmh is not None:
            return float(ph.until_speed_kmh)
    if scen.spec.initial_speed_kmh > 0:
        return float(scen.spec.initial_speed_kmh)
    raise ConfigError(scen.source, "driver", "a target speed (until_speed_kmh) or an "
                      "initial speed to vary")


def with_speed(scen: Scenario, kmh: float) -> Scenario:
    """The scenario at another speed; the duration grows so the slower car still gets past
    the event (the road, the route and the KPI window in stations are unchanged)."""
    ref = scenario_speed(scen)
    if not 0.0 < kmh <= 150.0:
        raise ConfigError("--values", SPEED, "speeds in (0, 150] km/h", kmh)
    spec = scen.spec
    phases = tuple(replace(ph, until_speed_kmh=kmh) if ph.until_speed_kmh is not None else ph
                   for ph in spec.driver)
    initial = kmh if spec.initial_speed_kmh > 0 else 0.0
    new = replace(spec, driver=phases, initial_speed_kmh=initial,
                  duration_s=spec.duration_s * max(1.0, ref / kmh))
    return replace(scen, spec=new)


def variant(setup: SweepSetup, unit: SweepUnit) -> tuple[PlantParams, Scenario]:
    """(plant, scenario) for one unit."""
    scen = study.scenario(setup.scenario)
    if unit.path == SPEED:
        return setup.plant, with_speed(scen, unit.value)
    return with_plant_value(setup.plant, unit.path, unit.value), scen


def evaluate_unit(setup: SweepSetup, unit: SweepUnit) -> tuple[RunOutcome, RunOutcome]:
    """Passive and NMPC closed loop on the changed plant (NaN KPIs if a run fails)."""
    outs = []
    for cfg in (study.passive(setup.cfg), setup.cfg):
        try:
            plant, scen = variant(setup, unit)
            outs.append(study.closed_loop(cfg, scen, plant, setup.seed))
        except Exception as exc:  # report the value as failed, keep the sweep going
            outs.append(RunOutcome.failed(exc))
    return outs[0], outs[1]


def plan(setup: SweepSetup, params: Sequence[str],
         values: Sequence[float] | None = None) -> list[SweepUnit]:
    """The units: `values` for one parameter, else each one's defaults x nominal."""
    scen = study.scenario(setup.scenario)
    units = []
    for name in params:
        p = resolve(name)
        base = nominal(p, setup.plant, scen)
        vals = values if values is not None else [round(f * base, 12) for f in p.factors]
        for v in vals:
            u = SweepUnit(p.name, p.path, float(v))
            variant(setup, u)  # a bad value fails here, before any run
            units.append(u)
    return units


def sweep(setup: SweepSetup, units: Sequence[SweepUnit], *, jobs: int | None = None,
          scheduler: Any = None, progress: study.Progress | None = None) -> list[SweepRow]:
    """Run every unit (passive + NMPC each) and return the table rows in unit order."""
    study.prepare(setup.cfg)
    outs = study.parallel_map(evaluate_unit, setup, units, jobs=jobs, scheduler=scheduler,
                              progress=progress)
    return [SweepRow(u.param, u.path, u.value, _unit(u.param), p, n)
            for u, (p, n) in zip(units, outs, strict=True)]


def _unit(name: str) -> str:
    return PARAMS[name].unit if name in PARAMS else ""


# Output ----------------------------------------------------------------------------------
def csv_header() -> list[str]:
    """Columns of sweep.csv: the reductions first, then the KPIs behind them."""
    return (["param", "path", "value", "unit"] + [f"red_pct.{k}" for k in kpi.KPI_KEYS]
            + [f"passive.{k}" for k in kpi.KPI_KEYS] + [f"nmpc.{k}" for k in kpi.KPI_KEYS]
            + ["nmpc_failures", "speed_at_event_kmh"])


def write_csv(rows: Sequence[SweepRow], path: Path) -> None:
    """sweep.csv: one row per swept value, numbers in full precision."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(csv_header())
        for r in rows:
            red = r.reduction
            w.writerow([r.param, r.path, repr(r.value), r.unit]
                       + [repr(red[k]) for k in kpi.KPI_KEYS]
                       + [repr(r.passive.kpis[k]) for k in kpi.KPI_KEYS]
                       + [repr(r.nmpc.kpis[k]) for k in kpi.KPI_KEYS]
                       + [str(r.nmpc.failures), repr(r.nmpc.speed_event_kmh)])


_SHORT = {"rms_acc_error": "RMS acc", "vdv": "VDV", "rms_jerk": "RMS jerk",
          "max_acc_error": "max acc", "rms_wheel_acc_error": "RMS wheel",
          "rms_speed_osc": "RMS v osc", "p2p_speed_osc": "p2p v osc"}


def table(rows: Sequence[SweepRow]) -> str:
    """The printed table: KPI reductions [%] by the NMPC per parameter value."""
    head = f"{'param':<20}{'value':>11}" + "".join(f"{_SHORT[k]:>11}" for k in kpi.KPI_KEYS)
    lines = ["KPI reduction by the NMPC vs passive [%] (paper Section 5; plant varied, "
             "controller nominal)", head]
    for r in rows:
        red = r.reduction
        lines.append(f"{r.param:<20}{r.value:>11.4g}"
                     + "".join(f"{red[k]:>11.1f}" for k in kpi.KPI_KEYS))
    return "\n".join(lines)


def plot(rows: Sequence[SweepRow], path: Path, nominals: dict[str, float] | None = None,
         dpi: int = 110) -> None:
    """sweep.png in the style of the paper's Fig. 14: reduction [%] against each value.

    The four KPIs of eqs 45-48 are drawn solid, the wheel and speed KPIs dashed.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    params = list(dict.fromkeys(r.param for r in rows))
    if not params:
        raise ValueError("nothing to plot")
    ncol = min(len(params), 4)
    nrow = math.ceil(len(params) / ncol)
    fig = Figure(figsize=(max(3.6 * ncol, 7.0), 3.0 * nrow + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrow, ncol, squeeze=False)
    paper = {"rms_acc_error", "vdv", "rms_jerk", "max_acc_error"}
    for ax, name in zip(axes.flat, params, strict=False):
        sel = sorted((r for r in rows if r.param == name), key=lambda r: r.value)
        x = [r.value for r in sel]
        for k in kpi.KPI_KEYS:
            ax.plot(x, [r.reduction[k] for r in sel], marker="o", ms=3,
                    ls="-" if k in paper else "--", lw=1.4 if k in paper else 0.9,
                    label=_SHORT[k])
        ax.axhline(0.0, color="k", lw=0.6)
        if nominals and name in nominals:
            ax.axvline(nominals[name], color="grey", ls=":", lw=0.8)
        unit = _unit(name)
        ax.set_xlabel(f"{PARAMS[name].label if name in PARAMS else name}"
                      + (f" [{unit}]" if unit else ""))
        ax.set_ylabel("reduction vs passive [%]")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(params):]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 2 * ncol + 2),
               fontsize=8)
    fig.savefig(path, dpi=dpi)


# CLI -------------------------------------------------------------------------------------
def add_subparser(sub: Any) -> None:
    """Register the `sweep` subcommand."""
    p = sub.add_parser(
        "sweep",
        description="Vary one plant parameter (or, with --all, each of the parameters below), run "
                    "the passive and the NMPC closed loop on the changed plant with the "
                    "controller unchanged, and write OUT/sweep.csv and OUT/sweep.png (KPI "
                    "reductions vs value, paper Fig. 14 style). Parameters: "
                    + ", ".join(PARAMS) + ", or a dotted plant parameter path.")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--param", metavar="NAME", help="the parameter to vary")
    what.add_argument("--all", action="store_true",
                      help="each named parameter at its default values (x nominal)")
    p.add_argument("--values", metavar="V1,V2,...",
                   help="values of --param (or LO:HI:N log-spaced); default: "
                        "its default factors x the nominal value")
    p.add_argument("--scenario", default="zebra-bump", metavar="NAME",
                   help="scenario name or YAML file (default zebra-bump)")
    p.add_argument("--seed", type=int, default=0, help="sensor seed of every run (default 0)")
    study.add_study_arguments(p, "out/sweep")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.common import log as glog
    from gateway.config import load_config
    from sim.params import load_params

    glog.setup("warning")
    if args.scheduler:
        study.require_dask()  # before any work: a plain install has no Dask client
    if args.all and args.values:
        raise ConfigError("--values", "", "no --values with --all (each parameter has its own)")
    cfg = load_config(args.config)
    setup = SweepSetup(cfg, load_params(args.plant_params), args.scenario, args.seed)
    names = list(PARAMS) if args.all else [args.param]
    values = study.parse_floats(args.values, "--values") if args.values else None
    units = plan(setup, names, values)
    scen = study.scenario(setup.scenario)
    nominals = {resolve(n).name: nominal(resolve(n), setup.plant, scen) for n in names}
    _err(f"sweep: {len(units)} values x (passive + NMPC) on {setup.scenario}")
    rows = sweep(setup, units, jobs=args.jobs, scheduler=args.scheduler,
                 progress=lambda d, n, e: _err(study.progress_line("sweep", d, n, e)))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "sweep.csv")
    plot(rows, out / "sweep.png", nominals)
    for r in rows:
        for label, run in (("passive", r.passive), ("NMPC", r.nmpc)):
            for w in run.warnings:
                _err(f"sweep: warning: {r.param}={r.value:g}, {label}: {w}")
    print(table(rows))
    print(f"table: {out / 'sweep.csv'}\nplot: {out / 'sweep.png'}")
    return 0


def _err(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
