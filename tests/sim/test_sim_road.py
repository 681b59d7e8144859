"""Road profiles and the two-cam tandem enveloping model (eqs 1-4)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.signal import csd, welch

from gateway.common.envelope import EnvelopeParams, envelope
from gateway.common.schema import ConfigError
from sim import road
from sim.params import PlantParams


@pytest.fixture()
def env(params: PlantParams) -> EnvelopeParams:
    return params.envelope


def test_flat_road_envelope_is_zero(env: EnvelopeParams) -> None:
    s = np.arange(0.0, 10.0, 0.01)
    w, tb = envelope(s, np.zeros_like(s), env)
    assert np.max(np.abs(w)) < 1e-12 and np.max(np.abs(tb)) < 1e-12
    # a constant offset is passed through unchanged
    w, tb = envelope(s, np.full_like(s, 0.1), env)
    assert np.allclose(w, 0.1) and np.max(np.abs(tb)) < 1e-12


def ramp_length(env: EnvelopeParams, height: float) -> float:
    """Analytic length of the effective ramp of a step (eqs 1-4): one cam's centre rises
    once the edge is within x* of it, where its profile is `height` above its lowest
    point, d(x*) = b_c - height; the two cams are l_s apart."""
    a, b, c = env.half_length_m, env.half_height_m, env.shape
    x_star = a * (1.0 - ((b - height) / b) ** c) ** (1.0 / c)
    return float(x_star + env.cam_spacing_m)


@pytest.mark.parametrize("height", [0.01, 0.02, 0.05])
def test_step_gives_a_smooth_ramp_of_the_right_height_and_length(env: EnvelopeParams,
                                                                  height: float) -> None:
    prof = road.step(20.0, 0.002, 10.0, height)
    w, tb = envelope(prof.station, prof.left, env)
    assert w[prof.station < 9.0] == pytest.approx(0.0, abs=1e-12)
    assert w[prof.station > 11.0] == pytest.approx(height, abs=1e-12)
    assert np.all(np.diff(w) >= -1e-12)  # monotonic
    rising = prof.station[(w > 1e-6) & (w < height - 1e-6)]
    length = rising[-1] - rising[0]
    assert length == pytest.approx(ramp_length(env, height), abs=0.01)
    # the effective ramp ends at the step (the cams climb before the wheel centre reaches it)
    assert rising[-1] == pytest.approx(10.0 + env.cam_spacing_m / 2, abs=0.01)
    # smooth: no jump in w anywhere
    assert np.max(np.abs(np.diff(w))) < 0.2 * height
    assert np.max(tb) > 0.0 and np.min(tb) > -1e-12


@pytest.mark.parametrize(("kind", "tol"), [("step", 0.12), ("bump", 0.12)])
def test_slope_is_consistent_with_the_finite_difference_of_w(env: EnvelopeParams, kind: str,
                                                              tol: float) -> None:
    height = 0.03
    prof = road.step(20.0, 0.002, 10.0, height) if kind == "step" else \
        road.bump(20.0, 0.002, 10.0, height, 0.25, 0.075)
    w, tb = envelope(prof.station, prof.left, env)
    ds = prof.station[1] - prof.station[0]
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (tb[1:] + tb[:-1]) * ds)))
    # tan(beta) is the mean of the cam slope over l_s, dw/dx its two-point (trapezoid)
    # estimate: the integral of tan(beta) follows w and ends where w ends
    assert np.max(np.abs(integral - w)) < tol * height
    assert integral[-1] == pytest.approx(w[-1], abs=1e-4)
    fd = np.gradient(w, prof.station)
    assert float(np.corrcoef(fd, tb)[0, 1]) > 0.9
    assert float(np.max(tb)) == pytest.approx(float(np.max(fd)), rel=0.5)


def test_bump_shape_and_its_envelope(env: EnvelopeParams) -> None:
    prof = road.bump(10.0, 0.001, 5.0, 0.03, 0.25, 0.075, sides="left")
    assert float(prof.left.max()) == pytest.approx(0.03)
    top = prof.station[prof.left >= 0.03 - 1e-12]
    assert top[-1] - top[0] == pytest.approx(0.10, abs=0.002)
    base = prof.station[prof.left > 0.0]
    assert base[-1] - base[0] == pytest.approx(0.25, abs=0.003)
    assert np.all(prof.right == 0.0)
    w, _ = envelope(prof.station, prof.left, env)
    # the tyre bridges the short bump: a wider, slightly lower effective profile
    assert 0.02 < float(w.max()) <= 0.03
    wide = prof.station[w > 1e-4]
    assert wide[-1] - wide[0] > 0.45


def test_iso8608_psd_matches_the_class(env: EnvelopeParams) -> None:
    dx = 0.01
    prof = road.iso8608(2000.0, dx, "B", seed=3, n_min=0.02, n_max=5.0, track_m=1.09,
                        coherence_decay=2.0)
    f, pxx = welch(prof.left, fs=1.0 / dx, nperseg=8192)
    for n in (0.1, 0.3, 1.0, 3.0):
        expected = road.ISO8608_GD_N0["B"] * (n / road.ISO8608_N0) ** -2.0
        band = (f > n / 1.3) & (f < n * 1.3)
        ratio = float(np.mean(pxx[band] / (road.ISO8608_GD_N0["B"]
                                           * (f[band] / road.ISO8608_N0) ** -2.0)))
        assert ratio == pytest.approx(1.0, rel=0.3), (n, ratio, expected)
    # class C has 4x the PSD of class B (same seed: same phases)
    prof_c = road.iso8608(2000.0, dx, "C", seed=3, n_min=0.02, n_max=5.0, track_m=1.09,
                          coherence_decay=2.0)
    assert np.std(prof_c.left) / np.std(prof.left) == pytest.approx(2.0, rel=1e-9)


def test_iso8608_is_seeded_and_partially_coherent() -> None:
    kw: dict[str, Any] = {"n_min": 0.02, "n_max": 5.0, "track_m": 1.09, "coherence_decay": 2.0}
    a = road.iso8608(1000.0, 0.01, "A", seed=7, **kw)
    b = road.iso8608(1000.0, 0.01, "A", seed=7, **kw)
    c = road.iso8608(1000.0, 0.01, "A", seed=8, **kw)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    assert not np.allclose(a.left, c.left)
    f, pxy = csd(a.left, a.right, fs=100.0, nperseg=4096)
    _, pxx = welch(a.left, fs=100.0, nperseg=4096)
    _, pyy = welch(a.right, fs=100.0, nperseg=4096)
    coh = np.abs(pxy) ** 2 / (pxx * pyy)
    assert float(np.mean(coh[(f > 0.03) & (f < 0.08)])) > 0.6   # long waves: shared
    assert float(np.mean(coh[(f > 2.0) & (f < 4.0)])) < 0.1     # short waves: independent


def test_csv_profile(tmp_path: Path) -> None:
    path = tmp_path / "road.csv"
    path.write_text("# measured\nstation,left,right\n0,0,0\n1,0.01,0.02\n2,0,0\n")
    prof = road.from_csv(path)
    assert list(prof.left) == [0.0, 0.01, 0.0]
    fine = road.from_csv(path, spacing_m=0.5)
    assert fine.right[1] == pytest.approx(0.01)
    path.write_text("0,0,0\n1,0.01\n")
    with pytest.raises(ConfigError, match="line 2"):
        road.from_csv(path)
    path.write_text("0,0,0\n0,1,1\n")
    with pytest.raises(ConfigError, match="increase"):
        road.from_csv(path)


def test_effective_road_samples_the_envelope(env: EnvelopeParams) -> None:
    prof = road.bump(30.0, 0.005, 10.0, 0.03, 0.25, 0.075, sides="left")
    eff = road.EffectiveRoad(prof, env)
    x = np.array([[9.9, 10.1], [10.1, 10.2], [9.95, 10.05], [10.0, 10.1]])
    w, tb = eff.sample(x)
    wl, tbl = envelope(prof.station, prof.left, env)
    assert w[0] == pytest.approx(np.interp(x[0], prof.station, wl), abs=2e-4)
    assert tb[2] == pytest.approx(np.interp(x[2], prof.station, tbl), abs=5e-3)
    assert np.all(w[[1, 3]] == 0.0)  # right track is flat


def test_envelope_parameters_shape_the_filter(env: EnvelopeParams) -> None:
    prof = road.step(10.0, 0.002, 5.0, 0.02)
    longer = dataclasses.replace(env, half_length_m=env.half_length_m * 1.5)
    w1, _ = envelope(prof.station, prof.left, env)
    w2, _ = envelope(prof.station, prof.left, longer)
    assert np.count_nonzero((w2 > 1e-6) & (w2 < 0.02 - 1e-6)) > \
        np.count_nonzero((w1 > 1e-6) & (w1 < 0.02 - 1e-6))
