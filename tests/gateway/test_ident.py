"""Powertrain identification on synthetic signals of known pure delay and lag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.ident import (
    IdentSettings,
    OnlineIdentifier,
    combine,
    find_events,
    identify,
    simulate,
)

DT = 0.01
S = IdentSettings()


def _plant(u: np.ndarray, delay: float, lag: float, fine: int = 50) -> np.ndarray:
    """Torque of a delayed first-order lag, integrated finely (not the fitted formula)."""
    h = DT / fine
    y = np.zeros(len(u))
    torque = float(u[0])
    y[0] = torque
    for k in range(len(u) - 1):
        for j in range(fine):
            idx = math.floor((k * DT + (j + 0.5) * h - delay) / DT + 1e-9)
            torque += h * (float(u[max(idx, 0)]) - torque) / lag
        y[k + 1] = torque
    return y


def _command(n: int = 700) -> np.ndarray:
    u = np.zeros(n)
    u[100:] = 40.0   # tip-in
    u[350:] = -1.5   # release
    u[560:600] = 10.0  # a short correction-like pulse
    return u


@pytest.mark.parametrize(("delay", "lag"), [(0.1, 0.16), (0.083, 0.128), (0.117, 0.192)])
def test_recovers_delay_and_lag_below_the_sample_period(delay: float, lag: float) -> None:
    u = _command()
    y = np.round(_plant(u, delay, lag), 2)  # the DBC's 0.01 N m resolution
    t = np.arange(len(u)) * DT
    est, events, fits = identify(t, u, y, S, DT)
    assert est is not None and len(events) == 3 and len(fits) == 3
    assert est.delay_s == pytest.approx(delay, abs=5e-4)
    assert est.lag_s == pytest.approx(lag, rel=0.01)
    assert est.fit_rmse_nm < 0.05


def test_interval_covers_the_truth_with_noise() -> None:
    u = _command()
    rng = np.random.default_rng(3)
    y = _plant(u, 0.105, 0.15) + rng.normal(0.0, 0.3, len(u))
    est, _, _ = identify(np.arange(len(u)) * DT, u, y, S, DT)
    assert est is not None
    lo, hi = est.delay_ci
    assert lo <= 0.105 <= hi and 0.0 < hi - lo < 0.02
    lo, hi = est.lag_ci
    assert lo <= 0.15 <= hi


def test_no_excitation_gives_no_estimate() -> None:
    n = 500
    t = np.arange(n) * DT
    flat = np.full(n, 20.0)
    assert identify(t, flat, flat.copy(), S, DT) == (None, [], [])
    small = flat + 1.5 * (np.arange(n) > 200)  # below min_step_nm
    assert find_events(small, S, DT) == []
    assert identify(t, small, _plant(small, 0.1, 0.16), S, DT)[0] is None


def test_torque_that_does_not_follow_is_rejected() -> None:
    u = _command()
    est, events, fits = identify(np.arange(len(u)) * DT, u, np.zeros(len(u)), S, DT)
    assert events and not fits and est is None


def test_simulate_matches_the_fine_integration() -> None:
    u = _command()
    y = _plant(u, 0.1234, 0.17, fine=200)
    model = simulate(u, float(y[80]), 80, 400, DT, 0.1234, 0.17)
    np.testing.assert_allclose(model, y[80:401], atol=0.02)


def test_online_matches_offline() -> None:
    u = _command()
    y = np.round(_plant(u, 0.095, 0.18), 2)
    t = np.arange(len(u)) * DT
    on = OnlineIdentifier(S, DT)
    got = [e for k in range(len(u)) if (e := on.add(float(t[k]), float(u[k]), float(y[k])))]
    assert len(got) == 3 and got[-1].events == 3
    assert got[-1].delay_s == pytest.approx(0.095, abs=5e-4)
    assert got[-1].lag_s == pytest.approx(0.18, rel=0.01)
    on.gap()
    assert on.add(100.0, 0.0, 0.0) is None  # a fresh buffer, the estimate is kept
    assert on.estimate is got[-1]


def test_combine_widens_to_the_spread() -> None:
    u = _command()
    y1 = np.round(_plant(u, 0.09, 0.16), 2)
    y2 = np.round(_plant(u, 0.11, 0.16), 2)
    t = np.arange(len(u)) * DT
    _, _, f1 = identify(t, u, y1, S, DT)
    _, _, f2 = identify(t, u, y2, S, DT)
    est = combine(f1 + f2)
    assert est is not None and est.events == 6
    assert est.delay_s == pytest.approx(0.10, abs=2e-3)
    assert est.delay_ci_half > 0.005  # the events disagree by 20 ms
    assert combine([]) is None


def test_continuous_excitation_is_cut_into_windows() -> None:
    n = 650
    t = np.arange(n) * DT
    u = np.where(t < 0.5, 20.0, 20.0 + 5.0 * np.sign(np.sin(2 * np.pi * 1.5 * (t - 0.5))))
    y = np.round(_plant(u, 0.11, 0.15), 2)
    events = find_events(u, S, DT)
    assert len(events) == 2 and events[-1].k1 == n - 1  # the last one ends with the trace
    assert all((e.k1 - e.k0) * DT <= S.max_window_s + S.post_s + 0.1 for e in events)
    est, _, _ = identify(t, u, y, S, DT)
    assert est is not None and est.delay_s == pytest.approx(0.11, abs=5e-4)
    on = OnlineIdentifier(S, DT)
    got = [e for k in range(n) if (e := on.add(float(t[k]), float(u[k]), float(y[k])))]
    assert 1 <= len(got) <= 2  # one fit per 3 s window, not one per cycle
    assert got[-1].delay_s == pytest.approx(0.11, abs=5e-4)
    assert len(on.fits) == got[-1].events == len(got)
