"""`quadgw sweep` (paper Section 5): parameter mapping, variants and the table's shape."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from gateway.cli import main
from gateway.common.schema import ConfigError
from gateway.config import load_config
from gateway.tools import runner as study
from gateway.tools import sweep
from gateway.tools.kpi import KPI_KEYS
from sim.params import load_params


def _setup(scenario: str = "zebra-bump") -> sweep.SweepSetup:
    return sweep.SweepSetup(load_config(None), load_params(None), scenario)


def test_every_named_parameter_maps_to_a_plant_value() -> None:
    s = _setup()
    scen = study.scenario(s.scenario)
    assert list(sweep.PARAMS) == ["motor_lag", "pure_delay", "mass", "drivetrain_inertia",
                                  "halfshaft_stiffness", "backlash", "speed"]
    p = s.plant
    expected = {"motor_lag": p.inverter.lag_s, "pure_delay": p.inverter.delay_s,
                "mass": p.mass.total_kg, "drivetrain_inertia": p.drivetrain.motor_inertia_kgm2,
                "halfshaft_stiffness": p.drivetrain.halfshaft_stiffness_nm_rad,
                "backlash": p.drivetrain.backlash_total_deg, "speed": 30.0}
    for name, value in expected.items():
        assert sweep.nominal(sweep.resolve(name), p, scen) == value
    units = sweep.plan(s, list(sweep.PARAMS))
    assert {u.param for u in units} == set(sweep.PARAMS)
    assert len(units) == sum(len(q.factors) for q in sweep.PARAMS.values())


def test_plant_value_is_set_and_range_checked() -> None:
    plant = load_params(None)
    changed = sweep.with_plant_value(plant, "inverter.lag_s", 0.08)
    assert changed.inverter.lag_s == 0.08 and plant.inverter.lag_s == 0.16
    assert changed.inverter.delay_s == plant.inverter.delay_s
    assert sweep.with_plant_value(plant, "integration.substeps", 5.0).integration.substeps == 5
    with pytest.raises(ConfigError, match=r"inverter\.lag_s"):
        sweep.with_plant_value(plant, "inverter.lag_s", -0.1)


@pytest.mark.parametrize("name", ["motor_lagg", "inverter.nope", "inverter", "sensors.imu"])
def test_unknown_parameters_are_config_errors(name: str) -> None:
    with pytest.raises(ConfigError):
        sweep.plan(_setup(), [name], [1.0])


def test_speed_changes_the_target_or_the_initial_speed() -> None:
    zebra = sweep.with_speed(study.scenario("zebra-bump"), 20.0)
    assert zebra.driver[0].until_speed_kmh == 20.0
    assert zebra.spec.initial_speed_kmh == 0.0
    assert zebra.duration_s == pytest.approx(8.5 * 30.0 / 20.0)  # time to reach the bump
    step = sweep.with_speed(study.scenario("step"), 50.0)
    assert step.spec.initial_speed_kmh == 50.0 and step.duration_s == 4.5
    with pytest.raises(ConfigError):
        sweep.with_speed(study.scenario("tip-in"), 20.0)  # no speed to vary
    with pytest.raises(ConfigError):
        sweep.with_speed(study.scenario("step"), 0.0)


def test_cli_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "--param", "bogus", "--values", "1", "--out", str(tmp_path)]) == 2
    assert "bogus" in capsys.readouterr().err
    assert main(["sweep", "--param", "mass", "--values", "1,x", "--out", str(tmp_path)]) == 2
    assert main(["sweep", "--all", "--values", "1", "--out", str(tmp_path)]) == 2
    with pytest.raises(SystemExit):  # argparse: --param or --all is required
        main(["sweep"])


@pytest.mark.slow
def test_two_value_sweep_table_has_the_promised_shape(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sw"
    assert main(["sweep", "--param", "pure_delay", "--values", "0.05,0.1", "--scenario", "step",
                 "--jobs", "2", "--out", str(out)]) == 0
    with (out / "sweep.csv").open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert header == sweep.csv_header()
    assert len(body) == 2  # rows = values
    red_cols = [header.index(f"red_pct.{k}") for k in KPI_KEYS]  # columns = KPI reductions
    assert red_cols == list(range(4, 4 + len(KPI_KEYS)))
    assert [float(r[2]) for r in body] == [0.05, 0.1]
    for r in body:
        assert r[0] == "pure_delay" and r[1] == "inverter.delay_s"
        assert all(math.isfinite(float(r[c])) for c in red_cols)
        assert int(r[header.index("nmpc_failures")]) == 0
    # at zero driver torque the passive car does not feel the delay; the NMPC does
    assert body[0][header.index("passive.vdv")] == body[1][header.index("passive.vdv")]
    assert body[0][header.index("nmpc.vdv")] != body[1][header.index("nmpc.vdv")]
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert printed.count("pure_delay") == 2 and "RMS acc" in printed
