"""`quadgw compile` builds the NMPC ahead; a compile tells the waiting user it runs."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import pytest

from gateway.cli import main
from gateway.common import casadi_build
from gateway.common import log as glog


def test_compile_progress_lines(tmp_path: Path) -> None:
    if casadi_build.compiler() is None:
        pytest.skip("no C compiler")
    x = ca.SX.sym("x")
    fn = ca.Function("progress_probe", [x], [ca.sin(x) * x])
    lines: list[str] = []
    glog.on_progress(lines.append)
    try:
        out = casadi_build.compiled(fn, tmp_path)
        assert float(out(0.5)) == pytest.approx(float(fn(0.5)))
        assert [ln.split()[0] for ln in lines] == ["compiling", "compiled"]
        assert "progress_probe" in lines[0] and str(tmp_path) in lines[0]
        lines.clear()
        casadi_build.compiled(fn, tmp_path)  # cached: silent
        assert lines == []
    finally:
        glog.on_progress(None)


def test_compile_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    passive = tmp_path / "p.yaml"
    passive.write_text("controller:\n  kind: passive\n")
    assert main(["compile", "--config", str(passive)]) == 0
    assert "nothing to compile" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  nmpc:\n    q_acc: many\n")
    assert main(["compile", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller.nmpc.q_acc" in err[0]
