"""The paper's Fig. 27 from CAN traces: four stacked plots against travelled distance.

Longitudinal acceleration (body IMU and front-left-wheel derived, with the eq-37
reference), speed (with the reference speed in the KPI window), rear-left suspension
travel and torque correction; passive and controlled runs overlaid, each in its own
colour (from the third trace on, e.g. the bounds, the acceleration panel shows the body
acceleration only, so the NMPC's and the bounds' curves stay apart); the road event
shaded where the front axle (light) and the rear axle (grey, as in the paper) cross it.
Rendered with the Agg canvas directly (no pyplot state, no display needed).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gateway.tools import kpi

if TYPE_CHECKING:
    from gateway.tools.analyze import TraceResult

_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")
_STYLES = ("-", "-", "-", (0, (5, 1.5)), "-.")
_MARGIN_M = 2.0


def plot_comparison(results: Sequence[TraceResult], path: str | Path,
                    labels: Sequence[str] | None = None, dpi: int = 120,
                    title: str | None = None) -> None:
    """Write the Fig. 27 style PNG of one or more analysed traces to `path`.

    Traces after the first are shifted in distance so that their detected events line
    up with the first one's (the shift is given in the legend when not negligible). The
    title is `title` (e.g. the scenario) and the traces' labels and files; every trace's
    event is shaded in its colour; the legends sit beside the plots, off the data.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from gateway.tools.analyze import SIG_SUSP

    if not results:
        raise ValueError("nothing to plot")
    labels = list(labels) if labels is not None else [r.trace.path.name for r in results]
    if len(labels) != len(results):
        raise ValueError("one label per trace")
    fig = Figure(figsize=(11.5, 10.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    ax_acc, ax_v, ax_susp, ax_tc = axes
    ref_event = results[0].event
    for i, (r, label) in enumerate(zip(results, labels, strict=True)):
        colour = _COLOURS[i % len(_COLOURS)]
        shift = 0.0
        if i and ref_event is not None and r.event is not None and r.event.detected:
            shift = ref_event.start_m - r.event.start_m
        s = r.distance + shift
        tag = label if abs(shift) < 0.05 else f"{label} (shifted {shift:+.2f} m)"
        style = _STYLES[i % len(_STYLES)]
        ax_acc.plot(s, r.signals.accel_body, color=colour, lw=1.2, ls=style,
                    label=f"{tag}: body (IMU)")
        if i < 2:
            ax_acc.plot(s, r.accel_wheel, color=colour, lw=1.0, ls="--",
                        label=f"{tag}: from FL wheel")
            ax_acc.plot(s, r.accel_ref, color=colour, lw=0.9, ls=":",
                        label=f"{tag}: reference")
        ax_v.plot(s, r.speed * 3.6, color=colour, lw=1.2, ls=style, label=tag)
        win = kpi.window_slice(r.distance, r.window)
        v_ref = kpi.reference_speed(r.signals.torque_request[win], float(r.speed[win.start]),
                                    r.signals.dt, r.signals.vp)
        ax_v.plot(s[win], v_ref * 3.6, color=colour, lw=0.9, ls=":",
                  label=f"{tag}: reference")
        ax_susp.plot(s, r.column(SIG_SUSP["RL"]), color=colour, lw=1.2, ls=style, label=tag)
        ax_tc.plot(s, r.correction, color=colour, lw=1.2, ls=style, label=tag)
        if r.event is not None:  # this trace's event: front axle, then rear axle
            wb = r.signals.vp.wheelbase
            for ax in axes:
                ax.axvspan(r.event.start_m + shift, r.event.end_m + shift, color=colour,
                           alpha=0.16, lw=0)
                ax.axvspan(r.event.start_m + shift + wb, r.event.end_m + shift + wb,
                           color=colour, alpha=0.08, lw=0)
    first = results[0]
    lo, hi = first.window
    for ax in axes:
        for x in (lo, hi):
            ax.axvline(x, color="0.4", lw=0.7, ls="-.")
        ax.grid(True, lw=0.4, alpha=0.6)
    ax_acc.set_ylabel("long. acceleration\n[m/s$^2$]")
    ax_v.set_ylabel("speed [km/h]")
    ax_susp.set_ylabel("rear-left susp.\ntravel [mm]")
    ax_tc.set_ylabel("torque correction\n[N m]")
    ax_tc.set_xlabel("travelled distance s [m] (front axle)")
    ax_tc.set_xlim(lo - _MARGIN_M, hi + _MARGIN_M)
    _autoscale_y(axes, lo - _MARGIN_M, hi + _MARGIN_M)
    for ax in axes:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    traces = ", ".join(f"{lab} ({r.trace.path.name})"
                       for lab, r in zip(labels, results, strict=True))
    note = ("road event shaded per trace: darker = front axle, lighter = rear axle; "
            "dash-dot: KPI window" if ref_event is not None
            else "no road event located: KPI window = whole trace")
    fig.suptitle(f"{title + ': ' if title else ''}{traces}\n{note}", fontsize=9)
    fig.savefig(str(path), dpi=dpi)


def _autoscale_y(axes: Any, lo: float, hi: float) -> None:
    """Fit every y axis to the data lines (not the 2-point markers) inside [lo, hi]."""
    for ax in axes:
        ys = []
        for line in ax.get_lines():
            x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
            if x.size != y.size or x.size < 3:
                continue
            inside = (x >= lo) & (x <= hi)
            if inside.any():
                ys.append(y[inside])
        if ys:
            y = np.concatenate(ys)
            y0, y1 = float(np.min(y)), float(np.max(y))
            pad = 0.08 * (y1 - y0) if y1 > y0 else 0.5
            ax.set_ylim(y0 - pad, y1 + pad)
