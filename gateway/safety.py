"""Safety layer: the gateway state machine and the torque-correction limiter, as pure functions.

States (GW_Status.GatewayState): INIT until the first complete set of inputs, STANDBY while
healthy but not allowed to act, ACTIVE while every condition holds, FAULT on any hard fault
(stale or invalid input, bad CRC or counter on a safety message, solver failure, loop
overrun), held until the inputs have been healthy for `recovery_s`.

The limiter follows openpilot's panda torque checks: absolute limit, per-frame rate limits
(growing / shrinking magnitude), a limit on the change within a sliding window, the motor
torque limits on request + correction, NaN and infinities mapped to zero, and zero whenever
the state is not ACTIVE (a fault zeroes the correction in the very next frame).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from gateway.config import SafetyConfig


class GwState(enum.IntEnum):
    """GW_Status.GatewayState."""

    INIT = 0
    STANDBY = 1
    ACTIVE = 2
    FAULT = 3


class FaultBit(enum.IntFlag):
    """GW_Status.FaultBits."""

    NONE = 0
    WHEEL_SPEED = 1 << 0
    SUSPENSION = 1 << 1
    GPS = 1 << 2
    TORQUE_REQUEST = 1 << 3
    INVERTER = 1 << 4
    E2E = 1 << 5  # bad CRC or alive counter on a safety message
    SOLVER = 1 << 6
    OVERRUN = 1 << 7
    LOCALISATION = 1 << 8
    TX = 1 << 9
    INVERTER_FAULT = 1 << 10
    BAD_FRAME = 1 << 11  # wrong DLC or out-of-range value on a needed message


def fault_names(bits: int) -> str:
    """The set bits by name, lowest first, joined by '|' ('NONE' when none is set)."""
    names = [b.name for b in FaultBit if b and bits & b and b.name]
    return "|".join(names) if names else "NONE"


# Conditions that keep the gateway out of ACTIVE without being a fault of the gateway.
SOFT_FAULTS = FaultBit.LOCALISATION
HARD_FAULTS = FaultBit(~SOFT_FAULTS & 0xFFFF)


@dataclass(frozen=True)
class SafetyInputs:
    """What the state machine looks at in one cycle."""

    faults: FaultBit
    enable: bool
    speed_mps: float
    have_inputs: bool = True


@dataclass(frozen=True)
class SafetyState:
    """State machine memory: state and the time the last hard fault was seen."""

    state: GwState = GwState.INIT
    last_fault_t: float = -math.inf


def step_state(prev: SafetyState, inp: SafetyInputs, now: float,
               cfg: SafetyConfig) -> SafetyState:
    """One transition of the gateway state machine."""
    # (an Enum Flag's operators are Python code: a clean cycle, the usual one, skips them)
    hard = inp.faults is not FaultBit.NONE and inp.faults & HARD_FAULTS
    if hard:
        if prev.state is GwState.INIT and not inp.have_inputs:
            return SafetyState(GwState.INIT, prev.last_fault_t)
        return SafetyState(GwState.FAULT, now)
    if prev.state is GwState.FAULT and now - prev.last_fault_t < cfg.recovery_s:
        return prev
    if not inp.have_inputs:
        return SafetyState(GwState.INIT, prev.last_fault_t)
    speed_kmh = inp.speed_mps * 3.6
    allowed = (inp.enable and inp.faults is FaultBit.NONE
               and cfg.speed_min_kmh <= speed_kmh <= cfg.speed_max_kmh)
    return SafetyState(GwState.ACTIVE if allowed else GwState.STANDBY, prev.last_fault_t)


@dataclass(frozen=True)
class LimiterState:
    """Recent commanded corrections (time, value) within the window, newest last."""

    history: tuple[tuple[float, float], ...] = ()

    @property
    def last(self) -> float:
        """The last commanded correction (0 before the first)."""
        return self.history[-1][1] if self.history else 0.0


def correction_bounds(torque_request: float, cfg: SafetyConfig) -> tuple[float, float]:
    """Admissible correction: |u| <= corr_max and request + u within the motor limits (eq 38)."""
    lo = max(-cfg.corr_max_nm, cfg.torque_min_nm - torque_request)
    hi = min(cfg.corr_max_nm, cfg.torque_max_nm - torque_request)
    return lo, hi


def limit_correction(requested: float, active: bool, torque_request: float, now: float,
                     dt: float, prev: LimiterState, cfg: SafetyConfig
                     ) -> tuple[float, LimiterState]:
    """Saturate and rate-limit the solver's correction; return it and the new limiter state.

    Order: per-frame rate limit (growing / shrinking magnitude, across zero growing from
    zero), window limit, then the absolute and motor-torque bounds, which win over the rate
    limits (less torque is safe).
    """
    window = tuple((t, u) for t, u in prev.history if now - t < cfg.window_s - 1e-9)
    out = 0.0
    if active and math.isfinite(requested) and math.isfinite(torque_request):
        last = prev.last
        up, down = cfg.rate_up_nm_per_s * dt, cfg.rate_down_nm_per_s * dt
        # As openpilot's torque rate limits: the magnitude grows by at most `up` and shrinks
        # by at most `down`; a step across zero may shrink to zero and grow from there, on
        # the other side, by at most `up`.
        lo_r = last - up if last <= 0.0 else max(last - down, -up)
        hi_r = last + up if last >= 0.0 else min(last + down, up)
        out = min(max(requested, lo_r), hi_r)
        # The window limits the change against every value of the window and the last one
        # (held since, however old); it never moves the correction past the last value
        # (after a zeroed or forced frame the window holds values further apart).
        values = [u for _, u in window] + [last]
        out = min(max(out, min(max(values) - cfg.window_max_delta_nm, last)),
                  max(min(values) + cfg.window_max_delta_nm, last))
        lo, hi = correction_bounds(torque_request, cfg)
        out = min(max(out, lo), hi) if lo <= hi else 0.0
    return out, LimiterState((*window, (now, out)))
