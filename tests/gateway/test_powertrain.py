"""Online identification in the daemon: the gate, the rate limit, the state file."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gateway.ident import Estimate, IdentSettings
from gateway.powertrain import (
    IDENT_CONFIDENT,
    IDENT_LOW,
    IDENT_NONE,
    Learned,
    PowertrainTracker,
    load_state,
    passes_gate,
    save_state,
    step_toward,
    targets,
)

DT = 0.01
S = IdentSettings(enabled=True)


def _estimate(delay: float = 0.12, lag: float = 0.16, ci: float = 1e-4, events: int = 3,
              ) -> Estimate:
    return Estimate(delay, lag, ci, ci, events, 0.01)


def _confident(tracker: PowertrainTracker, est: Estimate) -> None:
    tracker.ident.estimate = est


def _run(tracker: PowertrainTracker, cycles: int, t0: float = 0.0) -> list[tuple[float, float]]:
    out = []
    for k in range(cycles):  # a steady command: no new event, the estimate stays
        new = tracker.observe(t0 + k * DT, 10.0, 10.0)
        if new is not None:
            out.append(new)
    return out


def test_gate() -> None:
    assert passes_gate(_estimate(), S)
    assert not passes_gate(None, S)
    assert not passes_gate(_estimate(events=1), S)
    assert not passes_gate(_estimate(ci=0.02), S)  # delay interval too wide
    assert not passes_gate(Estimate(0.12, 0.16, 1e-4, 0.05, 3, 0.01), S)  # lag too uncertain


def test_low_confidence_keeps_the_delay() -> None:
    tr = PowertrainTracker(S, DT, 0.13, 0.16)
    assert tr.state == IDENT_NONE
    _confident(tr, _estimate(ci=0.03))
    assert _run(tr, 200) == [] and tr.delay_s == 0.13 and tr.lag_s == 0.16
    assert tr.state == IDENT_LOW
    assert tr.frame_values()["IdentState"] == IDENT_LOW
    assert tr.frame_values()["CompensatedDelay"] == pytest.approx(0.13)


def test_rate_limit_and_bounds() -> None:
    tr = PowertrainTracker(S, DT, 0.13, 0.16)
    _confident(tr, _estimate(delay=0.12, lag=0.2))
    changes = _run(tr, 400)
    delays = np.array([0.13] + [d for d, _ in changes])
    assert np.all(np.abs(np.diff(delays)) <= S.rate_s_per_s * DT + 1e-12)
    assert delays[-1] == pytest.approx(0.12 + S.latency_s)
    reached = int(np.argmax(delays >= 0.12 + S.latency_s - 1e-12))
    assert reached == pytest.approx(2.0 / DT, abs=2)  # 20 ms at 10 ms/s: 2 s
    lags = np.array([0.16] + [g for _, g in changes])
    assert np.all(np.abs(np.diff(lags)) <= S.lag_rate_pct_per_s / 100 * lags[:-1] * DT + 1e-12)
    assert tr.state == IDENT_CONFIDENT
    # a delay beyond the bound is clipped to it
    assert targets(_estimate(delay=0.5), S)[0] == S.delay_max_s
    assert step_toward(1.0, 0.0, 0.25) == 0.75 and step_toward(1.0, 1.1, 0.25) == 1.1


def test_adapt_off_never_changes() -> None:
    tr = PowertrainTracker(replace(S, adapt=False), DT, 0.13, 0.16)
    _confident(tr, _estimate(delay=0.08))
    assert _run(tr, 100) == [] and tr.delay_s == 0.13


def test_state_file_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "ident.json"
    learned = Learned(0.118, 0.17, 0.001, 0.004, 5, 0.148, 0.17)
    save_state(path, learned)
    assert load_state(path) == learned
    tr = PowertrainTracker(replace(S, state_file=str(path)), DT, 0.13, 0.16)
    assert tr.restored == learned and (tr.delay_s, tr.lag_s) == (0.148, 0.17)


def test_state_written_after_a_confident_event(tmp_path: Path) -> None:
    path = tmp_path / "ident.json"
    s = replace(S, state_file=str(path), min_events=1)
    tr = PowertrainTracker(s, DT, 0.13, 0.16)
    u = np.where(np.arange(300) >= 60, 30.0, 0.0)
    y = np.zeros(len(u))
    for k in range(1, len(u)):  # exact model: 100 ms delay, 160 ms lag
        y[k] = y[k - 1] * math.exp(-DT / 0.16) + (1 - math.exp(-DT / 0.16)) * u[max(k - 11, 0)]
    for k in range(len(u)):
        tr.observe(k * DT, float(u[k]), float(y[k]))
    assert tr.history and tr.history[-1]["events"] == 1
    data = json.loads(path.read_text())
    assert data["delay_s"] == pytest.approx(0.1, abs=1e-3)
    assert data["compensated_delay_s"] == pytest.approx(0.13, abs=1e-3)
    assert load_state(path) is not None


@pytest.mark.parametrize("text", ["not json", '{"version": 9}', '{"version": 1}',
                                  '{"version": 1, "delay_s": "x"}'])
def test_bad_state_file_is_ignored(tmp_path: Path, text: str) -> None:
    path = tmp_path / "ident.json"
    path.write_text(text)
    assert load_state(path) is None
    assert load_state(tmp_path / "missing.json") is None
    tr = PowertrainTracker(replace(S, state_file=str(path)), DT, 0.13, 0.16)
    assert tr.restored is None and tr.delay_s == 0.13
