"""`quadgw bench identify`: the identification against plants of known delay and lag.

Each plant variant (pure delay 80 / 100 / 120 ms times lag 128 / 160 / 192 ms, every
other parameter the packaged plant's) runs tip-in and zebra-bump in lockstep with the
packaged gateway (identification off: the controller is not changed); each run's trace is
identified offline by the code of `quadgw identify`, and the errors against the plant's
true figures are reported with their maxima.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from gateway.config import GatewayConfig
from gateway.tools.analyze import decode_frames
from gateway.tools.identify import identify_decoded
from gateway.tools.lockstep import run_lockstep

DELAYS_S = (0.08, 0.10, 0.12)
LAGS_S = (0.128, 0.16, 0.192)
SCENARIOS = ("tip-in", "zebra-bump")


def bench_identify(cfg: GatewayConfig, delays: tuple[float, ...] = DELAYS_S,
                   lags: tuple[float, ...] = LAGS_S,
                   scenarios: tuple[str, ...] = SCENARIOS) -> dict[str, Any]:
    """Per variant and scenario the true and identified figures; the largest errors."""
    from sim.params import load_params
    from sim.scenario import load_scenario

    base = load_params()
    cfg = replace(cfg, identification=replace(cfg.identification, enabled=False))
    rows: list[dict[str, Any]] = []
    for name in scenarios:
        scenario = load_scenario(name)
        for delay in delays:
            for lag in lags:
                params = replace(base, inverter=replace(base.inverter, delay_s=delay,
                                                        lag_s=lag))
                run = run_lockstep(cfg, scenario, params)
                res = identify_decoded([decode_frames(run.frames, f"{name}.log")], cfg)
                row: dict[str, Any] = {"scenario": name, "true_delay_s": delay,
                                       "true_lag_s": lag}
                est = res.estimate
                if est is None:
                    row.update(delay_s=None, lag_s=None, events=0)
                else:
                    row.update(delay_s=est.delay_s, lag_s=est.lag_s,
                               delay_ci_s=list(est.delay_ci), lag_ci_s=list(est.lag_ci),
                               events=est.events, fit_rmse_nm=est.fit_rmse_nm,
                               delay_error_ms=abs(est.delay_s - delay) * 1e3,
                               lag_error_pct=abs(est.lag_s - lag) / lag * 100.0)
                rows.append(row)
    found = [r for r in rows if r["delay_s"] is not None]
    missing = len(rows) - len(found)
    return {"variants": rows,
            "max_delay_error_ms": (max(r["delay_error_ms"] for r in found)
                                   if found and not missing else None),
            "max_lag_error_pct": (max(r["lag_error_pct"] for r in found)
                                  if found and not missing else None),
            "unidentified": missing}


def _lap_kpis(run: Any, span: tuple[float, float], cfg: GatewayConfig, scenario: Any,
              ) -> dict[str, float]:
    """The KPIs of one lap of a looped run (its frames, re-timed from the lap's start)."""
    import can

    from gateway.tools.analyze import analyze_trace
    from gateway.tools.runs import scenario_event, vehicle_constants

    t0, t1 = span
    frames = [can.Message(timestamp=round(m.timestamp - t0, 9), arbitration_id=m.arbitration_id,
                          data=m.data, is_extended_id=m.is_extended_id, dlc=m.dlc)
              for m in run.frames if t0 - 1e-9 <= m.timestamp <= t1 + 1e-9]
    res = analyze_trace(decode_frames(frames, "lap.log"), event=scenario_event(scenario, cfg),
                        vp=vehicle_constants(cfg))
    return res.kpis


def bench_online(cfg: GatewayConfig, plant_delay_s: float = 0.12, laps: int = 4,
                 scenario_name: str = "zebra-bump") -> dict[str, Any]:
    """Looped zebra-bump on a plant of `plant_delay_s` with the online identification on,
    against the NMPC on the nominal plant with its configured delay, and on this plant
    with the right delay configured (configured + the plant's change) and with the
    configured one (identification off). Reductions of rms_acc_error against passive."""
    from gateway.tools import kpi
    from sim.params import load_params
    from sim.scenario import load_scenario

    scenario = load_scenario(scenario_name)
    base = load_params()
    plant = replace(base, inverter=replace(base.inverter, delay_s=plant_delay_s))
    off = replace(cfg, identification=replace(cfg.identification, enabled=False))
    passive = replace(off, controller=replace(off.controller, kind="passive"))
    key = "rms_acc_error"

    def one(c: GatewayConfig, params: Any) -> dict[str, float]:
        run = run_lockstep(c, scenario, params)
        return _lap_kpis(run, (0.0, run.sim_s), c, scenario)

    nominal_delay = off.controller.nmpc.delay(off.controller.model)
    right = replace(off, controller=replace(off.controller, nmpc=replace(
        off.controller.nmpc, delay_s=round(nominal_delay + plant_delay_s
                                           - base.inverter.delay_s, 6))))
    p_nom, p_var = one(passive, base), one(passive, plant)
    red_nom = kpi.reduction_pct(p_nom, one(off, base))[key]
    red_right = kpi.reduction_pct(p_var, one(right, plant))[key]
    red_fixed = kpi.reduction_pct(p_var, one(off, plant))[key]
    on = replace(cfg, identification=replace(cfg.identification, enabled=True, adapt=True))
    run = run_lockstep(on, scenario, plant, laps=laps)
    per_lap = [kpi.reduction_pct(p_var, _lap_kpis(run, span, on, scenario))[key]
               for span in run.extra["laps"]]
    tracker = run.core.tracker
    history = list(tracker.history) if tracker is not None else []
    from_second = per_lap[1:]
    return {"plant_delay_s": plant_delay_s, "laps": laps, "kpi": key,
            "reduction_pct_nominal_plant_configured_delay": red_nom,
            "reduction_pct_this_plant_right_delay": red_right,
            "reduction_pct_this_plant_configured_delay": red_fixed,
            "reduction_pct_per_lap_identification": per_lap,
            "min_share_of_nominal_from_lap_2_pct": (100.0 * min(from_second) / red_nom
                                                    if from_second else None),
            "min_share_of_right_delay_from_lap_2_pct": (100.0 * min(from_second) / red_right
                                                        if from_second else None),
            "compensated_delay_end_s": tracker.delay_s if tracker is not None else None,
            "lag_end_s": tracker.lag_s if tracker is not None else None,
            "estimate_history": history}
