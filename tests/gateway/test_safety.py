"""Safety layer: state machine transitions and the torque limiter's guarantees."""

from __future__ import annotations

import itertools
import math

import pytest

from gateway.config import SafetyConfig
from gateway.safety import (
    FaultBit,
    GwState,
    LimiterState,
    SafetyInputs,
    SafetyState,
    correction_bounds,
    limit_correction,
    step_state,
)

CFG = SafetyConfig()
V_OK = 30 / 3.6


def _run(seq: list[tuple[FaultBit, bool, float]], dt: float = 0.01) -> list[GwState]:
    st, out, t = SafetyState(), [], 0.0
    for faults, enable, v in seq:
        st = step_state(st, SafetyInputs(faults, enable, v), t, CFG)
        out.append(st.state)
        t += dt
    return out


def test_active_only_when_everything_holds() -> None:
    assert _run([(FaultBit.NONE, True, V_OK)]) == [GwState.ACTIVE]
    assert _run([(FaultBit.NONE, False, V_OK)]) == [GwState.STANDBY]
    assert _run([(FaultBit.NONE, True, 1.0)]) == [GwState.STANDBY]  # below the window
    assert _run([(FaultBit.NONE, True, 100 / 3.6)]) == [GwState.STANDBY]  # above
    assert _run([(FaultBit.LOCALISATION, True, V_OK)]) == [GwState.STANDBY]
    assert _run([(FaultBit.SOLVER, True, V_OK)]) == [GwState.FAULT]


def test_init_until_inputs_then_fault_holds_for_recovery() -> None:
    st = step_state(SafetyState(), SafetyInputs(FaultBit.WHEEL_SPEED, True, 0, False), 0, CFG)
    assert st.state is GwState.INIT
    hold = int(CFG.recovery_s / 0.01)
    states = _run([(FaultBit.NONE, True, V_OK)] * 3 + [(FaultBit.E2E, True, V_OK)]
                  + [(FaultBit.NONE, True, V_OK)] * (hold + 2))
    assert states[:3] == [GwState.ACTIVE] * 3
    assert states[3] is GwState.FAULT
    assert all(s is GwState.FAULT for s in states[4:3 + hold])
    assert states[-1] is GwState.ACTIVE


@pytest.mark.parametrize("bit", [b for b in FaultBit if b and b is not FaultBit.LOCALISATION])
def test_every_hard_fault_leaves_active(bit: FaultBit) -> None:
    assert _run([(FaultBit.NONE, True, V_OK), (bit, True, V_OK)])[-1] is GwState.FAULT


def _limit(reqs: list[float], torque_request: float = 0.0, active: bool = True,
           cfg: SafetyConfig = CFG) -> list[float]:
    st, out = LimiterState(), []
    for i, r in enumerate(reqs):
        u, st = limit_correction(r, active, torque_request, i * 0.01, 0.01, st, cfg)
        out.append(u)
    return out


def test_inactive_or_non_finite_gives_zero() -> None:
    assert _limit([5.0, 5.0], active=False) == [0.0, 0.0]
    for bad in (math.nan, math.inf, -math.inf):
        assert _limit([bad]) == [0.0]
    assert _limit([5.0], torque_request=math.nan) == [0.0]


def test_absolute_and_rate_limits() -> None:
    out = _limit([1e9] * 20)
    assert max(out) == CFG.corr_max_nm
    steps = [b - a for a, b in zip([0.0, *out], out, strict=False)]
    assert max(steps) <= CFG.rate_up_nm_per_s * 0.01 + 1e-12
    down = _limit([1e9] * 20 + [0.0] * 5)
    drops = [a - b for a, b in itertools.pairwise(down)]
    assert max(drops) <= CFG.rate_down_nm_per_s * 0.01 + 1e-12


def test_window_limit() -> None:
    cfg = SafetyConfig(rate_up_nm_per_s=1e5, rate_down_nm_per_s=1e5, window_max_delta_nm=10.0)
    out = _limit([15.0, -15.0, 15.0, -15.0] * 10, cfg=cfg)
    n = round(cfg.window_s / 0.01)
    for i in range(len(out)):
        win = out[max(0, i - n + 1):i + 1]
        assert max(win) - min(win) <= 10.0 + 1e-9


def test_total_torque_inside_motor_limits() -> None:
    near_max = CFG.torque_max_nm - 3.0
    out = _limit([15.0] * 10, torque_request=near_max)
    assert max(out) <= 3.0 + 1e-12
    out = _limit([-15.0] * 10, torque_request=CFG.torque_min_nm + 2.0)
    assert min(out) >= -2.0 - 1e-12
    lo, hi = correction_bounds(CFG.torque_max_nm + 5.0, CFG)  # request already too high
    assert hi < 0 and lo <= hi


def test_fault_names() -> None:
    from gateway.safety import FaultBit, fault_names

    assert fault_names(FaultBit.NONE) == "NONE"
    assert fault_names(FaultBit.GPS | FaultBit.E2E) == "GPS|E2E"
    assert fault_names(0xFFFF).split("|") == [b.name for b in FaultBit if b]
