"""Torque limiter properties under hypothesis: any solver output, any valid configuration.

Whatever the solver returns (NaN, infinities, huge values), the correction stays within the
absolute and motor limits, obeys the per-frame rate limits and the window limit except
where the bounds force a step (the contract is spelled out in
`safety_support.check_limiter_step`), and is exactly zero while not active.
"""

from __future__ import annotations

import dataclasses
import math

from hypothesis import given
from hypothesis import strategies as st
from safety_support import EPS, check_limiter_step, fuzz

from gateway.config import SafetyConfig
from gateway.safety import LimiterState, limit_correction


@st.composite
def configs(draw: st.DrawFn) -> SafetyConfig:
    """Any SafetyConfig inside the ranges the configuration file accepts."""
    kw: dict[str, float] = {}
    for f in dataclasses.fields(SafetyConfig):
        lo, hi = f.metadata["min"], f.metadata["max"]
        kw[f.name] = draw(st.one_of(st.sampled_from([lo, hi, f.default]),
                                    st.floats(lo, hi)))
    return SafetyConfig(**kw)


SOLVER = st.one_of(
    st.floats(-40.0, 40.0),
    st.sampled_from([0.0, -0.0, math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324]),
    st.floats(allow_nan=True, allow_infinity=True))
TORQUE_REQUEST = st.one_of(st.floats(-100.0, 100.0),
                           st.sampled_from([math.nan, math.inf, -1e300, 57.0, -30.0]))
DT = st.sampled_from([0.01, 0.005, 0.02, 0.1, 0.3])
STEP = st.tuples(SOLVER, st.booleans() | st.just(True), TORQUE_REQUEST, DT)


@fuzz(300)
@given(cfg=configs(), steps=st.lists(STEP, min_size=1, max_size=60))
def test_any_solver_output_stays_within_the_contract(
        cfg: SafetyConfig, steps: list[tuple[float, bool, float, float]]) -> None:
    state, now = LimiterState(), 0.0
    for requested, active, torque_request, dt in steps:
        now = round(now + dt, 9)
        out, new = limit_correction(requested, active, torque_request, now, dt, state, cfg)
        check_limiter_step(requested, active, torque_request, now, dt, state, cfg, out)
        assert new.last == out
        assert all(now - t < cfg.window_s for t, _ in new.history)
        state = new


@fuzz(200)
@given(cfg=configs(), requests=st.lists(SOLVER, min_size=2, max_size=80))
def test_unforced_runs_keep_every_limit(cfg: SafetyConfig, requests: list[float]) -> None:
    """Active, torque request zero, finite solver values: nothing is ever forced, so every
    frame obeys the rate limits and the commanded values of every window lie within the
    window limit of each other."""
    dt, state, outs = 0.01, LimiterState(), [0.0]
    up, down = cfg.rate_up_nm_per_s * dt, cfg.rate_down_nm_per_s * dt
    n = round(cfg.window_s / dt)
    for k, r in enumerate(requests, start=1):
        requested = r if math.isfinite(r) else 0.0
        out, next_state = limit_correction(requested, True, 0.0, k * dt, dt, state, cfg)
        assert not check_limiter_step(requested, True, 0.0, k * dt, dt, state, cfg, out)
        last = outs[-1]
        if out * last >= 0 and abs(out) > abs(last):
            assert abs(out) - abs(last) <= up + EPS  # growing: rate_up
        elif out * last >= 0:
            assert abs(last) - abs(out) <= down + EPS  # shrinking: rate_down
        else:  # across zero: shrink to zero within rate_down, grow from zero within rate_up
            assert abs(out - last) <= down + EPS and abs(out) <= up + EPS
        outs.append(out)
        # the commanded values of every window (the first one also within the limit of the
        # zero held before it)
        window = outs[max(1, len(outs) - n):] if len(outs) > 2 else outs
        assert max(window) - min(window) <= cfg.window_max_delta_nm + EPS
        state = next_state


@fuzz(200)
@given(cfg=configs(), steps=st.lists(st.tuples(SOLVER, TORQUE_REQUEST), min_size=1,
                                     max_size=30))
def test_never_nonzero_while_not_active(cfg: SafetyConfig,
                                        steps: list[tuple[float, float]]) -> None:
    state = LimiterState(((0.0, cfg.corr_max_nm),))
    for k, (requested, torque_request) in enumerate(steps, start=1):
        out, state = limit_correction(requested, False, torque_request, k * 0.01, 0.01,
                                      state, cfg)
        assert out == 0.0
