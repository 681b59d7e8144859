"""`quadgw tune` (paper eq 49): grid syntax, a known optimum, best.yaml, pool and Dask runs."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import pytest
import yaml

from gateway.cli import main
from gateway.common.route import straight_route
from gateway.common.schema import ConfigError
from gateway.config import DEFAULT_CONFIG, load_config
from gateway.tools import runner as study
from gateway.tools import tune
from gateway.tools.kpi import KPI_KEYS
from gateway.tools.runner import RunOutcome
from sim.params import load_params


def test_parse_grid_lists_and_log_ranges() -> None:
    g = tune.parse_grid(" q_acc=1,10 ; r_du=1e-4:1e-2:3;r_u=1e-6")
    assert list(g) == ["q_acc", "r_du", "r_u"]
    assert g["q_acc"] == (1.0, 10.0)
    assert g["r_du"] == pytest.approx((1e-4, 1e-3, 1e-2))
    pts = tune.grid_points(g)
    assert len(pts) == 6
    assert pts[0] == {"q_acc": 1.0, "r_du": 1e-4, "r_u": 1e-6}
    assert pts[1]["r_du"] == pytest.approx(1e-3)  # the last name varies fastest


@pytest.mark.parametrize("text", ["", "q_acc", "q_acc=", "q_acc=1,x", "bogus=1",
                                  "q_acc=1;q_acc=2", "r_u=-1", "q_acc=1:10", "q_acc=0:1:3",
                                  "q_acc=nan"])
def test_parse_grid_rejects_bad_syntax(text: str) -> None:
    with pytest.raises(ConfigError):
        tune.parse_grid(text)


def test_weight_names_follow_the_solver_parameter_layout() -> None:
    from nmpc.ocp import weight_vector

    nmpc = load_config(None).controller.nmpc
    distinct = study.with_weights(load_config(None), {
        k: float(i + 2) for i, k in enumerate(study.WEIGHT_NAMES)}).controller.nmpc
    assert list(weight_vector(distinct)) == [float(i + 2) for i in range(len(study.WEIGHT_NAMES))]
    assert list(weight_vector(nmpc)) == [getattr(nmpc, k) for k in study.WEIGHT_NAMES]


def test_invalid_settings_are_rejected_before_any_run() -> None:
    setup = tune.TuneSetup(load_config(None), None)
    with pytest.raises(ConfigError):  # q_acc + q_terminal must not both be zero
        tune.tune(setup, {"q_acc": (0.0,), "q_terminal": (0.0,)}, ["step"],
                  evaluate=_synthetic, jobs=1)


# A synthetic evaluator with a known optimum: RMS is smallest at q_acc = 10, r_du = 1e-4,
# VDV at q_acc = 100, r_du = 1e-5; the passive runs give 1.0 and 2.0.
def _synthetic(setup: tune.TuneSetup, unit: tune.TuneUnit) -> RunOutcome:
    k = dict.fromkeys(KPI_KEYS, 1.0)
    if unit.point < 0:
        return RunOutcome({**k, "vdv": 2.0})
    w = dict(unit.weights)
    la, lr = math.log10(w["q_acc"]), math.log10(w["r_du"])
    scale = 2.0 if unit.scenario == "b" else 1.0
    k["rms_acc_error"] = scale * (0.1 + (la - 1) ** 2 + (lr + 4) ** 2)
    k["vdv"] = scale * (0.2 + (la - 2) ** 2 + (lr + 5) ** 2)
    return RunOutcome(k)


GRID = {"q_acc": (1.0, 10.0, 100.0), "r_du": (1e-5, 1e-4, 1e-3)}


@pytest.mark.parametrize(("w1", "w2", "best"), [(1.0, 0.0, {"q_acc": 10.0, "r_du": 1e-4}),
                                                (0.0, 1.0, {"q_acc": 100.0, "r_du": 1e-5})])
def test_finds_the_known_optimum_of_eq49(w1: float, w2: float, best: dict[str, float]) -> None:
    setup = tune.TuneSetup(load_config(None), None)
    res = tune.tune(setup, GRID, ["a", "b"], w1, w2, evaluate=_synthetic, jobs=1)
    assert len(res.points) == 9
    assert {k: res.best.weights[k] for k in best} == best
    assert res.best.weights["r_u"] == load_config(None).controller.nmpc.r_u  # not in the grid
    # eq 49 summed over the two scenarios (b counts twice)
    assert res.best.cost == pytest.approx(3.0 * (0.1 * w1 + 0.2 * w2))
    assert res.passive_cost == pytest.approx(2.0 * (w1 + 2.0 * w2))
    rows = tune.csv_rows(res)
    header = tune.csv_header(res.scenarios)
    assert len(rows) == 9 and all(len(r) == len(header) for r in rows)
    assert "a.red_pct.rms_acc_error" in header and "b.vdv" in header


def test_pool_returns_the_serial_results_in_grid_order() -> None:
    setup = tune.TuneSetup(load_config(None), None)
    serial = tune.tune(setup, GRID, ["a"], evaluate=_synthetic, jobs=1)
    seen: list[int] = []
    pooled = tune.tune(setup, GRID, ["a"], evaluate=_synthetic, jobs=2,
                       progress=lambda d, n, e: seen.append(d))
    assert pooled.points == serial.points
    assert seen == list(range(1, 11))  # 9 points + 1 passive run


def test_best_yaml_is_a_valid_config_alone_and_merged(tmp_path: Path) -> None:
    setup = tune.TuneSetup(load_config(None), None)
    res = tune.tune(setup, GRID, ["a"], 1.0, 0.0, evaluate=_synthetic, jobs=1)
    snippet = tune.best_snippet(res)
    (tmp_path / "best.yaml").write_text(snippet, encoding="utf-8")
    alone = load_config(tmp_path / "best.yaml")
    assert alone.controller.nmpc.q_acc == 10.0
    assert alone.controller.nmpc.r_du == pytest.approx(1e-4)
    base = yaml.safe_load(DEFAULT_CONFIG.read_text(encoding="utf-8"))
    merged = tune.merge(base, yaml.safe_load(snippet))
    merged["route"]["map"] = "route.csv"  # check-config loads it, beside the file
    straight_route(20.0, 1.0, 0.0, 51.0, 0.0).save(tmp_path / "route.csv")
    (tmp_path / "merged.yaml").write_text(yaml.safe_dump(merged), encoding="utf-8")
    cfg = load_config(tmp_path / "merged.yaml")
    assert study.weights_of(cfg) == res.best.weights
    assert cfg.safety == load_config(None).safety
    assert main(["check-config", str(tmp_path / "merged.yaml")]) == 0


def test_cli_rejects_bad_input_with_exit_code_2(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "--grid", "q_acc=1;nope=2", "--out", str(tmp_path)]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["tune", "--grid", "q_acc=1", "--scenario", "no-such-road",
                 "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "tune.csv").exists()


# Real closed loop --------------------------------------------------------------------------
@pytest.mark.slow
def test_retuned_controller_reproduces_a_fresh_one() -> None:
    """Reusing one compiled NMPC across grid points changes nothing (study.retune)."""
    cfg, plant, scen = load_config(None), load_params(None), study.scenario("step")
    a = study.with_weights(cfg, {"q_acc": 10.0, "r_du": 1e-4, "q_speed": 0.0})
    b = study.with_weights(cfg, {"q_acc": 1.0, "r_du": 1e-5, "q_speed": 300.0})
    study.closed_loop(a, scen, plant, 0)
    reused = study.closed_loop(b, scen, plant, 0)
    fresh: dict[str, RunOutcome] = {}
    th = threading.Thread(target=lambda: fresh.setdefault(  # new thread: new controller
        "b", study.closed_loop(b, scen, plant, 0)))
    th.start()
    th.join()
    assert reused.kpis == fresh["b"].kpis
    assert reused.failures == fresh["b"].failures == 0


@pytest.mark.slow
def test_real_two_point_grid_local_pool_equals_dask_cluster(tmp_path: Path) -> None:
    """Smoke on the closed loop, and the Dask run's table equals the local one exactly."""
    import dask.distributed

    dd: Any = dask.distributed  # untyped
    args = ["tune", "--scenario", "step", "--grid", "q_acc=1,10;r_du=1e-5", "--seed", "3"]
    assert main([*args, "--jobs", "2", "--out", str(tmp_path / "local")]) == 0
    local = (tmp_path / "local" / "tune.csv").read_text(encoding="utf-8")
    rows = local.splitlines()
    assert len(rows) == 3  # header + 2 grid points
    assert all(math.isfinite(float(v)) for v in rows[1].split(",")[1:])
    best = load_config(tmp_path / "local" / "best.yaml").controller.nmpc
    assert best.q_acc in (1.0, 10.0) and best.r_du == 1e-5
    with dd.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        assert main([*args, "--scheduler", cluster.scheduler_address,
                     "--out", str(tmp_path / "dask")]) == 0
    assert (tmp_path / "dask" / "tune.csv").read_text(encoding="utf-8") == local
    assert ((tmp_path / "dask" / "best.yaml").read_text(encoding="utf-8")
            == (tmp_path / "local" / "best.yaml").read_text(encoding="utf-8"))


@pytest.mark.parametrize("command", ["tune", "sweep"])
def test_scheduler_without_dask_names_the_extra(command: str, monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # as on a plain install
    argv = ([command, "--scheduler", "tcp://127.0.0.1:1", "--grid", "q_acc=1,3"]
            if command == "tune" else
            [command, "--scheduler", "tcp://127.0.0.1:1", "--param", "mass",
             "--values", "500"])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "quadgw[cluster]" in err[0] and "Traceback" not in err[0]
