"""The two-cam tandem elliptical enveloping model (Schmeitz's tandem model, seed eqs 1-4).

The geometric tyre filter that turns a raw road profile into the effective height and slope
a wheel feels. The plant rolls its tyres over it and the gateway's preview passes the route
map through it (eq 44), so it lives here, where both can import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.common.schema import rng

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EnvelopeParams:
    """Two-cam tandem elliptical enveloping model (eqs 1-4) and its precomputation grid."""

    half_length_m: float = field(metadata=rng(0.01, 1.0))
    half_height_m: float = field(metadata=rng(0.01, 1.0))
    shape: float = field(metadata=rng(1.0, 10.0))
    cam_spacing_m: float = field(metadata=rng(1e-3, 1.0))
    grid_m: float = field(metadata=rng(1e-4, 0.05))



def cam_profile(x: FloatArray, params: EnvelopeParams) -> FloatArray:
    """Eq 3: depth d(x_e) of the cam's lower boundary below its centre, |x_e| <= a_c."""
    a, b, c = params.half_length_m, params.half_height_m, params.shape
    return np.asarray(b * np.clip(1.0 - (np.abs(x) / a) ** c, 0.0, 1.0) ** (1.0 / c))


def cam_centre(stations: ArrayLike, heights: ArrayLike, params: EnvelopeParams,
               grid: FloatArray) -> FloatArray:
    """Eq 4: height Z_e of a cam centred at each `grid` station (upper envelope)."""
    s = np.asarray(stations, dtype=np.float64)
    z = np.asarray(heights, dtype=np.float64)
    dx = params.grid_m
    k = math.ceil(params.half_length_m / dx)
    offsets = np.arange(-k, k + 1) * dx
    offsets = offsets[np.abs(offsets) <= params.half_length_m]
    depth = cam_profile(offsets, params)
    k0 = round(-offsets[0] / dx)
    fine = grid[0] - k0 * dx + np.arange(grid.size + 2 * k0) * dx
    zf = np.interp(fine, s, z)
    out = np.full(grid.size, -np.inf)
    for j, d in enumerate(depth):
        np.maximum(out, zf[j:j + grid.size] + d, out=out)
    return out


def envelope(stations: ArrayLike, heights: ArrayLike,
             params: EnvelopeParams) -> tuple[FloatArray, FloatArray]:
    """Effective road height w and slope tan(beta_y) at `stations` (eqs 1-4).

    Pure and vectorised: the raw profile (`stations`, `heights`, held constant beyond its
    ends) is resampled on a grid of `params.grid_m`, each cam's centre height is the upper
    envelope of z_r + d (eq 4) and the two cams, `cam_spacing_m` apart, give
    w = (Z_F + Z_R) / 2 - b_c and tan(beta) = (Z_F - Z_R) / l_s (eq 1).
    """
    s = np.asarray(stations, dtype=np.float64)
    z = np.asarray(heights, dtype=np.float64)
    if s.ndim != 1 or s.shape != z.shape or s.size < 2:
        raise ValueError("envelope: stations and heights must be 1-D of equal length >= 2")
    if np.any(np.diff(s) <= 0.0):
        raise ValueError("envelope: stations must increase strictly")
    half = 0.5 * params.cam_spacing_m
    dx = params.grid_m
    lo, hi = s[0] - half - dx, s[-1] + half + dx
    grid = lo + np.arange(math.ceil((hi - lo) / dx) + 1) * dx
    centre = cam_centre(s, z, params, grid)
    zf = np.interp(s + half, grid, centre)
    zr = np.interp(s - half, grid, centre)
    w = 0.5 * (zf + zr) - params.half_height_m
    tan_beta = (zf - zr) / params.cam_spacing_m
    return w, tan_beta


# The road as the vehicle models take it, one column per sample time: the effective height
# w at FL, FR, RL, RR, then tan(beta) at the same corners (the plant's step, the gateway's
# preview and the NMPC's parameter vector all use this one layout).
ROAD_ROWS = 8
