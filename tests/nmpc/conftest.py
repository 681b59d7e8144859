"""Shared NMPC fixtures: one compiled default controller per session (cached .so files)."""

from __future__ import annotations

import pytest

from nmpc.reference import ReferenceSolver
from nmpc.solver import NmpcSettings, RtiController


@pytest.fixture(scope="session")
def ctrl() -> RtiController:
    return RtiController(NmpcSettings())


@pytest.fixture(scope="session")
def ref(ctrl: RtiController) -> ReferenceSolver:
    return ReferenceSolver(ctrl.settings, ctrl.params, ocp=ctrl.ocp)
