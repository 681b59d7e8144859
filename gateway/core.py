"""One gateway cycle: estimate, localise, preview, control, safety, frames out.

`GatewayCore.cycle(now)` is the whole per-period job, free of threads and sockets, so the
same code runs in the real-time daemon (`gateway.daemon`) and in the lockstep harness
(`gateway.tools.lockstep`). It calls the estimator, localiser, preview sampler, controller and
safety layer as separate modules, and returns the frames to send.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import can
import numpy as np

from gateway.common.codec import Codec, FrameError
from gateway.common.log import RateLimitedLog
from gateway.config import GatewayConfig
from gateway.estimator import Estimate, Estimator, Measurements
from gateway.localisation import GpsFix, Localisation, Localiser
from gateway.mass import MassEstimator
from gateway.powertrain import PowertrainTracker
from gateway.preview import PreviewSampler
from gateway.safety import (
    FaultBit,
    GwState,
    LimiterState,
    SafetyInputs,
    SafetyState,
    fault_names,
    limit_correction,
    step_state,
)
from gateway.store import LatestValueStore

_LOG = logging.getLogger("quadgw.gateway")

# Inputs the comfort function needs, and the fault bit each raises when stale or bad.
NEEDED: Mapping[str, FaultBit] = {
    "WheelSpeeds": FaultBit.WHEEL_SPEED,
    "SuspensionTravel": FaultBit.SUSPENSION,
    "VCU_TorqueRequest": FaultBit.TORQUE_REQUEST,
    "INV_Feedback": FaultBit.INVERTER,
    "VBOX_RTK_LAT": FaultBit.GPS,
    "VBOX_RTK_LON": FaultBit.GPS,
}
_E2E_KINDS = (FrameError.BAD_CRC, FrameError.COUNTER_REPEATED, FrameError.COUNTER_JUMPED)
INVERTER_FAULT_STATE = 4
_SENSOR_FAULTS = FaultBit.WHEEL_SPEED | FaultBit.SUSPENSION


@dataclass(frozen=True)
class ControlOutput:
    """What a controller returns each cycle."""

    correction: float
    ok: bool
    status: str
    solve_ms: float = 0.0
    iterations: int = 0
    held: bool = False  # the flank hold changed the correction (gateway/flank.py)


class Controller(Protocol):
    """The controller interface the gateway calls (the NMPC, or zero for passive runs)."""

    node_times: np.ndarray

    def step(self, est: Estimate, preview: np.ndarray, torque_request: float,
             prev_correction: float) -> ControlOutput: ...

    def commanded(self, total_torque: float) -> None: ...

    def reset(self) -> None: ...


@runtime_checkable
class PreparingController(Protocol):
    """A controller with work to do between its cycles (the NMPC's preparation phase)."""

    def prepare(self) -> None: ...


@runtime_checkable
class AdaptiveController(Protocol):
    """A controller whose compensated delay and lag can change at run time."""

    node_times: np.ndarray

    def set_powertrain(self, delay_s: float, lag_s: float) -> None: ...


@runtime_checkable
class MassAdaptiveController(Protocol):
    """A controller whose prediction model's total mass can change at run time."""

    def set_mass(self, mass_kg: float) -> None: ...


@dataclass
class CycleRecord:
    """Per-cycle figures kept for tests, benchmarks and the status frame."""

    t: float = 0.0
    state: GwState = GwState.INIT
    faults: FaultBit = FaultBit.NONE
    correction: float = 0.0
    requested: float = 0.0
    station: float = 0.0
    loc_valid: bool = False
    solve_ms: float = 0.0
    iterations: int = 0


@dataclass
class Counters:
    """Cumulative counts reported in logs and on exit."""

    cycles: int = 0
    solver_failures: int = 0
    held_cycles: int = 0  # cycles in which the flank hold changed the correction
    fault_cycles: int = 0
    active_cycles: int = 0
    faults_seen: dict[str, int] = field(default_factory=dict)


class GatewayCore:
    """The per-cycle logic of the gateway daemon."""

    def __init__(self, cfg: GatewayConfig, codec: Codec, store: LatestValueStore,
                 controller: Controller, estimator: Estimator, localiser: Localiser,
                 sampler: PreviewSampler, r_front: float,
                 tracker: PowertrainTracker | None = None,
                 mass: MassEstimator | None = None) -> None:
        self.cfg, self.codec, self.store = cfg, codec, store
        self.controller, self.estimator = controller, estimator
        # looked up once: a protocol check costs about 10 us, each cycle
        self._prepare = controller.prepare if isinstance(controller,
                                                         PreparingController) else None
        self._seen_all = False
        self.localiser, self.sampler = localiser, sampler
        self.r_front = r_front
        table = codec.table
        self.period = table.by_name["GW_TorqueCorrection"].period_s
        self.status_every = max(1, round(table.by_name["GW_Status"].period_s / self.period))
        self.ident_every = max(1, round(table.by_name["GW_Ident"].period_s / self.period))
        self.tracker = tracker
        adaptive = mass is not None and isinstance(controller, MassAdaptiveController)
        self._set_mass = controller.set_mass if adaptive else None  # type: ignore[attr-defined]
        self.mass = mass if adaptive else None
        self.safety = SafetyState()
        self.limiter = LimiterState()
        self.last = CycleRecord()
        self.counters = Counters()
        self._fix_seq = (0, 0)
        self._faults_unreported = FaultBit.NONE  # seen since the last GW_Status frame
        self.report_solver_time = True  # wall-clock figure; off where runs must repeat exactly
        self._rlog = RateLimitedLog(_LOG, cfg.logging.rate_limit_s)

    def cycle(self, now: float, extra: FaultBit = FaultBit.NONE) -> list[can.Message]:
        """Run one control period at scaled time `now`; return the frames to send.

        `extra` carries faults the caller saw (loop overrun, transmit error).
        """
        faults = self._input_faults(now)
        if extra is not FaultBit.NONE:  # (Flag operators are Python code: spared when clean)
            faults |= extra
        req = self.store.get("VCU_TorqueRequest")
        torque_request = req.decoded.values["TorqueRequest"] if req else 0.0
        enable = bool(req.decoded.values["ComfortEnable"]) if req else False
        inv = self.store.get("INV_Feedback")
        if inv is not None and int(inv.decoded.values["InverterState"]) == INVERTER_FAULT_STATE:
            faults |= FaultBit.INVERTER_FAULT
        est = self._estimate(faults)
        if self.mass is not None:
            self._weigh(self.mass, est)
        loc = self._localise(now, est)
        if not loc.valid:
            faults |= FaultBit.LOCALISATION
        out = ControlOutput(0.0, True, "idle")
        may_act = (est is not None and faults is FaultBit.NONE and enable
                   and self.safety.state in (GwState.STANDBY, GwState.ACTIVE))
        if may_act and est is not None:
            preview = self.sampler.sample(loc.station, est.speed)
            out = self._control(est, preview, torque_request)
            if not out.ok:
                faults |= FaultBit.SOLVER
        else:
            self.controller.reset()
        have_inputs = est is not None and self._all_seen()
        speed = est.speed if est is not None else 0.0
        self.safety = step_state(self.safety, SafetyInputs(faults, enable, speed, have_inputs),
                                 now, self.cfg.safety)
        active = self.safety.state is GwState.ACTIVE and out.ok
        corr, self.limiter = limit_correction(out.correction, active, torque_request, now,
                                              self.period, self.limiter, self.cfg.safety)
        self.controller.commanded(torque_request + corr)
        if self.tracker is not None:
            self._track(self.tracker, now, torque_request + (corr if active else 0.0))
        self._account(now, faults, corr, out, loc)
        if faults is not FaultBit.NONE:
            self._faults_unreported |= faults
        frames = [self.codec.encode("GW_TorqueCorrection", {
            "TorqueCorrection": corr, "CorrectionActive": int(active)}, timestamp=now)]
        if self.counters.cycles % self.status_every == 0:
            frames.append(self.status_frame(now))
        if self.tracker is not None and self.counters.cycles % self.ident_every == 0:
            frames.append(self.codec.encode("GW_Ident", self.tracker.frame_values(),
                                            timestamp=now))
        return frames

    def prepare(self) -> None:
        """The controller's work for the next cycle that needs no new input (the NMPC's
        preparation: `nmpc.solver`), called once this cycle's frames are sent, off the
        path from the input frames to the torque frame; never raises."""
        if self._prepare is None:
            return
        try:
            self._prepare()
        except Exception as exc:  # the controller must never take the loop down
            self._rlog.warning("prepare", "controller preparation failed", error=repr(exc))

    def _all_seen(self) -> bool:
        """Every needed input has been accepted at least once (until then the gateway is
        starting, INIT, and a missing input is no fault to report)."""
        if not self._seen_all:
            self._seen_all = all(self.store.get(n) is not None for n in NEEDED)
        return self._seen_all

    def _weigh(self, mass: MassEstimator, est: Estimate | None) -> None:
        """Feed the mass estimate; the controller predicts with a new mass when it says so."""
        if est is None:
            mass.gap()
            return
        try:
            new = mass.observe(est.motor_torque, est.speed, est.accel)
            if new is not None and self._set_mass is not None:
                self._set_mass(new)
                self._rlog.log(logging.INFO, "mass", "prediction model follows the mass "
                               "estimate", mass_kg=round(new, 1), samples=mass.samples)
        except Exception as exc:  # the estimate must never take the loop down
            mass.gap()
            self._rlog.warning("mass", "mass estimate failed", error=repr(exc))

    def _track(self, tracker: PowertrainTracker, now: float, command: float) -> None:
        """Feed the powertrain identification; retime the controller when it says so."""
        inv = self.store.get("INV_Feedback")
        if inv is None or not (self.store.fresh("INV_Feedback", now)
                               and self.store.fresh("VCU_TorqueRequest", now)):
            tracker.gap()
            return
        try:
            new = tracker.observe(now, command, inv.decoded.values["TorqueActual"])
        except Exception as exc:  # identification must never take the loop down
            tracker.gap()
            self._rlog.warning("ident", "identification failed", error=repr(exc))
            return
        if new is not None and isinstance(self.controller, AdaptiveController):
            try:
                self.controller.set_powertrain(*new)
            except ValueError as exc:  # beyond what the controller was built for
                self._rlog.warning("retime", "delay not changed", error=str(exc))
                return
            self.sampler.node_times = self.controller.node_times

    def status_frame(self, now: float) -> can.Message:
        """GW_Status: the last cycle's state and solver figures, and every fault bit seen
        since the previous GW_Status (a fault of one cycle between two 10 Hz frames shows)."""
        rec = self.last
        faults, self._faults_unreported = self._faults_unreported | rec.faults, FaultBit.NONE
        return self.codec.encode("GW_Status", {
            "GatewayState": int(rec.state), "FaultBits": int(faults) & 0xFFFF,
            "SolverTime": min(round(rec.solve_ms, 2), 655.35) if self.report_solver_time else 0,
            "SolverIterations": min(rec.iterations, 255)}, timestamp=now)

    def zero_frame(self, now: float) -> can.Message:
        """A zero, inactive correction (sent on shutdown)."""
        return self.codec.encode("GW_TorqueCorrection", {
            "TorqueCorrection": 0.0, "CorrectionActive": 0}, timestamp=now)

    def _input_faults(self, now: float) -> FaultBit:
        faults = FaultBit.NONE
        for name in self.store.stale(NEEDED, now):
            faults |= NEEDED[name]
        for name, kind in self.store.take_bad().items():
            if name in NEEDED:
                faults |= FaultBit.E2E if kind in _E2E_KINDS else FaultBit.BAD_FRAME
                faults |= NEEDED[name]
        return faults

    def _estimate(self, faults: FaultBit) -> Estimate | None:
        ws, susp = self.store.get("WheelSpeeds"), self.store.get("SuspensionTravel")
        inv = self.store.get("INV_Feedback")
        if (faults is not FaultBit.NONE and faults & _SENSOR_FAULTS) or not (ws and susp and inv):
            self.estimator.reset()
            return None
        w, s = ws.decoded.values, susp.decoded.values
        meas = Measurements(
            wheel_omega=(w["WheelSpeedFL"], w["WheelSpeedFR"], w["WheelSpeedRL"],
                         w["WheelSpeedRR"]),
            travel_m=(s["SuspTravelFL"] / 1000, s["SuspTravelFR"] / 1000,
                      s["SuspTravelRL"] / 1000, s["SuspTravelRR"] / 1000),
            torque_actual=inv.decoded.values["TorqueActual"],
            motor_speed=inv.decoded.values["MotorSpeed"])
        return self.estimator.update(meas)

    def _localise(self, now: float, est: Estimate | None) -> Localisation:
        fix = None
        seq = (self.store.seq("VBOX_RTK_LAT"), self.store.seq("VBOX_RTK_LON"))
        if seq[0] > self._fix_seq[0] and seq[1] > self._fix_seq[1]:
            self._fix_seq = seq
            lat, lon = self.store.get("VBOX_RTK_LAT"), self.store.get("VBOX_RTK_LON")
            v1 = self.store.get("VBOX_1")
            if lat is not None and lon is not None:
                fix = GpsFix(rx_time=max(lat.rx_time, lon.rx_time),
                             lat_min=lat.decoded.values["LatitudeRTK"],
                             lon_min=lon.decoded.values["LongitudeRTK"],
                             solution_type=int(min(lat.decoded.values["SolutionType"],
                                                   lon.decoded.values["SolutionType"])),
                             satellites=int(v1.decoded.values["Satellites"]) if v1 else 0)
        speed = est.speed if est is not None else 0.0
        return self.localiser.update(now, self.period, speed, fix)

    def _control(self, est: Estimate, preview: np.ndarray, torque_request: float
                 ) -> ControlOutput:
        try:
            return self.controller.step(est, preview, torque_request, self.limiter.last)
        except Exception as exc:  # the controller must never take the loop down
            self.controller.reset()
            return ControlOutput(0.0, False, f"exception: {exc}")

    def _account(self, now: float, faults: FaultBit, corr: float, out: ControlOutput,
                 loc: Localisation) -> None:
        c = self.counters
        c.cycles += 1
        if out.held:
            c.held_cycles += 1
        if not out.ok:
            c.solver_failures += 1
            self._rlog.warning("solver:" + out.status.split(":")[0], "solver failure",
                               status=out.status, count=c.solver_failures)
        state = self.safety.state
        if state is GwState.FAULT:
            c.fault_cycles += 1
        elif state is GwState.ACTIVE:
            c.active_cycles += 1
        if faults:  # a clean cycle (the usual one) has no bit to count
            for bit in FaultBit:
                if bit and faults & bit and bit.name:
                    c.faults_seen[bit.name] = c.faults_seen.get(bit.name, 0) + 1
        starting = state is GwState.INIT
        changed = (faults, starting) != (self.last.faults, self.last.state is GwState.INIT)
        if changed and faults & ~FaultBit.LOCALISATION:
            # while starting (INIT: an input not yet received) a missing input is expected:
            # the same line at info level; a fault once running is a warning
            self._rlog.log(logging.INFO if starting else logging.WARNING,
                           ("starting:" if starting else "faults:") + str(int(faults)),
                           "faults", bits=fault_names(faults),
                           state=state.name)
        self.last = CycleRecord(t=now, state=state, faults=faults, correction=corr,
                                requested=out.correction, station=loc.station,
                                loc_valid=loc.valid, solve_ms=out.solve_ms,
                                iterations=out.iterations)
