"""The traction inverter as a CAN node: correction acceptance, pure delay, torque limits.

The inverter adds the gateway's GW_TorqueCorrection to the driver's request only while the
last correction frame passed every receive check (`RxChecker`: DLC, CRC, alive counter,
range), is fresh (received within the message table's timeout) and has
CorrectionActive = 1. A frame that fails a check drops the correction at once (the E2E
substitute value is zero) until the next good frame. The total is limited to the motor's
torque range and then delayed (the seed's Section 6.2: ~100 ms pure delay); the first-order
lag that follows is a state of the vehicle model (eq 27).
"""

from __future__ import annotations

import math
from collections import deque

import can
import numpy as np
from numpy.typing import NDArray

from gateway.common.codec import BadFrame, Codec, Decoded, RxChecker
from sim.params import PlantParams

CORRECTION_MSG = "GW_TorqueCorrection"
FEEDBACK_MSG = "INV_Feedback"
STATE_READY, STATE_RUNNING = 1, 2  # DBC InverterState values

FloatArray = NDArray[np.float64]


class Inverter:
    """Receive side of the correction, command delay line and the feedback values."""

    def __init__(self, params: PlantParams, codec: Codec, initial_command: float = 0.0):
        self.params = params
        self.rx = RxChecker(codec)
        spec = codec.table.by_name[CORRECTION_MSG]
        self.timeout_s = spec.timeout_s
        dt = params.drivetrain
        self.t_min, self.t_max = dt.torque_min_nm, dt.torque_max_nm
        self.delay_s = params.inverter.delay_s
        self._corr = 0.0
        self._corr_active = False
        self._corr_time = -math.inf
        self.applied = False
        self.command = self._limit(initial_command)
        self.rejected = 0
        # Command history, one value per step (the command changes at step boundaries).
        self.step_s = params.integration.step_s
        depth = math.ceil(self.delay_s / self.step_s) + 3
        self._hist: deque[float] = deque([self.command] * depth, maxlen=depth)
        self._offsets: dict[tuple[float, ...], list[int]] = {}

    def _limit(self, torque: float) -> float:
        return min(max(torque, self.t_min), self.t_max)

    def on_frame(self, msg: can.Message, now: float) -> None:
        """Handle a received frame (only the correction matters to the inverter)."""
        result = self.rx.check(msg, now)
        if isinstance(result, Decoded):
            if result.name == CORRECTION_MSG:
                self._corr = float(result.values["TorqueCorrection"])
                self._corr_active = result.values["CorrectionActive"] >= 0.5
                self._corr_time = now
        elif isinstance(result, BadFrame) and result.name == CORRECTION_MSG:
            self.rejected += 1
            self._corr_active = False
            self._corr_time = -math.inf

    def correction_valid(self, now: float) -> bool:
        """Whether a correction is applied at `now` (checked, fresh and active)."""
        return self._corr_active and now - self._corr_time <= self.timeout_s + 1e-9

    def update(self, request_nm: float, now: float) -> float:
        """New total command at the step starting at `now` (limited); returns it."""
        self.applied = self.correction_valid(now)
        total = request_nm + (self._corr if self.applied else 0.0)
        self.command = self._limit(total)
        self._hist.append(self.command)
        return self.command

    def delayed(self, offsets_s: tuple[float, ...]) -> FloatArray:
        """The command in force `delay_s` before each of `offsets_s` into the current step.

        Zero-order hold: the command of a step holds from its start to the next step's.
        """
        key = offsets_s
        back = self._offsets.get(key)
        if back is None:  # steps back into the history, for each offset
            back = [max(math.floor((o - self.delay_s) / self.step_s + 1e-9), 1 - len(self._hist))
                    for o in key]
            self._offsets[key] = back
        last = len(self._hist) - 1
        return np.array([self._hist[last + b] for b in back])

    def state(self, motor_speed: float) -> int:
        """InverterState: running while turning or commanded, else ready."""
        moving = abs(motor_speed) > self.params.inverter.ready_speed_rad_s
        return STATE_RUNNING if moving or self.command != 0.0 else STATE_READY
