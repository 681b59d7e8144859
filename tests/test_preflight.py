"""`quadgw check-config` is the start-up check of `quadgw run` (one preflight), and `run`
opens the bus before anything slow: every bad input gives one line and exit code 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.cli import main
from gateway.common.route import straight_route

PASSIVE = "controller:\n  kind: passive\n"


def _route(folder: Path, name: str = "route.csv") -> Path:
    path = folder / name
    straight_route(30.0, 1.0, 0.0, 51.0, 0.0).save(path)
    return path


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


@pytest.mark.parametrize(("text", "files", "expected"), [
    ("", {}, "the file is empty"),
    ("route:\n  map: missing.csv\n", {}, "route.map"),
    ("route:\n  map: cols.csv\n", {"cols.csv": "a,b\n1,2\n3,4\n"}, "expected the columns"),
    (PASSIVE + "logging:\n  trace: out.xyz\n", {}, "unsupported trace format .xyz"),
    (PASSIVE + "logging:\n  trace: out.mf4\n  trace_max_bytes: 1000\n", {},
     "size rotation supports only"),
    (PASSIVE + "logging:\n  trace: no/such/folder/out.log\n", {}, "does not exist"),
    ("controller:\n  kind: nmpc\n", {}, "route map CSV file"),
])
@pytest.mark.parametrize("command", ["check-config", "run"])
def test_check_config_rejects_what_run_rejects(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        text: str, files: dict[str, str], expected: str, command: str) -> None:
    monkeypatch.chdir(tmp_path)
    for name, content in files.items():
        (tmp_path / name).write_text(content)
    cfg = tmp_path / "gw.yaml"
    cfg.write_text(text)
    argv = ["check-config", str(cfg)] if command == "check-config" else [
        "run", "--config", str(cfg), "--duration", "0.05"]
    assert main(argv) == 2
    line = _one_line(capsys)
    assert expected in line and "gw.yaml" in line


def test_relative_route_map_is_read_beside_the_config(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "etc"
    folder.mkdir()
    _route(folder)
    cfg = folder / "gw.yaml"
    cfg.write_text("route:\n  map: route.csv\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["check-config", str(cfg)]) == 0
    assert capsys.readouterr().out.strip() == f"OK: {cfg}"


def test_passive_needs_no_route_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                    ) -> None:
    cfg = tmp_path / "gw.yaml"
    cfg.write_text(PASSIVE + "bus:\n  channel: preflight-passive\n")
    assert main(["check-config", str(cfg)]) == 0
    assert main(["run", "--config", str(cfg), "--duration", "0.05"]) == 0


def test_missing_can_channel_names_it_and_the_fix(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "gw.yaml"
    cfg.write_text(PASSIVE)
    channel = "vcan93"
    assert not Path("/sys/class/net", channel).exists()
    assert main(["run", "--config", str(cfg), "--interface", "socketcan",
                 "--channel", channel]) == 2
    line = _one_line(capsys)
    assert f"no CAN interface '{channel}'" in line
    assert "modprobe vcan" in line and f"ip link add dev {channel} type vcan" in line


def test_bus_is_opened_before_the_nmpc_is_built(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import gateway.assemble

    built: list[bool] = []
    monkeypatch.setattr(gateway.assemble, "build_core", lambda *a, **k: built.append(True))
    cfg = tmp_path / "gw.yaml"
    cfg.write_text(f"route:\n  map: {_route(tmp_path)}\n")
    assert main(["run", "--config", str(cfg), "--interface", "socketcan",
                 "--channel", "vcan94"]) == 2
    assert "no CAN interface 'vcan94'" in _one_line(capsys)
    assert not built


def test_print_default(capsys: pytest.CaptureFixture[str]) -> None:
    from gateway.config import DEFAULT_CONFIG

    assert main(["check-config", "--print-default"]) == 0
    assert capsys.readouterr().out == DEFAULT_CONFIG.read_text(encoding="utf-8")
    assert main(["check-config"]) == 2
    assert "--print-default" in _one_line(capsys)


def test_log_leaves_no_file_when_the_bus_cannot_open(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rec.blf"
    assert main(["log", "--interface", "socketcan", "--channel", "vcan95",
                 "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert "no CAN interface 'vcan95'" in line and "modprobe vcan" in line
    assert not out.exists()


def test_a_config_without_a_route_runs_in_lockstep(tmp_path: Path) -> None:
    """What the error line says: the lockstep tools take the scenario's route."""
    from gateway.config import load_config
    from gateway.tools.lockstep import run_lockstep
    from sim.params import load_params
    from sim.scenario import load_scenario

    cfg = tmp_path / "gw.yaml"
    cfg.write_text("controller:\n  kind: nmpc\n")
    res = run_lockstep(load_config(cfg), load_scenario("step"), load_params(), duration=0.3)
    assert len(res.records) == 30 and all(r.loc_valid for r in res.records[5:])
