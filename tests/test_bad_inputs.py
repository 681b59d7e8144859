"""Bad files and unwritable outputs end in one line and exit code 2, never a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gateway.cli import main
from sim.params import load_params
from sim.scenario import SCENARIO_DIR


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = [ln for ln in capsys.readouterr().err.strip().splitlines()
           if not ln.startswith("demo: ")]  # progress lines
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


@pytest.fixture
def binary(tmp_path: Path) -> Path:
    path = tmp_path / "bin.yaml"
    path.write_bytes(b"\x00\xff\xfe\x89PNG binary")
    return path


@pytest.mark.parametrize("argv", [
    ["check-config", "{f}"],
    ["demo", "--scenario", "{f}", "--no-bound"],
    ["demo", "--plant-params", "{f}", "--no-bound"],
])
def test_binary_yaml_files(binary: Path, capsys: pytest.CaptureFixture[str],
                           argv: list[str]) -> None:
    assert main([a.format(f=binary) for a in argv]) == 2
    line = _one_line(capsys)
    assert str(binary) in line and "UTF-8" in line


@pytest.mark.parametrize(("name", "content"), [
    ("empty.blf", b""), ("empty.mf4", b""), ("garbage.blf", bytes(range(256)) * 8),
    ("garbage.mf4", bytes(range(256)) * 8), ("garbage.log", b"\x00\x01 not candump\n"),
])
def test_analyze_unreadable_traces(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                   name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    assert main(["analyze", str(path)]) == 2
    line = _one_line(capsys)
    assert line.startswith("quadgw analyze: ") and name in line


def test_analyze_outputs_that_cannot_be_written(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from test_analyze import synth_trace

    trace = tmp_path / "t.log"
    synth_trace(trace, 1.0)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    for opt, out in (("--plot", blocker / "fig.png"), ("--csv", blocker / "sig.csv"),
                     ("--plot", tmp_path / "fig.xyz")):
        assert main(["analyze", str(trace), "--event-m", "20:20.25", opt, str(out)]) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err
        lines = [ln for ln in err.splitlines() if "cannot write" in ln]
        assert len(lines) == 1 and str(out) in lines[0]


def test_demo_out_that_cannot_be_created(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["demo", "--out", str(blocker), "--no-bound"]) == 2
    assert "--out" in _one_line(capsys)


def test_duplicate_yaml_key(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text("controller:\n  kind: passive\nbus:\n  channel: a\n  channel: b\n")
    proc = subprocess.run([sys.executable, "-m", "gateway.cli", "check-config", str(path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "'channel'" in proc.stderr and "line 5" in proc.stderr


def test_partial_plant_params_keep_the_packaged_values(tmp_path: Path) -> None:
    path = tmp_path / "plant.yaml"
    path.write_text("inverter:\n  delay_s: 0.12\n")
    nominal, changed = load_params(), load_params(path)
    assert changed.inverter.delay_s == 0.12 != nominal.inverter.delay_s
    assert changed.inverter.lag_s == nominal.inverter.lag_s
    assert changed.mass == nominal.mass and changed.tyre == nominal.tyre


def test_route_shorter_than_the_drive(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    text = (SCENARIO_DIR / "zebra-bump.yaml").read_text()
    short = tmp_path / "short.yaml"
    short.write_text(text.replace("length_m: 120.0", "length_m: 30.0")
                     .replace("start_m: 45.0", "start_m: 25.0")
                     .replace("event_start_m: 43.5", "event_start_m: 23.5")
                     .replace("event_end_m: 56.0", "event_end_m: 28.0"))
    passive = tmp_path / "p.yaml"
    passive.write_text("controller:\n  kind: passive\n")
    assert main(["demo", "--scenario", str(short), "--config", str(passive), "--no-bound",
                 "--out", str(tmp_path / "out")]) == 2
    line = _one_line(capsys)
    assert "route.length_m" in line and "longer than the drive" in line
