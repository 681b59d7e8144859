"""Shared NMPC fixtures: one compiled default controller per session (cached .so files)."""

from __future__ import annotations

import pytest

from nmpc.reference import ReferenceSolver
from nmpc.solver import NmpcSettings, RtiController


@pytest.fixture(scope="session")
def ctrl() -> RtiController:
    # a generous budget: the tests check results, a loaded CI machine must not turn
    # them into budget failures (the budget path has its own test). Weights of the
    # model-against-itself studies (the gateway's defaults are tuned on the plant).
    return RtiController(NmpcSettings(budget_ms=1e3, r_du=1e-5, r_u=1e-7, q_speed=0.0,
                                      lash_rate_weight=0.0))


@pytest.fixture(scope="session")
def ref(ctrl: RtiController) -> ReferenceSolver:
    return ReferenceSolver(ctrl.settings, ctrl.params, ocp=ctrl.ocp)
