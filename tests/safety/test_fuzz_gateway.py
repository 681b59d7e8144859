"""The gateway core under hypothesis: any frame sequence, any solver output.

`GatewayCore` runs with the real codec, store, estimator, state machine and limiter; the
controller replays hypothesis-chosen outputs (NaN, infinities, huge values, failures,
exceptions) and the localiser's validity is chosen too. Each cycle the sensors send their
frames, some dropped, corrupted (CRC), replayed, with a jumped counter, out of range,
short, or joined by garbage. Properties, each cycle: the correction frame is valid for the
inverter; it is within the absolute and motor limits and obeys the limiter's contract; it
is non-zero only while ACTIVE, from a successful solve or forced by the motor limits,
and ACTIVE only when every needed input is fresh, no bad
frame of one arrived since the last cycle, the driver enabled the function, the inverter
is not in fault, the controller succeeded, and no fault was seen within `recovery_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from unittest import mock

import can
import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from safety_support import CODEC, DB, check_limiter_step, fuzz, raw_frame, resign
from test_fuzz_limiter import SOLVER

import gateway.core as core_mod
from gateway.common.codec import BadFrame, Codec, Decoded, RxChecker
from gateway.config import GatewayConfig, load_config
from gateway.core import NEEDED, ControlOutput, GatewayCore
from gateway.estimator import Estimate, Estimator
from gateway.localisation import GpsFix, Localisation
from gateway.safety import GwState, LimiterState, limit_correction
from gateway.store import LatestValueStore

CFG = load_config()
SAFETY = CFG.safety
R_FRONT = CFG.controller.model.radius_front
PERIOD = CODEC.table.by_name["GW_TorqueCorrection"].period_s
FAST = ("WheelSpeeds", "SuspensionTravel", "VCU_TorqueRequest", "INV_Feedback")
GPS = ("VBOX_RTK_LAT", "VBOX_RTK_LON")
FAULTS = ["none"] * 14 + ["drop", "crc", "replay", "jump", "range", "dlc", "garbage"]
OUT_OF_RANGE = {"WheelSpeeds": ("WheelSpeedFL", 161.0),
                "SuspensionTravel": ("SuspTravelFL", 250.0),
                "VCU_TorqueRequest": ("TorqueRequest", 70.0),
                "INV_Feedback": ("InverterState", 6.0),
                "VBOX_RTK_LAT": ("SolutionType", 9.0), "VBOX_RTK_LON": ("SolutionType", 9.0)}


@dataclass(frozen=True)
class Cycle:
    """One control period: what the sensors say, what goes wrong, what the solver returns."""

    torque_request: float
    enable: bool
    speed_kmh: float
    inverter_state: int
    solver: float
    solver_ok: bool
    solver_raises: bool
    loc_valid: bool
    fault: str
    target: str
    garbage: tuple[int, bytes]


CYCLES = st.builds(
    Cycle,
    torque_request=st.one_of(st.floats(-60.0, 60.0),
                             st.sampled_from([0.0, 57.0, 60.0, -30.0, -60.0, 50.0])),
    enable=st.sampled_from([True] * 9 + [False]),
    speed_kmh=st.one_of(st.just(30.0), st.floats(0.0, 80.0)),
    inverter_state=st.sampled_from([2] * 9 + [0, 3, 4]),
    solver=SOLVER,
    solver_ok=st.sampled_from([True] * 19 + [False]),
    solver_raises=st.sampled_from([False] * 29 + [True]),
    loc_valid=st.sampled_from([True] * 19 + [False]),
    fault=st.sampled_from(FAULTS),
    target=st.sampled_from(list(NEEDED)),
    garbage=st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)))


@dataclass
class ScriptedController:
    """Returns the cycle's scripted output; records the cycles it was asked in."""

    node_times: np.ndarray = field(default_factory=lambda: np.zeros(1))
    script: Cycle | None = None
    calls: list[float] = field(default_factory=list)
    now: float = 0.0

    def step(self, est: Estimate, preview: np.ndarray, torque_request: float,
             prev_correction: float) -> ControlOutput:
        """The scripted output (or exception)."""
        assert self.script is not None
        self.calls.append(self.now)
        if self.script.solver_raises:
            raise RuntimeError("scripted solver crash")
        return ControlOutput(self.script.solver, self.script.solver_ok, "scripted")

    def commanded(self, total_torque: float) -> None:
        """Nothing to remember."""

    def reset(self) -> None:
        """Nothing to reset."""


@dataclass
class ScriptedLocaliser:
    """Valid or not as scripted (the route geometry is not under test here)."""

    valid: bool = True

    def update(self, now: float, dt: float, speed: float, fix: GpsFix | None) -> Localisation:
        """The scripted validity at station 0."""
        return Localisation(0.0, self.valid, "scripted")


class FlatSampler:
    """A flat road ahead."""

    def sample(self, station: float, speed: float) -> np.ndarray:
        """Zero preview."""
        return np.zeros((1, 8))


@dataclass
class Sender:
    """The sensor nodes: their own codec and alive counters, and the last frame of each."""

    codec: Codec = field(default_factory=Codec)
    counters: dict[str, int] = field(default_factory=dict)
    last: dict[str, can.Message] = field(default_factory=dict)

    def values(self, name: str, c: Cycle) -> dict[str, float]:
        """The signal values of `name` in cycle `c`."""
        omega = c.speed_kmh / 3.6 / R_FRONT
        if name == "WheelSpeeds":
            return {f"WheelSpeed{w}": round(omega, 2) for w in ("FL", "FR", "RL", "RR")}
        if name == "SuspensionTravel":
            return {f"SuspTravel{w}": 1.0 for w in ("FL", "FR", "RL", "RR")}
        if name == "VCU_TorqueRequest":
            return {"TorqueRequest": round(c.torque_request, 2), "ComfortEnable": int(c.enable)}
        if name == "INV_Feedback":
            return {"InverterState": c.inverter_state, "CorrectionApplied": 0,
                    "TorqueActual": round(c.torque_request, 2),
                    "MotorSpeed": round(omega * 9.23, 2)}
        lat = name == "VBOX_RTK_LAT"
        return {"LatitudeRTK" if lat else "LongitudeRTK": 2900.0 if lat else 100.0,
                "PositionQuality": 100, "SolutionType": 4}

    def frame(self, name: str, c: Cycle, now: float, fault: str) -> can.Message | None:
        """The frame of `name` this cycle with `fault` applied (None: dropped)."""
        spec = self.codec.table.by_name[name]
        if fault == "drop":
            return None
        if fault == "replay" and name in self.last:
            return self.last[name]
        counter = None
        if spec.protected:
            step = 3 if fault == "jump" else 1
            counter = (self.counters.get(name, -1) + step) % 15
            self.counters[name] = counter
        vals = self.values(name, c)
        if fault == "range":
            sig, value = OUT_OF_RANGE[name]
            data = bytearray(DB.encode_message(name, {**vals, sig: value, "AliveCounter":
                                                      counter or 0, "CRC": 0}, strict=False)
                             if spec.protected else
                             DB.encode_message(name, {**vals, sig: value}, strict=False))
            msg = raw_frame(spec.frame_id, resign(spec.frame_id, data) if spec.protected
                            else bytes(data))
        else:
            msg = self.codec.encode(name, vals, timestamp=now, counter=counter)
        if fault == "crc":
            msg = raw_frame(spec.frame_id, bytes((msg.data[0] ^ 0x5A,)) + bytes(msg.data[1:]))
        elif fault == "dlc":
            msg = raw_frame(spec.frame_id, bytes(msg.data[:-1]))
        self.last[name] = msg
        return msg


@dataclass
class Observer:
    """What the test knows from the outside: good and bad receptions of each message."""

    good_at: dict[str, float] = field(default_factory=dict)
    bad: set[str] = field(default_factory=set)
    last_fault: float = -math.inf

    def put(self, store: LatestValueStore, msg: can.Message, now: float) -> None:
        """Deliver `msg` and remember the outcome."""
        res = store.put(msg, now)
        if isinstance(res, Decoded):
            self.good_at[res.name] = now
        elif isinstance(res, BadFrame) and res.name is not None:
            self.bad.add(res.name)

    def stale(self, now: float) -> set[str]:
        """Needed messages without a good frame within their timeout."""
        return {n for n in NEEDED if n not in self.good_at
                or now - self.good_at[n] > CODEC.table.by_name[n].timeout_s}


def _core(cfg: GatewayConfig) -> tuple[GatewayCore, ScriptedController, ScriptedLocaliser]:
    store = LatestValueStore(RxChecker(CODEC))
    ctrl, loc = ScriptedController(), ScriptedLocaliser()
    core = GatewayCore(cfg, Codec(), store, ctrl, Estimator(cfg.estimator, R_FRONT, PERIOD),
                       loc, FlatSampler(), R_FRONT)  # type: ignore[arg-type]
    return core, ctrl, loc


@fuzz(100)
@given(cycles=st.lists(CYCLES, min_size=5, max_size=80))
def test_gateway_correction_stays_safe(cycles: list[Cycle]) -> None:
    cfg = CFG
    core, ctrl, loc = _core(cfg)
    sender, seen, inverter = Sender(), Observer(), RxChecker(CODEC)
    calls: list[tuple[float, bool, float, LimiterState, float]] = []

    def checked_limit(requested: float, active: bool, torque_request: float, now: float,
                      dt: float, prev: LimiterState, scfg: object
                      ) -> tuple[float, LimiterState]:
        out, state = limit_correction(requested, active, torque_request, now, dt, prev, SAFETY)
        check_limiter_step(requested, active, torque_request, now, dt, prev, SAFETY, out)
        calls.append((requested, active, torque_request, prev, out))
        return out, state

    with mock.patch.object(core_mod, "limit_correction", checked_limit):
        for k, c in enumerate(cycles, start=1):
            now = round(k * PERIOD, 9)
            names = FAST + (GPS if k % 5 == 1 else ())
            for name in names:
                msg = sender.frame(name, c, now, c.fault if name == c.target else "none")
                if msg is not None:
                    seen.put(core.store, msg, now)
            if c.fault == "garbage":
                seen.put(core.store, raw_frame(*c.garbage), now)
            ctrl.script, ctrl.now, loc.valid = c, now, c.loc_valid
            prev_state = core.safety.state
            frames = core.cycle(now)
            _check_cycle(core, ctrl, seen, inverter, frames, now, prev_state, c)
            seen.bad.clear()
    assert len(calls) == len(cycles)


def _check_cycle(core: GatewayCore, ctrl: ScriptedController, seen: Observer,
                 inverter: RxChecker, frames: list[can.Message], now: float,
                 prev_state: GwState, c: Cycle) -> None:
    """The per-cycle properties (see the module docstring)."""
    out = inverter.check(frames[0], now)
    assert isinstance(out, Decoded) and out.name == "GW_TorqueCorrection", out
    corr, flag = out.values["TorqueCorrection"], out.values["CorrectionActive"] == 1
    state = core.safety.state
    assert flag is (state is GwState.ACTIVE)
    assert flag or corr == 0.0
    assert abs(corr) <= SAFETY.corr_max_nm
    req = core.store.get("VCU_TorqueRequest")
    inv = core.store.get("INV_Feedback")
    called = bool(ctrl.calls) and ctrl.calls[-1] == now
    solver_failed = called and (c.solver_raises or not c.solver_ok)
    inv_fault = inv is not None and inv.decoded.values["InverterState"] == 4
    fault = bool(seen.stale(now) or seen.bad & set(NEEDED) or inv_fault or solver_failed)
    if fault:
        assert corr == 0.0 and not flag
        assert state is GwState.FAULT or (state is GwState.INIT and prev_state is GwState.INIT)
        if state is GwState.FAULT:
            seen.last_fault = now
    if flag:
        assert req is not None and inv is not None
        assert req.decoded.values["ComfortEnable"] == 1 and c.loc_valid
        assert now - seen.last_fault >= SAFETY.recovery_s - 1e-9
    if corr != 0.0:
        # from the solver, or forced by the bounds alone: a torque request beyond the motor
        # limits is brought back onto them (eq 38), even before the controller is asked
        assert req is not None
        total = req.decoded.values["TorqueRequest"] + corr
        assert SAFETY.torque_min_nm - 0.006 <= total <= SAFETY.torque_max_nm + 0.006
        on_limit = min(abs(total - SAFETY.torque_max_nm), abs(total - SAFETY.torque_min_nm))
        assert (called and c.solver_ok and not c.solver_raises) or on_limit <= 0.006, (
            corr, total, state, prev_state, c)


CLEAN = st.tuples(CYCLES, st.floats(1.0, 10.0)).map(lambda cs: replace(
    cs[0], fault="none", enable=True, inverter_state=2, solver=cs[1], solver_ok=True,
    solver_raises=False, loc_valid=True, speed_kmh=30.0, torque_request=0.0))


@fuzz(30)
@given(cycles=st.lists(CLEAN, min_size=20, max_size=40))
def test_gateway_acts_when_all_is_well(cycles: list[Cycle]) -> None:
    """The property above is not vacuous: with clean inputs the gateway becomes ACTIVE and
    passes the solver's corrections on (rate limited: the first cycles ramp up)."""
    core, ctrl, _ = _core(CFG)
    sender, seen, inverter = Sender(), Observer(), RxChecker(CODEC)
    states, corrections = [], []
    for k, c in enumerate(cycles, start=1):
        now = round(k * PERIOD, 9)
        for name in FAST + (GPS if k % 5 == 1 else ()):
            msg = sender.frame(name, c, now, "none")
            assert msg is not None
            seen.put(core.store, msg, now)
        ctrl.script, ctrl.now = c, now
        prev_state = core.safety.state
        frames = core.cycle(now)
        _check_cycle(core, ctrl, seen, inverter, frames, now, prev_state, c)
        states.append(core.safety.state)
        corrections.append(core.last.correction)
    assert states[1:] == [GwState.ACTIVE] * (len(cycles) - 1)
    assert len(ctrl.calls) == len(cycles) - 1  # from the second cycle on
    assert corrections[-1] == cycles[-1].solver
