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

    The enveloped tracks are resampled once onto a uniform grid, stored with each cell's
    rise (value and rise as one complex number, so one gather reads both), so each cycle is
    a single vectorised linear interpolation for all wheels and both quantities; the
    positions are clipped to the map only when the horizon's ends leave it.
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
        table = np.column_stack([np.interp(grid, stations, c) for c in cols])
        rise = np.zeros_like(table)
        rise[:-1] = table[1:] - table[:-1]  # the last row holds: beyond the map, no rise
        self._cells = (table + 1j * rise).ravel()
        self._last = float(n - 1)
        self._cols = np.arange(ROAD_ROWS)
        self.offsets = np.array([a, a, -b, -b] * 2)
        self._off = self.offsets / self.ds
        self._off_lo, self._off_hi = float(self._off.min()), float(self._off.max())
        self.node_times = node_times

    @property
    def node_times(self) -> np.ndarray:
        """Times [s] from now of the preview's rows."""
        return self._times

    @node_times.setter
    def node_times(self, times: np.ndarray) -> None:
        self._times = np.asarray(times, dtype=float)
        self._steps = self._times / self.ds
        self._steps_hi = float(self._steps.max()) if self._steps.size else 0.0

    @property
    def shape(self) -> tuple[int, int]:
        """The shape of every preview array."""
        return (self._times.size, ROAD_ROWS)

    def sample(self, station: float, speed: float) -> np.ndarray:
        """Preview for the vehicle at `station` moving at `speed` (a fresh array)."""
        v = max(speed, 0.0)
        f0 = (station - self.s0) / self.ds
        # grid positions of each wheel at each node: x_u,0 + v t_k (eq 44), in cells
        f = np.add.outer(v * self._steps + f0, self._off)
        if not (f0 + self._off_lo >= 0.0 and f0 + v * self._steps_hi + self._off_hi <= self._last):
            np.maximum(f, 0.0, out=f)  # np.clip's bounds, without its dispatch cost
            np.minimum(f, self._last, out=f)
        i = f.astype(np.intp)
        cell = self._cells.take(i * ROAD_ROWS + self._cols)
        out: np.ndarray = cell.real + (f - i) * cell.imag
        return out
