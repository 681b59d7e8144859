"""`quadgw bench sim`: the JSON's real-time factors and where a lockstep cycle's time goes."""

from __future__ import annotations

import math

import pytest

from gateway.config import load_config
from gateway.tools.bench import bench_sim


def test_bench_sim_splits_each_cycle_into_gateway_plant_and_solve() -> None:
    out = bench_sim(load_config(None), "step", repeat=3)
    assert out["repeat"] == 3
    assert out["realtime_factor"] == out["lockstep_nmpc"]["realtime_factor"] > 0
    assert out["target_realtime_factor"] == 20.0
    assert math.isclose(out["ratio_lockstep_to_plant"],
                        out["realtime_factor"] / out["plant"]["real_time_factor"])
    for kind in ("passive", "nmpc"):
        run = out[f"lockstep_{kind}"]
        cycles = round(run["sim_s"] / 0.01)
        gw, plant, solve = (run["gateway_ms_per_cycle"], run["plant_ms_per_cycle"],
                            run["solve_ms_per_cycle"])
        assert gw > 0 and plant > 0
        # the two parts make up the run's wall time
        assert math.isclose((gw + plant) * cycles, 1e3 * run["wall_s"], rel_tol=1e-9)
        assert math.isclose(run["realtime_factor"], run["sim_s"] / run["wall_s"])
        assert 0.0 <= solve < gw
        # the run reported is the median of the three, passive and NMPC run in turn
        runs = run["realtime_factor_runs"]
        assert len(runs) == 3 and sorted(runs)[1] == run["realtime_factor"]
    assert out["lockstep_passive"]["solve_ms_per_cycle"] == 0.0  # passive: no solve
    assert out["lockstep_nmpc"]["solve_ms_per_cycle"] > 0.0


def test_bench_sim_refuses_no_run() -> None:
    with pytest.raises(ValueError, match="repeat"):
        bench_sim(load_config(None), "step", repeat=0)
