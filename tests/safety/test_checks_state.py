"""Gateway state machine: every transition, the boundaries, and a property over sequences."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from safety_support import fuzz

from gateway.config import SafetyConfig
from gateway.safety import (
    HARD_FAULTS,
    SOFT_FAULTS,
    FaultBit,
    GwState,
    SafetyInputs,
    SafetyState,
    step_state,
)

CFG = SafetyConfig()
V_OK = 30 / 3.6
OK = SafetyInputs(FaultBit.NONE, True, V_OK)
WINDOW = SafetyConfig(speed_min_kmh=18.0, speed_max_kmh=36.0)  # 5 and 10 m/s exactly


def _in(faults: FaultBit = FaultBit.NONE, enable: bool = True, speed: float = V_OK,
        have: bool = True) -> SafetyInputs:
    return SafetyInputs(faults, enable, speed, have)


def test_fault_classes() -> None:
    assert SOFT_FAULTS == FaultBit.LOCALISATION
    for bit in FaultBit:
        if bit:
            assert bool(bit & HARD_FAULTS) is (bit is not FaultBit.LOCALISATION), bit
    assert FaultBit(sum(b for b in FaultBit if b is not FaultBit.LOCALISATION)) == HARD_FAULTS
    assert SafetyState() == SafetyState(GwState.INIT, -math.inf)
    assert [int(s) for s in GwState] == [0, 1, 2, 3]


def test_init_waits_for_inputs_even_with_hard_faults() -> None:
    st = SafetyState(GwState.INIT, 1.5)
    assert step_state(st, _in(FaultBit.WHEEL_SPEED, have=False), 2.0, CFG) == st
    assert step_state(st, _in(have=False), 2.0, CFG) == st


@pytest.mark.parametrize("state", list(GwState))
def test_hard_fault_with_inputs_goes_to_fault_at_now(state: GwState) -> None:
    new = step_state(SafetyState(state, 0.5), _in(FaultBit.E2E), 2.0, CFG)
    assert new == SafetyState(GwState.FAULT, 2.0)


@pytest.mark.parametrize("state", [GwState.STANDBY, GwState.ACTIVE, GwState.FAULT])
def test_hard_fault_without_inputs_outside_init_is_fault(state: GwState) -> None:
    new = step_state(SafetyState(state, 0.5), _in(FaultBit.INVERTER, have=False), 2.0, CFG)
    assert new == SafetyState(GwState.FAULT, 2.0)


def test_fault_is_held_for_recovery_s_then_left() -> None:
    cfg = SafetyConfig(recovery_s=0.25)  # exact in binary: the boundary is tested exactly
    st = SafetyState(GwState.FAULT, 1.0)
    for t in (1.0, 1.125, 1.25 - 1e-9):
        assert step_state(st, OK, t, cfg) is st
    assert step_state(st, OK, 1.25, cfg) == SafetyState(GwState.ACTIVE, 1.0)
    assert step_state(st, _in(enable=False), 1.5, cfg) == SafetyState(GwState.STANDBY, 1.0)
    assert step_state(st, _in(have=False), 1.5, cfg) == SafetyState(GwState.INIT, 1.0)
    # a soft fault during the hold neither extends nor ends it early
    assert step_state(st, _in(FaultBit.LOCALISATION), 1.1, cfg) is st


@pytest.mark.parametrize("state", [GwState.INIT, GwState.STANDBY, GwState.ACTIVE])
def test_lost_inputs_without_fault_is_init(state: GwState) -> None:
    assert step_state(SafetyState(state, 0.5), _in(have=False), 2.0, CFG) == SafetyState(
        GwState.INIT, 0.5)


@pytest.mark.parametrize(("inputs", "state"), [
    (_in(), GwState.ACTIVE),
    (_in(enable=False), GwState.STANDBY),
    (_in(FaultBit.LOCALISATION), GwState.STANDBY),
    (_in(speed=5.0), GwState.ACTIVE),  # 18 km/h, the lower end of WINDOW
    (_in(speed=10.0), GwState.ACTIVE),  # 36 km/h, the upper end
    (_in(speed=5.0 - 1e-9), GwState.STANDBY),
    (_in(speed=10.0 + 1e-9), GwState.STANDBY),
    (_in(speed=-V_OK), GwState.STANDBY),
    (_in(speed=math.nan), GwState.STANDBY),
])
def test_active_needs_enable_no_fault_and_speed_window(inputs: SafetyInputs,
                                                       state: GwState) -> None:
    for prev in (GwState.INIT, GwState.STANDBY, GwState.ACTIVE):
        new = step_state(SafetyState(prev, 0.25), inputs, 2.0, WINDOW)
        assert new == SafetyState(state, 0.25)


BITS = st.sampled_from([b for b in FaultBit if b])
INPUTS = st.builds(SafetyInputs, faults=st.lists(BITS, max_size=2).map(
    lambda bs: FaultBit(sum(set(bs)))), enable=st.booleans(),
    speed_mps=st.floats(-5.0, 25.0) | st.just(math.nan), have_inputs=st.booleans())


@fuzz(300)
@given(seq=st.lists(st.tuples(INPUTS, st.sampled_from([0.01, 0.05, 0.1, 0.3])),
                    min_size=1, max_size=60))
def test_active_only_when_safe(seq: list[tuple[SafetyInputs, float]]) -> None:
    """ACTIVE only with every condition now and no hard fault within recovery_s; a hard
    fault always leaves ACTIVE in the same step."""
    st_, t, last_hard = SafetyState(), 0.0, -math.inf
    for inp, dt in seq:
        t = round(t + dt, 9)
        prev = st_
        st_ = step_state(st_, inp, t, CFG)
        hard = bool(inp.faults & HARD_FAULTS)
        if hard:
            assert st_.state in (GwState.FAULT, GwState.INIT)
            if prev.state is not GwState.INIT or inp.have_inputs:
                last_hard = t
        if st_.state is GwState.ACTIVE:
            assert inp.enable and inp.have_inputs and inp.faults == FaultBit.NONE
            assert CFG.speed_min_kmh <= inp.speed_mps * 3.6 <= CFG.speed_max_kmh
            assert t - last_hard >= CFG.recovery_s
        if st_.state is GwState.FAULT:
            assert t - last_hard < CFG.recovery_s or hard
