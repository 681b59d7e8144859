"""The lash-zone rate term of the cost: its row, and what it does to a bump's correction."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from nmpc_cases import TORQUE, bump_preview, steady_case

from nmpc.model import IX_TM
from nmpc.ocp import NmpcSettings, lash_rate_row
from nmpc.solver import RtiController


def test_row_weighs_the_rate_near_zero_torque_only() -> None:
    s = NmpcSettings(lash_rate_weight=1e-2, lash_band_nm=2.0)

    def row(torque: float, command: float) -> float:
        return float(ca.DM(lash_rate_row(torque, command, 0.16, 0.01, s)))

    scale = math.sqrt(1e-2 * 0.01) / 0.16
    assert row(0.0, 5.0) == pytest.approx(scale * 5.0)  # at zero torque: the full rate
    assert row(0.0, -5.0) == pytest.approx(-scale * 5.0)
    assert row(2.0, 7.0) == pytest.approx(scale * 5.0 * math.exp(-0.5))  # one band away
    assert abs(row(20.0, 25.0)) < 1e-20  # far from the lash: nothing
    assert row(1.0, 1.0) == 0.0  # no rate, no cost


def _crossing_rate(ctrl: RtiController) -> float:
    """Largest predicted motor torque rate inside the lash band, for a bump ahead."""
    ctrl.reset()
    case = steady_case(ctrl, bump_preview(ctrl, 0.25))
    res = ctrl.solve(*case, 0.0)
    assert res.ok
    t, states, _ = ctrl.predict(res.sequence, *case)
    torque = states[:, IX_TM]
    rate = np.abs(np.diff(torque) / np.diff(t))
    near = np.abs(torque[:-1]) < ctrl.settings.lash_band_nm
    assert near.any()
    return float(rate[near].max())


def test_the_term_slows_the_crossing_of_zero_torque(ctrl: RtiController) -> None:
    """At the coasting request (-2 N m) a bump's correction takes the torque across
    zero; with the term on, it crosses more slowly (same model, same bump)."""
    assert TORQUE < 0.0 and ctrl.settings.lash_rate_weight == 0.0
    on = RtiController(dataclasses.replace(ctrl.settings, lash_rate_weight=1e-3),
                       ctrl.params)
    assert on.ocp.residual.numel() > ctrl.ocp.residual.numel()  # the rows are there
    free, slowed = _crossing_rate(ctrl), _crossing_rate(on)
    assert slowed < 0.7 * free, (free, slowed)
