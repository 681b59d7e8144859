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
