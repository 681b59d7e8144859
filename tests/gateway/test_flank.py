"""The flank hold (gateway/flank.py): its rule cycle by cycle, its configuration, and in
lockstep the 2 cm x 40 cm bump at 30 km/h that the packaged controller makes worse."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from gateway.common.schema import ConfigError
from gateway.config import GatewayConfig, load_config
from gateway.flank import FlankHold, FlankHoldConfig
from gateway.tools.study import MODEL_PRESET_DIR

DT = 0.01
REQ = -1.5  # the coasting request: the overrun flank


RIGID = MODEL_PRESET_DIR / "rigid.yaml"


def _held(cfg: GatewayConfig) -> GatewayConfig:
    """`cfg` with the flank hold on at its default settings."""
    return replace(cfg, controller=replace(cfg.controller, flank_hold=FlankHoldConfig(True)))


def _hold(hold_m: float = 3.0, margin: float = 0.3) -> FlankHold:
    return FlankHold(FlankHoldConfig(True, hold_m, margin), DT)


def test_no_crossing_no_change() -> None:
    h = _hold()
    for c in (0.0, 1.0, 1.5, 1.79, -3.0, 0.5):  # total at most 0.29 N m: within the margin
        assert h.apply(c, REQ, 8.0) == c
    assert not h.holding and h.holds == 0


def test_a_crossing_is_held_for_the_distance_at_the_margin() -> None:
    h = _hold()
    assert h.apply(3.0, REQ, 8.0) == 3.0  # the crossing itself passes
    cycles = round(3.0 / 8.0 / DT)  # 3 m at 8 m/s
    got = [h.apply(-0.5, REQ, 8.0) for _ in range(cycles)]
    assert got == [pytest.approx(0.3 - REQ)] * cycles  # total +0.3 N m, the far flank
    assert h.apply(-0.5, REQ, 8.0) == -0.5  # then free to cross back
    assert h.holds == 1


def test_a_larger_correction_on_the_far_side_passes_while_held() -> None:
    h = _hold()
    h.apply(3.0, REQ, 8.0)
    assert h.apply(4.5, REQ, 8.0) == 4.5
    assert h.apply(0.0, REQ, 8.0) == pytest.approx(1.8)


def test_slow_car_holds_longer_and_a_standstill_does_not_hold_forever() -> None:
    fast, slow, still = _hold(), _hold(), _hold()
    for h, v in ((fast, 10.0), (slow, 2.0), (still, 0.0)):
        h.apply(3.0, REQ, v)
    n = {}
    for name, h in (("fast", fast), ("slow", slow), ("still", still)):
        k = 0
        while h.holding:
            h.apply(0.0, REQ, 0.0)
            k += 1
        n[name] = k
    assert n == {"fast": 30, "slow": 150, "still": 300}  # 3 m at 10, 2, and 1 m/s at least


def test_braking_request_mirrors_and_request_changing_side_releases() -> None:
    h = _hold()
    assert h.apply(-4.0, 2.0, 8.0) == -4.0  # from a driving request across to braking
    assert h.apply(0.0, 2.0, 8.0) == pytest.approx(-2.3)  # total -0.3 N m
    assert h.apply(0.0, -1.0, 8.0) == 0.0  # the driver's request crossed: no hold
    assert not h.holding


def test_never_held_beyond_the_crossing_correction() -> None:
    """A driver who brakes harder during a hold gets the brake: the hold lets go rather
    than ask for more correction than the one that crossed."""
    h = _hold()
    h.apply(2.5, REQ, 8.0)  # total +1.0: a crossing with 2.5 N m
    assert h.apply(0.0, -2.0, 8.0) == pytest.approx(2.3)  # held: within 2.5 N m
    assert h.apply(0.0, -10.0, 8.0) == 0.0  # holding would need 10.3 N m: released
    assert not h.holding


def test_reset_drops_the_hold() -> None:
    h = _hold()
    h.apply(3.0, REQ, 8.0)
    h.reset()
    assert not h.holding
    assert h.apply(0.0, REQ, 8.0) == 0.0


def test_zero_length_holds_one_cycle_and_bad_period_is_refused() -> None:
    h = _hold(hold_m=0.0)
    h.apply(3.0, REQ, 8.0)
    assert h.apply(0.0, REQ, 8.0) == pytest.approx(1.8)
    assert h.apply(0.0, REQ, 8.0) == 0.0
    with pytest.raises(ValueError, match="dt"):
        FlankHold(FlankHoldConfig(), 0.0)


def test_configuration(tmp_path: Path) -> None:
    assert load_config(None).controller.flank_hold == FlankHoldConfig(True, 3.0, 0.3)
    assert not load_config(RIGID).controller.flank_hold.enabled
    path = tmp_path / "c.yaml"
    path.write_text("controller:\n  flank_hold: {enabled: true, hold_m: 2.5}\n")
    got = load_config(path).controller.flank_hold
    assert got == FlankHoldConfig(True, 2.5, 0.3)
    path.write_text("controller:\n  flank_hold: {margin_nm: -1.0}\n")
    with pytest.raises(ConfigError, match="margin_nm"):
        load_config(path)


@pytest.mark.slow
def test_hold_turns_a_harmed_bump_into_a_gain() -> None:
    """The 2 cm x 40 cm bump at 30 km/h: the rigid controller without the hold (the
    preset of the one packaged before) crosses the lash back during the event and makes
    the ride worse; held, it does not."""
    from gateway.tools import kpi
    from gateway.tools import runner as study
    from gateway.tools.robustness import BumpSpec, bump_scenario
    from sim.params import load_params

    cfg = load_config(RIGID)
    held = _held(cfg)
    scen, plant = bump_scenario(BumpSpec(0.02, 0.40, 30.0)), load_params(None)
    passive = study.closed_loop(study.passive(cfg), scen, plant, 0)
    red = {}
    for name, c in (("free", cfg), ("held", held)):
        out = study.closed_loop(c, scen, plant, 0)
        red[name] = kpi.reduction_pct(passive.kpis, out.kpis)
        assert abs(out.speed_event_kmh - passive.speed_event_kmh) < 0.2
    assert red["free"]["rms_acc_error"] < 0.0  # the harm the hold is for
    assert red["held"]["rms_acc_error"] > 3.0 and red["held"]["vdv"] > 5.0


@pytest.mark.slow
def test_held_cycles_are_counted() -> None:
    """The core counts the cycles in which the hold changed the correction (the daemon's
    `stopped` line reports them as `held_cycles`); none without the hold."""
    from gateway.tools import runner as study
    from gateway.tools.lockstep import run_lockstep
    from gateway.tools.robustness import BumpSpec, bump_scenario
    from sim.params import load_params

    cfg = load_config(RIGID)
    held = _held(cfg)
    scen, plant = bump_scenario(BumpSpec(0.02, 0.40, 30.0)), load_params(None)
    counts = {}
    for name, c in (("free", cfg), ("held", held)):
        run = run_lockstep(c, scen, plant, seed=0, controller=study.nmpc_for(c))
        counts[name] = run.core.counters.held_cycles
    assert counts["free"] == 0
    assert 10 <= counts["held"] <= 200  # 3 m at 30 km/h is 36 cycles a hold
