"""`quadgw identify TRACE...`: the powertrain's pure delay and lag from recorded CAN traffic.

The total torque command (VCU_TorqueRequest.TorqueRequest plus GW_TorqueCorrection's
correction while CorrectionActive, within the motor limits) and INV_Feedback.TorqueActual
are put on one uniform grid of the request's frame period (the command held, the torque
interpolated, a gap in either splits the trace), and `gateway.ident` finds the events and
fits the delay and lag with their 95 % intervals (the paper's Section 6.2, Fig. 25).
`--write-config` writes what the controller compensates: `controller.nmpc.delay_s` (the
identified pure delay plus `identification.latency_s`) and `controller.model.motor_lag`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gateway.config import GatewayConfig, load_config
from gateway.ident import (
    Estimate,
    Event,
    EventFit,
    IdentSettings,
    combine,
    find_events,
    fit_event,
    rmse_with,
    simulate,
)
from gateway.tools.analyze import AnalysisError, DecodedTrace, read_trace

FloatArray = np.ndarray
REQ, CORR, ACTIVE = ("VCU_TorqueRequest.TorqueRequest", "GW_TorqueCorrection.TorqueCorrection",
                     "GW_TorqueCorrection.CorrectionActive")
ACTUAL = "INV_Feedback.TorqueActual"
GAP_PERIODS = 3.0


@dataclass
class Segment:
    """A gap-free stretch of one trace on a uniform grid."""

    label: str
    t: FloatArray
    u: FloatArray
    y: FloatArray

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])


def _hold(t_src: FloatArray, v_src: FloatArray, t: FloatArray, default: float) -> FloatArray:
    idx = np.searchsorted(t_src, t, side="right") - 1
    out = np.where(idx >= 0, v_src[np.maximum(idx, 0)], default)
    return np.asarray(out, dtype=float)


def segments(trace: DecodedTrace, limits: tuple[float, float]) -> list[Segment]:
    """The command and measured torque of a decoded trace on uniform, gap-free grids."""
    s = trace.series
    for name in (REQ, ACTUAL):
        if name not in s or len(s[name][0]) < 2:
            raise AnalysisError(f"{trace.path}: no {name.split('.')[0]} frames")
    tr, req = s[REQ]
    ti, act = s[ACTUAL]
    dt = float(np.median(np.diff(tr)))
    if not dt > 0.0:
        raise AnalysisError(f"{trace.path}: {REQ.split('.')[0]} timestamps do not advance")
    t0, t1 = max(tr[0], ti[0]), min(tr[-1], ti[-1])
    grid = t0 + dt * np.arange(math.floor((t1 - t0) / dt + 1e-6) + 1)
    u = _hold(tr, req, grid + 1e-6, 0.0)
    if CORR in s:
        tc, corr = s[CORR]
        on = s[ACTIVE][1] if ACTIVE in s else np.ones_like(corr)
        u = u + _hold(tc, corr * (on >= 0.5), grid + 0.5 * dt, 0.0)
    u = np.clip(u, limits[0], limits[1])
    y = np.interp(grid, ti, act)
    bad = np.zeros(len(grid), dtype=bool)
    for ts in (tr, ti):  # a grid point inside a gap of either series
        gaps = np.flatnonzero(np.diff(ts) > GAP_PERIODS * dt)
        for g in gaps:
            bad |= (grid > ts[g]) & (grid < ts[g + 1])
    out: list[Segment] = []
    edges = np.flatnonzero(np.diff(np.concatenate(([1], bad.astype(int), [1]))))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        out.append(Segment(str(trace.path), grid[a:b], u[a:b], y[a:b]))
    return out


@dataclass
class Identified:
    """The outcome over all traces."""

    estimate: Estimate | None
    events: list[tuple[Segment, Event, EventFit]]
    rejected: int
    dt: float


def identify_traces(paths: list[str], cfg: GatewayConfig) -> Identified:
    """Events of every trace file, fitted one by one and combined."""
    return identify_decoded([read_trace(p) for p in paths], cfg)


def identify_decoded(traces: list[DecodedTrace], cfg: GatewayConfig) -> Identified:
    """Events of every decoded trace, fitted one by one and combined."""
    s: IdentSettings = cfg.identification
    limits = (cfg.safety.torque_min_nm, cfg.safety.torque_max_nm)
    found: list[tuple[Segment, Event, EventFit]] = []
    rejected = 0
    dt = 0.01
    for trace in traces:
        for seg in segments(trace, limits):
            if len(seg.t) < 3:
                continue
            dt = seg.dt
            for ev in find_events(seg.u, s, dt):
                fit = fit_event(seg.t, seg.u, seg.y, ev, s, dt)
                if fit is None:
                    rejected += 1
                else:
                    found.append((seg, ev, fit))
    est = combine([f for _, _, f in found])
    if est is not None:  # the fit error of the combined figures over every event
        err = [rmse_with(seg.u, seg.y, [ev], seg.dt, est.delay_s, est.lag_s) ** 2
               * (ev.k1 - ev.k0 + 1) for seg, ev, _ in found]
        n = sum(ev.k1 - ev.k0 + 1 for _, ev, _ in found)
        est = Estimate(est.delay_s, est.lag_s, est.delay_ci_half, est.lag_ci_half,
                       est.events, math.sqrt(sum(err) / n))
    return Identified(est, found, rejected, dt)


def to_json(res: Identified) -> dict[str, Any]:
    """The `--json` object (the estimate must exist)."""
    est = res.estimate
    if est is None:
        raise ValueError("no estimate")
    return {"delay_s": est.delay_s, "lag_s": est.lag_s, "delay_ci_s": list(est.delay_ci),
            "lag_ci_s": list(est.lag_ci), "fit_rmse_nm": est.fit_rmse_nm,
            "events": [{"trace": seg.label, "t_s": round(f.t0, 4), "step_nm": f.step_nm,
                        "delay_s": f.delay_s, "lag_s": f.lag_s, "rmse_nm": f.rmse_nm}
                       for seg, _, f in res.events],
            "rejected": res.rejected}


def config_fragment(est: Estimate, cfg: GatewayConfig) -> str:
    """YAML for `quadgw run --config`: the delay the NMPC compensates and the model lag."""
    delay = est.delay_s + cfg.identification.latency_s
    return ("# identified by quadgw identify: pure delay "
            f"{est.delay_s:.4f} s (95 % CI {est.delay_ci[0]:.4f}..{est.delay_ci[1]:.4f}) + "
            f"latency {cfg.identification.latency_s} s; lag {est.lag_s:.4f} s "
            f"(95 % CI {est.lag_ci[0]:.4f}..{est.lag_ci[1]:.4f}), {est.events} events\n"
            "controller:\n"
            "  nmpc:\n"
            f"    delay_s: {delay:.4f}\n"
            "  model:\n"
            f"    motor_lag: {est.lag_s:.4f}\n")


def plot_events(res: Identified, path: str | Path, dpi: int = 110) -> None:
    """The paper's Fig. 25 per event: command, measured torque and the fitted model."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    est = res.estimate
    if est is None:
        raise ValueError("no estimate")
    n = len(res.events)
    fig = Figure(figsize=(8.0, 2.6 * n + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    for ax, (seg, ev, f) in zip(axes, res.events, strict=True):
        t = seg.t[ev.k0:ev.k1 + 1] - seg.t[ev.k0]
        model = simulate(seg.u, float(seg.y[ev.k0]), ev.k0, ev.k1, seg.dt, est.delay_s,
                         est.lag_s)
        ax.step(t, seg.u[ev.k0:ev.k1 + 1], where="post", color="#555555", lw=1.0,
                label="commanded (request + correction)")
        ax.plot(t, seg.y[ev.k0:ev.k1 + 1], color="#1f77b4", lw=1.4, label="measured (TorqueActual)")
        ax.plot(t, model, color="#d62728", lw=1.0, ls="--",
                label=f"model: delay {est.delay_s * 1e3:.1f} ms, lag {est.lag_s * 1e3:.1f} ms")
        ax.set_title(f"{Path(seg.label).name} at {f.t0:.2f} s: this event {f.delay_s * 1e3:.1f} ms"
                     f" / {f.lag_s * 1e3:.1f} ms, rms {f.rmse_nm:.3f} N m", fontsize=9)
        ax.set_ylabel("torque [N m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("time from the window start [s]")
    fig.savefig(str(path), dpi=dpi)


def add_subparser(sub: Any) -> None:
    """Register the `identify` subcommand."""
    p = sub.add_parser(
        "identify",
        description="Identify the powertrain's pure delay and first-order lag (the paper's "
                    "Section 6.2) from the torque command and the inverter's TorqueActual "
                    "in CAN traces (any format python-can reads).")
    p.add_argument("traces", nargs="+", metavar="TRACE", help="trace files")
    p.add_argument("--config", metavar="FILE",
                   help="gateway configuration (identification and safety keys)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE", help="Fig. 25 per event (PNG)")
    p.add_argument("--write-config", metavar="FILE",
                   help="write controller.nmpc.delay_s and controller.model.motor_lag as YAML")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    try:
        res = identify_traces(list(args.traces), cfg)
    except AnalysisError as exc:
        print(f"quadgw identify: {exc}", file=sys.stderr)
        return 2
    est = res.estimate
    if est is None:
        print(f"quadgw identify: no usable excitation in {', '.join(args.traces)} (no command "
              f"change of {cfg.identification.min_step_nm} N m or more that the torque "
              f"followed; {res.rejected} windows rejected): no estimate", file=sys.stderr)
        return 2
    if args.plot:
        plot_events(res, args.plot)
    if args.write_config:
        Path(args.write_config).write_text(config_fragment(est, cfg), encoding="utf-8")
    if args.json:
        print(json.dumps(to_json(res)))
        return 0
    print(f"events: {est.events} ({res.rejected} rejected)")
    print(f"delay_s: {est.delay_s:.4f} (95 % CI {est.delay_ci[0]:.4f} .. {est.delay_ci[1]:.4f})")
    print(f"lag_s: {est.lag_s:.4f} (95 % CI {est.lag_ci[0]:.4f} .. {est.lag_ci[1]:.4f})")
    print(f"fit_rmse_nm: {est.fit_rmse_nm:.4f}")
    print(f"compensated delay (+ latency {cfg.identification.latency_s} s): "
          f"{est.delay_s + cfg.identification.latency_s:.4f} s")
    return 0
