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


def test_threads_asking_for_the_same_function_compile_it_once(tmp_path: Path) -> None:
    """Two threads of one process (a lockstep run beside a background reference run) ask
    for the same uncompiled function at once: one compile, both get the compiled one."""
    import threading

    if casadi_build.compiler() is None:
        pytest.skip("no C compiler")
    x = ca.SX.sym("x", 3)
    fn = ca.Function("quadgw_test_race", [x], [ca.sin(x) * 2.0 + x[0] ** 3])
    lines: list[str] = []
    glog.on_progress(lines.append)
    got: list[ca.Function] = []
    errors: list[BaseException] = []
    start = threading.Barrier(2)

    def build() -> None:
        start.wait()
        try:
            got.append(casadi_build.compiled(fn, cache_dir=tmp_path))
        except BaseException as exc:  # the failure this test is about
            errors.append(exc)

    threads = [threading.Thread(target=build) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    glog.on_progress(None)
    assert not errors
    assert [f.name() for f in got] == ["quadgw_test_race"] * 2
    assert all(f.class_name() == "External" for f in got)  # loaded from the shared object
    assert sum(line.startswith("compiling quadgw_test_race") for line in lines) == 1
    files = list(tmp_path.iterdir())
    assert len(files) == 1 and files[0].suffix == ".so"  # no temporary file left
    assert float(got[0](ca.DM([1.0, 0.0, 0.0]))[0]) == pytest.approx(2.0 * 0.8414709848 + 1.0)
