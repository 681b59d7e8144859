"""The online mass estimate (gateway/mass.py): the least squares on the pull-away's
balance, its gates, the cautious bound, and the prediction following it in lockstep."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from gateway.common.schema import ConfigError
from gateway.config import load_config
from gateway.core import GatewayCore
from gateway.mass import MassEstimator, MassSettings
from gateway.tools.study import MODEL_PRESET_DIR
from nmpc.model import ModelParams, drag

P = ModelParams()
DT = 0.01


def _pull_away(mass: float, torque: float = 57.0, n: int = 300) -> list[tuple[float, ...]]:
    """(torque, speed, accel) of a car of `mass` on the model's flat-road balance."""
    car = replace(P, mass_total=mass)
    out: list[tuple[float, ...]] = []
    v = 2.0
    for _ in range(n):
        a = (car.drive_force(torque) - drag(v, car)
             - (car.roll_f0 + car.roll_f2 * v * v) * car.mass_total * car.gravity
             ) / car.mass_equivalent
        out.append((torque, v, a))
        v += a * DT
    return out


def _feed(est: MassEstimator, samples: list[tuple[float, ...]]) -> list[float]:
    return [m for s in samples if (m := est.observe(*s)) is not None]


def test_the_balance_gives_the_mass_back() -> None:
    est = MassEstimator(MassSettings(cautious=False), P, DT)
    followed = _feed(est, _pull_away(480.0))
    assert est.estimate == pytest.approx(480.0, rel=1e-9)
    assert followed == [pytest.approx(480.0, rel=1e-9)]  # one step: then within step_pct
    assert est.applied == followed[0]


def test_no_figure_before_min_samples_and_the_settling_window() -> None:
    cfg = MassSettings(cautious=False, min_samples=50, settle_s=0.3)
    est = MassEstimator(cfg, P, DT)
    samples = _pull_away(480.0, n=80)
    results = [est.observe(*s) for s in samples]
    first = next(i for i, r in enumerate(results) if r is not None)
    assert first == 30 + 50 - 1  # 31 torques in the window, then 50 samples
    assert est.samples == 80 - 30


@pytest.mark.parametrize(("torque", "speed", "why"), [(10.0, 5.0, "low torque"),
                                                     (57.0, 0.5, "low speed")])
def test_coasting_and_standstill_do_not_count(torque: float, speed: float, why: str) -> None:
    est = MassEstimator(MassSettings(cautious=False, min_samples=1), P, DT)
    for _ in range(200):
        assert est.observe(torque, speed, 0.5) is None, why
    assert est.samples == 0


def test_a_changing_torque_does_not_count() -> None:
    est = MassEstimator(MassSettings(cautious=False, min_samples=1), P, DT)
    for i in range(200):
        est.observe(40.0 + 5.0 * (i % 2), 5.0, 2.0)
    assert est.samples == 0
    for _ in range(40):  # steady again: counted once the window is full
        est.observe(40.0, 5.0, 2.0)
    assert est.samples > 0
    est.gap()  # stale inputs: the window starts again
    n = est.samples
    est.observe(40.0, 5.0, 2.0)
    assert est.samples == n


def test_cautious_never_predicts_a_heavier_car() -> None:
    est = MassEstimator(MassSettings(), P, DT)
    assert _feed(est, _pull_away(650.0)) == []
    assert est.estimate == pytest.approx(650.0, rel=1e-9) and est.applied == P.mass_total
    light = MassEstimator(MassSettings(), P, DT)
    assert _feed(light, _pull_away(470.0)) == [pytest.approx(470.0, rel=1e-9)]


def test_small_differences_and_bounds() -> None:
    est = MassEstimator(MassSettings(cautious=False), P, DT)
    assert _feed(est, _pull_away(545.0)) == []  # within step_pct (3 %) of 554 kg
    low = MassEstimator(MassSettings(cautious=False, min_kg=500.0), P, DT)
    assert _feed(low, _pull_away(420.0)) == [500.0]
    est = MassEstimator(MassSettings(cautious=False), P, DT)
    assert est.observe(57.0, float("nan"), 1.0) is None and est.samples == 0
    for _ in range(50):
        assert est.observe(float("inf"), 5.0, 1.0) is None
    assert est.samples == 0


def test_bounds_in_the_wrong_order_are_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("mass_estimation: {min_kg: 700, max_kg: 600}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert err.value.key == "mass_estimation.min_kg"


def test_packaged_settings() -> None:
    cfg = load_config(None).mass_estimation
    assert cfg == replace(MassSettings(), enabled=True) and cfg.cautious  # on, downwards only
    assert not load_config(MODEL_PRESET_DIR / "rigid.yaml").mass_estimation.enabled


@pytest.mark.slow
def test_lockstep_prediction_follows_a_light_car_only() -> None:
    from gateway.tools import runner as study
    from gateway.tools.lockstep import run_lockstep
    from gateway.tools.robustness import BumpSpec, bump_scenario
    from gateway.tools.sweep import with_plant_value
    from sim.params import load_params

    cfg = load_config(None)
    cfg = replace(cfg, mass_estimation=replace(cfg.mass_estimation, enabled=True))
    scen = bump_scenario(BumpSpec(0.03, 0.25, 30.0))
    masses = {}
    for plant_mass in (470.0, 554.0, 665.0):
        plant = with_plant_value(load_params(None), "mass.total_kg", plant_mass)
        ctrl = study.nmpc_for(cfg)
        assert ctrl.mass_kg == cfg.controller.model.mass_total  # a cached controller reset
        run = run_lockstep(cfg, scen, plant, seed=0, controller=ctrl)
        assert run.core.mass is not None
        assert run.core.mass.estimate == pytest.approx(plant_mass, rel=0.03)
        masses[plant_mass] = ctrl.mass_kg
    assert masses[470.0] == pytest.approx(470.0, rel=0.03)
    assert masses[554.0] == masses[665.0] == cfg.controller.model.mass_total


def test_a_new_mass_is_applied_in_the_preparation_off_the_frame_path() -> None:
    from gateway.assemble import make_controller
    from gateway.controller import NmpcController

    ctrl = make_controller(load_config(None), DT)
    assert isinstance(ctrl, NmpcController)
    ctrl.set_mass(480.0)
    assert ctrl.mass_kg == P.mass_total  # not yet
    ctrl.prepare()
    assert ctrl.mass_kg == 480.0
    with pytest.raises(ValueError):
        ctrl.set_mass(float("nan"))


def test_solver_rejects_a_mass_below_the_unsprung_masses() -> None:
    from nmpc.solver import RtiController

    ctrl = RtiController()
    with pytest.raises(ValueError):
        ctrl.set_mass(50.0)
    ctrl.set_mass(500.0)
    assert ctrl.mass == 500.0


def _core(kind: str) -> GatewayCore:
    from gateway.assemble import build_core
    from gateway.common.codec import Codec, RxChecker
    from gateway.config import GatewayConfig
    from gateway.store import LatestValueStore
    from sim.scenario import load_scenario

    cfg = GatewayConfig()
    cfg = replace(cfg, mass_estimation=replace(cfg.mass_estimation, enabled=True),
                  controller=replace(cfg.controller, kind=kind))
    codec = Codec()
    return build_core(cfg, codec, LatestValueStore(RxChecker(codec)),
                      load_scenario("zebra-bump").route)


def test_the_core_weighs_only_for_a_controller_that_can_follow() -> None:
    assert _core("passive").mass is None
    assert _core("nmpc").mass is not None


def test_a_failing_estimate_never_takes_the_loop_down(caplog: pytest.LogCaptureFixture) -> None:
    from gateway.estimator import Estimate

    core = _core("nmpc")
    mass = core.mass
    assert mass is not None

    def boom(*_: float) -> float:
        raise ZeroDivisionError("bad sample")

    mass.observe = boom  # type: ignore[method-assign, assignment]
    est = Estimate(5.0, 1.0, (0.0,) * 4, (0.0,) * 4, 50.0)
    with caplog.at_level("WARNING"):
        core._weigh(mass, est)
        core._weigh(mass, None)
    assert "mass estimate failed" in caplog.text
