"""`quadgw study paper-step`: the paper's symmetric step on its SUV (three layouts)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from gateway.cli import main
from gateway.tools import study as ps
from gateway.tools.suv_bridge import model_from_plant
from nmpc.suv import SuvController
from sim.params import load_preset


def test_table_2_is_the_papers() -> None:
    t = ps.TABLE2
    assert t["in-wheel"]["passive"] == (0.419, 0.581, 44.6, 1.547)
    assert t["4-on-board"]["nmpc_preview"] == (0.045, 0.063, 8.1, 0.178)
    assert t["2-on-board"]["rt_nmpc_preview"] == (0.369, 0.533, 51.7, 1.371)
    assert t["4-on-board"]["rt_nmpc_no_preview"] == (0.343, 0.597, 49.5, 1.698)
    # Section 5.2: NMPC(prev) reduces every KPI by >82 % for '4 on-board', and by ~12 %
    # to >26 % for '2 on-board'
    assert min(ps.paper_reduction("4-on-board", "nmpc_preview").values()) > 82.0
    red2 = ps.paper_reduction("2-on-board", "nmpc_preview")
    assert 11.5 < min(red2.values()) < 13.0 and max(red2.values()) > 26.0


def test_controller_preset_and_models() -> None:
    pre = ps.load_controller_preset("suv-4-on-board")
    assert pre.plant == "suv-4-on-board"
    assert pre.nmpc.loop_dt == 0.004 and len(pre.nmpc.steps) == 7  # Section 6.1
    p = load_preset(pre.plant)
    front, rear = (model_from_plant(p, axle) for axle in (0, 1))
    assert (front.n_states, front.corners, rear.axle) == (10, 1, 1)
    assert model_from_plant(load_preset("suv-2-on-board"), 0).corners == 2
    assert model_from_plant(load_preset("suv-in-wheel"), 0).n_states == 8
    ctrl = SuvController(pre.nmpc, front)
    bad = ctrl.solve(np.zeros(3), np.zeros(ctrl.preview_shape), np.zeros(0), 0.0)
    assert not bad.ok and bad.status == "bad_shape" and bad.correction == 0.0
    with pytest.raises(Exception, match="suv-in-wheel"):
        ps.load_controller_preset("no-such-preset")


@pytest.fixture(scope="module")
def study() -> dict[str, Any]:
    return ps.paper_step()


def test_nmpc_beats_passive_on_the_step_for_every_layout(study: dict[str, Any]) -> None:
    for config in ps.CONFIGS:
        runs = study["runs"][config]
        assert runs["nmpc"]["failures"] == 0
        for k in ("rms_acc_error", "vdv", "max_acc_error"):
            assert runs["nmpc"]["kpis"][k] < 0.7 * runs["passive"]["kpis"][k], (config, k)


def test_table_has_every_row_and_column(study: dict[str, Any]) -> None:
    rows = study["rows"]
    assert [(r["configuration"], r["kpi"]) for r in rows] == [
        (c, k) for c in ps.CONFIGS for k in ps.KPIS]
    assert set(rows[0]) == {"configuration", "kpi", "passive", "nmpc", "reduction_pct",
                            "paper_reduction_pct", "paper_rt_reduction_pct", "paper_passive"}
    r = rows[ps.KPIS.index("vdv")]
    assert r["paper_reduction_pct"] == pytest.approx(100 * (1 - 0.135 / 0.581))
    assert r["reduction_pct"] == pytest.approx(100 * (1 - r["nmpc"] / r["passive"]))
    text = ps.format_table(study)
    assert len(text.splitlines()) == 2 + len(rows) and "paper rt %" in text
    assert study["test"] == {"step_height_m": 0.02, "speed_kmh": 40.0,
                             "torque_request_nm": 0.0, "symmetric": True, "preview": True}


def test_cli_json_and_progress(study: dict[str, Any], monkeypatch: pytest.MonkeyPatch,
                               capsys: pytest.CaptureFixture[str]) -> None:
    def fake(configs: tuple[str, ...], preview: bool, speed: float, progress: Any) -> Any:
        progress("paper-step: in-wheel passive (1/6)")
        assert (configs, preview, speed) == (("in-wheel",), False, 20.0)
        return study

    monkeypatch.setattr(ps, "paper_step", fake)
    assert main(["study", "paper-step", "--config", "in-wheel", "--no-preview",
                 "--speed-kmh", "20", "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["rows"] == study["rows"]
    assert out.err.startswith("paper-step: in-wheel passive")
    assert main(["study", "paper-step", "--speed-kmh", "500"]) == 2
