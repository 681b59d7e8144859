"""The compact Gauss-Newton and residual functions (one substep called along the horizon,
forward sensitivities) against the spelled-out SX residual and its CasADi Jacobian."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from nmpc.model import ModelParams, steady_state
from nmpc.ocp import NmpcSettings, build_ocp, weight_vector
from nmpc.sensitivity import gauss_newton_function, residual_function

CASES = [
    (NmpcSettings(delay_s=0.13), ModelParams()),  # the packaged rigid drivetrain
    (NmpcSettings(delay_s=0.11, iterations=3), ModelParams(halfshaft_stiffness=3500.0)),
    (NmpcSettings(steps=(0.01, 0.05), substep=0.02, delay_s=0.0), ModelParams()),  # no delay
    # the lash-zone rate rows, a band wide enough that they weigh on every point
    (NmpcSettings(delay_s=0.13, lash_rate_weight=1.0, lash_band_nm=20.0), ModelParams()),
]


def _point(settings: NmpcSettings, params: ModelParams, seed: int) -> tuple[np.ndarray, ...]:
    """A random correction sequence and packed parameter vector near a driving state."""
    o = build_ocp(settings, params)
    lay, rng = o.layout, np.random.default_rng(seed)
    p = np.zeros(lay.size)
    x0 = steady_state(float(rng.uniform(3.0, 15.0)), float(rng.uniform(-10.0, 40.0)), params)
    p[lay.x0] = x0 + rng.normal(size=lay.n_states) * 1e-3
    p[lay.preview] = rng.normal(size=lay.preview.stop - lay.preview.start) * 0.01
    p[lay.pending] = rng.uniform(-10.0, 40.0, size=o.grid.n_pending)
    p[lay.torque_request] = rng.uniform(-10.0, 40.0)
    p[lay.prev_correction] = rng.uniform(-5.0, 5.0)
    p[lay.weights] = weight_vector(settings)
    p[lay.speed_offset] = rng.normal() * 0.1
    p[lay.delay_h] = o.grid.delay_intervals(settings.delay(params))
    p[lay.motor_lag] = params.motor_lag
    p[lay.mass] = params.mass_total * float(rng.uniform(0.8, 1.2))
    u = rng.uniform(-15.0, 15.0, size=o.grid.n_controls)
    return u, p


@pytest.mark.parametrize(("settings", "params"), CASES)
def test_compact_functions_equal_the_spelled_out_residual(settings: NmpcSettings,
                                                          params: ModelParams) -> None:
    o = build_ocp(settings, params)
    jac = ca.jacobian(o.residual, o.u)
    full = ca.Function("full", [o.u, o.p], [o.residual, ca.mtimes(jac.T, jac),
                                            ca.mtimes(jac.T, o.residual)])
    gn, res = gauss_newton_function(settings, params), residual_function(settings, params)
    for seed in range(3):
        u, p = _point(settings, params, seed)
        want = [np.array(v) for v in full(u, p)]
        got = [np.array(v) for v in gn(u, p)]
        for w, g in zip(want, got, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-12 * np.abs(w).max())
        np.testing.assert_allclose(np.array(res(u, p)), want[0], rtol=1e-12, atol=1e-15)
        assert np.abs(want[2]).max() > 0.0  # the corrections do move the residual


def test_compact_code_is_a_fraction_of_the_spelled_out_one() -> None:
    """What a cycle has to load from a cold cache: the generated C of the compact
    Gauss-Newton function against the SX one's (about 1.8 MB of machine code)."""
    settings, params = CASES[0]
    o = build_ocp(settings, params)
    jac = ca.jacobian(o.residual, o.u)
    spelled = ca.Function("quadgw_nmpc_gn", [o.u, o.p], [o.residual, ca.mtimes(jac.T, jac),
                                                          ca.mtimes(jac.T, o.residual)])
    sizes = []
    for fn in (spelled, gauss_newton_function(settings, params)):
        gen = ca.CodeGenerator("gn.c", {"with_header": False})
        gen.add(fn)
        sizes.append(len(gen.dump()))
    assert sizes[1] < 0.2 * sizes[0], sizes
