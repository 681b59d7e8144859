"""Help texts state names and defaults and speak to the user; the demo's table aligns."""

from __future__ import annotations

import math

import pytest

from gateway.cli import COMMANDS, main
from gateway.tools import kpi
from sim.scenario import list_scenarios


@pytest.fixture(autouse=True)
def _wide(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "400")  # no word broken at a hyphen


def _help(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as done:
        main([*argv, "--help"])
    assert done.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps lines


def test_demo_help_lists_scenarios_and_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    text = _help(capsys, "demo")
    assert all(name in text for name in list_scenarios())
    assert "(default: out/demo)" in text and "(default: 0)" in text


def test_run_help_says_a_route_map_is_needed(capsys: pytest.CaptureFixture[str]) -> None:
    text = _help(capsys, "run")
    assert "route map" in text and "passive runs without one" in text


@pytest.mark.parametrize("command", [name for name, _, _ in COMMANDS])
def test_no_internal_wording(capsys: pytest.CaptureFixture[str], command: str) -> None:
    text = _help(capsys, command).lower()
    assert "issue" not in text and "session" not in text


def test_unknown_scenario_lists_the_names(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--scenario", "no-such-scenario", "--no-bound"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "zebra-bump" in err[0]


def test_demo_table_columns_align() -> None:
    from gateway.tools.demo import _table

    k = {key: 1.234 * (i + 1) for i, key in enumerate(kpi.KPI_KEYS)}
    red = {key: 35.6 for key in kpi.KPI_KEYS}
    share = {key: math.nan if i == 0 else 100.0 for i, key in enumerate(kpi.KPI_KEYS)}
    rep = {"scenario": "zebra-bump", "passive": k, "nmpc": k, "bound": k, "bound_gateway": k,
           "reduction_pct": {"nmpc": red, "bound": red, "bound_gateway": red},
           "of_bound_pct": share, "of_bound_gateway_pct": share,
           "entry_speed_kmh": {"passive": 31.4, "nmpc": 31.4},
           "realtime_factor": 4.0, "traces": [], "plot": "demo.png"}
    rows = _table(rep).splitlines()[1:2 + len(kpi.KPI_KEYS)]
    assert len({len(r) for r in rows}) == 1, rows  # every row as wide as the header
    head = rows[0]
    for name in ("passive", "nmpc", "bound", "gw bound", "NMPC red.", "bound red.",
                 "gw bound red.", "NMPC of it"):
        end = head.index(name) + len(name)
        # every value ends where its column's title ends (a value's '%' one further)
        assert all(r[end - 1] != " " for r in rows[1:]), name


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.startswith("quadgw ")
