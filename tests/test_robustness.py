"""`quadgw study robustness`: the matrix, its outputs' shapes, and a small matrix in lockstep
in which no cell may be harmed."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from gateway.cli import main
from gateway.common.schema import ConfigError
from gateway.tools import kpi
from gateway.tools.robustness import (
    HARM_PCT,
    BumpSpec,
    Cell,
    CellResult,
    RobustSetup,
    bump_scenario,
    default_matrix,
    load_matrix,
    run_matrix,
)
from gateway.tools.robustness_report import heatmap, to_json, write_csv
from gateway.tools.runner import RunOutcome


def _result(scenario: str, plant: str, set_: str, factor: float) -> CellResult:
    passive = dict.fromkeys(kpi.KPI_KEYS, 1.0)
    nmpc = {k: factor for k in kpi.KPI_KEYS}
    return CellResult(Cell(scenario, plant, set_), RunOutcome(passive, speed_event_kmh=30.0),
                      RunOutcome(nmpc, speed_event_kmh=30.0))


def test_default_matrix_is_the_documented_one() -> None:
    m = default_matrix()
    assert len(m.cells) == 46
    assert {c.set for c in m.cells} == {"training", "held-out"}
    assert sum(c.set == "training" for c in m.cells) == 14
    for c in m.cells:
        assert c.scenario in m.scenarios and c.plant in m.plants
    assert m.plants["delay-120ms"] == {"inverter.delay_s": 0.12}


def test_generated_bump_enters_at_the_target_speed_after_the_release() -> None:
    scen = bump_scenario(BumpSpec(0.03, 0.25, 30.0))
    phases = scen.spec.driver
    assert [p.comfort_enable for p in phases] == [False, False, True]
    assert phases[0].until_speed_kmh == 30.0
    road = scen.spec.road
    assert road.height_m == 0.03 and road.length_m == 0.25
    assert scen.spec.event_start_m < road.start_m < scen.spec.event_end_m
    assert scen.route.station[-1] > scen.spec.event_end_m


@pytest.mark.parametrize("speed_kmh", [45.0, 60.0])
def test_generated_bump_route_covers_the_whole_drive(speed_kmh: float) -> None:
    """At the fastest speeds a matrix allows, the car coasts past 120 m before the run
    ends: the route must be longer than the drive (a shorter one is an error)."""
    scen = bump_scenario(BumpSpec(0.015, 0.6, speed_kmh))
    top = speed_kmh / 3.6
    assert scen.route.station[-1] > scen.spec.start_station_m + top * scen.spec.duration_s


def test_harm_and_summary() -> None:
    results = [_result("a", "nominal", "training", 0.8), _result("b", "nominal", "held-out", 1.02),
               _result("c", "x", "held-out", 1.0 + HARM_PCT / 200)]
    assert [r.harmed for r in results] == [False, True, False]
    out = to_json(results)
    assert out["harm_cells"] == 1
    assert out["summary"]["min_reduction_pct"]["rms_acc_error"] == pytest.approx(-2.0)
    assert out["summary"]["median_reduction_pct"]["vdv"] == pytest.approx(-HARM_PCT / 2)
    assert out["training"]["cells"] == 1 and out["held_out"]["cells"] == 2
    cell = out["cells"][0]
    assert set(cell) >= {"scenario", "plant", "set", "passive", "nmpc", "reduction_pct"}
    assert cell["reduction_pct"]["rms_acc_error"] == pytest.approx(20.0)
    json.dumps(out, allow_nan=False)


def test_csv_and_heatmap(tmp_path: Path) -> None:
    results = [_result("a", "nominal", "training", 0.8), _result("b", "heavy", "held-out", 1.1)]
    write_csv(results, tmp_path / "robustness.csv")
    with (tmp_path / "robustness.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["scenario"] for r in rows] == ["a", "b"]
    assert [r["harmed"] for r in rows] == ["0", "1"]
    assert math.isclose(float(rows[1]["red_pct.vdv"]), -10.0)
    heatmap(results, tmp_path / "robustness.png")
    assert (tmp_path / "robustness.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(("text", "key"), [
    ("scenarios: {}\n", "scenarios"),
    ("scenarios: {a: step}\ncells: [{scenario: b, plant: nominal}]\n", "cells[0].scenario"),
    ("scenarios: {a: step}\ncells: [{scenario: a, plant: heavy}]\n", "cells[0].plant"),
    ("scenarios: {a: step}\ncells: [{scenario: a, plant: nominal, set: test}]\n", "cells[0].set"),
    ("scenarios: {a: {bump: {height_m: 0.03}}}\n", "scenarios.a"),
    ("scenarios: {a: step}\nplants: {p: {mass_kg: heavy}}\n", "plants.p"),
    ("scenarios: {a: step}\nroads: 1\n", "roads"),
])
def test_a_bad_matrix_file_names_its_key(tmp_path: Path, text: str, key: str) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_matrix(path)
    assert err.value.key == key


def test_a_bad_matrix_is_one_line_and_exit_2(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("scenarios: {a: step}\ncells: [{scenario: a, plant: heavy}]\n")
    assert main(["study", "robustness", "--matrix", str(path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cells[0].plant" in err[0]


SMALL = """\
scenarios:
  bump-3x25cm-30kmh: {bump: {height_m: 0.03, length_m: 0.25, speed_kmh: 30}}
plants:
  mass-665kg: {mass_kg: 665}
cells:
  - {scenario: bump-3x25cm-30kmh, plant: nominal, set: training}
  - {scenario: bump-3x25cm-30kmh, plant: mass-665kg, set: held-out}
"""


@pytest.mark.slow
def test_small_matrix_in_lockstep_harms_no_cell(tmp_path: Path) -> None:
    from gateway.config import load_config
    from sim.params import load_params

    path = tmp_path / "m.yaml"
    path.write_text(SMALL)
    setup = RobustSetup(load_config(None), load_params(None), load_matrix(path))
    results = run_matrix(setup, jobs=1)
    for r in results:
        assert not r.harmed, (r.cell, r.reduction)
        assert r.reduction["rms_acc_error"] > 0.0
        assert abs(r.passive.speed_event_kmh - r.nmpc.speed_event_kmh) < 0.2


class _Stop(Exception):
    """Raised by the stand-in of run_matrix with the setup the command built."""


def test_count_lead_in_reaches_the_cells_bound(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    import gateway.tools.bound as bound_mod
    from gateway.tools import robustness, robustness_report

    def stop(setup: RobustSetup, **_: object) -> None:
        raise _Stop(setup)

    monkeypatch.setattr(robustness_report, "run_matrix", stop)
    path = tmp_path / "m.yaml"
    path.write_text(SMALL)
    with pytest.raises(_Stop) as got:
        main(["study", "robustness", "--matrix", str(path), "--out", str(tmp_path),
              "--bound", "--count-lead-in"])
    setup = got.value.args[0]
    assert setup.with_bound and setup.bound_lead_in
    asked: list[bool] = []

    def fake(*_: object, lead_in: bool = False, **__: object) -> Any:
        asked.append(lead_in)
        return SimpleNamespace(bound=SimpleNamespace(kpis={"rms_acc_error": 0.5}))

    monkeypatch.setattr(bound_mod, "compute_bounds", fake)
    cell = setup.matrix.cells[0]
    plant, scen = robustness.cell_inputs(setup, cell)
    assert robustness._bound(setup, scen, plant) == {"rms_acc_error": 0.5}
    assert asked == [True]


def test_the_shipped_matrices_load_by_name_with_their_scenario_files() -> None:
    """Each matrix of `sim/matrices` loads by its name; a scenario file it names lies
    beside it and builds; every cell names a scenario and a plant of its own matrix."""
    from gateway.tools.robustness import MATRIX_DIR, list_matrices, load_matrix
    from sim.scenario import load_scenario

    names = list_matrices()
    assert {"fourth", "fifth", "sixth", "ninth", "drivetrain-variants", "iso-pullaway",
            "coasting"} <= set(names)
    for name in names:
        m = load_matrix(name)
        assert m.cells and {c.scenario for c in m.cells} <= set(m.scenarios)
        assert {c.plant for c in m.cells} <= set(m.plants)
        for scen in m.scenarios.values():
            if isinstance(scen, str) and scen.endswith(".yaml"):
                assert Path(scen).parent == MATRIX_DIR / "scenarios"
                assert load_scenario(scen).spec.event_end_m > 0.0
    with pytest.raises(ConfigError, match="one of: coasting"):
        load_matrix("no-such-matrix")
