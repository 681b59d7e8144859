"""The bound: the schedule replays through the gateway; it never loses against its start."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gateway.config import load_config
from gateway.tools.bound import BoundController, Schedule, optimise_bound_result
from gateway.tools.lockstep import run_lockstep
from sim.params import load_params
from sim.scenario import load_scenario


def test_schedule_lookup() -> None:
    s = Schedule(1.0, 0.01, np.array([1.0, 2.0, 3.0]))
    assert s.at(0.99) == 0.0 and s.at(1.0) == 1.0 and s.at(1.02) == 3.0 and s.at(1.03) == 0.0


@pytest.mark.slow
def test_replay_passes_the_limiter_and_the_optimum_is_not_worse() -> None:
    cfg = load_config()
    sc, params = load_scenario("zebra-bump"), load_params()
    u = np.zeros(round(sc.duration_s / 0.01) + 1)
    u[500:520] = 50.0  # beyond the absolute limit: the gateway's limiter must clip it
    ctrl = BoundController(Schedule(0.0, 0.01, u))
    run = run_lockstep(cfg, sc, params, controller=ctrl, hook=ctrl.hook)
    applied = [r.correction for r in run.records]
    assert max(applied) == pytest.approx(cfg.safety.corr_max_nm)
    res = optimise_bound_result(replace(cfg), sc, params, iterations=1)
    assert res.rms_history[-1] <= res.rms_history[0]
    assert res.objective == min(res.rms_history)
