"""Benchmark core: the result layout, the closed-loop bump cases, the cost gap."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from nmpc.bench import bench_solver, bump_cases, bump_profile
from nmpc.model import N_STATES
from nmpc.reference import ReferenceSolver
from nmpc.solver import RtiController


def test_bump_profile() -> None:
    s = np.array([-0.1, 0.0, 0.0625, 0.125, 0.25, 0.3])
    z, slope = bump_profile(s)
    np.testing.assert_allclose(z, [0, 0, 0.015, 0.03, 0, 0], atol=1e-12)
    assert slope[2] == pytest.approx(0.5 * 0.03 * 2 * math.pi / 0.25)
    assert slope[3] == pytest.approx(0.0, abs=1e-12)


def test_closed_loop_bump_is_improved(ctrl: RtiController) -> None:
    passive = bump_cases(None, duration=1.0)
    run = bump_cases(ctrl, duration=1.0)
    assert len(run.cases) == len(passive.time) == 100 and not passive.cases
    assert np.abs(passive.accel - passive.accel_ref).max() > 1.0  # the bump is felt
    assert run.rms_error() < 0.95 * passive.rms_error()
    lo, hi = ctrl.bounds(-2.0)
    assert run.correction.min() >= lo and run.correction.max() <= hi
    x0, preview, pending, _ = run.cases[50]
    assert x0.shape == (N_STATES,) and preview.shape == ctrl.preview_shape
    assert pending.shape == (ctrl.n_pending,)


def test_bench_solver_layout_and_gap(ctrl: RtiController, ref: ReferenceSolver) -> None:
    cases = bump_cases(ctrl, start=-0.5, duration=0.3).cases
    out = bench_solver(cases, controller=ctrl, reference=ref)
    # with the preparation phase (the default) timed apart from the step after the inputs
    assert set(out) == {"rti", "reference", "speedup", "cost_gap_pct", "prepare"}
    rti, reference, prep = out["rti"], out["reference"], out["prepare"]
    assert isinstance(rti, dict) and isinstance(reference, dict) and isinstance(prep, dict)
    assert set(rti) == {"median_ms", "p99_ms", "max_ms"} == set(prep)
    assert all(math.isfinite(v) and v > 0 for v in prep.values())
    assert set(reference) == {"median_ms", "p99_ms"}
    assert all(math.isfinite(v) and v > 0 for v in (*rti.values(), *reference.values()))
    assert out["speedup"] == pytest.approx(reference["median_ms"] / rti["median_ms"])
    gap = out["cost_gap_pct"]
    assert isinstance(gap, float) and -1e-3 < gap < 1.0


def test_bench_needs_cases(ctrl: RtiController) -> None:
    with pytest.raises(ValueError):
        bench_solver([], controller=ctrl)


def test_bench_solver_without_the_preparation(ctrl: RtiController, ref: ReferenceSolver) -> None:
    full = RtiController(dataclasses.replace(ctrl.settings, prepare=False), ctrl.params,
                         ocp=ctrl.ocp)
    out = bench_solver(bump_cases(ctrl, start=-0.5, duration=0.1).cases, controller=full,
                       reference=ref)
    assert "prepare" not in out and set(out) == {"rti", "reference", "speedup", "cost_gap_pct"}
