"""Closed loop in lockstep: named scenarios in, KPIs out, the NMPC against passive; faults.

The scenario tests run plant and gateway on the python-can virtual bus and analyse the
frames with the same code as `quadgw analyze`. The fault tests inject each fault while
the NMPC is correcting and check: zero correction in the very cycle the fault is seen,
the right fault bits in the status, and recovery once the input is healthy again.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from gateway.common.codec import Codec, Decoded
from gateway.config import GatewayConfig, load_config
from gateway.core import ControlOutput, GatewayCore
from gateway.safety import FaultBit, GwState
from gateway.tools.analyze import analyze_trace, decode_frames
from gateway.tools.lockstep import LockstepResult, run_lockstep
from gateway.tools.runs import scenario_event, vehicle_constants
from sim.params import load_params
from sim.scenario import load_scenario

pytestmark = pytest.mark.slow
CFG = load_config()
PARAMS = load_params()


def _kpis(cfg: GatewayConfig, name: str, **kw: Any) -> tuple[dict[str, float], LockstepResult]:
    scenario = load_scenario(name)
    run = run_lockstep(cfg, scenario, PARAMS, seed=0, **kw)
    res = analyze_trace(decode_frames(run.frames, f"{name}.log"),
                        event=scenario_event(scenario, cfg), vp=vehicle_constants(cfg))
    return res.kpis, run


def _passive(cfg: GatewayConfig) -> GatewayConfig:
    return replace(cfg, controller=replace(cfg.controller, kind="passive"))


@pytest.mark.parametrize("name", ["zebra-bump", "step", "iso8608-c"])
def test_nmpc_beats_passive(name: str) -> None:
    passive, prun = _kpis(_passive(CFG), name)
    nmpc, run = _kpis(CFG, name)
    assert run.core.counters.solver_failures == 0
    assert run.core.counters.active_cycles > 0.5 * len(run.records)
    assert max(abs(r.correction) for r in run.records) > 0.5  # it did something
    assert max(abs(r.correction) for r in prun.records) == 0.0
    for key in ("rms_acc_error", "vdv"):
        assert nmpc[key] < passive[key], (key, nmpc[key], passive[key])


def test_late_enable_same_entry_speed_and_still_beats_passive() -> None:
    """zebra-bump-late-enable: the comfort function starts after the torque release, so
    both runs enter the KPI window at the same speed (zebra-bump's NMPC is ~2.4 km/h
    slower there) and the reductions are the bump's alone: at least a tenth of each KPI
    (the packaged controller's 13.6 % and 20.9 %)."""
    name = "zebra-bump-late-enable"
    sc = load_scenario(name)
    passive, prun = _kpis(_passive(CFG), name)
    nmpc, run = _kpis(CFG, name)
    speeds = [float(np.interp(sc.event_start_m, r.truth.station, r.truth.speed))
              for r in (prun, run)]
    assert abs(speeds[0] - speeds[1]) < 0.05 / 3.6, speeds  # within 0.05 km/h
    enable_t = next(r.t for r in run.records if r.state is GwState.ACTIVE)
    assert float(np.interp(enable_t, run.truth.time, run.truth.station)) > 38.0
    assert run.core.counters.solver_failures == 0
    for key in ("rms_acc_error", "vdv"):
        assert nmpc[key] < 0.9 * passive[key], (key, nmpc[key], passive[key])


def test_gps_fixes_folded_a_cycle_after_they_arrived_keep_the_reduction() -> None:
    """On a real bus the GPS logger is not in phase with the loop: a fix that arrives just
    after a cycle started is folded in at the next one. Every fix delayed so (stored with
    its arrival time, a period before the cycle that sees it) must cost the NMPC little:
    the localiser ages it by the time since it arrived (8 cm at 30 km/h otherwise, and
    the reduction fell from 36 % to 13 %)."""
    name = "zebra-bump"
    vbox = {s.frame_id for s in Codec().table.sent_by("VBOX")}
    held: list[tuple[float, can.Message]] = []

    def hold(t: float, msg: can.Message) -> can.Message | None:
        if msg.arbitration_id in vbox:
            held.append((t, msg))
            return None
        return msg

    def release(t: float, core: GatewayCore, plant: Any) -> None:
        while held and held[0][0] < t - 1e-9:
            t_prev, msg = held.pop(0)
            core.store.put(msg, t_prev + 1e-4)  # came 0.1 ms after the previous cycle
        return None

    passive, _ = _kpis(_passive(CFG), name)
    nominal, _ = _kpis(CFG, name)
    late, run = _kpis(CFG, name, tamper=hold, hook=release)
    assert run.core.counters.active_cycles > 0.5 * len(run.records)
    for key in ("rms_acc_error", "vdv"):
        red = [100.0 * (1.0 - k[key] / passive[key]) for k in (nominal, late)]
        assert red[1] > red[0] - 3.0, (key, red)


@pytest.fixture(scope="module")
def reference_run() -> LockstepResult:
    return run_lockstep(CFG, load_scenario("zebra-bump"), PARAMS, seed=0, duration=6.5)


def _fault_time(ref: LockstepResult) -> float:
    """A cycle where the NMPC is correcting by more than 1 N m, before the bump."""
    for rec in ref.records:
        if rec.t > 4.0 and abs(rec.correction) > 1.0 and rec.state is GwState.ACTIVE:
            return round(rec.t, 2)
    raise AssertionError("the NMPC never corrected by more than 1 N m")


def _check_fault(run: LockstepResult, t_seen: float, bits: FaultBit, healthy_from: float,
                 ) -> None:
    recs = {round(r.t, 2): r for r in run.records}
    first = recs[round(t_seen, 2)]
    assert first.faults & bits == bits, (first.t, first.faults)
    assert first.correction == 0.0 and first.state is GwState.FAULT
    faulted = [r for r in run.records if r.faults & bits]
    assert faulted and all(r.correction == 0.0 for r in faulted)
    # recovery: active and correcting again after the input is healthy for recovery_s
    later = [r for r in run.records if r.t > healthy_from + CFG.safety.recovery_s + 0.05]
    assert later and later[0].state is GwState.ACTIVE, later[0] if later else None
    assert any(r.correction != 0.0 for r in later)




def test_stale_wheel_speed(reference_run: LockstepResult) -> None:
    t_f = _fault_time(reference_run)
    wid = 0x200

    def drop(t: float, msg: can.Message) -> can.Message | None:
        return None if msg.arbitration_id == wid and t_f <= t < t_f + 0.3 else msg

    run = run_lockstep(CFG, load_scenario("zebra-bump"), PARAMS, duration=6.5, tamper=drop)
    # last good frame at t_f - 0.01; stale once older than the 30 ms timeout
    _check_fault(run, t_f - 0.01 + 0.04, FaultBit.WHEEL_SPEED, t_f + 0.3)


def test_stale_gps(reference_run: LockstepResult) -> None:
    t_f = _fault_time(reference_run)

    def drop(t: float, msg: can.Message) -> can.Message | None:
        return None if 0x301 <= msg.arbitration_id <= 0x30A and t_f <= t < t_f + 0.5 else msg

    run = run_lockstep(CFG, load_scenario("zebra-bump"), PARAMS, duration=6.5, tamper=drop)
    # (at start-up the GPS is missing too, while its first fix waits for a second: INIT)
    stale = [r for r in run.records if r.faults & FaultBit.GPS and r.t >= t_f]
    assert stale and stale[0].t <= t_f + 0.15 + 0.01  # within the 150 ms GPS timeout
    _check_fault(run, stale[0].t, FaultBit.GPS, t_f + 0.55)


def test_bad_crc_on_torque_request(reference_run: LockstepResult) -> None:
    t_f = _fault_time(reference_run)

    def corrupt(t: float, msg: can.Message) -> can.Message | None:
        if msg.arbitration_id == 0x100 and abs(t - t_f) < 1e-6:
            data = bytearray(msg.data)
            data[0] ^= 0x5A
            return can.Message(arbitration_id=msg.arbitration_id, data=data,
                               is_extended_id=False, timestamp=msg.timestamp)
        return msg

    run = run_lockstep(CFG, load_scenario("zebra-bump"), PARAMS, duration=6.5, tamper=corrupt)
    bits = FaultBit.E2E | FaultBit.TORQUE_REQUEST
    _check_fault(run, t_f, bits, t_f)
    assert run.core.store.checker.stats.bad_total >= 1
    # a fault of one cycle shows in the next GW_Status frame (10 Hz), whichever cycle it was
    last_bad = max(r.t for r in run.records if r.faults & bits)
    assert last_bad < t_f + 0.05
    status = [Codec().decode(m) for m in run.frames
              if m.arbitration_id == 0x130 and m.timestamp > last_bad - 1e-6]
    assert isinstance(status[0], Decoded) and status[0].timestamp <= last_bad + 0.1 + 1e-6
    assert int(status[0].values["FaultBits"]) & bits == bits
    assert int(status[1].values["FaultBits"]) & bits == 0  # reported once


def test_solver_exception(reference_run: LockstepResult) -> None:
    t_f = _fault_time(reference_run)

    def hook(t: float, core: GatewayCore, plant: Any) -> FaultBit | None:
        ctrl = core.controller
        if abs(t - t_f) < 1e-6:
            original = ctrl.step

            def boom(*args: Any) -> ControlOutput:
                ctrl.step = original  # type: ignore[method-assign]
                raise RuntimeError("injected solver failure")

            ctrl.step = boom  # type: ignore[method-assign]
        return None

    run = run_lockstep(CFG, load_scenario("zebra-bump"), PARAMS, duration=6.5, hook=hook)
    _check_fault(run, t_f, FaultBit.SOLVER, t_f)
    assert run.core.counters.solver_failures == 1


def test_loop_overrun(reference_run: LockstepResult) -> None:
    t_f = _fault_time(reference_run)

    def hook(t: float, core: GatewayCore, plant: Any) -> FaultBit | None:
        return FaultBit.OVERRUN if abs(t - t_f) < 1e-6 else None

    run = run_lockstep(CFG, load_scenario("zebra-bump"), PARAMS, duration=6.5, hook=hook)
    _check_fault(run, t_f, FaultBit.OVERRUN, t_f)


def test_lockstep_is_deterministic(tmp_path: Path) -> None:
    from gateway.trace import TraceRecorder

    paths = []
    for i in range(2):
        path = tmp_path / f"run{i}.log"
        rec = TraceRecorder(path)
        run_lockstep(CFG, load_scenario("zebra-bump"), PARAMS, seed=3, duration=2.0,
                     record=rec.record)
        rec.stop()
        paths.append(path)
    a, b = (p.read_bytes() for p in paths)
    assert len(a) > 10000 and a == b
    assert np.all(np.diff([float(line.split(b")")[0][1:]) for line in a.splitlines()]) >= 0)
