"""Margins of the plausibility checks over what the plant produces on each scenario.

Each packaged scenario runs in lockstep (passive and NMPC); the receive path's checks see
every frame, and their peak usage (observed over allowed, 1 = the threshold) is the
margin. `python tests/gateway/plausibility_margins.py` prints the table; the test
(`test_plausibility_scenarios.py`) asserts it.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from gateway.common.codec import FrameError
from gateway.config import GatewayConfig, load_config
from gateway.plausibility import Plausibility
from gateway.tools.lockstep import run_lockstep

SCENARIOS = tuple(sorted(p.stem for p in (Path(__file__).parents[2] / "sim" / "scenarios")
                         .glob("*.yaml")))


def scenario_peaks(name: str, kind: str, cfg: GatewayConfig | None = None
                   ) -> tuple[dict[str, float], int, int]:
    """(peak usage per check, implausible frames, frames checked) of one lockstep run."""
    from sim.params import load_params
    from sim.scenario import load_scenario

    cfg = cfg or load_config()
    cfg = replace(cfg, controller=replace(cfg.controller, kind=kind))
    run = run_lockstep(cfg, load_scenario(name), load_params(None))
    checker = run.core.store.checker
    assert isinstance(checker.plausible, Plausibility)
    return (dict(checker.plausible.peak), checker.stats.bad[FrameError.IMPLAUSIBLE],
            checker.stats.good + checker.stats.bad_total)


def main(argv: list[str]) -> int:
    """Print the peak usage of every check per scenario and controller."""
    names = argv or list(SCENARIOS)
    overall: dict[str, float] = {}
    for name in names:
        for kind in ("passive", "nmpc"):
            peaks, bad, n = scenario_peaks(name, kind)
            for k, v in peaks.items():
                overall[k] = max(overall.get(k, 0.0), v)
            cells = " ".join(f"{k}={v:.3f}" for k, v in sorted(peaks.items()))
            print(f"{name:24s} {kind:7s} frames={n} implausible={bad} {cells}")
    print("peak over all runs: " + " ".join(f"{k}={v:.3f} (margin x{1 / v:.1f})"
                                            for k, v in sorted(overall.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
