"""The delay and motor lag as run-time parameters: the same answers as a function built
for them, whatever the compiled maximum."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from nmpc.model import ModelParams, steady_state
from nmpc.solver import NmpcSettings, RtiController
from tests.nmpc.nmpc_cases import SPEED, bump_preview

BASE = NmpcSettings(budget_ms=1e4, compile=False)


def _solve(ctrl: RtiController, pending_tail: np.ndarray) -> np.ndarray:
    pad = np.full(ctrl.n_pending - len(pending_tail), 99.0)  # unused: zero-length intervals
    pending = np.concatenate((pad, pending_tail))
    x0 = steady_state(SPEED, float(pending_tail[0]), ctrl.params)
    ctrl.reset()  # the same (cold) start for every controller compared
    res = ctrl.solve(x0, bump_preview(ctrl, 0.22), pending, -1.5, 0.0)
    assert res.ok and not ctrl.failures
    lo, hi = ctrl.bounds(-1.5)
    assert np.all((res.sequence > lo + 0.1) & (res.sequence < hi - 0.1))  # not saturated
    return np.asarray(res.sequence)


@pytest.fixture(scope="module")
def wide() -> RtiController:
    return RtiController(replace(BASE, delay_s=0.13, max_delay_s=0.2))


def test_same_as_the_fixed_delay_function(wide: RtiController) -> None:
    fixed = RtiController(replace(BASE, delay_s=0.13))
    assert (wide.n_pending, fixed.n_pending) == (20, 13)
    tail = np.linspace(1.0, -1.5, 13)
    np.testing.assert_allclose(wide.preview_times()[7:], fixed.preview_times(), atol=1e-12)
    np.testing.assert_allclose(_solve(wide, tail), _solve(fixed, tail), atol=1e-7)


def test_fractional_delay_and_lag_at_run_time(wide: RtiController) -> None:
    other = RtiController(replace(BASE, delay_s=0.125),
                          replace(ModelParams(), motor_lag=0.2))
    assert other.n_pending == 13  # one interval of 5 ms, then twelve of 10 ms
    wide.set_powertrain(0.125, 0.2)
    try:
        assert wide.delay == 0.125 and wide.lag == 0.2
        assert wide.preview_times()[20] == pytest.approx(0.125)
        tail = np.linspace(2.0, -1.5, 13)
        np.testing.assert_allclose(_solve(wide, tail), _solve(other, tail), atol=1e-5)
        base_seq = _solve(RtiController(replace(BASE, delay_s=0.125)), tail)
        assert np.max(np.abs(base_seq - _solve(wide, tail))) > 1e-3  # the lag matters
    finally:
        wide.set_powertrain(0.13, ModelParams().motor_lag)
    with pytest.raises(ValueError):
        wide.set_powertrain(0.21, 0.16)
    with pytest.raises(ValueError):
        wide.set_powertrain(0.1, 0.0)
