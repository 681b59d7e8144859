"""The survey: route maps from simulated passive laps against the true road; bad laps."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gateway.cli import main
from gateway.common.envelope import envelope
from gateway.common.route import RouteMap
from gateway.config import load_config
from gateway.safety import GwState
from gateway.tools.analyze import DecodedTrace, analyze_trace, decode_frames
from gateway.tools.lockstep import run_lockstep
from gateway.tools.road_estimate import CornerRoad, corner_offsets, spectral_derivatives
from gateway.tools.runs import scenario_event, vehicle_constants
from gateway.tools.survey import deenvelope, save_survey, survey
from gateway.tools.survey_bench import compare
from gateway.tools.survey_laps import LAT, LON, Lap, SurveyError, tie_front_rear
from gateway.trace import TraceRecorder
from sim.params import load_params
from sim.scenario import build_scenario, load_scenario

pytestmark = pytest.mark.slow
CFG = load_config()
PASSIVE = replace(CFG, controller=replace(CFG.controller, kind="passive"))
PARAMS = load_params()
ENV = CFG.controller.envelope


@pytest.fixture(scope="module")
def laps() -> list[DecodedTrace]:
    sc = load_scenario("curve-bump")
    return [decode_frames(run_lockstep(PASSIVE, sc, PARAMS, seed=s).frames, f"lap{s}")
            for s in (1, 2)]


def test_survey_of_plant_laps_against_the_true_road(laps: list[DecodedTrace]) -> None:
    sc = load_scenario("curve-bump")
    res = survey(laps, ENV, CFG.controller.model)
    fig = compare(res.route, sc, CFG)
    assert res.route.length_m > 30.0
    assert fig["event_covered_pct"] == pytest.approx(100.0)
    # the bump is found where it is, and its enveloped height to within 2.5 mm rms
    assert fig["station_error_m"] <= 0.06
    assert fig["height_rms_error_mm"] < 2.5
    assert np.all(res.sigma > 0.0)


def test_airborne_tyres_leave_a_bridged_and_uncertain_stretch(
        laps: list[DecodedTrace]) -> None:
    sc = load_scenario("curve-bump")
    res = survey(laps, ENV, CFG.controller.model)
    # at 30 km/h the tyres leave the bump's far ramp: that stretch is marked, not measured
    assert sum("airborne" in n for n in res.notes) == 2
    probe = np.arange(0, res.route.station.size, 25)
    lat, lon = res.route.to_latlon_min(res.route.east[probe], res.route.north[probe])
    e, n = sc.route.from_latlon_min(lat, lon)
    offset = float(np.median([sc.route.project(float(a), float(b))[0] for a, b
                              in zip(e, n, strict=True)] - res.route.station[probe]))
    s_true = res.route.station + offset
    unsure = res.sigma > 5.0 * float(np.median(res.sigma))
    assert unsure.any()
    # the uncertain stations are on the bump's far side and nowhere else
    assert np.all((s_true[unsure] > 45.0) & (s_true[unsure] < 45.8))


def test_spectral_derivatives_keep_a_wheel_hop() -> None:
    dt, f = 0.01, 15.0
    t = np.arange(0.0, 4.0, dt)
    x = np.sin(2 * np.pi * f * t)[:, None]
    _, v, a = spectral_derivatives(x, dt, 35.0)
    mid = slice(100, 300)
    w = 2 * np.pi * f
    assert np.max(np.abs(v[mid, 0] - w * np.cos(w * t[mid]))) < 0.03 * w
    assert np.max(np.abs(a[mid, 0] + w**2 * x[mid, 0])) < 0.03 * w**2
    # what central differences would have given: a quarter of the acceleration lost
    a_cd = np.gradient(np.gradient(x[:, 0], dt), dt)
    assert np.max(np.abs(a_cd[mid])) < 0.8 * w**2


def test_deenvelope_leaves_free_stations_to_the_cams() -> None:
    s = np.arange(0.0, 4.0, 0.01)
    z = np.where((s > 1.8) & (s < 2.0), 0.03, 0.0)
    w = envelope(s, z, ENV)[0]
    free = (s > 2.05) & (s < 2.25)  # as if no tyre touched the road there
    w_in = np.where(free, w + 0.01, w)  # what an airborne tyre would have read
    z_map = deenvelope(s, w_in, ENV, free=free)
    i = np.flatnonzero(free)
    low = min(w_in[i[0] - 1], w_in[i[-1] + 1])  # the lower side: the road fell away
    assert np.all(z_map[free] == pytest.approx(low, abs=1e-12))
    w_map = envelope(s, z_map, ENV)[0]
    assert np.sqrt(np.mean((w_map - w) ** 2)) < 1e-3
    assert np.max(w_map[free] - w[free]) < 0.005


def _without_fixes(trace: DecodedTrace, t0: float, t1: float) -> DecodedTrace:
    series = dict(trace.series)
    for key in (LAT, LON):
        t, v = series[key]
        keep = (t < t0) | (t > t1)
        series[key] = (t[keep], v[keep])
    return DecodedTrace(trace.path, series, trace.frames, trace.bad)


def test_a_gps_gap_in_every_lap_is_an_error_not_garbage(laps: list[DecodedTrace]) -> None:
    gapped = [_without_fixes(t, 3.0, 4.5) for t in laps]
    with pytest.raises(SurveyError, match="covered by no lap"):
        survey(gapped, ENV)


def test_a_gps_gap_in_one_lap_is_marked_and_bridged_by_the_other(
        laps: list[DecodedTrace]) -> None:
    res = survey([laps[0], _without_fixes(laps[1], 3.0, 4.5)], ENV)
    assert any("GPS gap" in n for n in res.notes)


def test_a_lap_off_the_route_is_marked(laps: list[DecodedTrace]) -> None:
    series = dict(laps[1].series)
    t, lat = series[LAT]
    moved = lat + np.where((t > 3.0) & (t < 4.0), 0.01, 0.0)  # 18 m north for a second
    series[LAT] = (t, moved)
    res = survey([laps[0], DecodedTrace(laps[1].path, series, 0, laps[1].bad)], ENV)
    assert any("off the route" in n for n in res.notes)


def test_cli_json_and_map_loads(tmp_path: Path, laps: list[DecodedTrace],
                                capsys: pytest.CaptureFixture[str]) -> None:
    sc = load_scenario("curve-bump")
    paths = []
    for i, seed in enumerate((1, 2)):
        p = tmp_path / f"lap{i}.log"
        rec = TraceRecorder(p)
        run_lockstep(PASSIVE, sc, PARAMS, seed=seed, record=rec.record)
        rec.stop()
        paths.append(str(p))
    out = tmp_path / "route.csv"
    assert main(["survey", *paths, "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["laps_used"] == 2 and rep["length_m"] > 30.0
    assert rep["height_range_mm"]["left"] > 10.0  # the bump is in the map
    route = RouteMap.load(out)
    assert route.station.size > 1000
    save_survey(survey(laps, ENV), tmp_path / "again.csv")


def test_cli_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "empty.log"
    bad.write_text("")
    assert main(["survey", str(bad), "--out", str(tmp_path / "r.csv")]) == 2
    assert "survey:" in capsys.readouterr().err
    assert main(["survey", str(bad), "--out", "x.csv", "--spacing-m", "0"]) == 2
    assert main(["survey", str(bad), "--out", "x.csv", "--smooth-m", "-1"]) == 2
    assert "--smooth-m" in capsys.readouterr().err


def test_nmpc_localises_on_the_curve_and_beats_passive() -> None:
    sc = load_scenario("curve-bump")
    event = scenario_event(sc, CFG)
    vp = vehicle_constants(CFG)
    runs = {label: run_lockstep(cfg, sc, PARAMS, seed=0)
            for label, cfg in (("passive", PASSIVE), ("nmpc", CFG))}
    kp = {k: analyze_trace(decode_frames(r.frames, k), event=event, vp=vp).kpis
          for k, r in runs.items()}
    assert kp["nmpc"]["rms_acc_error"] < 0.98 * kp["passive"]["rms_acc_error"]
    # the same drive on a straight route: the bend changes nothing the controller sees
    straight = build_scenario(replace(sc.spec, route=replace(sc.spec.route, kind="straight")))
    run = run_lockstep(CFG, straight, PARAMS, seed=0)
    k_straight = analyze_trace(decode_frames(run.frames, "s"), event=event, vp=vp).kpis
    assert abs(k_straight["rms_acc_error"] - kp["nmpc"]["rms_acc_error"]) < 0.005
    recs = runs["nmpc"].records
    on_bend = [r for r in recs if 32.0 < r.station < 70.0]
    assert on_bend and all(r.loc_valid for r in on_bend)  # localised through the bend
    assert sum(r.state == GwState.ACTIVE for r in on_bend) > 0.9 * len(on_bend)


def test_front_and_rear_tyres_on_one_road_give_the_slow_pitch() -> None:
    m = CFG.controller.model
    lx = corner_offsets(m)
    dt = 0.01
    t = np.arange(0.0, 12.0, dt)
    station = 10.0 + 3.0 * t + 0.25 * t**2  # a long pull: 3 to 9 m/s
    rng = np.random.default_rng(4)
    road_s = np.arange(0.0, 120.0, 0.02)
    road = np.cumsum(rng.normal(0.0, 2e-4, road_s.size))
    true = np.column_stack([np.interp(station + x, road_s, road) for x in lx])
    squat = 0.02 * np.sin(2 * np.pi * 0.08 * t)  # a slow pitch the inversion missed
    w = true - squat[:, None] * lx[None, :]
    lap = Lap("synthetic", t, t, t, t, station - station[0],
              CornerRoad(t, w.copy(), np.full(w.shape, 1e-3), np.ones(w.shape, dtype=bool)))
    lap.station = station
    lap.usable = np.ones(t.size, dtype=bool)
    corrected = tie_front_rear(lap, lx, 0.3)
    assert corrected > 0.005  # it saw the squat
    mid = (t > 2.0) & (t < 10.0)
    before = np.sqrt(np.mean((w - true)[mid] ** 2))
    after = np.sqrt(np.mean((lap.road.w - true)[mid] ** 2))
    assert after < 0.1 * before
