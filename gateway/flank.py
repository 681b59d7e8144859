"""Flank hold: the correction keeps the drivetrain on one flank of its lash through an event.

At the coasting request the drivetrain rests on its overrun flank. A positive correction
takes the motor torque across zero, and the half-shafts through their backlash; when the
correction comes back across zero while an axle meets the road event, the flanks meet
again with a jolt that a rigid prediction model does not have (README: "Robust comfort
control"). After the commanded total torque (request + correction) has crossed zero, away
from the side of the driver's request, `FlankHold` keeps it at least `margin_nm` beyond
zero on that far side for `hold_m` of travel, so that the rear axle is past what the front
axle met before the drivetrain may cross back. It never asks for a larger correction than
the one that crossed: when the driver's request moves so that holding would need more
(a harder brake at the coasting request, say), or changes side, it lets go at once. Not in
the paper: a rule of this project (`controller.flank_hold`, on in the packaged configuration).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gateway.common.schema import rng

MIN_SPEED_M_S = 1.0  # the hold's length in time is hold_m / max(speed, this)


@dataclass(frozen=True)
class FlankHoldConfig:
    """`controller.flank_hold` in the configuration."""

    enabled: bool = False
    hold_m: float = field(default=3.0, metadata=rng(0.0, 100.0))
    margin_nm: float = field(default=0.3, metadata=rng(0.0, 10.0))


class FlankHold:
    """The hold's state between cycles: which flank it keeps, and for how many cycles."""

    def __init__(self, cfg: FlankHoldConfig, dt: float) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.cfg, self.dt = cfg, dt
        self._left = 0  # cycles still held
        self._sign = 0.0  # the held side of zero total torque: +1 or -1
        self._limit = 0.0  # the crossing correction's magnitude: never held beyond it
        self.holds = 0  # holds started (for tests and logs)

    @property
    def holding(self) -> bool:
        """Whether the next call may hold."""
        return self._left > 0

    def apply(self, correction: float, torque_request: float, speed: float) -> float:
        """This cycle's correction, held on the far flank while a hold lasts."""
        side = -1.0 if torque_request < 0.0 else 1.0
        margin = self.cfg.margin_nm
        if self._left > 0 and self._sign == -side:
            held = self._sign * margin - torque_request  # the total torque at the margin
            if abs(held) <= self._limit:
                self._left -= 1
                return max(correction, held) if self._sign > 0 else min(correction, held)
        self._left = 0
        total = torque_request + correction
        if total * side < 0.0 and abs(total) > margin:
            self._sign, self._limit = -side, abs(correction)
            self._left = max(1, round(self.cfg.hold_m / max(speed, MIN_SPEED_M_S) / self.dt))
            self.holds += 1
        return correction

    def reset(self) -> None:
        """No hold (the comfort function was off, or the controller failed)."""
        self._left = 0
