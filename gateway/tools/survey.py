"""`quadgw survey TRACE... --out route.csv`: the route map built from the car's own sensors.

From recorded passive laps: the route's path from the first lap's GPS fixes, each lap
placed on it by GPS and odometry (`gateway.tools.survey_laps`), the effective road under
each tyre by inverting the vertical dynamics (`gateway.tools.road_estimate`), the slow
body pitch the inversion misses taken from the front and rear tyres on the same road
(`tie_front_rear`), front and rear wheels of each track and every lap averaged on the
map's stations (an airborne tyre
does not see the road: a stretch only airborne tyres passed is bridged below their path
and marked uncertain), the average smoothed over about the distance between two travel
frames (`--smooth-m`), turned back into raw heights whose tandem-cam envelope (seed eqs
1-4, as the preview applies it) is the measured effective road, and the wavelengths
longer than `--max-wavelength-m` removed (there is no absolute vertical reference on the
car). The CSV is what `route.map` reads, with the uncertainty per station as its
`z_sigma_m` column.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d, uniform_filter1d

from gateway.common.envelope import EnvelopeParams, envelope
from gateway.common.route import COLUMNS, SIGMA_COLUMN, RouteMap
from gateway.common.schema import ConfigError
from gateway.tools.analyze import AnalysisError, DecodedTrace, read_trace
from gateway.tools.road_estimate import InversionTuning, corner_offsets
from gateway.tools.survey_laps import (
    Lap,
    SurveyError,
    lap_from_trace,
    lap_stations,
    reference_path,
    tie_front_rear,
)
from nmpc.model import ModelParams

FloatArray = np.ndarray
TRACKS = ((0, 2), (1, 3))  # left: FL, RL; right: FR, RR
# the average's smoothing (1 sigma) as a share of the distance between two travel frames of
# a lap: a lap samples the road only that often, and the map's noise is the preview's slope
SMOOTH_SHARE = 0.7


@dataclass
class SurveyResult:
    """The surveyed map, its uncertainty and the per-lap profiles (for the plot)."""

    route: RouteMap
    sigma: FloatArray
    laps: list[Lap]
    lap_heights: list[tuple[FloatArray, FloatArray]]
    notes: list[str]
    smooth_m: float = 0.0


def deenvelope(s: FloatArray, w: FloatArray, env: EnvelopeParams, iterations: int = 8,
               free: NDArray[np.bool_] | None = None) -> FloatArray:
    """Raw heights z whose envelope (eqs 1-4) is `w`: fixed point z += w - envelope(z).

    At the `free` stations (no tyre touched the road there) the raw road is put at the
    lower of the heights either side, and the envelope of the neighbouring road (the cams
    reaching over it) gives the effective height there."""
    z = w.copy()
    fit = np.ones(w.size, dtype=bool) if free is None else ~free
    if free is not None:
        for a, b in _runs(free):
            z[a:b] = min(w[max(a - 1, 0)], w[min(b, w.size - 1)])
    for _ in range(iterations):
        z = z + np.where(fit, w - envelope(s, z, env)[0], 0.0)
    return z


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end) of each run of True in `mask`."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True))


def _bridge_airborne(grid: FloatArray, covered: NDArray[np.bool_], upper: FloatArray,
                     w: FloatArray, sig: FloatArray) -> NDArray[np.bool_]:
    """Stations only airborne tyres passed (between covered ones): `w` there is the line
    between its ends (below the tyres' path), `sig` the gap up to that path (in place)."""
    bridge: NDArray[np.bool_] = ~covered & np.isfinite(upper)
    for a, b in _runs(bridge):
        if a == 0 or b == grid.size or not (covered[a - 1] and covered[b]):
            bridge[a:b] = False
            continue
        line = np.interp(grid[a:b], grid[[a - 1, b]], w[[a - 1, b]])
        w[a:b] = np.minimum(line, upper[a:b])
        sig[a:b] = np.maximum(np.maximum(upper[a:b] - w[a:b], 0.0), sig[[a - 1, b]].max())
    return bridge


def _highpass(s: FloatArray, z: FloatArray, wavelength_m: float) -> FloatArray:
    ds = float(s[1] - s[0])
    size = max(round(wavelength_m / ds), 1)
    out: FloatArray = z - uniform_filter1d(z, size, mode="nearest")
    return out


def survey(traces: list[DecodedTrace], env: EnvelopeParams, m: ModelParams | None = None,
           spacing_m: float = 0.02, gps_latency_s: float = 0.02, max_lateral_m: float = 2.0,
           max_gap_s: float = 0.5, max_wavelength_m: float = 10.0, min_solution_type: int = 3,
           min_satellites: int = 5, smooth_m: float | None = None) -> SurveyResult:
    """Survey a route from passive laps (see the module docstring); `smooth_m` None:
    SMOOTH_SHARE of the distance the car covers between two travel frames."""
    m = m or ModelParams()
    if not traces:
        raise SurveyError("no trace given")
    first = lap_from_trace(traces[0], None, gps_latency_s, min_solution_type, min_satellites, m)
    lat0 = float(first.notes[0].split()[1].split(",")[0])
    lon0 = float(first.notes[0].split()[1].split(",")[1])
    base = (lat0, lon0)
    laps = [first] + [lap_from_trace(t, base, gps_latency_s, min_solution_type,
                                     min_satellites, m) for t in traces[1:]]
    path = reference_path(first, spacing_m, base)
    notes: list[str] = []
    for lap in laps:
        lap.notes.pop(0)
        lap_stations(lap, path, max_lateral_m, max_gap_s)
        tie_front_rear(lap, corner_offsets(m), InversionTuning().body_highpass_hz)
        notes += [f"{lap.name}: {n}" for n in lap.notes]
    grid = path.station
    ds_m = float(grid[1] - grid[0])
    step = [float(np.median(np.diff(lp.station[lp.usable]))) for lp in laps
            if lp.usable.sum() > 2]
    smooth = SMOOTH_SHARE * float(np.median(step)) if smooth_m is None and step \
        else float(smooth_m or 0.0)
    lx = corner_offsets(m)
    tracks_z: list[FloatArray] = []
    tracks_sig: list[FloatArray] = []
    lap_heights: list[tuple[FloatArray, FloatArray]] = []
    per_lap: list[list[FloatArray]] = [[np.full(grid.size, np.nan)] * 2 for _ in laps]
    bridges: list[NDArray[np.bool_]] = []
    for side, corners in enumerate(TRACKS):
        num = np.zeros(grid.size)
        den = np.zeros(grid.size)
        upper = np.full(grid.size, np.inf)  # an airborne tyre is above the road
        samples: list[FloatArray] = []
        for li, lap in enumerate(laps):
            lap_mean = np.zeros(grid.size)
            lap_n = np.zeros(grid.size)
            for k in corners:
                sk = lap.station + lx[k]
                mono = lap.usable & np.r_[True, np.diff(sk) > 1e-4]
                ok = mono & lap.road.contact[:, k]
                if ok.sum() < 2:
                    continue
                w = np.interp(grid, sk[ok], lap.road.w[ok, k], left=np.nan, right=np.nan)
                inside = np.isfinite(w)
                # a stretch the lap did not use (gap, off route, airborne) stays uncovered
                used = np.interp(grid, sk, ok.astype(float), left=0.0, right=0.0) > 0.999
                inside &= used
                air = mono & ~lap.road.contact[:, k]
                if air.any():
                    flown = np.interp(grid, sk[mono], air[mono].astype(float),
                                      left=0.0, right=0.0) > 0.0
                    w_air = np.interp(grid, sk[mono], lap.road.w[mono, k])
                    upper[flown] = np.minimum(upper[flown], w_air[flown])
                var = float(np.mean(lap.road.w_sigma[ok, k])) ** 2
                num[inside] += w[inside] / var
                den[inside] += 1.0 / var
                lap_mean[inside] += w[inside]
                lap_n[inside] += 1.0
                samples.append(np.where(inside, w, np.nan))
            with np.errstate(invalid="ignore"):
                per_lap[li][side] = np.where(lap_n > 0, lap_mean / np.maximum(lap_n, 1), np.nan)
        covered = den > 0
        if not covered.any():
            raise SurveyError("no lap gave a usable stretch of road")
        w_avg = np.where(covered, num / np.where(covered, den, 1.0), 0.0)
        stack = np.array(samples)
        n_cov = np.sum(np.isfinite(stack), axis=0)
        spread = np.zeros(grid.size)
        several = n_cov > 1
        spread[several] = np.nanstd(stack[:, several], axis=0)
        sig = np.sqrt(1.0 / np.where(covered, den, 1.0)
                      + np.nan_to_num(spread) ** 2 / np.maximum(n_cov, 1))
        bridge = _bridge_airborne(grid, covered, upper, w_avg, sig)
        if bridge.any():
            for li in range(len(laps)):
                per_lap[li][side][bridge] = w_avg[bridge]
            notes.append(f"{ds_m * bridge.sum():.2f} m of the {('left', 'right')[side]} "
                         f"track under airborne tyres in every lap: bridged, marked uncertain")
        lo, hi = np.flatnonzero(covered | bridge)[[0, -1]]
        inner = ~(covered | bridge)[lo:hi + 1]
        if inner.any():
            i = int(np.argmax(inner)) + lo
            raise SurveyError(f"station {grid[i]:.1f} m is covered by no lap (GPS gap or off "
                              f"the route in every lap): record another lap over it")
        bridges.append(bridge)
        tracks_z.append(w_avg)
        tracks_sig.append(sig)
    # keep the stations every track covers
    cov = np.ones(grid.size, dtype=bool)
    for side in range(2):
        c = np.zeros(grid.size, dtype=bool)
        for li in range(len(laps)):
            c |= np.isfinite(per_lap[li][side])
        cov &= c
    idx = np.flatnonzero(cov)
    if idx.size < 10:
        raise SurveyError("the laps cover less than 10 map points in common")
    keep = slice(int(idx[0]), int(idx[-1]) + 1)
    s = grid[keep]
    zs = []
    for side in range(2):
        w_s = gaussian_filter1d(tracks_z[side][keep], max(smooth / ds_m, 1e-6),
                                mode="nearest")
        w = _highpass(s, w_s, max_wavelength_m)
        zs.append(deenvelope(s, w, env, free=bridges[side][keep]))
        for li in range(len(laps)):
            raw = per_lap[li][side][keep]
            lap_heights.append((s, raw - np.nanmean(raw) + np.mean(w)))
    sigma = np.maximum(tracks_sig[0][keep], tracks_sig[1][keep])
    route = RouteMap(s - s[0], path.east[keep], path.north[keep], zs[0], zs[1],
                     base[0], base[1], source="survey")
    return SurveyResult(route, sigma, laps, lap_heights, notes, smooth)


def save_survey(res: SurveyResult, path: Path) -> None:
    """The route CSV with its `z_sigma_m` column (what `route.map` reads)."""
    r = res.route
    out = [f"# base_lat_deg={r.base_lat_deg:.9f} base_lon_deg={r.base_lon_deg:.9f}",
           "# surveyed by quadgw survey from " + ", ".join(Path(lp.name).name
                                                             for lp in res.laps),
           ",".join((*COLUMNS, SIGMA_COLUMN))]
    for row in zip(r.station, r.east, r.north, r.z_left, r.z_right, res.sigma, strict=True):
        s, e, n, zl, zr, sg = row
        out.append(f"{s:.4f},{e:.4f},{n:.4f},{zl:.5f},{zr:.5f},{sg:.5f}")
    path.write_text("\n".join(out) + "\n", encoding="utf-8")


def summary(res: SurveyResult) -> dict[str, Any]:
    """The --json object."""
    r = res.route
    return {"laps_used": len(res.laps), "length_m": round(r.length_m, 3),
            "points": int(r.station.size),
            "height_range_mm": {"left": round(1e3 * float(np.ptp(r.z_left)), 2),
                                "right": round(1e3 * float(np.ptp(r.z_right)), 2)},
            "mean_uncertainty_mm": round(1e3 * float(np.mean(res.sigma)), 3),
            "smooth_m": round(res.smooth_m, 4),
            "notes": res.notes}


def plot_survey(res: SurveyResult, path: Path) -> None:
    """Heights against station: each lap (thin) and the map (thick), per track."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    n = len(res.laps)
    for side, (ax, name) in enumerate(zip(axes, ("left", "right"), strict=True)):
        for li in range(n):
            s, z = res.lap_heights[side * n + li]
            ax.plot(s - s[0], 1e3 * z, lw=0.6, alpha=0.7, label=f"lap {li + 1}")
        z_map = res.route.z_left if side == 0 else res.route.z_right
        ax.plot(res.route.station, 1e3 * z_map, "k", lw=1.4, label="map")
        ax.set_ylabel(f"{name} track height [mm]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    axes[1].set_xlabel("station [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_subparser(sub: Any) -> None:
    """Register the `survey` subcommand."""
    p = sub.add_parser(
        "survey",
        description="Build the route map (route.map) from recorded passive laps: the path "
                    "from GPS, the left and right road heights from the suspension travels "
                    "and body accelerations, laps aligned by GPS and averaged.")
    p.add_argument("traces", nargs="+", metavar="TRACE", help="recorded passive laps")
    p.add_argument("--out", required=True, metavar="FILE", help="route map CSV to write")
    p.add_argument("--plot", metavar="FILE", help="plot the heights against station")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.add_argument("--config", metavar="FILE", help="gateway configuration: vehicle model, "
                   "envelope, GPS latency and fix quality (default: packaged)")
    p.add_argument("--spacing-m", type=float, default=0.02, help="map spacing (default 0.02)")
    p.add_argument("--max-wavelength-m", type=float, default=10.0,
                   help="longest road wavelength kept (default 10)")
    p.add_argument("--smooth-m", type=float, default=None, metavar="M",
                   help="smoothing of the heights along the route, 1 sigma (default: 0.7 of "
                        "the distance the car covers between two suspension frames)")
    p.add_argument("--max-gap-s", type=float, default=0.5,
                   help="a longer gap in the GPS fixes is not bridged (default 0.5)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from gateway.config import load_config

    cfg = load_config(args.config)
    if not (0.001 <= args.spacing_m <= 1.0):
        raise ConfigError("--spacing-m", "", "in [0.001, 1]", args.spacing_m)
    if not args.max_wavelength_m > 4 * args.spacing_m:
        raise ConfigError("--max-wavelength-m", "", "above 4 spacings", args.max_wavelength_m)
    if args.smooth_m is not None and not (0.0 <= args.smooth_m <= 1.0):
        raise ConfigError("--smooth-m", "", "in [0, 1]", args.smooth_m)
    try:
        traces = [read_trace(t) for t in args.traces]
        res = survey(traces, cfg.controller.envelope, cfg.controller.model, args.spacing_m,
                     cfg.route.gps_latency_s, cfg.route.max_lateral_m, args.max_gap_s,
                     args.max_wavelength_m, cfg.route.min_solution_type,
                     cfg.route.min_satellites, args.smooth_m)
        save_survey(res, Path(args.out))
        if args.plot:
            plot_survey(res, Path(args.plot))
    except (AnalysisError, SurveyError) as exc:
        print(f"survey: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"survey: cannot write: {exc.strerror}", file=sys.stderr)
        return 2
    for note in res.notes:
        print(f"survey: {note}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary(res)))
    else:
        s = summary(res)
        print(f"{args.out}: {s['laps_used']} laps, {s['length_m']} m, height range "
              f"{s['height_range_mm']['left']} / {s['height_range_mm']['right']} mm, "
              f"mean uncertainty {s['mean_uncertainty_mm']} mm")
    return 0

