"""`quadgw tune --matrix`: the robust eq 49's ranking, tune.csv and best.yaml, and a small
matrix in lockstep through the command line (training chosen on, held out reported)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import yaml

from gateway.cli import main
from gateway.common.schema import ConfigError
from gateway.config import load_config
from gateway.tools import kpi
from gateway.tools import tune_matrix as tm
from gateway.tools.robustness import Cell, CellResult, Matrix, RobustSetup
from gateway.tools.runner import TUNABLE_NAMES, RunOutcome
from tests.test_robustness import SMALL  # one training and one held-out cell

CELLS = (Cell("a", "nominal", "training"), Cell("b", "nominal", "training"),
         Cell("c", "nominal", "training"))
MATRIX = Matrix({"a": "step", "b": "step", "c": "step"}, {"nominal": {}}, CELLS)
# Per r_du: each cell's NMPC/passive ratio of rms_acc_error and vdv. 1e-5: the best mean
# but cell c 3 % worse than passive; 1e-4: nothing harmed, a smaller mean; 1e-3: nothing
# harmed, the best mean of the unharmed points; 1e-2: NaN on one cell (a failed run).
RATIOS = {1e-5: (0.5, 0.5, 1.03), 1e-4: (0.9, 0.9, 0.99), 1e-3: (0.8, 0.85, 0.995),
          1e-2: (0.1, math.nan, 0.1)}


def _synthetic(setup: RobustSetup, unit: tm.MatrixUnit) -> RunOutcome:
    k = dict.fromkeys(kpi.KPI_KEYS, 2.0)
    if unit.point < 0:
        return RunOutcome(k)
    ratio = RATIOS[dict(unit.weights)["r_du"]][CELLS.index(unit.cell)]
    return RunOutcome({**k, "rms_acc_error": 2.0 * ratio, "vdv": 2.0 * ratio})


def _tuned() -> tm.MatrixTuneResult:
    setup = RobustSetup(load_config(None), None, MATRIX)  # type: ignore[arg-type]
    return tm.tune_matrix(setup, [{"r_du": r} for r in RATIOS], evaluate=_synthetic, jobs=1)


def test_harmed_cells_rank_before_the_mean_reduction() -> None:
    res = _tuned()
    by_rdu = {p.weights["r_du"]: p for p in res.points}
    assert by_rdu[1e-5].harm_cells == 1 and by_rdu[1e-4].harm_cells == 0
    assert by_rdu[1e-2].harm_cells == 1  # a failed run counts as harmed
    assert by_rdu[1e-5].score > by_rdu[1e-3].score > by_rdu[1e-4].score
    assert res.best.weights["r_du"] == 1e-3
    assert res.best.score == pytest.approx(100 * (1 - (0.8 + 0.85 + 0.995) / 3))


def test_cell_score_is_eq49_relative_to_passive() -> None:
    passive = RunOutcome({"rms_acc_error": 2.0, "vdv": 4.0})
    nmpc = RunOutcome({"rms_acc_error": 1.0, "vdv": 4.0})
    r = CellResult(CELLS[0], passive, nmpc)
    assert tm.cell_score(r, 1.0, 1.0) == pytest.approx(25.0)
    assert tm.cell_score(r, 1.0, 0.0) == pytest.approx(50.0)
    zero = CellResult(CELLS[0], RunOutcome({"rms_acc_error": 0.0, "vdv": 1.0}), nmpc)
    assert math.isnan(tm.cell_score(zero, 1.0, 1.0))


def test_invalid_points_and_weights_fail_before_any_run() -> None:
    setup = RobustSetup(load_config(None), None, MATRIX)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        tm.tune_matrix(setup, [{"corr_max": 40.0}], evaluate=_synthetic, jobs=1)
    with pytest.raises(ConfigError):
        tm.tune_matrix(setup, [{"r_du": 1e-4}], 0.0, 0.0, evaluate=_synthetic, jobs=1)


def test_csv_and_best_yaml(tmp_path: Path) -> None:
    res = _tuned()
    tm.write_csv(res, tmp_path / "tune.csv")
    with (tmp_path / "tune.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(RATIOS)
    assert set(TUNABLE_NAMES) <= set(rows[0])
    assert {r["r_du"]: int(r["harm_cells"]) for r in rows} == {
        repr(k): p.harm_cells for k, p in zip(RATIOS, res.points, strict=True)}
    assert float(rows[2]["c@nominal.red_pct.rms_acc_error"]) == pytest.approx(0.5)
    assert float(rows[2]["score_pct"]) == pytest.approx(res.best.score)
    (tmp_path / "best.yaml").write_text(tm.best_snippet(res))
    nmpc = load_config(tmp_path / "best.yaml").controller.nmpc
    assert nmpc.r_du == 1e-3
    assert yaml.safe_load((tmp_path / "best.yaml").read_text())["controller"]["nmpc"][
        "lash_rate_weight"] == load_config(None).controller.nmpc.lash_rate_weight




@pytest.mark.slow
def test_small_matrix_through_the_command_line(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(SMALL)
    out = tmp_path / "out"
    assert main(["tune", "--matrix", str(path), "--grid", "r_du=3e-4,3e-2", "--jobs", "1",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "chosen on (1 cells): harm_cells 0" in text
    assert "held out, not used for the choice (1 cells): harm_cells 0" in text
    with (out / "tune.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["r_du"]) for r in rows] == [3e-4, 3e-2]
    assert list(rows[0])[-2:] == ["bump-3x25cm-30kmh@nominal.red_pct.rms_acc_error",
                                  "bump-3x25cm-30kmh@nominal.red_pct.vdv"]
    # The packaged weight reduces more on this cell than a hundred times its change cost.
    assert float(rows[0]["score_pct"]) > float(rows[1]["score_pct"]) > 0.0
    assert load_config(out / "best.yaml").controller.nmpc.r_du == 3e-4


def test_matrix_and_scenario_together_is_an_error(capsys: pytest.CaptureFixture[str],
                                                  tmp_path: Path) -> None:
    assert main(["tune", "--matrix", "--scenario", "step", "--grid", "r_du=1e-4",
                 "--out", str(tmp_path)]) == 2
    assert "--scenario" in capsys.readouterr().err
