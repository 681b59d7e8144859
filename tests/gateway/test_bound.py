"""The bounds: exact gradients, limits, never worse than the NMPC, replayed, cached."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gateway.config import load_config
from gateway.tools import bound, kpi
from gateway.tools import bound_opt as opt
from gateway.tools.bound import BoundController, Schedule
from gateway.tools.lockstep import run_lockstep
from sim.params import load_params
from sim.scenario import load_scenario

SCENARIO = "zebra-bump-late-enable"


def test_schedule_lookup() -> None:
    s = Schedule(1.0, 0.01, np.array([1.0, 2.0, 3.0]))
    assert s.at(0.99) == 0.0 and s.at(1.0) == 1.0 and s.at(1.02) == 3.0 and s.at(1.03) == 0.0


def _fd_check(fn: Any, u: np.ndarray, eps: float = 1e-6) -> None:
    _, g = fn(u)
    for i in (0, 3, u.size // 2, u.size - 1):
        du = np.zeros_like(u)
        du[i] = eps
        fd = (fn(u + du)[0] - fn(u - du)[0]) / (2 * eps)
        assert fd == pytest.approx(g[i], rel=1e-4, abs=1e-6)


def test_limit_penalty_and_regulariser_gradients() -> None:
    cfg = load_config().safety
    lim = opt.Limits.of(replace(cfg, rate_up_nm_per_s=800.0), 0.01)
    rng = np.random.default_rng(1)
    u = rng.uniform(-15.0, 15.0, 60)
    value, _ = lim.penalty(u)
    assert value > 0.0  # random swings of 30 N m break the window limit
    _fd_check(lim.penalty, u)
    _fd_check(opt.regulariser, u)
    assert lim.penalty(np.full(60, 3.0))[0] == 0.0  # a held value breaks nothing


def test_projection_passes_the_limiter_and_fit_window_scales() -> None:
    cfg = load_config().safety
    lim = opt.Limits.of(cfg, 0.01)
    u = np.concatenate((np.full(10, 15.0), np.full(10, -15.0), np.zeros(30)))
    assert not opt.passes_limiter(u, lim.lags, cfg, -1.5, 0.01)
    proj = opt.project(u, lim.lags, cfg, -1.5, 0.01)
    assert opt.passes_limiter(proj, lim.lags, cfg, -1.5, 0.01)
    fitted = opt.fit_window(u, lim)
    assert np.ptp(fitted) <= lim.delta + 1e-9 and np.ptp(fitted) > 0.9 * lim.delta


@pytest.fixture(scope="module")
def bounds(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """Both bounds of a short optimisation (one smoothing, few iterations), cached in tmp."""
    mp = pytest.MonkeyPatch()
    cache = tmp_path_factory.mktemp("bound-cache")
    mp.setattr(bound, "cache_dir", lambda: cache)
    mp.setattr(opt, "SMOOTHING", (2000.0,))
    mp.setattr(opt, "ITERATIONS", (6,))
    cfg, params, sc = load_config(), load_params(), load_scenario(SCENARIO)
    passive = bound._plain_run("passive", replace(cfg, controller=replace(
        cfg.controller, kind="passive")), sc, params, 0)
    nmpc = bound._plain_run("nmpc", cfg, sc, params, 0)
    out = tmp_path_factory.mktemp("bound-out")
    res = bound.compute_bounds(cfg, sc, params, 0, passive=passive, nmpc=nmpc, out=out)
    yield {"res": res, "cfg": cfg, "params": params, "sc": sc, "passive": passive,
           "nmpc": nmpc, "out": out, "cache": cache}
    mp.undo()


@pytest.mark.slow
def test_bounds_against_the_nmpc_and_each_other(bounds: Any) -> None:
    res = bounds["res"]
    assert res.bound.objective <= res.nmpc_objective
    assert res.bound_gateway.objective <= res.nmpc_objective
    assert res.bound.objective <= res.bound_gateway.objective  # the gateway limits cost
    for b in (res.bound, res.bound_gateway):
        assert len(b.starts) >= 2 and all(math.isfinite(s["objective"]) for s in b.starts)
        assert set(b.kpis) == set(kpi.KPI_KEYS)
    # measured, not predicted: the kept run's own trace gives the same KPIs
    for label in ("bound", "bound_gateway"):
        assert res.runs[label].result.kpis == getattr(res, label).kpis
        assert (bounds["out"] / f"{label}.log").exists()
    assert abs(res.entry_speed_kmh["bound"] - res.entry_speed_kmh["passive"]) <= 0.2


@pytest.mark.slow
def test_gateway_bound_passes_the_safety_layer_unchanged(bounds: Any) -> None:
    res, cfg = bounds["res"], bounds["cfg"]
    bg = res.bound_gateway
    assert bg.passes_safety
    u = np.asarray(bg.u)
    assert opt.passes_limiter(u, 1, cfg.safety, -1.5, 0.01)
    run = res.runs["bound_gateway"].run
    applied = np.array([0.0] + [r.correction for r in run.records])
    np.testing.assert_allclose(applied[:u.size], u, atol=1e-9)
    # and the physical bound's replay was not limited by the gateway's rate/window limits
    assert opt.passes_limiter(np.asarray(res.bound.u), 1, bound.physical_safety(cfg.safety),
                              -1.5, 0.01)


@pytest.mark.slow
def test_model_matches_the_plant(bounds: Any) -> None:
    from gateway.tools.bound_model import Shooting
    from sim.road import EffectiveRoad

    sc, params, passive = bounds["sc"], bounds["params"], bounds["passive"]
    setup = bound.build_problem(bounds["cfg"], sc, params, passive)
    shoot = Shooting(params, EffectiveRoad(sc.road, params.envelope), setup.prob,
                     passive.result.signals.vp, 2000.0, opt.SPEED_TOL_M_S, opt.SPEED_WEIGHT)
    j, v, _ = shoot.evaluate(np.zeros(setup.prob.n))
    # the gradient is exact: against a central difference on one knot near the window
    u = np.zeros(setup.prob.n)
    _, g = shoot(u)
    i = int(np.argmax(np.abs(g)))
    du = np.zeros_like(u)
    du[i] = 1e-4
    fd = (shoot(u + du)[0] - shoot(u - du)[0]) / 2e-4
    assert fd == pytest.approx(g[i], rel=1e-3)
    r = passive.result
    measured = r.kpis["rms_acc_error"] ** 2 * setup.prob.weight.sum()
    assert j == pytest.approx(measured, rel=0.02)  # the sensor noise and filter differ
    assert v * 3.6 == pytest.approx(bound.entry_speed_kmh(r), abs=0.1)


@pytest.mark.slow
def test_lead_in_counts_the_ride_before_the_window(bounds: Any) -> None:
    cfg, sc, params, passive = bounds["cfg"], bounds["sc"], bounds["params"], bounds["passive"]
    setup = bound.build_problem(cfg, sc, params, passive)
    win = setup.prob.weight
    lead = bound.build_problem(cfg, sc, params, passive, lead_in=True).prob.weight
    first = int(np.argmax(win))
    assert first > 0 and not win[:first].any() and lead[:first].all()
    np.testing.assert_array_equal(lead[first:], win[first:])  # the window counts alike
    assert bound.cache_key(cfg, sc, params, 0, None, lead_in=True) != bound.cache_key(
        cfg, sc, params, 0, None)
    # before the window the passive car rides on a flat road: a small error; a run whose
    # corrections start before the window (the physical bound's) has its own figure
    t_first = setup.k0 * 0.01
    calm = bound.lead_in_rms(passive.result, t_first)
    assert 0.0 < calm < 0.1
    assert math.isfinite(bound.lead_in_rms(bounds["res"].runs["bound"].result, t_first))


@pytest.mark.slow
def test_cache_hit_and_no_cache(bounds: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bound, "cache_dir", lambda: bounds["cache"])
    monkeypatch.setattr(opt, "SMOOTHING", (2000.0,))
    monkeypatch.setattr(opt, "ITERATIONS", (6,))
    b = bounds
    hit = bound.compute_bounds(b["cfg"], b["sc"], b["params"], 0, passive=b["passive"],
                               nmpc=b["nmpc"])
    assert hit.cached and hit.key == b["res"].key
    assert hit.bound.kpis == b["res"].bound.kpis and hit.bound.u == b["res"].bound.u
    called = []
    real = bound._compute
    monkeypatch.setattr(bound, "_compute", lambda *a: called.append(1) or real(*a))
    again = bound.compute_bounds(b["cfg"], b["sc"], b["params"], 0, cache=False,
                                 passive=b["passive"], nmpc=b["nmpc"])
    assert called and not again.cached
    assert again.bound_gateway.objective == pytest.approx(b["res"].bound_gateway.objective)
    # a changed limit is another key
    cfg2 = replace(b["cfg"], safety=replace(b["cfg"].safety, window_max_delta_nm=20.0))
    assert bound.cache_key(cfg2, b["sc"], b["params"], 0, None) != bound.cache_key(
        b["cfg"], b["sc"], b["params"], 0, None)


@pytest.mark.slow
def test_demo_json_shape(bounds: Any, monkeypatch: pytest.MonkeyPatch,
                         capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from gateway.cli import main

    monkeypatch.setattr(bound, "cache_dir", lambda: bounds["cache"])
    assert main(["demo", "--scenario", SCENARIO, "--json", "--out", str(tmp_path)]) == 0
    rep = json.loads(capsys.readouterr().out)
    for key in ("passive", "nmpc", "bound", "bound_gateway"):
        assert set(rep[key]) == set(kpi.KPI_KEYS)
    assert set(rep["reduction_pct"]) == {"nmpc", "bound", "bound_gateway"}
    assert set(rep["of_bound_pct"]) == set(rep["of_bound_gateway_pct"]) == set(kpi.KPI_KEYS)
    assert set(rep["entry_speed_kmh"]) == {"passive", "nmpc", "bound", "bound_gateway"}
    assert rep["bound"] == pytest.approx(bounds["res"].bound.kpis, abs=1e-6)
    assert len(rep["traces"]) == 4 and (tmp_path / "demo.png").exists()


def test_replay_passes_the_limiter() -> None:
    cfg = load_config()
    sc, params = load_scenario(SCENARIO), load_params()
    u = np.zeros(round(sc.duration_s / 0.01) + 1)
    u[500:520] = 50.0  # beyond the absolute limit: the gateway's limiter must clip it
    ctrl = BoundController(Schedule(0.0, 0.01, u))
    run = run_lockstep(cfg, sc, params, controller=ctrl, hook=ctrl.hook, duration=5.5)
    applied = [r.correction for r in run.records]
    assert max(applied) == pytest.approx(cfg.safety.corr_max_nm)


@pytest.mark.slow
def test_compute_bounds_from_corrections_alone(bounds: Any,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """The per-cell call of a study: only the NMPC's corrections are given."""
    monkeypatch.setattr(bound, "cache_dir", lambda: bounds["cache"])
    monkeypatch.setattr(opt, "SMOOTHING", (2000.0,))
    monkeypatch.setattr(opt, "ITERATIONS", (2,))
    b = bounds
    corr = bound.sent_corrections(b["nmpc"].run.records)
    res = bound.compute_bounds(b["cfg"], b["sc"], b["params"], 0, nmpc_corrections=corr,
                               cache=False)
    # the NMPC's corrections replayed through the gateway give the NMPC's own objective
    assert res.nmpc_objective == pytest.approx(b["res"].nmpc_objective, rel=1e-9)
    assert res.bound.objective <= res.bound_gateway.objective <= res.nmpc_objective
    assert res.key == b["res"].key
