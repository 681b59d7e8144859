"""The NMPC's preparation between cycles (`controller.nmpc.prepare`): the gateway calls it
once a cycle's frames are sent, the corrections do not depend on it, and it is never fatal."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest

from gateway.config import GatewayConfig, load_config
from gateway.core import ControlOutput, GatewayCore
from gateway.estimator import Estimate
from gateway.tools.lockstep import run_lockstep
from sim.params import load_params
from sim.scenario import load_scenario


def _prepared_config() -> GatewayConfig:
    cfg = load_config()
    return replace(cfg, controller=replace(cfg.controller,
                                           nmpc=replace(cfg.controller.nmpc, prepare=True)))


def test_lockstep_prepares_after_each_cycle_and_the_corrections_do_not_depend_on_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    cfg, sc, params = _prepared_config(), load_scenario("step"), load_params()
    calls: list[float] = []
    prepare = GatewayCore.prepare

    def counted(core: GatewayCore) -> None:
        calls.append(core.last.t)
        prepare(core)

    monkeypatch.setattr(GatewayCore, "prepare", counted)
    run = run_lockstep(cfg, sc, params, duration=3.0)
    assert calls == [r.t for r in run.records]  # once per cycle, after it
    # never prepared between cycles: each solve prepares itself first, the same way
    monkeypatch.setattr(GatewayCore, "prepare", lambda core: None)
    alone = run_lockstep(cfg, sc, params, duration=3.0)
    got = np.array([r.correction for r in run.records])
    assert np.array_equal(got, [r.correction for r in alone.records])
    assert run.core.counters.active_cycles > 100 and np.abs(got).max() > 0.5


class _Failing:
    """A controller whose preparation raises."""

    node_times = np.linspace(0.0, 0.3, 31)

    def __init__(self) -> None:
        self.steps = 0

    def step(self, est: Estimate, preview: np.ndarray, torque_request: float,
             prev_correction: float) -> ControlOutput:
        self.steps += 1
        return ControlOutput(0.5, True, "ok")

    def commanded(self, total_torque: float) -> None:
        pass

    def reset(self) -> None:
        pass

    def prepare(self) -> None:
        raise RuntimeError("preparation crashed")


def test_a_failing_preparation_is_logged_and_the_loop_goes_on(
        caplog: pytest.LogCaptureFixture) -> None:
    ctrl = _Failing()
    with caplog.at_level(logging.WARNING, logger="quadgw.gateway"):
        run = run_lockstep(load_config(), load_scenario("step"), load_params(),
                           controller=ctrl, duration=2.0)
    assert ctrl.steps > 50 and run.core.counters.active_cycles > 50
    lines = [r.getMessage() for r in caplog.records if "preparation failed" in r.getMessage()]
    assert 1 <= len(lines) < 10  # rate limited
