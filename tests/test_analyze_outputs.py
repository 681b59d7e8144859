"""`analyze --csv` carries units and what the KPIs are computed from; the plot names its
traces, keeps its legends off the data and shades every trace's event."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_analyze import synth_trace

from gateway.cli import main


@pytest.fixture
def traces(tmp_path: Path) -> tuple[Path, Path]:
    a, b = tmp_path / "passive.log", tmp_path / "nmpc.log"
    synth_trace(a, 1.0)
    synth_trace(b, 0.5, correction=3.0)
    return a, b


def test_csv_units_and_derived_columns(traces: tuple[Path, Path], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sig.csv"
    assert main(["analyze", str(traces[0]), "--csv", str(out), "--json"]) == 0
    import json

    kpis = json.loads(capsys.readouterr().out)["kpis"][0]
    with out.open() as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert all(h.endswith("]") and " [" in h for h in header), header
    data = np.array(rows[1:], dtype=float)
    col = {h: data[:, i] for i, h in enumerate(header)}
    inside = col["kpi_window [0/1]"] > 0.5
    err = col["acc_error [m/s^2]"][inside]
    assert math.sqrt(float(np.mean(err ** 2))) == pytest.approx(kpis["rms_acc_error"],
                                                                 abs=2e-6)
    wheel = col["wheel_acc_error [m/s^2]"][inside]
    assert math.sqrt(float(np.mean(wheel ** 2))) == pytest.approx(
        kpis["rms_wheel_acc_error"], abs=2e-6)
    assert np.allclose(col["accel_fl [m/s^2]"] - col["accel_ref [m/s^2]"],
                       col["wheel_acc_error [m/s^2]"])
    assert np.isnan(col["speed_ref [m/s]"][~inside]).all()


def test_plot_title_legend_and_shading(traces: tuple[Path, Path], tmp_path: Path,
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    figs: list[Any] = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: figs.append(self))
    assert main(["analyze", str(traces[0]), str(traces[1]), "--plot",
                 str(tmp_path / "fig.png")]) == 0
    fig = figs[0]
    title = fig._suptitle.get_text()
    assert "passive.log" in title and "nmpc.log" in title
    fig.canvas.draw()
    for ax in fig.axes:
        legend = ax.get_legend()
        assert legend is not None
        box, frame = legend.get_window_extent(), ax.get_window_extent()
        assert box.x0 >= frame.x1  # beside the plot, never over the data
        spans = [p for p in ax.patches if isinstance(p, Rectangle)]
        assert len({p.get_facecolor()[:3] for p in spans}) == 2  # one colour per trace
