"""Online powertrain identification in the daemon: the estimate, its gate, the state file.

`PowertrainTracker.observe` takes each cycle's total torque command and measured torque,
runs the identifier of `gateway.ident` on them and decides what the NMPC compensates:
the delay target is the identified pure delay plus the loop latency (`latency_s`), the
lag target the identified lag, both clipped to their configured bounds; they are
followed only while the estimate passes the confidence gate, and never faster than the
configured rates. Without a usable estimate the configured (or restored) figures stay.
Each fitted event is logged; the estimate is written to the state file (JSON, replaced
atomically) and read back at start-up, so a car starts from what it learned last time.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

from gateway.common import log as glog
from gateway.ident import Estimate, IdentSettings, OnlineIdentifier

_LOG = logging.getLogger("quadgw.ident")
STATE_VERSION = 1
HISTORY = 1000  # estimates kept in memory (`history`), the newest
IDENT_NONE, IDENT_LOW, IDENT_CONFIDENT = 0, 1, 2  # DBC GW_Ident.IdentState


@dataclass(frozen=True)
class Learned:
    """What the state file keeps: the last estimate and the figures compensated."""

    delay_s: float
    lag_s: float
    delay_ci_half_s: float
    lag_ci_half_s: float
    events: int
    compensated_delay_s: float
    compensated_lag_s: float


def passes_gate(est: Estimate | None, s: IdentSettings) -> bool:
    """Whether an estimate is confident enough to be followed."""
    return (est is not None and est.events >= s.min_events
            and est.delay_ci_half <= s.gate_delay_ci_s
            and est.lag_ci_half <= s.gate_lag_ci_pct / 100.0 * est.lag_s)


def step_toward(current: float, target: float, max_step: float) -> float:
    """`current` moved towards `target` by at most `max_step`."""
    return current + min(max(target - current, -max_step), max_step)


def targets(est: Estimate, s: IdentSettings) -> tuple[float, float]:
    """Compensated delay (pure delay + latency) and lag, within their bounds."""
    delay = min(max(est.delay_s + s.latency_s, s.delay_min_s), s.delay_max_s)
    lag = min(max(est.lag_s, s.lag_min_s), s.lag_max_s)
    return delay, lag


def load_state(path: str | Path) -> Learned | None:
    """The learned figures of a state file; None (and one log line) if absent or bad."""
    p = Path(path)
    if not p.exists():
        return None
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        if data.get("version") != STATE_VERSION:
            raise ValueError(f"version {data.get('version')!r}")
        learned = Learned(float(data["delay_s"]), float(data["lag_s"]),
                          float(data["delay_ci_half_s"]), float(data["lag_ci_half_s"]),
                          int(data["events"]), float(data["compensated_delay_s"]),
                          float(data["compensated_lag_s"]))
        if not all(math.isfinite(float(v)) for v in asdict(learned).values()):
            raise ValueError("non-finite value")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        _LOG.warning(glog.kv("identification state file ignored", path=str(p), error=str(exc)))
        return None
    return learned


def save_state(path: str | Path, learned: Learned) -> None:
    """Write the state file atomically (a temporary file renamed over it)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps({"version": STATE_VERSION, **asdict(learned)}, indent=1) + "\n",
                   encoding="utf-8")
    os.replace(tmp, p)


class PowertrainTracker:
    """The identifier, its gate and rate limit, and the state file (module docstring)."""

    def __init__(self, settings: IdentSettings, dt: float, delay_s: float, lag_s: float,
                 torque_limits: tuple[float, float] = (-math.inf, math.inf)) -> None:
        self.s, self.dt = settings, dt
        self.ident = OnlineIdentifier(settings, dt)
        self.limits = torque_limits
        self.delay_s = min(max(delay_s, settings.delay_min_s), settings.delay_max_s)
        self.lag_s = min(max(lag_s, settings.lag_min_s), settings.lag_max_s)
        self.restored: Learned | None = None
        self.history: deque[dict[str, float]] = deque(maxlen=HISTORY)
        if settings.state_file:
            self.restored = load_state(settings.state_file)
            if self.restored is not None:
                self.delay_s = min(max(self.restored.compensated_delay_s, settings.delay_min_s),
                                   settings.delay_max_s)
                self.lag_s = min(max(self.restored.compensated_lag_s, settings.lag_min_s),
                                 settings.lag_max_s)
                _LOG.info(glog.kv("identification restored", path=settings.state_file,
                                  delay_s=self.delay_s, lag_s=self.lag_s))

    @property
    def estimate(self) -> Estimate | None:
        return self.ident.estimate

    @property
    def state(self) -> int:
        """DBC IdentState: none, below the gate, confident."""
        est = self.ident.estimate
        if est is None:
            return IDENT_NONE
        return IDENT_CONFIDENT if passes_gate(est, self.s) else IDENT_LOW

    def gap(self) -> None:
        """Inputs stale or missing this cycle."""
        self.ident.gap()

    def observe(self, now: float, command_nm: float, torque_nm: float,
                ) -> tuple[float, float] | None:
        """One cycle; the (delay, lag) to compensate when they changed, else None."""
        u = min(max(command_nm, self.limits[0]), self.limits[1])
        new = self.ident.add(now, u, torque_nm)
        if new is not None:
            self._on_estimate(now, new)
        est = self.ident.estimate
        if not (self.s.adapt and passes_gate(est, self.s)) or est is None:
            return None
        d_target, l_target = targets(est, self.s)
        delay = step_toward(self.delay_s, d_target, self.s.rate_s_per_s * self.dt)
        lag = step_toward(self.lag_s, l_target,
                          self.s.lag_rate_pct_per_s / 100.0 * self.lag_s * self.dt)
        if delay == self.delay_s and lag == self.lag_s:
            return None
        self.delay_s, self.lag_s = delay, lag
        return delay, lag

    def _on_estimate(self, now: float, est: Estimate) -> None:
        confident = passes_gate(est, self.s)
        self.history.append({"t": now, "delay_s": est.delay_s, "lag_s": est.lag_s,
                             "delay_ci_half_s": est.delay_ci_half,
                             "lag_ci_half_s": est.lag_ci_half, "events": est.events,
                             "confident": float(confident), "compensated_delay_s": self.delay_s})
        _LOG.info(glog.kv("powertrain estimate", delay_s=round(est.delay_s, 5),
                          delay_ci_s=round(est.delay_ci_half, 5), lag_s=round(est.lag_s, 5),
                          lag_ci_s=round(est.lag_ci_half, 5), events=est.events,
                          rmse_nm=round(est.fit_rmse_nm, 4), confident=confident,
                          compensated_delay_s=round(self.delay_s, 5)))
        if self.s.state_file and confident:
            d, g = targets(est, self.s)
            try:
                save_state(self.s.state_file, Learned(
                    est.delay_s, est.lag_s, est.delay_ci_half, est.lag_ci_half, est.events,
                    d if self.s.adapt else self.delay_s, g if self.s.adapt else self.lag_s))
            except OSError as exc:
                _LOG.warning(glog.kv("identification state file not written",
                                     path=self.s.state_file, error=str(exc)))

    def frame_values(self) -> dict[str, float]:
        """GW_Ident signal values (saturated to the DBC ranges)."""
        est = self.ident.estimate
        vals = {"DelayEstimate": 0.0, "LagEstimate": 0.0, "DelayCI": 0.0, "LagCI": 0.0,
                "CompensatedDelay": min(round(self.delay_s, 3), 0.255),
                "IdentEvents": 0.0, "IdentState": float(self.state)}
        if est is not None:
            vals.update(DelayEstimate=min(round(est.delay_s, 4), 6.5535),
                        LagEstimate=min(round(est.lag_s, 4), 6.5535),
                        DelayCI=min(round(est.delay_ci_half, 4), 0.1275),
                        LagCI=min(round(est.lag_ci_half, 3), 0.51),
                        IdentEvents=float(min(est.events, 15)))
        return vals
