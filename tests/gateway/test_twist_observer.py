"""The drivetrain twist observer: the lash/twist model corrected by the measured twist rate.

A synthetic check that inside the lash the twist follows the measured rate (and the open
loop does not), and a lockstep check against the plant's true half-shaft twist while the
NMPC with the lash in its prediction model corrects across the lash.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gateway.config import load_config
from gateway.controller import NmpcController, TwistObserver
from gateway.core import ControlOutput
from gateway.estimator import Estimate
from gateway.tools.lockstep import LOCKSTEP_BUDGET_MS, run_lockstep
from gateway.tools.study import MODEL_PRESET_DIR
from nmpc.model import ModelParams
from sim import vehicle as veh
from sim.params import load_params
from sim.scenario import load_scenario

LASH = ModelParams(halfshaft_stiffness=3500.0)


def _estimate(torque: float, motor_speed: float | None, rear: float) -> Estimate:
    return Estimate(speed=rear * LASH.radius_rear, accel=0.0, travel_m=(0.0,) * 4,
                    travel_rate=(0.0,) * 4, motor_torque=torque, motor_speed=motor_speed,
                    rear_omega=rear)


@pytest.mark.parametrize(("gains", "follows"), [((20.0, 0.5), True), ((0.0, 0.0), False)])
def test_inside_the_lash_the_twist_follows_the_measured_rate(
        gains: tuple[float, float], follows: bool) -> None:
    obs = TwistObserver(LASH, 0.01, *gains)
    rear, rate = 30.0, 0.05
    obs.update(_estimate(0.0, rear * LASH.gear_ratio, rear), static_twist=-0.01)  # rate 0
    motor = (rear + rate) * LASH.gear_ratio  # now the case turns 0.05 rad/s faster
    for _ in range(20):  # 0.2 s at zero torque: 10 mrad, inside the 35 mrad lash
        twist, est_rate = obs.update(_estimate(0.0, motor, rear), 0.0)
    moved = twist + 0.01
    if follows:
        assert abs(moved - rate * 0.2) < 0.25 * rate * 0.2
        assert abs(est_rate - rate) < 0.1 * rate
    else:  # the model alone never hears of it
        assert abs(moved - rate * 0.2) > 0.5 * rate * 0.2


def test_without_motor_speed_it_runs_open_loop() -> None:
    a, b = TwistObserver(LASH, 0.01, 20.0, 0.5), TwistObserver(LASH, 0.01, 0.0, 0.0)
    for obs in (a, b):
        for _ in range(20):
            out = obs.update(_estimate(5.0, None, 30.0), -LASH.backlash_half)
    assert a.state == b.state == out
    assert a.measured_rate(_estimate(5.0, None, 30.0)) is None


class _Probe:
    """The NMPC, recording the observer's twist at each cycle's time."""

    def __init__(self, ctrl: NmpcController) -> None:
        self.c, self.node_times, self.t = ctrl, ctrl.node_times, 0.0
        self.rows: list[tuple[float, float]] = []

    def hook(self, t: float, core: object, plant: object) -> None:
        self.t = t

    def step(self, est: Estimate, preview: np.ndarray, tr: float, prev: float) -> ControlOutput:
        out = self.c.step(est, preview, tr, prev)
        assert self.c.twist.state is not None
        self.rows.append((self.t, self.c.twist.state[0]))
        return out

    def commanded(self, total: float) -> None:
        self.c.commanded(total)

    def reset(self) -> None:
        self.c.reset()


@pytest.mark.slow
def test_observer_tracks_the_plants_twist_while_the_nmpc_crosses_the_lash() -> None:
    from gateway.assemble import make_controller

    base = load_config(MODEL_PRESET_DIR / "rigid.yaml")  # no flank hold: free crossings
    errs = {}
    for gains in ((20.0, 0.5), (0.0, 0.0)):
        # an NMPC that takes the drivetrain across its lash again and again (the speed
        # term on, no lash-zone rate term), so the observer is tested where it is hardest;
        # no wall-clock budget, as lockstep lifts it for the controllers it builds (a solve
        # over budget on a busy host would change the run)
        nmpc = replace(base.controller.nmpc, q_speed=1000.0, lash_rate_weight=0.0,
                       budget_ms=LOCKSTEP_BUDGET_MS)
        cfg = replace(base, controller=replace(base.controller, model=LASH, nmpc=nmpc,
                                               twist_gain_rate=gains[0], twist_gain=gains[1]))
        ctrl = make_controller(cfg, 0.01)
        assert isinstance(ctrl, NmpcController)
        probe = _Probe(ctrl)
        run = run_lockstep(cfg, load_scenario("zebra-bump-late-enable"), load_params(),
                           controller=probe, hook=probe.hook)
        rows = np.array(probe.rows)
        x = run.truth.state
        true = np.interp(rows[:, 0], run.truth.time, 0.5 * (x[:, veh.TWIST_L] + x[:, veh.TWIST_R]))
        assert true.max() > LASH.backlash_half > -LASH.backlash_half > true.min()  # crossed
        errs[gains] = float(np.sqrt(np.mean((rows[:, 1] - true) ** 2)))
    assert errs[(20.0, 0.5)] < 0.004  # rad: a tenth of the 35 mrad lash
    assert errs[(20.0, 0.5)] < 0.5 * errs[(0.0, 0.0)]
