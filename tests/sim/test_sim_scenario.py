"""Scenario files, the driver phase logic and the plant parameter file."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from gateway.common.schema import ConfigError
from sim.params import DEFAULT_PARAMS, DamperParams, PlantParams, load_params
from sim.scenario import (
    KMH,
    DriverPhase,
    driver_start,
    driver_step,
    list_scenarios,
    load_scenario,
    with_comfort,
)

NAMED = ("zebra-bump", "step", "step-asym", "iso8608-a", "iso8608-b", "iso8608-c", "tip-in")


def test_named_scenarios_are_shipped_and_load() -> None:
    assert set(NAMED) <= set(list_scenarios())
    for name in NAMED:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.route.station[0] == 0.0
        assert sc.route.length_m == pytest.approx(sc.spec.route.length_m)
        assert sc.road.station[-1] == pytest.approx(sc.spec.route.length_m)
        assert sc.event_start_m < sc.event_end_m
        # the surveyed map carries the road heights the plant drives on
        zl, zr = sc.road.heights(sc.route.station)
        assert np.allclose(sc.route.z_left, zl) and np.allclose(sc.route.z_right, zr)


def test_zebra_bump_is_the_papers_test() -> None:
    sc = load_scenario("zebra-bump")
    assert float(sc.road.left.max()) == pytest.approx(0.03)
    assert sc.driver[0].torque_nm == pytest.approx(57.0)
    assert sc.driver[0].until_speed_kmh == pytest.approx(30.0)
    assert -3.0 < sc.driver[1].torque_nm < 0.0
    assert sc.initial_speed_m_s == 0.0


def test_route_is_straight_along_the_heading() -> None:
    sc = load_scenario("step")
    heading = math.radians(sc.spec.route.heading_deg)
    de, dn = np.diff(sc.route.east), np.diff(sc.route.north)
    assert np.allclose(np.arctan2(de, dn), heading)


def write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


BASE = """
name: custom
duration_s: 2.0
event_start_m: 20
event_end_m: 30
initial_speed_kmh: 30
driver:
  - {torque_nm: 0.0}
"""


def test_user_file_with_a_csv_road(tmp_path: Path) -> None:
    (tmp_path / "road.csv").write_text("station,left,right\n0,0,0\n25,0,0\n25.5,0.01,0\n"
                                       "200,0.01,0\n")
    path = write(tmp_path, BASE + "road: {kind: csv, csv: road.csv}\n"
                 "route: {length_m: 100, survey_noise_m: 0.001}\n")
    sc = load_scenario(path)
    assert sc.name == "custom" and sc.source == str(path)
    assert float(sc.road.heights(30.0)[0]) == pytest.approx(0.01)
    assert float(sc.road.heights(30.0)[1]) == 0.0
    assert 0.0 < float(np.std(sc.route.z_left[:100])) < 0.002  # survey noise


@pytest.mark.parametrize(("extra", "key"), [
    ("road: {kind: potholes}\n", "road.kind"),
    ("road: {height_m: high}\n", "road.height_m"),
    ("road: {bogus: 1}\n", "road.bogus"),
    ("route: {heading_deg: 400}\n", "route.heading_deg"),
    ("road: {kind: csv}\n", "road.csv"),
    ("road: {kind: bump, length_m: 0.1, ramp_m: 0.1}\n", "road.ramp_m"),
    ("start_station_m: 500\n", "start_station_m"),
])
def test_bad_scenarios_name_the_key(tmp_path: Path, extra: str, key: str) -> None:
    path = write(tmp_path, BASE + extra)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.key == key and str(path) in str(info.value)


def test_unknown_scenario_name_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="zebra-bump"):
        load_scenario("no-such-scenario")


def test_driver_phases_end_on_speed_time_and_station() -> None:
    phases = (DriverPhase(torque_nm=57.0, until_speed_kmh=30.0),
              DriverPhase(torque_nm=-1.5, ramp_s=0.1, until_station_m=100.0),
              DriverPhase(torque_nm=5.0, until_time_s=20.0, comfort_enable=False),
              DriverPhase(torque_nm=0.0))
    st = driver_start(phases, 0.0)
    st, torque, enable = driver_step(phases, st, 0.0, 0.0, 0.0)
    assert (st.phase, torque, enable) == (0, 57.0, True)
    st, torque, _ = driver_step(phases, st, 3.0, 29.9 * KMH, 20.0)
    assert st.phase == 0
    st, torque, _ = driver_step(phases, st, 3.1, 30.1 * KMH, 21.0)
    assert st.phase == 1 and torque == pytest.approx(57.0)  # the ramp starts here
    _, torque, _ = driver_step(phases, st, 3.15, 30.0 * KMH, 21.5)
    assert torque == pytest.approx(57.0 + (-1.5 - 57.0) * 0.5)
    st, torque, _ = driver_step(phases, st, 3.3, 30.0 * KMH, 22.0)
    assert torque == pytest.approx(-1.5)
    st, torque, enable = driver_step(phases, st, 10.0, 20.0 * KMH, 100.5)
    assert (st.phase, torque, enable) == (2, 5.0, False)
    st, torque, _ = driver_step(phases, st, 20.0, 20.0 * KMH, 150.0)
    assert (st.phase, torque) == (3, 0.0)
    st, _, _ = driver_step(phases, st, 30.0, 20.0 * KMH, 200.0)
    assert st.phase == 3  # the last phase lasts


def test_speed_target_below_the_start_speed_ends_when_slowing_down() -> None:
    phases = (DriverPhase(torque_nm=-20.0, until_speed_kmh=20.0), DriverPhase(torque_nm=0.0))
    st = driver_start(phases, 40.0 * KMH)
    st, _, _ = driver_step(phases, st, 1.0, 25.0 * KMH, 10.0)
    assert st.phase == 0
    st, _, _ = driver_step(phases, st, 2.0, 19.0 * KMH, 20.0)
    assert st.phase == 1


def test_with_comfort_forces_every_phase() -> None:
    sc = with_comfort(load_scenario("zebra-bump"), False)
    assert not any(ph.comfort_enable for ph in sc.driver)
    assert sc.road.left.max() == pytest.approx(0.03)


def damper_force(d: DamperParams, v: float) -> float:
    """Eq 7 with a1 chosen for F(0) = 0, as the plant does."""
    a1 = -d.b1 * math.atan(d.d1) - d.b2 * math.atan(d.d2)
    return a1 + d.b1 * math.atan(d.c1 * v + d.d1) + d.b2 * math.atan(d.c2 * v + d.d2)


def test_default_params_and_damper_fit(params: PlantParams) -> None:
    assert params.sprung_kg == pytest.approx(554.0 - 2 * 18.0 - 2 * 24.0)
    assert params.backlash_half_rad == pytest.approx(math.radians(1.0))
    for axle, slope0 in ((params.suspension.front, 1000.0), (params.suspension.rear, 1200.0)):
        d = axle.damper
        assert damper_force(d, 0.0) == pytest.approx(0.0, abs=1e-9)
        slope = (damper_force(d, 1e-4) - damper_force(d, -1e-4)) / 2e-4
        assert slope == pytest.approx(slope0, rel=0.01)
        high = (damper_force(d, 1.0 + 1e-4) - damper_force(d, 1.0 - 1e-4)) / 2e-4
        assert high < 0.6 * slope0  # digressive
        assert damper_force(d, 1.0) > -damper_force(d, -1.0)  # rebound above compression


def test_param_file_errors_name_the_key(tmp_path: Path) -> None:
    text = DEFAULT_PARAMS.read_text()
    bad = tmp_path / "p.yaml"
    bad.write_text(text.replace("cg_to_rear_m: 0.726", "cg_to_rear_m: 0.9"))
    with pytest.raises(ConfigError, match=r"geometry\.cg_to_rear_m"):
        load_params(bad)
    bad.write_text(text.replace("substeps: 10", "substeps: 1"))
    with pytest.raises(ConfigError, match=r"integration\.substeps"):
        load_params(bad)
    bad.write_text(text.replace("  mf_b: 10.0\n", "  mf_b: 10.0\n  mf_x: 1\n"))
    with pytest.raises(ConfigError, match=r"tyre\.mf_x"):
        load_params(bad)
    bad.write_text(text.replace("teeth: 48", "teeth: 2"))
    with pytest.raises(ConfigError, match=r"sensors\.wheel_speed\.teeth"):
        load_params(bad)


def test_params_are_frozen(params: PlantParams) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.mass.total_kg = 1.0  # type: ignore[misc]
