"""`quadgw analyze`: decode CAN traces, rebuild the vehicle motion, compute the comfort KPIs.

Pipeline: any trace python-can reads (`can.LogReader`) -> DBC decode with the codec's
checks (bad frames counted by class, never fatal) -> every signal zero-order held onto a
common 10 ms grid -> speed, acceleration and travelled distance from the front-left
wheel -> road event and KPI window in travelled distance (`gateway.tools.kpi`) -> KPIs. With two
traces (passive, then controlled) the percent reduction of each KPI is reported too.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from gateway.common import mf4
from gateway.common.codec import Codec, Decoded
from gateway.common.messages import PROTECTION_SIGNALS
from gateway.tools import kpi

FloatArray = kpi.FloatArray
Progress = Callable[[str], None]

SIG_WHEEL_FL = "WheelSpeeds.WheelSpeedFL"
SIG_ACCEL = "IMU_Accel.AccelLongitudinal"
SIG_TORQUE_REQ = "VCU_TorqueRequest.TorqueRequest"
SIG_CORRECTION = "GW_TorqueCorrection.TorqueCorrection"
SIG_CORRECTION_ACTIVE = "GW_TorqueCorrection.CorrectionActive"
SIG_SUSP = {c: f"SuspensionTravel.SuspTravel{c}" for c in ("FL", "FR", "RL", "RR")}

PROGRESS_EVERY_FRAMES = 200_000


class AnalysisError(ValueError):
    """A trace that cannot be analysed (unreadable, or missing a required signal)."""


@dataclass
class DecodedTrace:
    """The decoded samples of one trace: `series[Message.Signal] = (timestamps, values)`."""

    path: Path
    series: dict[str, tuple[FloatArray, FloatArray]]
    frames: int
    bad: Counter[str]
    warnings: list[str] = field(default_factory=list)

    @property
    def bad_total(self) -> int:
        """Frames that failed a check (any class)."""
        return sum(self.bad.values())


def iter_frames(path: str | Path, warnings: list[str] | None = None) -> Iterator[can.Message]:
    """Every frame of a trace file, in file order (python-can's `LogReader`).

    A file that cannot be opened raises `AnalysisError`. A read error part-way (a
    truncated or corrupt file) ends the iteration after the frames before it and, if
    `warnings` is given, appends a line to it.
    """
    p = Path(path)
    if p.is_file() and p.stat().st_size == 0:
        raise AnalysisError(f"{p}: cannot read trace: the file is empty")
    mf4.require_for(p)
    try:
        reader = can.LogReader(p)
    except Exception as exc:  # each format's reader fails its own way on garbage
        raise AnalysisError(f"{p}: cannot read trace: {_reason(exc)}") from exc
    count = 0
    try:
        for msg in reader:
            count += 1
            yield msg
    except Exception as exc:  # a corrupt file: keep what was read
        if warnings is not None:
            warnings.append(f"read stopped after {count} frames: {exc!r}")
    finally:
        reader.stop()


def _reason(exc: BaseException) -> str:
    """One line for a reader's error (an OS error by its text, others by their message)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = str(exc).strip().splitlines()
    return f"not a readable trace of this format ({type(exc).__name__}: {text[0] if text else ''})"


def read_trace(path: str | Path, codec: Codec | None = None,
               progress: Progress | None = None) -> DecodedTrace:
    """Read (`iter_frames`) and decode every frame of `path`; bad frames are only counted."""
    p = Path(path)
    warnings: list[str] = []
    trace = decode_frames(iter_frames(p, warnings), p, codec, progress)
    trace.warnings[:0] = warnings
    return trace


def decode_frames(source: Iterable[can.Message], path: str | Path, codec: Codec | None = None,
                  progress: Progress | None = None) -> DecodedTrace:
    """Decode frames (from a file or from memory, e.g. a lockstep run) into series."""
    p = Path(path)
    codec = codec or Codec()
    stamps: dict[str, list[float]] = {}
    values: dict[str, dict[str, list[float]]] = {}
    bad: Counter[str] = Counter()
    warnings: list[str] = []
    frames = 0
    for msg in source:
        frames += 1
        if progress is not None and frames % PROGRESS_EVERY_FRAMES == 0:
            progress(f"analyze: {p.name}: {frames} frames read")
        dec = codec.decode(msg)
        if not isinstance(dec, Decoded):
            bad[dec.kind.value] += 1
            continue
        stamps.setdefault(dec.name, []).append(float(msg.timestamp))
        per = values.setdefault(dec.name, {})
        for sig, val in dec.values.items():
            if sig not in PROTECTION_SIGNALS:
                per.setdefault(sig, []).append(val)
    series: dict[str, tuple[FloatArray, FloatArray]] = {}
    for spec in codec.table:  # DBC order: by frame id, then signal position
        if spec.name not in stamps:
            continue
        t = np.asarray(stamps[spec.name], dtype=np.float64)
        order = np.argsort(t, kind="stable")
        for sig in spec.signals:
            if sig in values[spec.name]:
                vals = np.asarray(values[spec.name][sig], dtype=np.float64)
                series[f"{spec.name}.{sig}"] = (t[order], vals[order])
    return DecodedTrace(p, series, frames, bad, warnings)


@dataclass(frozen=True)
class Grid:
    """Signals zero-order held on a uniform grid; `t` in seconds from the first frame."""

    t: FloatArray
    t0: float
    columns: dict[str, FloatArray]


def resample(trace: DecodedTrace, dt: float = kpi.DT) -> Grid:
    """Zero-order hold of every series onto t0 + k dt (t0: the first decoded frame).

    A grid point takes the last sample at or before it (1 us tolerance, so frames stamped
    on the grid are not shifted by float rounding); before a signal's first sample its
    first value is held backwards.
    """
    if not trace.series:
        raise AnalysisError(f"{trace.path}: no decodable frame")
    t0 = min(float(t[0]) for t, _ in trace.series.values())
    t1 = max(float(t[-1]) for t, _ in trace.series.values())
    n = math.floor((t1 - t0) / dt + 1e-6) + 1
    t = np.arange(n, dtype=np.float64) * dt
    columns: dict[str, FloatArray] = {}
    for name in trace.series:
        ts, vs = trace.series[name]
        idx = np.searchsorted(ts - t0, t + 1e-6, side="right") - 1
        columns[name] = vs[np.clip(idx, 0, len(vs) - 1)]
    return Grid(t, t0, columns)


@dataclass
class TraceResult:
    """One analysed trace: the grid, the derived motion, the event, the window, the KPIs."""

    trace: DecodedTrace
    grid: Grid
    signals: kpi.KpiSignals
    distance: FloatArray
    speed: FloatArray
    accel_wheel: FloatArray
    accel_ref: FloatArray
    event: kpi.RoadEvent | None
    window: tuple[float, float]
    kpis: dict[str, float]
    warnings: list[str]

    def column(self, name: str) -> FloatArray:
        """A resampled signal, zeros if the trace does not carry it."""
        col = self.grid.columns.get(name)
        return col if col is not None else np.zeros_like(self.grid.t)

    @property
    def correction(self) -> FloatArray:
        """The torque correction in force: TorqueCorrection while CorrectionActive [N m]."""
        corr = self.column(SIG_CORRECTION)
        if SIG_CORRECTION_ACTIVE in self.grid.columns:
            corr = corr * (self.grid.columns[SIG_CORRECTION_ACTIVE] > 0.5)
        return corr


def analyze_trace(path: str | Path | DecodedTrace, event: kpi.RoadEvent | None = None,
                  before_m: float = kpi.DEFAULT_WINDOW_BEFORE_M,
                  after_m: float = kpi.DEFAULT_WINDOW_AFTER_M,
                  cutoff_hz: float = kpi.DEFAULT_ACCEL_CUTOFF_HZ,
                  vp: kpi.VehicleConstants = kpi.DEFAULT_VEHICLE,
                  codec: Codec | None = None, progress: Progress | None = None) -> TraceResult:
    """Read, decode, resample and evaluate one trace.

    `event` None: located from the front suspension travels (`kpi.event_from_suspension`);
    if none is found the whole trace is the window and a warning says so.
    """
    trace = path if isinstance(path, DecodedTrace) else read_trace(path, codec, progress)
    warnings = list(trace.warnings)
    grid = resample(trace)
    for required in (SIG_WHEEL_FL, SIG_ACCEL):
        if required not in grid.columns:
            raise AnalysisError(f"{trace.path}: no valid {required} frame in the trace")
    if SIG_TORQUE_REQ not in grid.columns:
        warnings.append(f"no {SIG_TORQUE_REQ}: reference computed for 0 N m")
    if len(grid.t) < 16:
        raise AnalysisError(f"{trace.path}: trace too short ({len(grid.t)} samples of 10 ms)")
    torque = grid.columns.get(SIG_TORQUE_REQ, np.zeros_like(grid.t))
    signals = kpi.KpiSignals(grid.columns[SIG_ACCEL], grid.columns[SIG_WHEEL_FL], torque,
                             kpi.DT, cutoff_hz, vp)
    distance, speed = signals.distance, signals.speed
    if event is None and all(SIG_SUSP[c] in grid.columns for c in ("FL", "FR")):
        try:
            event = kpi.event_from_suspension(distance, grid.columns[SIG_SUSP["FL"]],
                                              grid.columns[SIG_SUSP["FR"]])
        except kpi.EventNotFoundError as exc:
            warnings.append(f"{exc}; using the whole trace as the KPI window")
    elif event is None:
        warnings.append("no front suspension travels to locate the event; "
                        "using the whole trace as the KPI window")
    if event is not None:
        lo, hi = kpi.kpi_window(event, vp.wheelbase, before_m, after_m)
        d0, d1 = float(distance[0]), float(distance[-1])
        if lo < d0 or hi > d1:
            warnings.append(f"KPI window {lo:.2f}-{hi:.2f} m clipped to the trace "
                            f"({d0:.2f}-{d1:.2f} m)")
        window = (max(lo, d0), min(hi, d1))
    else:
        window = (float(distance[0]), float(distance[-1]))
    try:
        kpis = kpi.compute_kpis(signals, window)
    except ValueError as exc:
        raise AnalysisError(f"{trace.path}: {exc}") from exc
    return TraceResult(trace, grid, signals, distance, speed, signals.accel_wheel,
                       kpi.reference_accel(torque, speed, vp), event, window, kpis, warnings)


# --- output ------------------------------------------------------------------------------


def _num(x: float) -> float | None:
    return round(x, 6) if math.isfinite(x) else None


def to_json(results: Sequence[TraceResult]) -> dict[str, Any]:
    """The `--json` object: traces, per-trace windows, KPIs and (two traces) reductions."""
    traces = []
    for r in results:
        traces.append({
            "path": str(r.trace.path), "frames": r.trace.frames,
            "bad_frames": dict(sorted(r.trace.bad.items())),
            "duration_s": _num(float(r.grid.t[-1])), "distance_m": _num(float(r.distance[-1])),
            "event_m": None if r.event is None else [_num(r.event.start_m), _num(r.event.end_m)],
            "event_detected": bool(r.event is not None and r.event.detected),
            "warnings": r.warnings})
    out: dict[str, Any] = {
        "traces": traces,
        "window_m": [[_num(r.window[0]), _num(r.window[1])] for r in results],
        "kpis": [{k: _num(v) for k, v in r.kpis.items()} for r in results],
        "reduction_pct": None, "units": kpi.KPI_UNITS}
    if len(results) == 2:
        red = kpi.reduction_pct(results[0].kpis, results[1].kpis)
        out["reduction_pct"] = {k: _num(v) for k, v in red.items()}
    return out


def format_table(results: Sequence[TraceResult], labels: Sequence[str]) -> str:
    """The human-readable report: one line per trace, then one row per KPI."""
    lines = []
    for label, r in zip(labels, results, strict=True):
        bad = f", bad {r.trace.bad_total} ({bad_text(r.trace.bad)})" if r.trace.bad else ""
        ev = "none (whole trace)" if r.event is None else (
            f"{r.event.start_m:.2f}-{r.event.end_m:.2f} m "
            f"{'detected' if r.event.detected else 'given'}")
        lines.append(f"{label}: {r.trace.path} - {r.trace.frames} frames{bad}; "
                     f"{r.grid.t[-1]:.1f} s, {r.distance[-1]:.1f} m")
        lines.append(f"  event (front axle) {ev}; KPI window {r.window[0]:.2f}-"
                     f"{r.window[1]:.2f} m")
        lines.extend(f"  warning: {w}" for w in r.warnings)
    head = f"{'KPI':<22}{'unit':<10}" + "".join(f"{lab:>12}" for lab in labels)
    red = kpi.reduction_pct(results[0].kpis, results[1].kpis) if len(results) == 2 else {}
    if red:
        head += f"{'reduction':>12}"
    lines += ["", head]
    for key in kpi.KPI_KEYS:
        row = f"{key:<22}{kpi.KPI_UNITS[key]:<10}" + "".join(
            f"{r.kpis[key]:>12.4f}" for r in results)
        if red:
            row += f"{red[key]:>10.1f} %" if math.isfinite(red[key]) else f"{'n/a':>12}"
        lines.append(row)
    return "\n".join(lines)


def bad_text(bad: Counter[str]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(bad.items()))


def derived_columns(result: TraceResult) -> dict[str, FloatArray]:
    """What the KPIs and the plot are computed from, on the grid, by CSV header (with unit):
    speed and acceleration from the FL wheel, the eq-37 reference, the errors against it,
    the reference speed and the speed oscillation in the KPI window (NaN outside), the
    correction in force and a 0/1 mask of the KPI window."""
    sig = result.signals
    win = kpi.window_slice(result.distance, result.window)
    mask = np.zeros_like(result.grid.t)
    mask[win] = 1.0
    v_ref = np.full_like(result.grid.t, np.nan)
    v_ref[win] = kpi.reference_speed(sig.torque_request[win], float(result.speed[win.start]),
                                     sig.dt, sig.vp)
    return {
        "speed_fl [m/s]": result.speed,
        "accel_fl [m/s^2]": result.accel_wheel,
        "accel_body [m/s^2]": sig.accel_body,
        "accel_ref [m/s^2]": result.accel_ref,
        "acc_error [m/s^2]": sig.accel_body - result.accel_ref,
        "wheel_acc_error [m/s^2]": result.accel_wheel - result.accel_ref,
        "speed_ref [m/s]": v_ref,
        "speed_osc [m/s]": result.speed - v_ref,
        "correction_in_force [N m]": result.correction,
        "kpi_window [0/1]": mask,
    }


def write_csv(result: TraceResult, path: str | Path, codec: Codec | None = None) -> None:
    """Every decoded signal on the grid (`Message.Signal [unit]` columns, units from the
    DBC), with time, distance and the derived quantities (`derived_columns`)."""
    units = _units(codec or Codec())
    names = list(result.grid.columns)
    derived = derived_columns(result)
    cols = ([result.grid.t, result.distance] + [result.grid.columns[n] for n in names]
            + list(derived.values()))
    header = (["time [s]", "distance [m]"] + [f"{n} [{units.get(n) or '-'}]" for n in names]
              + list(derived))
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in zip(*cols, strict=True):
            w.writerow([f"{v:.9g}" for v in row])


def _units(codec: Codec) -> dict[str, str]:
    return {f"{m.name}.{sig.name}": sig.unit or "" for m in codec.db.messages
            for sig in m.signals}


def csv_paths(path: str | Path, n: int) -> list[Path]:
    """FILE for one trace; FILE_passive / FILE_controlled (same suffix) for two."""
    p = Path(path)
    if n == 1:
        return [p]
    return [p.with_name(f"{p.stem}_{tag}{p.suffix}") for tag in ("passive", "controlled")]
