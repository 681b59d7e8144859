"""Shared plant fixtures: nominal parameters and a helper that runs a scenario alone."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import can
import pytest

from sim.node import PlantNode
from sim.params import PlantParams, load_params
from sim.scenario import Scenario, load_scenario

_CHANNELS = itertools.count()

RunFn = Callable[..., PlantNode]


@pytest.fixture(scope="session")
def params() -> PlantParams:
    return load_params()


@pytest.fixture()
def run(params: PlantParams) -> RunFn:
    """run(scenario, duration=None, seed=0, params=None) -> the PlantNode after the run."""

    def _run(scenario: Scenario | str, duration: float | None = None, seed: int = 0,
             plant: PlantParams | None = None) -> PlantNode:
        sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
        bus = can.Bus(interface="virtual", channel=f"sim-test-{next(_CHANNELS)}")
        try:
            node = PlantNode(plant or params, sc, bus, seed=seed)
            node.step_to(sc.duration_s if duration is None else duration)
        finally:
            bus.shutdown()
        return node

    return _run
