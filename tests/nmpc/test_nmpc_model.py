"""Prediction model: state layout, steady state, reference acceleration, force signs."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from nmpc import model as m
from nmpc.model import ModelParams, dynamics, reference_accel, steady_state

P = ModelParams()
_X = ca.SX.sym("x", m.N_STATES)
_W = ca.SX.sym("w", 4)
_B = ca.SX.sym("b", 4)
_U = ca.SX.sym("u")
F = ca.Function("f", [_X, _U, _W, _B], [dynamics(_X, _U, _W, _B, P)])


def xdot(x: np.ndarray, cmd: float, w: np.ndarray | None = None,
         tanb: np.ndarray | None = None) -> np.ndarray:
    zero = np.zeros(4)
    return np.array(F(x, cmd, zero if w is None else w, zero if tanb is None else tanb)).ravel()


def test_state_layout() -> None:
    assert len(m.STATE_NAMES) == m.N_STATES == 24
    names = m.STATE_NAMES
    assert names[m.IX_V] == "v" and names[m.IX_TM] == "T_m"
    assert names[m.IX_TW] == "twist" and names[m.IX_TW_DOT] == "twist_rate"
    assert names[m.IX_ZB] == "z_b" and names[m.IX_PITCH] == "pitch"
    assert names[m.IX_ZB_DOT] == "z_b_dot" and names[m.IX_PITCH_DOT] == "pitch_dot"
    for sl, stem in ((m.IX_DX, "dx_"), (m.IX_DX_DOT, "dx_dot_"), (m.IX_ZU, "z_u_"),
                     (m.IX_ZU_DOT, "z_u_dot_")):
        assert list(names[sl]) == [stem + c for c in m.CORNERS]


def test_derived_masses() -> None:
    assert P.mass_sprung == pytest.approx(554 - 2 * 18 - 2 * 24)
    assert P.cg_to_rear == pytest.approx(0.726)
    spin = 2 * 0.6 / 0.27**2 + (2 * 0.8 + 0.03 * 9.23**2) / 0.28**2
    assert P.mass_equivalent == pytest.approx(554 + spin)


def test_reference_accel_eq37() -> None:
    v, t = 8.0, 20.0
    force = t * 9.23 * 0.95 / 0.28 - (0.012 + 5e-6 * v**2) * 554 * 9.81 - 0.5 * 1.2 * 0.9 * v**2
    assert reference_accel(t, v, P) == pytest.approx(force / P.mass_equivalent)


@pytest.mark.parametrize(("v", "torque"), [(0.0, 0.0), (30 / 3.6, -2.0), (12.0, 40.0)])
def test_steady_state_is_quasi_static(v: float, torque: float) -> None:
    x = steady_state(v, torque, P)
    assert x[m.IX_V] == v and x[m.IX_TM] == torque
    d = xdot(x, torque)
    assert d[m.IX_V] == pytest.approx(reference_accel(torque, v, P), abs=1e-12)
    rest = np.delete(d, m.IX_V)
    assert np.abs(rest).max() < 1e-9  # every mass shares the acceleration, no rates


def test_steady_state_load_transfer_and_bushings() -> None:
    x = steady_state(10.0, 50.0, P)
    travel = m.suspension_travel(x, P)
    assert travel[2] > 0 > travel[0]  # squat: rear compressed, front extended
    assert np.all(x[m.IX_DX][2:] > 0)  # driven rear hubs pushed ahead of the body
    at_rest = steady_state(0.0, 0.0, P)
    assert np.abs(m.suspension_travel(at_rest, P)).max() < 1e-3


def test_travel_helpers_roundtrip() -> None:
    x = steady_state(8.0, 5.0, P)
    x[m.IX_PITCH] = 0.01
    travel = np.array([0.01, -0.02, 0.005, 0.0])
    rate = np.array([0.1, 0.0, -0.1, 0.2])
    y = m.with_suspension_travel(x, travel, rate, P)
    np.testing.assert_allclose(m.suspension_travel(y, P), travel, atol=1e-15)
    assert y[m.IX_ZB] == x[m.IX_ZB] and y[m.IX_PITCH] == x[m.IX_PITCH]
    corner_rate = y[m.IX_ZU_DOT] - (y[m.IX_ZB_DOT] - np.array([1, 1, -1, -1])
                                    * np.array([P.sprung_cg_to_front] * 2
                                               + [P.wheelbase - P.sprung_cg_to_front] * 2)
                                    * y[m.IX_PITCH_DOT])
    np.testing.assert_allclose(corner_rate, rate, atol=1e-12)


def test_upslope_pushes_hub_back_and_up() -> None:
    """A rising effective road ahead (eq 11) lifts the hub and pushes it backwards."""
    x = steady_state(8.0, 0.0, P)
    flat = xdot(x, 0.0)
    tanb = np.array([0.2, 0.2, 0.0, 0.0])
    slope = xdot(x, 0.0, tanb=tanb)
    assert np.all(slope[m.IX_DX_DOT][:2] < flat[m.IX_DX_DOT][:2] - 1.0)
    assert np.all(slope[m.IX_ZU_DOT][:2] > flat[m.IX_ZU_DOT][:2])  # w_dot = v tan(beta)
    np.testing.assert_allclose(slope[m.IX_DX_DOT][2:], flat[m.IX_DX_DOT][2:])
    w = xdot(x, 0.0, w=np.array([0.0, 0.0, 0.01, 0.01]))
    assert np.all(w[m.IX_ZU_DOT][2:] > 0.0)


def test_motor_lag_and_drive() -> None:
    x = steady_state(8.0, 0.0, P)
    d = xdot(x, 16.0)
    assert d[m.IX_TM] == pytest.approx(16.0 / P.motor_lag)
    x[m.IX_TM] = 10.0
    d = xdot(x, 10.0)
    assert np.all(d[m.IX_DX_DOT][2:] > 0) and np.allclose(d[m.IX_DX_DOT][:2], d[m.IX_DX_DOT][0])
    assert d[m.IX_PITCH_DOT] < 0  # drive reaction: nose up


@pytest.mark.parametrize("bad", [{"mass_total": -1.0}, {"cg_to_front": 2.0},
                                 {"efficiency": 1.5}, {"motor_lag": float("nan")}])
def test_params_validated(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        ModelParams(**bad)


@pytest.mark.parametrize("params", [ModelParams(), ModelParams(halfshaft_stiffness=3500.0)],
                         ids=["rigid", "compliant"])
def test_state_builder_equals_steady_state_with_travel(params: ModelParams) -> None:
    """The loop's state build is the composition it replaces, to the last bit."""
    build = m.StateBuilder(params)
    rng = np.random.default_rng(5)
    for _ in range(50):
        v, torque = rng.uniform(0.0, 20.0), rng.uniform(-40.0, 60.0)
        travel, rate = rng.normal(0.0, 0.01, 4), rng.normal(0.0, 0.1, 4)
        ref = m.with_suspension_travel(steady_state(v, torque, params), travel, rate, params)
        np.testing.assert_array_equal(build.state(v, torque, tuple(travel), tuple(rate)), ref)
        no_twist = build.state(v, torque, travel, rate, twist=False)
        if params.compliant:
            assert no_twist[m.IX_TW] == 0.0 and ref[m.IX_TW] != 0.0
            no_twist[m.IX_TW] = ref[m.IX_TW]
        np.testing.assert_array_equal(no_twist, ref)


@pytest.mark.parametrize("compliant", [False, True])
def test_a_mass_parameter_predicts_as_a_model_of_that_mass(compliant: bool) -> None:
    """The run-time total mass (the NMPC's `mass` slot) gives the dynamics, the output and
    the reference of a model built with that mass (sprung centre of mass, static loads)."""
    from dataclasses import replace

    from nmpc.ocp import _Quadricycle

    base = replace(P, halfshaft_stiffness=3500.0 if compliant else 0.0)
    heavy = replace(base, mass_total=640.0)
    msym = ca.SX.sym("m")
    rng = np.random.default_rng(3)
    x = steady_state(9.0, 6.0, heavy) + rng.normal(size=m.N_STATES) * 1e-3
    w, tb = rng.normal(size=4) * 0.01, rng.normal(size=4) * 0.05
    with_param = ca.Function("fp", [_X, _U, _W, _B, msym],
                             [dynamics(_X, _U, _W, _B, base, msym), m.body_accel(_X, base, msym)])
    built = ca.Function("fb", [_X, _U, _W, _B], [dynamics(_X, _U, _W, _B, heavy),
                                                  m.body_accel(_X, heavy)])
    d_p, a_p = with_param(x, 7.0, w, tb, 640.0)
    d_b, a_b = built(x, 7.0, w, tb)
    assert np.allclose(np.array(d_p), np.array(d_b), rtol=1e-12, atol=1e-9)
    assert float(a_p) == pytest.approx(float(a_b), rel=1e-12, abs=1e-12)
    ref_p = _Quadricycle(base, mass=640.0).reference(7.0, 9.0)
    assert float(ref_p) == pytest.approx(reference_accel(7.0, 9.0, heavy), rel=1e-12)
    # and the nominal mass as a parameter is the nominal model
    d_n, _ = with_param(x, 7.0, w, tb, base.mass_total)
    d_0 = ca.Function("f0", [_X, _U, _W, _B], [dynamics(_X, _U, _W, _B, base)])(x, 7.0, w, tb)
    assert np.allclose(np.array(d_n), np.array(d_0), rtol=1e-12, atol=1e-9)
    assert not np.allclose(np.array(d_p), np.array(d_0), rtol=1e-6, atol=1e-6)
