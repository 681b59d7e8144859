"""Shared NMPC fixtures: one compiled default controller per session (cached .so files)."""

from __future__ import annotations

import pytest

from nmpc.reference import ReferenceSolver
from nmpc.solver import NmpcSettings, RtiController


@pytest.fixture(scope="session")
def ctrl() -> RtiController:
    # a generous budget: the tests check results, a loaded CI machine must not turn
    # them into budget failures (the budget path has its own test)
    return RtiController(NmpcSettings(budget_ms=1e3))


@pytest.fixture(scope="session")
def ref(ctrl: RtiController) -> ReferenceSolver:
    return ReferenceSolver(ctrl.settings, ctrl.params, ocp=ctrl.ocp)
