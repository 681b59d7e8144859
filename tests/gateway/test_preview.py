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
