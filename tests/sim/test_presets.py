"""Plant presets: the paper's SUV of Table 1 in three layouts (sim/presets, sim/suv.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from gateway.cli import main
from sim import road as roads
from sim import suv
from sim import vehicle as veh
from sim.params import PlantParams, list_presets, load_params, load_preset
from sim.road import EffectiveRoad

SUV = ("suv-in-wheel", "suv-4-on-board", "suv-2-on-board")


def test_presets_are_listed_and_the_quadricycle_is_the_default_file() -> None:
    assert list_presets() == ["quadricycle", "suv-2-on-board", "suv-4-on-board", "suv-in-wheel"]
    assert load_preset("quadricycle") == load_params()
    assert load_params().drivetrain.layout == "rear-central"


@pytest.mark.parametrize(("name", "layout", "m_b", "m_u", "j_u", "gear", "backlash", "tau",
                          "t_max"), [
    ("suv-in-wheel", "in-wheel", 2593.0, 65.0, 1.60, 1.0, 0.0, 0.0057, 1500.0),
    ("suv-4-on-board", "4-on-board", 2789.0, 30.0, 1.39, 4.5, 1.26, 0.0057, 350.0),
    ("suv-2-on-board", "2-on-board", 2707.0, 30.0, 1.39, 8.0, 3.44, 0.025, 400.0),
])
def test_presets_carry_table_1(name: str, layout: str, m_b: float, m_u: float, j_u: float,
                               gear: float, backlash: float, tau: float, t_max: float) -> None:
    p = load_preset(name)
    assert p.drivetrain.layout == layout
    assert p.sprung_kg == pytest.approx(m_b)
    assert p.mass.unsprung_front_kg == m_u == p.mass.unsprung_rear_kg
    assert p.wheels.spin_inertia_front_kgm2 == j_u
    assert p.drivetrain.gear_ratio == gear
    assert p.drivetrain.backlash_total_deg == backlash
    assert p.inverter.lag_s == tau
    assert p.drivetrain.torque_max_nm == t_max
    assert p.inverter.delay_s == 0.0
    assert (p.geometry.cg_to_front_m, p.geometry.cg_to_rear_m, p.mass.cg_height_m) == (
        1.473, 1.455, 0.631)
    assert p.resistance.cda_m2 == pytest.approx(0.28 * 2.65)


def test_the_bus_plant_refuses_suv_layouts() -> None:
    p = load_preset("suv-4-on-board")
    road = EffectiveRoad(roads.flat(50.0, 0.01), p.envelope)
    with pytest.raises(ValueError, match="rear-central"):
        veh.Vehicle(p, road, np.zeros(veh.N_STATES))
    assert main(["plant", "--preset", "suv-in-wheel", "--interface", "virtual"]) == 2
    assert main(["plant", "--preset", "no-such-car", "--interface", "virtual"]) == 2


def _fast(p: PlantParams) -> PlantParams:
    return replace(p, integration=replace(p.integration, step_s=0.004, substeps=4))


@pytest.mark.parametrize("name", SUV)
def test_initial_state_is_steady(name: str) -> None:
    p = load_preset(name)
    lay = suv.layout_of(p)
    x = suv.initial_state(p, 10.0, 11.0, 100.0)
    ode = suv.build_ode(p)
    dx = np.asarray(ode(x, np.concatenate((np.full(lay.n_motors, 100.0), np.zeros(8))))[0])
    a_ref = float(suv.reference_accel(p, 100.0, 11.0))
    assert a_ref > 0.0
    assert dx[veh.VXB, 0] == pytest.approx(a_ref, abs=2e-3)
    np.testing.assert_allclose(dx[veh.VXU:veh.VXU + 4, 0], a_ref, atol=2e-2)
    np.testing.assert_allclose(dx[veh.VZU:veh.VZU + 4, 0], 0.0, atol=2e-2)
    assert abs(dx[veh.WPITCH, 0]) < 1e-2


@pytest.mark.parametrize("name", SUV)
def test_passive_step_rings(name: str) -> None:
    """The 20 mm step excites a decaying oscillation of the body acceleration."""
    p = _fast(load_preset(name))
    v = 40.0 / 3.6
    road = EffectiveRoad(roads.step(80.0, 0.005, 40.0, 0.02, "both", 0.0), p.envelope)
    car = suv.SuvVehicle(p, road, suv.initial_state(p, 40.0 - 1.473 - 1.0, v, 0.0))
    speed = [car.x[veh.VXB]]
    for _ in range(300):
        car.step(np.zeros(car.layout.n_motors))
        speed.extend(car.traj[veh.VXB])
    err = np.diff(speed) / 0.001 - suv.reference_accel(p, 0.0, v)
    before, after = err[:40], err[40:]  # the cams feel the step ~0.4 m ahead of the wheel
    assert np.abs(before).max() < 0.02  # steady until the front wheels reach the step
    assert 0.4 < np.abs(after).max() < 3.0
    signs = np.sign(after[np.abs(after) > 0.1])
    assert np.count_nonzero(np.diff(signs)) >= 4  # it oscillates, it does not just dip
    assert math.isfinite(float(np.sum(err)))
