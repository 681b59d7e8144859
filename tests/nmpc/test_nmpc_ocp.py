"""OCP grid, parameter layout, bounds, warm-start shift and settings validation."""

from __future__ import annotations

import numpy as np
import pytest

from nmpc.model import ModelParams
from nmpc.ocp import (
    NmpcSettings,
    ParamLayout,
    correction_bounds,
    make_grid,
    shift_sequence,
)

P = ModelParams()


def test_default_grid() -> None:
    g = make_grid(NmpcSettings(), P)
    assert g.n_pending == 10 and g.n_controls == 8
    # 10 delay substeps, 4 of 10 ms, 4 x 5 of 10 ms
    assert len(g.sub_h) == 10 + 4 + 20 and g.n_nodes == 35
    np.testing.assert_allclose(g.node_times, np.arange(35) * 0.01, atol=1e-12)
    assert g.first_horizon_node == 10
    assert g.sub_input[:10] == tuple(range(10))
    assert g.sub_input[10:14] == (10, 11, 12, 13)
    assert g.sub_input[14:] == tuple(k for k in range(14, 18) for _ in range(5))
    np.testing.assert_allclose(g.control_starts, [0, .01, .02, .03, .04, .09, .14, .19])
    assert sum(NmpcSettings().steps) == pytest.approx(0.24)


def test_grid_substep_and_no_delay() -> None:
    s = NmpcSettings(steps=(0.01, 0.05), substep=0.02, delay_s=0.0)
    g = make_grid(s, P)
    assert g.n_pending == 0 and g.first_horizon_node == 0
    np.testing.assert_allclose(g.sub_h, [0.01] + [0.05 / 3] * 3)
    assert g.node_times[-1] == pytest.approx(0.06)


def test_layout_is_contiguous() -> None:
    lay = ParamLayout(n_nodes=35, n_pending=10)
    assert lay.x0 == slice(0, 24) and lay.preview == slice(24, 304)  # 24 states: twist too
    assert lay.pending == slice(304, 314)
    assert (lay.torque_request, lay.prev_correction) == (314, 315)
    assert lay.weights == slice(316, 321) and lay.speed_offset == 321
    assert lay.delay_h == slice(322, 332) and lay.motor_lag == 332
    assert lay.mass == 333 and lay.size == 334


def test_delay_intervals_run_time() -> None:
    g = make_grid(NmpcSettings(delay_s=0.1, max_delay_s=0.15), P)
    assert g.n_pending == 15
    np.testing.assert_allclose(g.delay_intervals(0.1), [0.0] * 5 + [0.01] * 10)
    np.testing.assert_allclose(g.delay_intervals(0.125), [0.0] * 2 + [0.005] + [0.01] * 12)
    np.testing.assert_allclose(g.delay_intervals(0.15), [0.01] * 15)
    t = g.node_times_for(0.125)
    assert t[15] == pytest.approx(0.125) and t[-1] == pytest.approx(0.125 + 0.24)
    np.testing.assert_allclose(g.node_times, g.node_times_for(0.1))
    with pytest.raises(ValueError):
        g.delay_intervals(0.16)


def test_shift_on_the_variable_grid() -> None:
    starts = np.array([0, .01, .02, .03, .04, .09, .14, .19])
    seq = np.arange(8.0)
    # each new step start + 10 ms, read on the old piecewise-constant sequence
    np.testing.assert_array_equal(shift_sequence(seq, starts, 0.01), [1, 2, 3, 4, 4, 5, 6, 7])
    np.testing.assert_array_equal(shift_sequence(seq, starts, 0.05), [4, 4, 4, 4, 5, 6, 7, 7])
    np.testing.assert_array_equal(shift_sequence(seq, starts, 0.0), seq)
    np.testing.assert_array_equal(shift_sequence(seq, starts, 1.0), [7] * 8)  # hold the last


def test_bounds_box_and_motor_limits() -> None:
    s = NmpcSettings(corr_max=15.0)
    assert correction_bounds(0.0, s, P) == (-15.0, 15.0)
    assert correction_bounds(50.0, s, P) == (-15.0, 7.0)  # 57 N m motor limit
    assert correction_bounds(-25.0, s, P) == (-5.0, 15.0)  # -30 N m motor limit
    lo, hi = correction_bounds(100.0, s, P)  # request beyond the motor: pull back, box wins
    assert lo == hi == -15.0


@pytest.mark.parametrize("bad", [{"steps": ()}, {"steps": (0.01, -0.05)}, {"substep": 0.0},
                                 {"iterations": 0}, {"qp_solver": "gurobi"},
                                 {"delay_s": 0.13, "max_delay_s": 0.1}, {"r_du": -1.0},
                                 {"q_acc": 0.0, "q_terminal": 0.0}, {"budget_ms": float("inf")}])
def test_settings_validated(bad: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        s = NmpcSettings(**bad)  # type: ignore[arg-type]
        s.n_pending(P)
