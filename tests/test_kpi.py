"""KPIs (eqs 45-48), the eq-37 reference, the wheel acceleration and the event window."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.tools import kpi

DT = kpi.DT


def _t(seconds: float) -> np.ndarray:
    return np.arange(round(seconds / DT)) * DT


# --- eqs 45-48 on analytic signals -------------------------------------------------------


def test_rms_of_sinusoid_is_amplitude_over_sqrt2() -> None:
    t = _t(2.0)  # whole periods of 2 Hz
    assert kpi.rms(1.7 * np.sin(2 * np.pi * 2.0 * t)) == pytest.approx(1.7 / math.sqrt(2), 1e-9)


def test_vdv_of_constant_and_of_sinusoid() -> None:
    t = _t(4.0)
    assert kpi.vdv(np.full(t.size, 0.5), DT) == pytest.approx(0.5 * 4.0**0.25, 1e-9)
    # integral of A^4 sin^4 over whole periods = 3/8 A^4 T
    e = 2.0 * np.sin(2 * np.pi * 1.0 * t)
    assert kpi.vdv(e, DT) == pytest.approx(2.0 * (3 / 8 * 4.0) ** 0.25, 1e-6)


def test_rms_jerk_of_ramp_is_its_slope() -> None:
    t = _t(1.0)
    assert kpi.rms_jerk(3.0 * t - 1.0, DT) == pytest.approx(3.0, 1e-9)
    assert kpi.rms_jerk(np.full(50, 2.0), DT) == pytest.approx(0.0, abs=1e-12)


def test_rms_jerk_of_sinusoid() -> None:
    t = np.arange(1000) * 0.001
    a = np.sin(2 * np.pi * 5.0 * t)
    expected = 2 * np.pi * 5.0 / math.sqrt(2)
    assert kpi.rms_jerk(a, 0.001) == pytest.approx(expected, rel=2e-3)


def test_max_abs() -> None:
    assert kpi.max_abs([0.1, -0.7, 0.3]) == pytest.approx(0.7)


def test_empty_and_bad_inputs_raise() -> None:
    with pytest.raises(ValueError):
        kpi.rms([])
    with pytest.raises(ValueError):
        kpi.vdv([1.0], 0.0)
    with pytest.raises(ValueError):
        kpi.jerk([1.0], DT)


def test_reduction_pct() -> None:
    red = kpi.reduction_pct({"a": 2.0, "b": 1.0, "c": 0.0, "d": 1.0},
                            {"a": 1.0, "b": 1.5, "c": 0.0})
    assert red["a"] == pytest.approx(50.0)
    assert red["b"] == pytest.approx(-50.0)
    assert math.isnan(red["c"])
    assert "d" not in red


# --- eq 37 -------------------------------------------------------------------------------


def test_equivalent_mass_includes_wheels_and_motor() -> None:
    vp = kpi.VehicleConstants()
    expected = 554 + 2 * 0.6 / 0.27**2 + 2 * 0.8 / 0.28**2 + 0.03 * 9.23**2 / 0.28**2
    assert vp.m_equiv == pytest.approx(expected)


def test_reference_accel_values_and_signs() -> None:
    vp = kpi.VehicleConstants()
    # standstill: traction only
    a = kpi.reference_accel(10.0, 0.0, vp)
    assert float(a) == pytest.approx(10.0 * 9.23 * 0.95 / 0.28 / vp.m_equiv)
    assert float(kpi.reference_accel(0.0, 0.0, vp)) == 0.0
    # coasting at 30 km/h: rolling resistance and drag decelerate
    v = 30 / 3.6
    f = (0.012 + 5e-6 * v * v) * 554 * 9.81 + 0.5 * 1.2 * 0.9 * v * v
    assert float(kpi.reference_accel(0.0, v, vp)) == pytest.approx(-f / vp.m_equiv)
    # resistance opposes the motion when reversing
    assert float(kpi.reference_accel(0.0, -v, vp)) == pytest.approx(f / vp.m_equiv)
    # arrays broadcast
    out = kpi.reference_accel(np.array([0.0, 20.0]), np.array([v, v]), vp)
    assert out.shape == (2,) and out[1] > 0 > out[0]


def test_reference_speed_without_resistance_is_linear() -> None:
    vp = kpi.VehicleConstants(f0=0.0, f2=0.0, cda=0.0)
    torque = np.full(101, 15.0)
    v = kpi.reference_speed(torque, 2.0, DT, vp)
    a = 15.0 * vp.gear * vp.eff / vp.r_rear / vp.m_equiv
    assert v[-1] == pytest.approx(2.0 + a * 1.0, 1e-9)


def test_vehicle_constants_are_validated() -> None:
    with pytest.raises(ValueError, match="m_tot"):
        kpi.VehicleConstants(m_tot=-1.0)
    with pytest.raises(ValueError, match="cda"):
        kpi.VehicleConstants(cda=float("nan"))


# --- wheel acceleration ------------------------------------------------------------------


def test_wheel_accel_of_speed_ramp() -> None:
    t = _t(3.0)
    r = 0.27
    omega = (8.0 - 1.5 * t) / r
    acc = kpi.wheel_accel(omega, DT, 10.0, r)
    np.testing.assert_allclose(acc, -1.5, atol=1e-6)
    np.testing.assert_allclose(kpi.wheel_speed(omega, DT, 10.0, r), 8.0 - 1.5 * t, atol=1e-6)


def test_wheel_accel_keeps_slow_and_cuts_fast_content() -> None:
    t = _t(4.0)
    r = 0.27
    slow, fast = 0.2 * np.sin(2 * np.pi * 1.0 * t), 0.01 * np.sin(2 * np.pi * 40.0 * t)
    acc = kpi.wheel_accel((8.0 + slow + fast) / r, DT, 10.0, r)
    inner = slice(50, -50)
    expected = 0.2 * 2 * np.pi * np.cos(2 * np.pi * t)  # d/dt of the slow part
    assert kpi.rms(acc[inner] - expected[inner]) < 0.03 * kpi.rms(expected[inner])
    # the 40 Hz part alone would give 2.5 m/s^2 amplitude; it is cut well below 0.1
    assert kpi.max_abs(acc[inner] - expected[inner]) < 0.1


def test_lowpass_rejects_bad_cutoff_and_short_signals() -> None:
    with pytest.raises(ValueError, match="cutoff"):
        kpi.lowpass(np.zeros(100), DT, 60.0)
    with pytest.raises(ValueError, match="short"):
        kpi.lowpass(np.zeros(5), DT, 10.0)


def test_travelled_distance() -> None:
    d = kpi.travelled_distance(np.full(101, 10.0), DT, 0.3)
    assert d[0] == 0.0 and d[-1] == pytest.approx(3.0)


# --- event and window ----------------------------------------------------------------------


def _travels(n: int, k_bump: int, pitch: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Front travels: a 12 mm torque-release pitch at sample 100 (160 ms lag into a 2 Hz,
    0.3-damped body mode, as the plant's), then a bump at `k_bump`."""
    from scipy.signal import lsim

    t = np.arange(n) * DT
    x = np.zeros(n)
    if pitch:
        wn, zeta = 2 * np.pi * 2.0, 0.3
        lagged = np.where(t > 1.0, 12.0 * (1 - np.exp(-(t - 1.0) / 0.16)), 0.0)
        x = lsim(([wn**2], [1, 2 * zeta * wn, wn**2]), lagged, t)[1]
    bump = np.zeros(n)
    bump[k_bump:k_bump + 4] = [8.0, 18.0, 12.0, 4.0]
    return x + bump, x + 0.9 * bump


def test_event_found_at_the_bump_not_at_the_pitch_change() -> None:
    n = 600
    d = np.arange(n) * 0.08  # 8 m/s
    fl, fr = _travels(n, 300)
    ev = kpi.event_from_suspension(d, fl, fr)
    assert ev.detected
    assert ev.start_m == pytest.approx(d[300])
    assert ev.end_m == pytest.approx(d[304])


def test_event_length_is_capped() -> None:
    n = 400
    d = np.arange(n) * 0.08
    fl = np.zeros(n)
    fl[200:] = 20.0  # never comes back
    ev = kpi.event_from_suspension(d, fl, fl, max_event_m=0.5)
    assert ev.end_m - ev.start_m == pytest.approx(0.5)


def test_no_event_raises() -> None:
    n = 400
    d = np.arange(n) * 0.08
    fl, fr = _travels(n, 0, pitch=True)
    fl[:4] = fr[:4] = 0.0
    fl[250] += 6.0  # a one-sample glitch is no event
    with pytest.raises(kpi.EventNotFoundError, match="--event-m"):
        kpi.event_from_suspension(d, fl, fr)
    # a bump while standing still is not a road event either
    fl2, fr2 = _travels(n, 300, pitch=False)
    with pytest.raises(kpi.EventNotFoundError):
        kpi.event_from_suspension(np.zeros(n), fl2, fr2)


def test_kpi_window_and_event_parsing() -> None:
    ev = kpi.RoadEvent.parse("20:20.25")
    assert kpi.kpi_window(ev, 1.686, 1.0, 3.0) == pytest.approx((19.0, 20.25 + 1.686 + 3.0))
    with pytest.raises(ValueError):
        kpi.RoadEvent.parse("20")
    with pytest.raises(ValueError):
        kpi.RoadEvent(5.0, 4.0)


def test_window_slice() -> None:
    d = np.arange(100) * 0.1
    s = kpi.window_slice(d, (2.0, 3.0))
    assert d[s][0] == pytest.approx(2.0) and d[s][-1] == pytest.approx(3.0)
    with pytest.raises(ValueError):
        kpi.window_slice(d, (20.0, 30.0))


# --- the KPI set ---------------------------------------------------------------------------


def _signals(amp: float, n: int = 600) -> tuple[kpi.KpiSignals, np.ndarray]:
    vp = kpi.VehicleConstants()
    torque = np.full(n, -2.0)
    v_ref = kpi.reference_speed(torque, 8.0, DT, vp)
    a_ref = kpi.reference_accel(torque, v_ref, vp)
    t = np.arange(n) * DT
    u = t - 2.0
    osc = np.where(u > 0, amp * np.exp(-u / 0.4) * np.sin(2 * np.pi * 2.5 * u), 0.0)
    v = v_ref + np.concatenate([[0.0], np.cumsum(0.5 * (osc[1:] + osc[:-1]) * DT)])
    return kpi.KpiSignals(a_ref + osc, v / vp.r_front, torque), osc


def test_compute_kpis_keys_and_values() -> None:
    sig, osc = _signals(1.0)
    window = (10.0, 40.0)
    out = kpi.compute_kpis(sig, window)
    assert tuple(out) == kpi.KPI_KEYS
    s = kpi.window_slice(sig.distance, window)
    assert out["rms_acc_error"] == pytest.approx(kpi.rms(osc[s]), rel=1e-3)
    assert out["max_acc_error"] == pytest.approx(kpi.max_abs(osc[s]), rel=1e-3)
    assert out["vdv"] == pytest.approx(kpi.vdv(osc[s]), rel=1e-3)
    assert out["rms_wheel_acc_error"] == pytest.approx(out["rms_acc_error"], rel=0.05)
    assert out["p2p_speed_osc"] > out["rms_speed_osc"] > 0


def test_no_oscillation_gives_near_zero_errors_and_halving_halves() -> None:
    quiet = kpi.compute_kpis(_signals(0.0)[0], (10.0, 40.0))
    assert quiet["rms_acc_error"] < 1e-6 and quiet["rms_speed_osc"] < 1e-4
    red = kpi.reduction_pct(kpi.compute_kpis(_signals(1.0)[0], (10.0, 40.0)),
                            kpi.compute_kpis(_signals(0.5)[0], (10.0, 40.0)))
    for key in kpi.KPI_KEYS:
        assert red[key] == pytest.approx(50.0, abs=1.0), key


def test_kpi_signals_reject_mismatched_lengths() -> None:
    with pytest.raises(ValueError, match="length"):
        kpi.KpiSignals(np.zeros(10), np.zeros(11), np.zeros(10))
