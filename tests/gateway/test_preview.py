"""Preview sampler (eq 44): wheel positions x_u,0 + v t_k, tracks, hold beyond the map."""

from __future__ import annotations

import numpy as np

from gateway.common.route import straight_route
from gateway.preview import PreviewSampler


def _identity(s: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return z.copy(), np.gradient(z, s)


def _route() -> object:
    s = np.arange(0.0, 100.0 + 1e-9, 0.01)
    return straight_route(100.0, 0.01, 90.0, 51.0, -0.5, z_left=0.001 * s, z_right=0.002 * s)


def test_columns_follow_wheels_and_tracks() -> None:
    route = _route()
    t = np.array([0.0, 0.1, 0.2])
    ps = PreviewSampler(route, _identity, a=1.0, b=0.7, node_times=t)  # type: ignore[arg-type]
    p = ps.sample(station=50.0, speed=10.0)
    assert p.shape == ps.shape == (3, 8)
    x_front = 50.0 + 1.0 + 10.0 * t
    x_rear = 50.0 - 0.7 + 10.0 * t
    np.testing.assert_allclose(p[:, 0], 0.001 * x_front, atol=1e-9)  # FL: left track
    np.testing.assert_allclose(p[:, 1], 0.002 * x_front, atol=1e-9)  # FR: right track
    np.testing.assert_allclose(p[:, 2], 0.001 * x_rear, atol=1e-9)  # RL
    np.testing.assert_allclose(p[:, 3], 0.002 * x_rear, atol=1e-9)  # RR
    np.testing.assert_allclose(p[:, 4], 0.001, atol=1e-9)
    np.testing.assert_allclose(p[:, 7], 0.002, atol=1e-9)


def test_hold_last_value_beyond_map_and_fresh_arrays() -> None:
    route = _route()
    ps = PreviewSampler(route, _identity, a=1.0, b=0.7,  # type: ignore[arg-type]
                        node_times=np.linspace(0, 1.0, 11))
    p = ps.sample(station=98.0, speed=20.0)
    assert np.all(p[-3:, 0] == p[-1, 0]) and p[-1, 0] == 0.001 * 100.0
    q = ps.sample(station=10.0, speed=0.0)
    assert not np.shares_memory(p, q)
    np.testing.assert_allclose(q[:, 0], 0.001 * 11.0)  # standing still: no advance


def _reference(ps: PreviewSampler, table: np.ndarray, station: float,
               speed: float) -> np.ndarray:
    """The interpolation spelled out: positions clipped to the map, then lerp per cell."""
    x = (station + max(speed, 0.0) * ps.node_times)[:, None] + ps.offsets[None, :]
    f = np.clip((x - ps.s0) / ps.ds, 0.0, table.shape[0] - 1.0)
    i = np.minimum(f.astype(int), table.shape[0] - 2)
    cols = np.arange(table.shape[1])
    return table[i, cols] + (f - i) * (table[i + 1, cols] - table[i, cols])


def test_sample_matches_the_spelled_out_interpolation_everywhere() -> None:
    """Inside the map, across both of its ends and at its last cell, with retimed nodes."""
    route = _route()
    ps = PreviewSampler(route, _identity, a=1.0, b=0.7,  # type: ignore[arg-type]
                        node_times=np.linspace(0, 0.35, 36))
    table = ps._cells.real.reshape(-1, 8)
    rng = np.random.default_rng(7)
    cases = [(s, v) for s, v in zip(rng.uniform(-5.0, 105.0, 200), rng.uniform(-1.0, 40.0, 200),
                                    strict=True)]
    cases += [(0.7, 0.0), (99.0, 0.0), (100.0 - 1.0, 0.0), (-3.0, 30.0), (95.0, 30.0)]
    for times in (np.linspace(0, 0.35, 36), np.r_[0.0, 0.0, np.linspace(0.01, 0.5, 30)]):
        ps.node_times = times
        assert ps.shape == (times.size, 8)
        for station, speed in cases:
            np.testing.assert_allclose(ps.sample(station, speed),
                                       _reference(ps, table, station, speed), rtol=0, atol=1e-12)
