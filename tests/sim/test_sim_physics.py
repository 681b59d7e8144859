"""Physics checks of the plant against analytic results (each could fail)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest
from scipy.optimize import brentq

from sim import vehicle as veh
from sim.node import PlantNode
from sim.params import PlantParams
from sim.scenario import (
    DriverPhase,
    RoadSpec,
    RouteSpec,
    Scenario,
    ScenarioSpec,
    build_scenario,
    load_scenario,
)

RunFn = Callable[..., PlantNode]


def flat_scenario(speed_kmh: float, torque: float, duration: float,
                  phases: tuple[DriverPhase, ...] | None = None) -> Scenario:
    spec = ScenarioSpec(name="flat-test", duration_s=duration, event_start_m=0.0,
                        event_end_m=1.0, driver=phases or (DriverPhase(torque_nm=torque),),
                        initial_speed_kmh=speed_kmh, start_station_m=10.0,
                        road=RoadSpec(kind="flat"), route=RouteSpec(length_m=400.0))
    return build_scenario(spec)


def m_eff(p: PlantParams) -> float:
    """Translating mass plus every rotating inertia reflected to the wheels (analytic)."""
    w, d = p.wheels, p.drivetrain
    rot = 2 * w.spin_inertia_front_kgm2 / w.radius_front_m**2 \
        + 2 * w.spin_inertia_rear_kgm2 / w.radius_rear_m**2
    j_case = (d.motor_inertia_kgm2 * d.gear_ratio**2 + d.gear_case_inertia_kgm2
              + 2 * d.side_gear_inertia_kgm2
              + (d.halfshaft_inertia_left_kgm2 + d.halfshaft_inertia_right_kgm2) / 2)
    return p.mass.total_kg + rot + j_case / w.radius_rear_m**2


def resistance(p: PlantParams, v: float) -> float:
    r = p.resistance
    return 0.5 * r.air_density_kg_m3 * r.cda_m2 * v * v + \
        (r.rolling_f0 + r.rolling_f2_s2_m2 * v * v) * p.mass.total_kg * r.gravity_m_s2


@pytest.mark.parametrize("speed_kmh", [20.0, 40.0, 70.0])
def test_coast_down_matches_drag_and_rolling_resistance(run: RunFn, params: PlantParams,
                                                        speed_kmh: float) -> None:
    node = run(flat_scenario(speed_kmh, 0.0, 2.0))
    tr = node.truth
    sel = (tr.time > 0.5) & (tr.time < 1.5)
    # measured deceleration: slope of speed, and the mean body acceleration
    slope = np.polyfit(tr.time[sel], tr.speed[sel], 1)[0]
    v_mid = float(np.mean(tr.speed[sel]))
    analytic = -resistance(params, v_mid) / m_eff(params)
    assert slope == pytest.approx(analytic, rel=0.03)
    assert float(np.mean(tr.accel[sel])) == pytest.approx(analytic, rel=0.03)


def test_steady_speed_under_constant_torque(run: RunFn, params: PlantParams) -> None:
    d = params.drivetrain
    torque = 8.0
    drive = d.gear_ratio * d.efficiency * torque / params.wheels.radius_rear_m
    v_star = brentq(lambda v: drive - resistance(params, v), 0.1, 60.0)
    node = run(flat_scenario(v_star * 3.6, torque, 3.0))
    tr = node.truth
    assert np.max(np.abs(tr.speed - v_star)) < 0.002 * v_star
    assert np.max(np.abs(tr.accel)) < 0.005
    # and a torque off the balance accelerates the vehicle as the rigid model says
    node = run(flat_scenario(v_star * 3.6, torque + 10.0, 1.0))
    tr = node.truth
    sel = tr.time > 0.6
    expected = (drive * (torque + 10.0) / torque - resistance(params, float(tr.speed[sel][0]))) \
        / m_eff(params)
    assert float(np.mean(tr.accel[sel])) == pytest.approx(expected, rel=0.03)


def test_tip_in_shows_the_pure_delay_and_the_first_order_lag(run: RunFn,
                                                            params: PlantParams) -> None:
    sc = load_scenario("tip-in")
    t0 = sc.driver[0].until_time_s
    assert t0 is not None
    step = sc.driver[1].torque_nm
    tr = run(sc).truth
    delay, lag = params.inverter.delay_s, params.inverter.lag_s
    before = tr.time <= t0 + delay + 1e-9
    assert np.max(np.abs(tr.torque_applied[before])) < 1e-9
    assert np.max(np.abs(tr.accel[tr.time <= t0 + delay - 0.01])) < 1e-6
    at_tau = int(np.argmin(np.abs(tr.time - (t0 + delay + lag))))
    assert tr.torque_applied[at_tau] / step == pytest.approx(1.0 - np.exp(-1.0), abs=0.01)
    # the vehicle moves off after the delay and keeps accelerating
    assert tr.speed[-1] > 1.0


def test_flat_road_gives_no_suspension_oscillation(run: RunFn) -> None:
    tr = run(flat_scenario(40.0, 4.2, 3.0)).truth
    travel = tr.susp_travel
    assert np.max(np.abs(travel - travel[0])) < 2e-6
    assert np.std(tr.accel) < 1e-3
    assert np.max(np.abs(tr.pitch - tr.pitch[0])) < 1e-6


def test_passive_zebra_bump_excites_decaying_5_to_20_hz_oscillations(run: RunFn,
                                                                    params: PlantParams) -> None:
    sc = load_scenario("zebra-bump")
    tr = run(sc).truth
    ref = veh.reference_accel(params, tr.torque_applied, tr.speed)
    err = tr.accel - ref
    bump = sc.spec.road.start_m
    g = params.geometry
    hits = [float(np.interp(bump - off, tr.station, tr.time))
            for off in (g.cg_to_front_m, -g.cg_to_rear_m)]  # front axle, then rear axle
    peaks = []
    for t_hit in hits:
        seg = err[(tr.time >= t_hit) & (tr.time < t_hit + 0.18)]
        peaks.append(float(np.max(np.abs(seg))))
        # oscillation frequency from the sign changes of the error after the impact
        signs = np.signbit(seg[2:])
        crossings = int(np.count_nonzero(signs[1:] != signs[:-1]))
        freq = crossings / 2.0 / ((seg.size - 2) * 0.01)
        assert 5.0 <= freq <= 20.0, freq
    assert all(0.2 < pk < 5.0 for pk in peaks), peaks
    # it decays: 0.3-0.5 s after the rear hit the error is a small fraction of the peak
    late = (tr.time >= hits[1] + 0.3) & (tr.time < hits[1] + 0.5)
    assert float(np.max(np.abs(err[late]))) < 0.15 * peaks[1]
    # before the bump the coasting vehicle follows the reference
    quiet = (tr.time > 4.5) & (tr.station < bump - g.cg_to_front_m - 0.2)
    assert float(np.max(np.abs(err[quiet]))) < 0.02
    # the spectrum of the error in the KPI window peaks in the 5-20 Hz band
    win = (tr.station >= sc.event_start_m) & (tr.station <= sc.event_end_m)
    e = err[win]
    freqs = np.fft.rfftfreq(e.size, 0.01)
    power = np.abs(np.fft.rfft(e * np.hanning(e.size)))
    assert 5.0 <= freqs[1 + int(np.argmax(power[1:]))] <= 20.0


def test_step_raises_the_body_by_the_step_height(run: RunFn) -> None:
    sc = load_scenario("step")
    node = run(sc)
    x = node.vehicle.x
    # after the step and the decay, heave equals the step height (all four wheels up)
    assert x[veh.ZB] == pytest.approx(sc.spec.road.height_m, abs=1e-3)
    assert np.max(np.abs(node.truth.susp_travel[-1])) < 1e-3


def test_one_sided_step_mostly_moves_the_left_wheels(run: RunFn) -> None:
    # no roll degree of freedom: the right corners follow the body's heave and pitch only,
    # so they move, but clearly less than the left ones that roll over the step
    tr = run("step-asym").truth
    peak = np.max(np.abs(tr.susp_travel), axis=0)
    assert peak[0] > 1.5 * peak[1] and peak[2] > 1.5 * peak[3]
    assert tr.susp_travel[-1, 0] == pytest.approx(-tr.susp_travel[-1, 1], abs=1e-3)


def test_compiled_and_interpreted_steps_agree(params: PlantParams) -> None:
    sc = load_scenario("zebra-bump")
    from sim.road import EffectiveRoad
    road = EffectiveRoad(sc.road, params.envelope)
    x0 = veh.initial_state(params, 44.0, 8.5, -1.5)
    interp = dataclasses.replace(params, integration=dataclasses.replace(
        params.integration, compile=False))
    a = veh.Vehicle(params, road, x0)
    b = veh.Vehicle(interp, road, x0)
    cmd = np.full(params.integration.substeps, -1.5)
    for _ in range(40):
        a.step(cmd)
        b.step(cmd)
    assert np.allclose(a.x, b.x, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", ["zebra-bump", "step", "step-asym", "iso8608-a",
                                  "iso8608-b", "iso8608-c", "tip-in"])
def test_named_scenarios_run_to_the_end_on_the_map(run: RunFn, name: str) -> None:
    node = run(name)
    tr, sc = node.truth, node.scenario
    assert tr.time[-1] == pytest.approx(sc.duration_s)
    assert np.all(np.isfinite(tr.accel)) and np.all(np.isfinite(tr.susp_travel))
    # the vehicle ends well inside the surveyed route (the gateway previews ahead)
    assert tr.station[-1] < sc.route.station[-1] - 20.0
    assert sc.event_end_m <= tr.station[-1]  # the KPI window is driven through
    assert np.max(np.abs(tr.susp_travel)) < 0.1


def test_initial_state_is_solved_once_and_handed_out_as_copies(params: PlantParams) -> None:
    """The start's solve is cached per process; each caller gets its own array."""
    a = veh.initial_state(params, 44.0, 8.5, -1.5)
    a[:] = 0.0
    b = veh.initial_state(params, 44.0, 8.5, -1.5)
    assert b.flags.writeable and float(np.abs(b).max()) > 0.0 and b is not a
    assert np.array_equal(b, veh.initial_state(params, np.float64(44.0), 8.5, -1.5))
