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

from gateway.route import RouteMap

EnvelopeFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


class PreviewSampler:
    """Fixed-shape preview array (n_nodes, 8): w at FL, FR, RL, RR then tan(beta) likewise."""

    def __init__(self, route: RouteMap, envelope: EnvelopeFn, a: float, b: float,
                 node_times: np.ndarray) -> None:
        self.stations = np.asarray(route.station, dtype=float)
        w_l, tb_l = envelope(self.stations, np.asarray(route.z_left, dtype=float))
        w_r, tb_r = envelope(self.stations, np.asarray(route.z_right, dtype=float))
        self._tracks = (w_l, w_r, tb_l, tb_r)
        self.offsets = np.array([a, a, -b, -b])
        self.node_times = np.asarray(node_times, dtype=float)
        self._out = np.zeros((self.node_times.size, 8))

    @property
    def shape(self) -> tuple[int, int]:
        """The shape of every preview array."""
        return (self.node_times.size, 8)

    def sample(self, station: float, speed: float) -> np.ndarray:
        """Preview for the vehicle at `station` moving at `speed` (a fresh array)."""
        out = self._out
        ahead = station + max(speed, 0.0) * self.node_times
        w_l, w_r, tb_l, tb_r = self._tracks
        for col, (off, w, tb) in enumerate(((self.offsets[0], w_l, tb_l),
                                            (self.offsets[1], w_r, tb_r),
                                            (self.offsets[2], w_l, tb_l),
                                            (self.offsets[3], w_r, tb_r))):
            x = ahead + off
            out[:, col] = np.interp(x, self.stations, w)
            out[:, 4 + col] = np.interp(x, self.stations, tb)
        return out.copy()
