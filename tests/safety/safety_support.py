"""Helpers of the safety tests: hypothesis settings, frame builders, the limiter's contract."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import cast

import can
from hypothesis import HealthCheck, settings

from gateway.common.codec import Codec
from gateway.common.e2e import crc8_reference
from gateway.config import SafetyConfig
from gateway.safety import LimiterState, correction_bounds

CODEC = Codec()
DB = CODEC.db
EPS = 1e-9


def dbc_values(frame_id: int, data: bytes | bytearray) -> dict[str, float]:
    """cantools' own decode of a frame: physical values, no choices, no range check."""
    raw = DB.get_message_by_frame_id(frame_id).decode(bytes(data), decode_choices=False)
    return {k: float(v) for k, v in cast(Mapping[str, float], raw).items()}


def fuzz(examples: int) -> settings:
    """Settings of one property test: `examples` at the default 100, scaled by the profile."""
    scale = settings().max_examples / 100  # the active profile's count
    return settings(max_examples=max(1, round(examples * scale)), database=None,
                    deadline=None, suppress_health_check=[HealthCheck.too_slow])


def midrange(name: str, frac: float = 1 / 3) -> dict[str, float]:
    """A value for every non-protection signal of `name`, `frac` of the way into its range."""
    out: dict[str, float] = {}
    for sig in DB.get_message_by_name(name).signals:
        if sig.name in ("CRC", "AliveCounter"):
            continue
        assert sig.minimum is not None and sig.maximum is not None
        lo, hi = float(sig.minimum), float(sig.maximum)
        raw = round((lo + (hi - lo) * frac - sig.offset) / sig.scale)
        out[sig.name] = raw * sig.scale + sig.offset
    return out


def frame(name: str, values: Mapping[str, float] | None = None, counter: int = 0,
          timestamp: float = 0.0) -> can.Message:
    """A correct frame of `name` (protected ones with `counter` and the CRC)."""
    vals = midrange(name) if values is None else values
    spec = CODEC.table.by_name[name]
    return CODEC.encode(name, vals, timestamp=timestamp,
                        counter=counter if spec.protected else None)


def resign(frame_id: int, data: bytes | bytearray) -> bytes:
    """`data` with byte 0 replaced by the reference (crccheck) CRC."""
    body = bytes(data)
    if not body:
        return body
    return bytes((crc8_reference(frame_id, body),)) + body[1:]


def raw_frame(frame_id: int, data: bytes, *, extended: bool = False, dlc: int | None = None,
              error: bool = False, remote: bool = False) -> can.Message:
    """A frame exactly as given (no checks by python-can)."""
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended,
                       dlc=len(data) if dlc is None else dlc, is_error_frame=error,
                       is_remote_frame=remote, check=False)


def clamp(x: float, lo: float, hi: float) -> float:
    """`x` limited to [lo, hi]."""
    return min(max(x, lo), hi)


def rate_interval(last: float, cfg: SafetyConfig, dt: float) -> tuple[float, float]:
    """The per-frame rate limits of openpilot's torque checks, around the last correction.

    The magnitude may grow by at most `rate_up * dt` and shrink by at most
    `rate_down * dt`; a step across zero shrinks to zero (within `rate_down * dt` in
    total) and grows on the other side from zero (at most `rate_up * dt`).
    """
    up, down = cfg.rate_up_nm_per_s * dt, cfg.rate_down_nm_per_s * dt
    if last > 0:
        return max(last - down, -up), last + up
    if last < 0:
        return last - up, min(last + down, up)
    return -up, up


def window_interval(prev: LimiterState, now: float, cfg: SafetyConfig) -> tuple[float, float]:
    """The window limit: within `window_max_delta` of every correction of the last
    `window_s` and of the last one (held since, however old), relaxed to include the last
    (the window limits change, it never moves the correction past the last value)."""
    last = prev.last
    values = [u for t, u in prev.history if now - t < cfg.window_s - EPS] + [last]
    return (min(max(values) - cfg.window_max_delta_nm, last),
            max(min(values) + cfg.window_max_delta_nm, last))


def check_limiter_step(requested: float, active: bool, torque_request: float, now: float,
                       dt: float, prev: LimiterState, cfg: SafetyConfig, out: float) -> bool:
    """Assert the limiter's contract for one frame; return whether the bounds forced the step.

    - not active, or a non-finite request or torque request: exactly zero;
    - no admissible correction (the request alone is beyond the motor limits by more than
      `corr_max`): exactly zero;
    - otherwise `out` is admissible (|out| <= corr_max, request + out within the motor
      limits) and, when some admissible value satisfies the rate and window limits, `out`
      is the one nearest to the solver's request;
    - only when none does, the bounds win (forced step): `out` is the admissible value
      nearest to the rate/window set, and the step either reduces |correction| or puts
      request + correction on the motor limit it had crossed.
    """
    assert isinstance(out, float) and math.isfinite(out)
    assert abs(out) <= cfg.corr_max_nm + EPS
    if not (active and math.isfinite(requested) and math.isfinite(torque_request)):
        assert out == 0.0
        return False
    lo, hi = correction_bounds(torque_request, cfg)
    if lo > hi:
        assert out == 0.0
        return False
    assert lo - EPS <= out <= hi + EPS
    assert cfg.torque_min_nm - EPS <= torque_request + out <= cfg.torque_max_nm + EPS
    f_lo, f_hi = rate_interval(prev.last, cfg, dt)
    w_lo, w_hi = window_interval(prev, now, cfg)
    f_lo, f_hi = max(f_lo, w_lo), min(f_hi, w_hi)
    assert f_lo <= prev.last <= f_hi  # holding the last value always satisfies the limits
    a_lo, a_hi = max(f_lo, lo), min(f_hi, hi)
    if a_lo <= a_hi:
        assert math.isclose(out, clamp(requested, a_lo, a_hi), abs_tol=EPS), (out, a_lo, a_hi)
        return False
    assert math.isclose(out, hi if f_lo > hi else lo, abs_tol=EPS)
    on_limit = (math.isclose(torque_request + out, cfg.torque_max_nm, abs_tol=EPS)
                or math.isclose(torque_request + out, cfg.torque_min_nm, abs_tol=EPS))
    assert abs(out) < abs(prev.last) or on_limit
    return True
