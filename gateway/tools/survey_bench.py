"""`quadgw bench survey`: surveyed route maps against the true roads of the scenarios.

Each scenario is driven passively in lockstep a few times (different sensor seeds), the
laps are surveyed (`gateway.tools.survey`), the map is placed on the true route by its
positions, and its enveloped heights (seed eqs 1-4, as the preview applies them) are
compared with the true road's through the same filter, both with the wavelengths longer
than the survey's cut-off removed and the height datum (one constant per map) taken out,
over the scenario's event regions (`event_covered_pct`: how much of them the map covers).
Then zebra-bump-late-enable runs with the NMPC on the true map and on a surveyed one:
`reduction_kept_pct` is the rms_acc_error reduction with the surveyed map as a percent of
the reduction with the true map.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from gateway.common.envelope import envelope
from gateway.common.route import RouteMap
from gateway.config import GatewayConfig
from gateway.tools import kpi
from gateway.tools.analyze import analyze_trace, decode_frames
from gateway.tools.lockstep import run_lockstep
from gateway.tools.runs import scenario_event, vehicle_constants
from gateway.tools.survey import _highpass, survey

SCENARIOS = ("zebra-bump", "step", "iso8608-c", "curve-bump")
SEEDS = (1, 2, 3)
WAVELENGTH_M = 10.0


def _laps(cfg: GatewayConfig, scenario: Any, params: Any) -> list[Any]:
    passive = replace(cfg, controller=replace(cfg.controller, kind="passive"))
    return [decode_frames(run_lockstep(passive, scenario, params, seed=s).frames,
                          f"{scenario.name}-seed{s}") for s in SEEDS]


def event_regions(scenario: Any) -> list[tuple[float, float]]:
    """Road stations compared: around a bump or a step, else the scenario's event range."""
    rd = scenario.spec.road
    if rd.kind in ("bump", "step"):
        length = rd.length_m if rd.kind == "bump" else 0.0
        return [(rd.start_m - 1.0, rd.start_m + length + 2.0)]
    return [(scenario.event_start_m, scenario.event_end_m)]


def compare(surveyed: RouteMap, scenario: Any, cfg: GatewayConfig) -> dict[str, float]:
    """Height rms error (mm) over the event regions and the station error (m)."""
    env = cfg.controller.envelope
    true = scenario.route
    probe = np.arange(0, surveyed.station.size, 25)
    lat, lon = surveyed.to_latlon_min(surveyed.east[probe], surveyed.north[probe])
    east, north = true.from_latlon_min(lat, lon)  # the map's frame is its own
    st_true = np.array([true.project(float(e), float(n))[0] for e, n in zip(east, north,
                                                                          strict=True)])
    offset = float(np.median(st_true - surveyed.station[probe]))
    s_t = surveyed.station + offset
    errs: list[float] = []
    lags: list[float] = []
    wanted = covered = 0.0
    for side in (0, 1):
        z_true = true.heights(s_t)[side]
        w_true = _highpass(s_t, envelope(s_t, z_true, env)[0], WAVELENGTH_M)
        z_map = surveyed.z_left if side == 0 else surveyed.z_right
        w_map = envelope(surveyed.station, z_map, env)[0]
        for lo, hi in event_regions(scenario):
            sel = (s_t >= lo) & (s_t <= hi)
            wanted += hi - lo
            covered += max(min(hi, float(s_t[-1])) - max(lo, float(s_t[0])), 0.0)
            if sel.sum() < 10:
                return {"height_rms_error_mm": float("nan"), "station_error_m": float("nan"),
                        "event_covered_pct": 0.0}
            e = w_map[sel] - w_true[sel]
            e = e - float(np.mean(w_map - w_true))  # the height datum of the map
            errs.append(float(np.sqrt(np.mean(e**2))))
            shifts = np.arange(-50, 51)
            ds = float(s_t[1] - s_t[0])
            idx = np.flatnonzero(sel)
            cost = [np.mean((w_map[np.clip(idx + k, 0, s_t.size - 1)] - w_true[idx]
                             - np.mean(w_map - w_true)) ** 2) for k in shifts]
            lags.append(abs(float(shifts[int(np.argmin(cost))]) * ds))
    return {"height_rms_error_mm": 1e3 * max(errs), "station_error_m": max(lags),
            "event_covered_pct": 100.0 * covered / wanted}


def bench_survey(cfg: GatewayConfig) -> dict[str, Any]:
    """Survey every scenario of SCENARIOS and zebra-bump-late-enable; the figures."""
    from sim.params import load_params
    from sim.scenario import load_scenario

    params = load_params()
    env = cfg.controller.envelope
    m = cfg.controller.model
    per: dict[str, Any] = {}
    for name in SCENARIOS:
        sc = load_scenario(name)
        res = survey(_laps(cfg, sc, params), env, m, max_wavelength_m=WAVELENGTH_M)
        per[name] = compare(res.route, sc, cfg)
        per[name]["length_m"] = round(res.route.length_m, 2)
    late = load_scenario("zebra-bump-late-enable")
    surveyed = survey(_laps(cfg, late, params), env, m, max_wavelength_m=WAVELENGTH_M).route
    per["zebra-bump-late-enable"] = compare(surveyed, late, cfg)
    event = scenario_event(late, cfg)
    vp = vehicle_constants(cfg)

    def rms(run_cfg: GatewayConfig, route: RouteMap | None) -> float:
        run = run_lockstep(run_cfg, late, params, seed=0, route=route)
        res = analyze_trace(decode_frames(run.frames, "bench"), event=event, vp=vp)
        return float(res.kpis["rms_acc_error"])

    passive = rms(replace(cfg, controller=replace(cfg.controller, kind="passive")), None)
    with_true = rms(cfg, None)
    with_survey = rms(cfg, surveyed)
    red_true = 100.0 * (passive - with_true) / passive
    red_survey = 100.0 * (passive - with_survey) / passive
    worst = max(SCENARIOS, key=lambda n: per[n]["height_rms_error_mm"])
    return {"height_rms_error_mm": per[worst]["height_rms_error_mm"], "worst_scenario": worst,
            "station_error_m": max(per[n]["station_error_m"] for n in SCENARIOS),
            "reduction_kept_pct": 100.0 * red_survey / red_true if red_true else float("nan"),
            "reduction_true_map_pct": red_true, "reduction_surveyed_map_pct": red_survey,
            "scenarios": per, "laps_per_scenario": len(SEEDS),
            "wavelength_cutoff_m": WAVELENGTH_M, "kpi": "rms_acc_error",
            "kpi_keys": list(kpi.KPI_KEYS)[:1]}
