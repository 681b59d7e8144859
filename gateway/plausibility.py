"""Plausibility of the sensor frames that carry no end-to-end protection.

WheelSpeeds, SuspensionTravel, IMU_Accel and the VBOX GPS frames have no CRC and no alive
counter: a corrupted or injected frame whose values lie inside the DBC ranges decodes as a
good one. Every such frame that passed the codec's checks is held here against physics
before it is stored (`RxChecker` calls a `Plausibility`; a frame that fails is a bad frame
of the class `implausible`, counted, logged rate limited, and not stored):

- WheelSpeeds: each wheel's speed changes since the last accepted frame by at most
  `wheel_accel_max_rad_s2 * dt`; each wheel's ground speed (omega times its rolling
  radius) lies within `wheel_spread_m_s + wheel_spread_rel * |v|` of the median of the
  four; and the mean of the rear wheels (the open differential's carrier) agrees with the
  inverter's motor speed over the gear ratio within `motor_speed_tol_rad_s +
  motor_speed_tol_rel * |omega|` (when a fresh INV_Feedback is there).
- SuspensionTravel: each corner's travel changes by at most `travel_rate_max_mm_s * dt`.
- IMU_Accel: each axis inside its bound; the vertical axis is the specific force, so its
  bound is on the deviation from one g.
- VBOX: the speed over ground agrees with the front (undriven) wheels' odometry within
  `gps_speed_tol_m_s`; each position coordinate (VBOX_1 / VBOX_2 and the RTK frames)
  moves between fixes by at most the odometry distance plus `gps_position_tol_m`; while
  the odometry is stale, `speed_max_m_s` stands for it (the GPS speed at most that, a
  coordinate's move at most that times the interval plus the tolerance); the
  logger's clocks (time since midnight, time of week) advance by the elapsed time within
  `gps_time_tol_s`. The fix against the route map and the dead-reckoned station is the
  localiser's job (`gateway.localisation`: lateral offset, innovation), not repeated here.

`dt` is the time since the last accepted frame of that message, at least its period (a
frame that waited behind a backlog is not held to a shorter interval). A reference older
than the message's timeout is dropped. A message checked against its own history
(`CONFIRMED`) then has nothing to hold its next frame against: that frame, if it passes
the checks that need no history, is held as a candidate (`UNCONFIRMED`: not stored, not a
bad frame) and accepted only when the next frame of that message agrees with it (the
history checks passed against the candidate); one that does not agree becomes the new
candidate, and one that fails a check drops it (so two random frames that happen to agree
across a run of rejected ones between them confirm nothing). So at
start-up and after an outage an input needs two consistent frames, and a single random
frame between lost ones never reaches the estimator. A stream of implausible frames
leaves the input stale (the control loop sees no fresh value: zero correction, fault bit)
for one timeout, after which two consistent frames bring it back. A check whose other
reference (the inverter's motor speed, a latitude) is missing or stale is skipped.

Each check's usage (observed over allowed; above 1 is implausible) is kept as a peak per
check, so the margin over a clean run can be read off (`peak`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from gateway.common.codec import UNCONFIRMED_DETAIL, Codec, Decoded, RxChecker
from gateway.common.messages import MessageTable
from gateway.config import GatewayConfig, PlausibilityConfig

KNOT_M_S = 1852.0 / 3600.0
MINUTE_M = 1852.0  # one minute of arc of latitude: a nautical mile
GRAVITY_M_S2 = 9.81
DAY_S = 86400.0
WEEK_S = 7 * DAY_S
WHEELS = ("WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR")
TRAVELS = ("SuspTravelFL", "SuspTravelFR", "SuspTravelRL", "SuspTravelRR")
LATITUDES = (("VBOX_RTK_LAT", "LatitudeRTK"), ("VBOX_1", "Latitude"))
CHECKED = ("WheelSpeeds", "SuspensionTravel", "IMU_Accel", "VBOX_1", "VBOX_2",
           "VBOX_RTK_LAT", "VBOX_RTK_LON", "VBOX_TIME")
# the messages checked against their own last accepted frame: a first one needs a second
CONFIRMED = frozenset(CHECKED) - {"IMU_Accel"}
UNCONFIRMED = UNCONFIRMED_DETAIL

# (check, signal, observed, allowed)
Test = tuple[str, str, float, float]


@dataclass(frozen=True)
class Geometry:
    """What the checks need of the vehicle: rolling radii and the gear ratio."""

    radius_front: float
    radius_rear: float
    gear_ratio: float


class Plausibility:
    """Physical plausibility of the unprotected sensor frames; call it with each good frame."""

    def __init__(self, cfg: PlausibilityConfig, geometry: Geometry, table: MessageTable,
                 confirm: bool = True) -> None:
        self.cfg, self.geo, self.confirm = cfg, geometry, confirm
        self._period = {s.name: s.period_s for s in table}
        self._timeout = {s.name: s.timeout_s for s in table}
        self._last: dict[str, Decoded] = {}
        self._candidate: dict[str, Decoded] = {}
        # what the history checks of the frame being judged compare it with
        self._against: Decoded | None = None
        self.peak: dict[str, float] = {}
        self._checks: dict[str, Callable[[Decoded], Iterable[Test]]] = {
            "WheelSpeeds": self._wheels, "SuspensionTravel": self._travel,
            "IMU_Accel": self._imu, "VBOX_1": self._vbox1, "VBOX_2": self._vbox2,
            "VBOX_RTK_LAT": self._rtk_lat, "VBOX_RTK_LON": self._rtk_lon,
            "VBOX_TIME": self._vbox_time}

    def __call__(self, dec: Decoded) -> str | None:
        """None when `dec` is plausible (it becomes the reference), `UNCONFIRMED` when it is
        held as a candidate, else why it is implausible."""
        check = self._checks.get(dec.name) if self.cfg.enabled else None
        if check is None:
            self._last[dec.name] = dec
            return None
        self._against = self._ref(dec.name, dec.timestamp)
        if self._against is not None or not self.confirm or dec.name not in CONFIRMED:
            detail = self._judge(check(dec))
            if detail is None:
                self._last[dec.name] = dec
            return detail
        return self._confirm(dec, check)

    def _confirm(self, dec: Decoded, check: Callable[[Decoded], Iterable[Test]]) -> str | None:
        """`dec` has no fresh reference: held, or accepted when it agrees with the candidate."""
        candidate = self._candidate.pop(dec.name, None)  # only the next frame confirms it
        detail = self._judge(check(dec))  # the checks that need no history
        if detail is not None:
            return detail
        if candidate is not None and dec.timestamp - candidate.timestamp <= self._timeout[dec.name]:
            self._against = candidate
            if self._judge(check(dec), record=False) is None:
                self._last[dec.name] = dec
                return None
        self._candidate[dec.name] = dec
        return UNCONFIRMED

    def _judge(self, tests: Iterable[Test], record: bool = True) -> str | None:
        worst: str | None = None
        for check, signal, observed, allowed in tests:
            usage = observed / allowed
            if record and usage > self.peak.get(check, 0.0):
                self.peak[check] = usage
            if usage > 1.0 and worst is None:
                worst = f"{check}: {signal} {observed:.4g} > {allowed:.4g}"
        return worst

    def _ref(self, name: str, now: float) -> Decoded | None:
        """The last accepted frame of `name`, if it is not older than its timeout."""
        ref = self._last.get(name)
        if ref is None or now - ref.timestamp > self._timeout[name]:
            return None
        return ref

    def _dt(self, name: str, ref: Decoded, now: float) -> float:
        return max(now - ref.timestamp, self._period[name])

    def _odometry(self, now: float) -> float | None:
        """Speed over ground from the front (undriven) wheels, m/s, if fresh."""
        ws = self._ref("WheelSpeeds", now)
        if ws is None:
            return None
        v = ws.values
        return abs(v["WheelSpeedFL"] + v["WheelSpeedFR"]) / 2 * self.geo.radius_front

    def _rates(self, check: str, dec: Decoded, signals: tuple[str, ...],
               rate: float) -> list[Test]:
        """Change of each signal since the reference, against `rate * dt`."""
        ref = self._against
        if ref is None:
            return []
        allowed = rate * self._dt(dec.name, ref, dec.timestamp)
        return [(check, s, abs(dec.values[s] - ref.values[s]), allowed) for s in signals]

    def _wheels(self, dec: Decoded) -> list[Test]:
        c, g, v = self.cfg, self.geo, dec.values
        tests = self._rates("wheel_accel", dec, WHEELS, c.wheel_accel_max_rad_s2)
        radii = (g.radius_front, g.radius_front, g.radius_rear, g.radius_rear)
        ground = [v[s] * r for s, r in zip(WHEELS, radii, strict=True)]
        mid = sorted(ground)
        median = (mid[1] + mid[2]) / 2
        spread = c.wheel_spread_m_s + c.wheel_spread_rel * abs(median)
        tests += [("wheel_spread", s, abs(u - median), spread)
                  for s, u in zip(WHEELS, ground, strict=True)]
        inv = self._ref("INV_Feedback", dec.timestamp)
        if inv is not None:
            expected = inv.values["MotorSpeed"] / g.gear_ratio
            carrier = (v["WheelSpeedRL"] + v["WheelSpeedRR"]) / 2
            tests.append(("motor_speed", "rear mean", abs(carrier - expected),
                          c.motor_speed_tol_rad_s + c.motor_speed_tol_rel * abs(expected)))
        return tests

    def _travel(self, dec: Decoded) -> list[Test]:
        return self._rates("travel_rate", dec, TRAVELS, self.cfg.travel_rate_max_mm_s)

    def _imu(self, dec: Decoded) -> list[Test]:
        c, v = self.cfg, dec.values
        return [("imu_longitudinal", "AccelLongitudinal", abs(v["AccelLongitudinal"]),
                 c.imu_longitudinal_max_m_s2),
                ("imu_lateral", "AccelLateral", abs(v["AccelLateral"]), c.imu_lateral_max_m_s2),
                ("imu_vertical", "AccelVertical", abs(v["AccelVertical"] - GRAVITY_M_S2),
                 c.imu_vertical_max_m_s2)]

    def _position(self, dec: Decoded, signal: str, metres_per_unit: float) -> list[Test]:
        """A coordinate's move since the last fix against the odometry distance."""
        now = dec.timestamp
        ref, speed = self._against, self._odometry(now)
        if ref is None:
            return []
        if speed is None:  # no fresh odometry: the fastest the car goes
            speed = self.cfg.speed_max_m_s
        moved = abs(dec.values[signal] - ref.values[signal]) * metres_per_unit
        allowed = speed * self._dt(dec.name, ref, now) + self.cfg.gps_position_tol_m
        return [("gps_position", signal, moved, allowed)]

    def _east_scale(self) -> float | None:
        """Metres per minute of longitude at the last accepted latitude."""
        for name, signal in LATITUDES:
            lat = self._last.get(name)
            if lat is not None:
                return MINUTE_M * math.cos(math.radians(lat.values[signal] / 60.0))
        return None

    def _clock(self, dec: Decoded, signal: str, modulo: float) -> list[Test]:
        """The logger's clock advances by the elapsed receive time."""
        ref = self._against
        if ref is None:
            return []
        ticked = (dec.values[signal] - ref.values[signal] + modulo / 2) % modulo - modulo / 2
        elapsed = dec.timestamp - ref.timestamp
        return [("gps_time", signal, abs(ticked - elapsed), self.cfg.gps_time_tol_s)]

    def _vbox1(self, dec: Decoded) -> list[Test]:
        return (self._clock(dec, "TimeSinceMidnight", DAY_S)
                + self._position(dec, "Latitude", MINUTE_M))

    def _vbox2(self, dec: Decoded) -> list[Test]:
        tests: list[Test] = []
        speed = self._odometry(dec.timestamp)
        gps = dec.values["Speed"] * KNOT_M_S
        if speed is not None:
            tests.append(("gps_speed", "Speed", abs(gps - speed), self.cfg.gps_speed_tol_m_s))
        else:
            tests.append(("gps_speed_max", "Speed", gps, self.cfg.speed_max_m_s))
        scale = self._east_scale()
        if scale is not None:
            tests += self._position(dec, "Longitude", scale)
        return tests

    def _rtk_lat(self, dec: Decoded) -> list[Test]:
        return self._position(dec, "LatitudeRTK", MINUTE_M)

    def _rtk_lon(self, dec: Decoded) -> list[Test]:
        scale = self._east_scale()
        return [] if scale is None else self._position(dec, "LongitudeRTK", scale)

    def _vbox_time(self, dec: Decoded) -> list[Test]:
        return self._clock(dec, "TimeOfWeek", WEEK_S)


def from_config(cfg: GatewayConfig, table: MessageTable) -> Plausibility:
    """The checks with the configured thresholds and the prediction model's geometry."""
    m = cfg.controller.model
    return Plausibility(cfg.plausibility, Geometry(m.radius_front, m.radius_rear, m.gear_ratio),
                        table)


def rx_checker(cfg: GatewayConfig, codec: Codec) -> RxChecker:
    """The gateway's receive checks: the codec's, the alive counters' and these."""
    return RxChecker(codec, cfg.logging.rate_limit_s, from_config(cfg, codec.table))
