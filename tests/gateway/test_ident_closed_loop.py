"""Online identification in the gateway, in lockstep with the plant: GW_Ident on the bus."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from gateway.common.codec import Codec, Decoded
from gateway.config import GatewayConfig
from gateway.tools.lockstep import run_lockstep
from sim.params import load_params
from sim.scenario import load_scenario


def _ident_frames(cfg: GatewayConfig, delay: float) -> list[dict[str, float]]:
    base = load_params()
    plant = replace(base, inverter=replace(base.inverter, delay_s=delay))
    run = run_lockstep(cfg, load_scenario("tip-in"), plant)
    codec = Codec()
    out = []
    for msg in run.frames:
        dec = codec.decode(msg)
        if isinstance(dec, Decoded) and dec.name == "GW_Ident":
            out.append(dict(dec.values))
    return out


def test_gw_ident_reports_the_plant_delay() -> None:
    cfg = GatewayConfig()
    cfg = replace(cfg, controller=replace(cfg.controller, kind="passive"),
                  identification=replace(cfg.identification, enabled=True, min_events=1))
    frames = _ident_frames(cfg, 0.09)
    assert len(frames) == 2  # 1 s period: at 1 s and 2 s (the last cycle's frames are not read)
    assert frames[0]["IdentState"] == 0 and frames[0]["DelayEstimate"] == 0.0
    last = frames[-1]  # after the tip-in at 0.5 s and its 0.8 s window
    assert last["IdentState"] == 2 and last["IdentEvents"] == 1
    assert last["DelayEstimate"] == pytest.approx(0.09, abs=1e-3)
    assert last["LagEstimate"] == pytest.approx(0.16, abs=2e-3)
    # passive: nothing to retime
    assert last["CompensatedDelay"] == pytest.approx(cfg.controller.nmpc.delay_s)


def test_identification_off_sends_no_gw_ident() -> None:
    cfg = GatewayConfig()
    cfg = replace(cfg, controller=replace(cfg.controller, kind="passive"))
    assert _ident_frames(cfg, 0.1) == []


def test_start_up_from_the_state_file(tmp_path: Path) -> None:
    from gateway.assemble import build_core
    from gateway.common.codec import RxChecker
    from gateway.controller import NmpcController
    from gateway.powertrain import Learned, save_state
    from gateway.store import LatestValueStore

    state = tmp_path / "ident.json"
    save_state(state, Learned(0.12, 0.17, 1e-4, 1e-4, 4, 0.15, 0.17))
    cfg = GatewayConfig()
    cfg = replace(cfg, identification=replace(cfg.identification, enabled=True,
                                              state_file=str(state)))
    codec = Codec()
    core = build_core(cfg, codec, LatestValueStore(RxChecker(codec)),
                      load_scenario("zebra-bump").route)
    ctrl = core.controller
    assert isinstance(ctrl, NmpcController)
    assert ctrl.delay_s == pytest.approx(0.15) and ctrl.lag_s == pytest.approx(0.17)
    assert ctrl.solver.n_pending == 20  # compiled for delays up to delay_max_s
    assert core.sampler.node_times[20] == pytest.approx(0.15)
    assert core.tracker is not None and core.tracker.frame_values()["CompensatedDelay"] == 0.15
