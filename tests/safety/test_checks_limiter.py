"""Torque limiter, frame by frame: every stage, the regressions, the forced steps."""

from __future__ import annotations

import math

import pytest
from safety_support import check_limiter_step

from gateway.config import SafetyConfig
from gateway.safety import LimiterState, correction_bounds, limit_correction

CFG = SafetyConfig()
DT = 0.01
UP, DOWN = CFG.rate_up_nm_per_s * DT, CFG.rate_down_nm_per_s * DT


def _after(last: float, now: float = 1.0) -> LimiterState:
    return LimiterState(((now - DT, last),))


def _step(requested: float, prev: LimiterState, *, now: float = 1.0, active: bool = True,
          torque_request: float = 0.0, cfg: SafetyConfig = CFG) -> float:
    out, state = limit_correction(requested, active, torque_request, now, DT, prev, cfg)
    check_limiter_step(requested, active, torque_request, now, DT, prev, cfg, out)
    assert state.history[-1] == (now, out) and state.last == out
    return out


def test_first_frame_rate_up_from_zero() -> None:
    assert LimiterState().last == 0.0
    assert _step(100.0, LimiterState()) == UP
    assert _step(-100.0, LimiterState()) == -UP
    assert _step(3.0, LimiterState()) == 3.0


def test_growing_magnitude_uses_rate_up() -> None:
    cfg = SafetyConfig(rate_up_nm_per_s=200.0)
    assert _step(10.0, _after(5.0), cfg=cfg) == pytest.approx(7.0)
    assert _step(-10.0, _after(-5.0), cfg=cfg) == pytest.approx(-7.0)
    assert _step(6.0, _after(5.0), cfg=cfg) == 6.0  # within the limit: as asked


def test_shrinking_magnitude_uses_rate_down() -> None:
    cfg = SafetyConfig(rate_down_nm_per_s=300.0)
    assert _step(0.0, _after(10.0), cfg=cfg) == pytest.approx(7.0)
    assert _step(0.0, _after(-10.0), cfg=cfg) == pytest.approx(-7.0)
    assert _step(8.0, _after(10.0), cfg=cfg) == 8.0  # within the limit: as asked


def test_crossing_zero_grows_on_the_new_side_at_rate_up_only() -> None:
    """Regression: a step across zero used rate_down for the whole step, so the new sign
    grew at rate_down (twice rate_up by default) when corr_max allows it."""
    cfg = SafetyConfig(corr_max_nm=30.0, window_max_delta_nm=100.0)
    assert _step(-30.0, _after(5.0), cfg=cfg) == pytest.approx(-UP)
    assert _step(30.0, _after(-5.0), cfg=cfg) == pytest.approx(UP)
    # the shrinking part still obeys rate_down: from 20 with 10 N m per frame down
    slow = SafetyConfig(corr_max_nm=30.0, window_max_delta_nm=100.0, rate_down_nm_per_s=1000.0)
    assert _step(-30.0, _after(20.0), cfg=slow) == pytest.approx(10.0)
    assert _step(30.0, _after(-20.0), cfg=slow) == pytest.approx(-10.0)
    # and reaching the other side needs both: 5 -> 0 (down) -> -x (up)
    assert _step(-30.0, _after(5.0), cfg=slow) == pytest.approx(max(5.0 - 10.0, -UP))


def test_window_limits_the_change_within_the_window() -> None:
    cfg = SafetyConfig(rate_up_nm_per_s=1e5, rate_down_nm_per_s=1e5, window_max_delta_nm=10.0)
    hist = LimiterState(((0.80, -5.0), (0.99, 0.0)))
    assert _step(15.0, hist, cfg=cfg) == pytest.approx(5.0)  # -5 + 10
    hist = LimiterState(((0.80, 5.0), (0.99, 0.0)))
    assert _step(-15.0, hist, cfg=cfg) == pytest.approx(-5.0)  # 5 - 10


def test_window_forgets_values_older_than_window_s() -> None:
    cfg = SafetyConfig(rate_up_nm_per_s=1e5, rate_down_nm_per_s=1e5, window_max_delta_nm=10.0)
    # an entry exactly window_s old has left the window, one just younger has not
    old = LimiterState(((0.75, -10.0), (0.99, 0.0)))
    assert _step(10.0, old, cfg=cfg) == 10.0
    young = LimiterState(((0.7500001, -10.0), (0.99, 0.0)))
    assert _step(10.0, young, cfg=cfg) == pytest.approx(0.0)
    _, state = limit_correction(10.0, True, 0.0, 1.0, DT, old, cfg)
    assert state.history == ((0.99, 0.0), (1.0, 10.0))


def test_window_never_pushes_past_the_last_value() -> None:
    """Regression: after a zeroed frame the window pushed the correction back towards the
    values before it, so the solver asked for 0 and got 5 N m (window 10 N m)."""
    cfg = SafetyConfig(window_max_delta_nm=10.0)
    state = LimiterState(tuple((1.0 + i * DT, 15.0) for i in range(24)))
    now = 1.24
    out, state = limit_correction(15.0, False, 0.0, now, DT, state, cfg)
    assert out == 0.0
    assert _step(0.0, state, now=now + DT, cfg=cfg) == 0.0
    # towards the old values it still limits the change: 15 - 10 = 5 from 15
    assert _step(-15.0, state, now=now + DT, cfg=cfg) == pytest.approx(0.0)


def test_bounds_win_over_the_rate_limits() -> None:
    # the request rises to the motor maximum: the correction is cut at once (forced)
    out = _step(15.0, _after(15.0), torque_request=CFG.torque_max_nm)
    assert out == 0.0
    out = _step(15.0, _after(15.0), torque_request=CFG.torque_max_nm + 10.0)
    assert out == pytest.approx(-10.0)  # request + correction back on the motor maximum
    out = _step(-15.0, _after(-15.0), torque_request=CFG.torque_min_nm - 10.0)
    assert out == pytest.approx(10.0)
    # beyond the motor limit by more than corr_max: no admissible correction, zero
    assert _step(15.0, _after(15.0), torque_request=CFG.torque_max_nm + 20.0) == 0.0
    assert _step(-15.0, _after(-15.0), torque_request=CFG.torque_min_nm - 20.0) == 0.0


def test_absolute_limit() -> None:
    assert _step(1e300, _after(14.0)) == CFG.corr_max_nm
    assert _step(-1e300, _after(-14.0)) == -CFG.corr_max_nm


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_is_zero(bad: float) -> None:
    assert _step(bad, _after(10.0)) == 0.0
    assert _step(5.0, _after(10.0), torque_request=bad) == 0.0


def test_inactive_is_zero_and_recorded() -> None:
    out, state = limit_correction(10.0, False, 0.0, 1.0, DT, _after(10.0), CFG)
    assert out == 0.0 and state.history[-1] == (1.0, 0.0)


def test_correction_bounds() -> None:
    assert correction_bounds(0.0, CFG) == (-CFG.corr_max_nm, CFG.corr_max_nm)
    assert correction_bounds(50.0, CFG) == (-CFG.corr_max_nm, CFG.torque_max_nm - 50.0)
    assert correction_bounds(-20.0, CFG) == (CFG.torque_min_nm + 20.0, CFG.corr_max_nm)


def test_window_counts_the_held_value_on_the_first_frame_and_after_a_gap() -> None:
    """Regression: with an empty window (first frame, or a gap longer than window_s) the
    window limit was skipped, so a 10 N m window let the first frame jump by rate_up (15)."""
    cfg = SafetyConfig(window_max_delta_nm=10.0)
    assert _step(15.0, LimiterState(), cfg=cfg) == pytest.approx(10.0)
    assert _step(-15.0, LimiterState(((0.0, 5.0),)), cfg=cfg) == pytest.approx(-5.0)


def test_from_zero_either_sign_grows_at_rate_up_even_when_rate_down_is_slower() -> None:
    cfg = SafetyConfig(rate_up_nm_per_s=2000.0, rate_down_nm_per_s=500.0)  # 20 / 5 per frame
    assert _step(12.0, _after(0.0), cfg=cfg) == 12.0
    assert _step(-12.0, _after(0.0), cfg=cfg) == -12.0
    assert _step(-12.0, _after(3.0), cfg=cfg) == pytest.approx(-2.0)  # 3 -> 0 -> -2 (down 5)
    assert _step(12.0, _after(-3.0), cfg=cfg) == pytest.approx(2.0)


def test_window_tolerates_1_ns_of_clock_jitter() -> None:
    """An entry up to 1 ns short of window_s old counts as having left the window."""
    cfg = SafetyConfig(rate_up_nm_per_s=1e5, rate_down_nm_per_s=1e5, window_max_delta_nm=10.0)
    gone = LimiterState(((1.0 - (0.25 - 0.5e-9), -10.0), (0.99, 0.0)))
    assert _step(10.0, gone, cfg=cfg) == 10.0
    kept = LimiterState(((1.0 - (0.25 - 1.5e-9), -10.0), (0.99, 0.0)))
    assert _step(10.0, kept, cfg=cfg) == pytest.approx(0.0)
    # exactly 1 ns short is the first age counted as gone (now - t is exact here)
    now, age = 0.375, 0.25 - 1e-9
    assert now - (now - age) == age
    edge = LimiterState(((now - age, -10.0), (now - DT, 0.0)))
    assert _step(10.0, edge, now=now, cfg=cfg) == 10.0
