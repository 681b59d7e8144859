"""Road preview (paper eq 44): the enveloped route profile sampled at the predicted wheels.

At start-up the surveyed heights of each track are passed once through the two-cam
tandem elliptical enveloping model (eqs 1-4), giving the effective height w and slope
tan(beta) along the route. Each cycle the wheels' stations are predicted at every node of
the controller's grid as x_u,k = x_u,0 + v * t_k (constant speed over the horizon, as in
the paper); the node times include the powertrain's pure delay, which is how the preview
is offset by that delay. Beyond the end of the map the last value is held (eq 44).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gateway.common.envelope import ROAD_ROWS
from gateway.common.route import RouteMap

EnvelopeFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


class PreviewSampler:
    """Fixed-shape preview array (n_nodes, ROAD_ROWS): w at FL, FR, RL, RR then tan(beta) likewise.

    The enveloped tracks are resampled once onto a uniform grid, so each cycle is a single
    vectorised linear interpolation for all wheels and both quantities.
    """

    def __init__(self, route: RouteMap, envelope: EnvelopeFn, a: float, b: float,
                 node_times: np.ndarray, grid_m: float = 0.005) -> None:
        stations = np.asarray(route.station, dtype=float)
        w_l, tb_l = envelope(stations, np.asarray(route.z_left, dtype=float))
        w_r, tb_r = envelope(stations, np.asarray(route.z_right, dtype=float))
        n = max(int(np.ceil((stations[-1] - stations[0]) / grid_m)) + 1, 2)
        self.s0, self.ds = float(stations[0]), (float(stations[-1]) - float(stations[0])) / (n - 1)
        grid = self.s0 + self.ds * np.arange(n)
        # table[:, c] for the preview's columns: w FL, FR, RL, RR, tan(beta) FL, FR, RL, RR
        cols = (w_l, w_r, w_l, w_r, tb_l, tb_r, tb_l, tb_r)
        self._table = np.column_stack([np.interp(grid, stations, c) for c in cols])
        self._cols = np.arange(ROAD_ROWS)
        self.offsets = np.array([a, a, -b, -b] * 2)
        self.node_times = np.asarray(node_times, dtype=float)

    @property
    def shape(self) -> tuple[int, int]:
        """The shape of every preview array."""
        return (self.node_times.size, ROAD_ROWS)

    def sample(self, station: float, speed: float) -> np.ndarray:
        """Preview for the vehicle at `station` moving at `speed` (a fresh array)."""
        x = (station + max(speed, 0.0) * self.node_times)[:, None] + self.offsets[None, :]
        f = (x - self.s0) / self.ds
        np.maximum(f, 0.0, out=f)  # np.clip's bounds, without its dispatch cost
        np.minimum(f, self._table.shape[0] - 1.0, out=f)
        i = np.minimum(f.astype(np.intp), self._table.shape[0] - 2)
        frac = f - i
        lo = self._table[i, self._cols]
        hi = self._table[i + 1, self._cols]
        out: np.ndarray = lo + frac * (hi - lo)
        return out
