"""`quadgw analyze A B` evaluates both traces in one event window; no event, no reduction."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_analyze import synth_trace

from gateway.cli import main
from gateway.common.route import straight_route
from gateway.tools import event


def test_one_window_for_both_traces(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                    ) -> None:
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    synth_trace(a, 1.0)
    synth_trace(b, 0.3, correction=3.0)  # rings less: detected alone, its event is shorter
    assert main(["analyze", str(a), str(b), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (lo_a, hi_a), (lo_b, hi_b) = doc["window_m"]
    assert hi_a - lo_a == pytest.approx(hi_b - lo_b, abs=1e-6)
    assert doc["traces"][0]["event_m"] == doc["traces"][1]["event_m"]
    assert any("same distance" in w for w in doc["traces"][1]["warnings"])  # no GPS here


def test_no_event_no_reduction(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    flat, bump = tmp_path / "flat.log", tmp_path / "bump.log"
    synth_trace(flat, 0.0, bump=False)
    synth_trace(bump, 1.0)
    assert main(["analyze", str(flat), str(bump)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "no road event" in err[0] and "--event-m" in err[0]
    assert main(["analyze", str(flat), str(bump), "--event-m", "20:20.25"]) == 0


def test_route_event_needs_gps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    trace, csv = tmp_path / "t.log", tmp_path / "route.csv"
    synth_trace(trace, 1.0)
    z = np.zeros(61)
    z[30:33] = 0.03
    straight_route(60.0, 1.0, 0.0, 51.0, 0.0, z, z).save(csv)
    assert event.route_event(straight_route(60.0, 1.0, 0.0, 51.0, 0.0, z, z), 0.96) == (
        pytest.approx(29.0 - 0.96), pytest.approx(33.0 - 0.96))
    assert main(["analyze", str(trace), "--route", str(csv)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no GPS fixes" in err[0]


def test_placed_where_the_track_passes() -> None:
    d = np.linspace(0.0, 50.0, 51)
    track = event.Track(east=d + 5.0, north=np.zeros_like(d), distance=d)  # started 5 m on
    assert event._distance_at(track, 30.0, 0.1) == pytest.approx(25.0)
