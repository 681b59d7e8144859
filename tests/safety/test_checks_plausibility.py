"""Plausibility of the unprotected sensor frames: each check at its threshold, the
reference handling, and the receive path's `implausible` class."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st
from safety_support import CODEC, frame, midrange

from gateway.common.codec import BadFrame, Decoded, FrameError, RxChecker
from gateway.config import GatewayConfig, PlausibilityConfig, load_config
from gateway.plausibility import (
    KNOT_M_S,
    MINUTE_M,
    TRAVELS,
    UNCONFIRMED,
    WHEELS,
    Geometry,
    Plausibility,
    from_config,
    rx_checker,
)
from gateway.store import LatestValueStore

CFG = PlausibilityConfig()
GEO = Geometry(radius_front=0.27, radius_rear=0.28, gear_ratio=9.23)
TABLE = CODEC.table
PERIOD = TABLE.by_name["WheelSpeeds"].period_s
TIMEOUT = TABLE.by_name["WheelSpeeds"].timeout_s
GPS_PERIOD = TABLE.by_name["VBOX_RTK_LAT"].period_s
GPS_TIMEOUT = TABLE.by_name["VBOX_RTK_LAT"].timeout_s
IN = 1 - 1e-6  # a hair inside a threshold
OUT = 1 + 1e-3  # a little outside

omega = st.floats(-100.0, 100.0, allow_nan=False)
unit = st.floats(0.0, IN)
over = st.floats(OUT, 50.0)


def _p(cfg: PlausibilityConfig = CFG, confirm: bool = False) -> Plausibility:
    """The checks; without `confirm` a first frame is accepted at once (the thresholds'
    tests), with it a first frame is held until a second agrees."""
    return Plausibility(cfg, GEO, TABLE, confirm=confirm)


def _wheels(w: float | tuple[float, float, float, float], t: float) -> Decoded:
    ws = (w,) * 4 if isinstance(w, float) else w
    ground = [GEO.radius_front, GEO.radius_front, GEO.radius_rear, GEO.radius_rear]
    # the same ground speed on every wheel for a scalar `w` (front wheels' omega)
    if isinstance(w, float):
        ws = tuple(w * GEO.radius_front / r for r in ground)  # type: ignore[assignment]
    return Decoded("WheelSpeeds", dict(zip(WHEELS, ws, strict=True)), t)


def _inv(motor: float, t: float) -> Decoded:
    return Decoded("INV_Feedback", {**midrange("INV_Feedback"), "MotorSpeed": motor}, t)


def _rear_omega(w_front: float) -> float:
    return w_front * GEO.radius_front / GEO.radius_rear


# ---- wheel speeds -------------------------------------------------------------------------

@given(omega, unit, st.sampled_from(WHEELS), st.booleans())
def test_wheel_change_inside_the_acceleration_bound_passes(w: float, frac: float,
                                                           wheel: str, up: bool) -> None:
    p = _p(replace(CFG, wheel_spread_m_s=100.0))
    assert p(_wheels(w, 0.0)) is None
    ref = _wheels(w, 0.0).values
    step = (1 if up else -1) * frac * CFG.wheel_accel_max_rad_s2 * PERIOD
    values = {**ref, wheel: ref[wheel] + step}
    assert p(Decoded("WheelSpeeds", values, PERIOD)) is None
    assert p.peak.get("wheel_accel", 0.0) <= 1.0


@given(omega, over, st.sampled_from(WHEELS), st.booleans())
def test_wheel_change_beyond_the_acceleration_bound_is_implausible(w: float, frac: float,
                                                                   wheel: str, up: bool) -> None:
    p = _p(replace(CFG, wheel_spread_m_s=100.0))
    p(_wheels(w, 0.0))
    ref = _wheels(w, 0.0).values
    step = (1 if up else -1) * frac * CFG.wheel_accel_max_rad_s2 * PERIOD
    detail = p(Decoded("WheelSpeeds", {**ref, wheel: ref[wheel] + step}, PERIOD))
    assert detail is not None and detail.startswith(f"wheel_accel: {wheel} ")
    assert p.peak["wheel_accel"] > 1.0


def test_wheel_interval_is_at_least_the_period_and_grows_with_the_gap() -> None:
    limit = CFG.wheel_accel_max_rad_s2
    p = _p()
    p(_wheels(30.0, 0.0))
    # a frame 1 ms after the last (a backlog) is held to one period, not to 1 ms
    assert p(_wheels(30.0 + IN * limit * PERIOD, 0.001)) is None
    # two periods later (one frame lost): twice the change is plausible, more is not
    base = 30.0 + IN * limit * PERIOD
    assert p(_wheels(base + IN * limit * 2 * PERIOD, 0.001 + 2 * PERIOD)) is None
    p2 = _p()
    p2(_wheels(30.0, 0.0))
    assert p2(_wheels(30.0 + OUT * limit * 2 * PERIOD, 2 * PERIOD)) is not None


def test_a_rejected_frame_is_not_the_reference_and_a_stale_one_is_dropped() -> None:
    p = _p()
    assert p(_wheels(30.0, 0.0)) is None
    assert p(_wheels(90.0, PERIOD)) is not None  # a jump: rejected
    assert p(_wheels(30.0, 2 * PERIOD)) is None  # measured against the last accepted
    # a stream of jumps: rejected while the reference is fresh ...
    t = 2 * PERIOD
    while t + PERIOD - 2 * PERIOD <= TIMEOUT - 1e-9:
        t += PERIOD
        assert p(_wheels(90.0, t)) is not None
    # ... then the reference is older than the timeout: the next frame is a first one
    assert p(_wheels(90.0, 2 * PERIOD + TIMEOUT + 1e-6)) is None


@given(st.floats(-40.0, 40.0), unit, st.sampled_from(WHEELS), st.booleans())
def test_wheel_spread_at_its_threshold(v: float, frac: float, wheel: str, up: bool) -> None:
    """Three wheels at ground speed v, the fourth off by `frac` of the allowed spread
    (the median is then v): inside passes, outside is implausible."""
    allowed = CFG.wheel_spread_m_s + CFG.wheel_spread_rel * abs(v)
    radius = GEO.radius_front if wheel.endswith(("FL", "FR")) else GEO.radius_rear
    sign = 1 if up else -1
    for f, ok in ((frac, True), (OUT + frac, False)):
        values = dict(_wheels(v / GEO.radius_front, 0.0).values)
        values[wheel] += sign * f * allowed / radius
        detail = _p()(Decoded("WheelSpeeds", values, 0.0))
        assert (detail is None) is ok, (f, detail)
        if not ok:
            assert detail is not None and detail.startswith(f"wheel_spread: {wheel} ")


@given(st.floats(-150.0, 150.0), unit, st.booleans())
def test_rear_wheels_against_the_motor_speed(w: float, frac: float, up: bool) -> None:
    """The rear wheels' mean against MotorSpeed / gear ratio, at the threshold."""
    cfg = replace(CFG, wheel_spread_m_s=100.0)
    expected = _rear_omega(w)
    allowed = cfg.motor_speed_tol_rad_s + cfg.motor_speed_tol_rel * abs(expected)
    sign = 1 if up else -1
    for f, ok in ((frac, True), (OUT + frac, False)):
        p = _p(cfg)
        assert p(_inv(expected * GEO.gear_ratio, 0.0)) is None  # not a checked message
        fl, fr, rl, rr = _wheels(w, 0.0).values.values()
        off = sign * f * allowed
        detail = p(_wheels((fl, fr, rl + 2 * off, rr), 0.005))
        assert (detail is None) is ok, (f, detail)
        if not ok:
            assert detail is not None and detail.startswith("motor_speed: rear mean ")


def test_motor_check_skipped_without_a_fresh_inverter_frame() -> None:
    p = _p()
    assert p(_wheels(30.0, 0.0)) is None  # no INV_Feedback yet
    p(_inv(0.0, 0.0))
    assert p(_wheels(30.0, 0.005)) is not None  # 30 rad/s against a motor at rest
    inv_timeout = TABLE.by_name["INV_Feedback"].timeout_s
    assert p(_wheels(30.0, inv_timeout + 1e-6)) is None  # the inverter frame is stale


# ---- suspension, IMU ----------------------------------------------------------------------

@given(st.floats(-150.0, 150.0), unit, st.sampled_from(TRAVELS), st.booleans())
def test_travel_rate_at_its_threshold(s: float, frac: float, corner: str, up: bool) -> None:
    allowed = CFG.travel_rate_max_mm_s * PERIOD
    sign = 1 if up else -1
    for f, ok in ((frac, True), (OUT + frac, False)):
        p = _p()
        ref = dict.fromkeys(TRAVELS, s)
        assert p(Decoded("SuspensionTravel", ref, 0.0)) is None
        detail = p(Decoded("SuspensionTravel", {**ref, corner: s + sign * f * allowed}, PERIOD))
        assert (detail is None) is ok, (f, detail)
        if not ok:
            assert detail is not None and detail.startswith(f"travel_rate: {corner} ")


AXES = (("AccelLongitudinal", "imu_longitudinal_max_m_s2", 0.0),
        ("AccelLateral", "imu_lateral_max_m_s2", 0.0),
        ("AccelVertical", "imu_vertical_max_m_s2", 9.81))


@given(st.sampled_from(AXES), unit, st.booleans())
def test_imu_axes_at_their_bounds(axis: tuple[str, str, float], frac: float, up: bool) -> None:
    signal, key, centre = axis
    bound = getattr(CFG, key)
    sign = 1 if up else -1
    rest = {"AccelLongitudinal": 0.0, "AccelLateral": 0.0, "AccelVertical": 9.81}
    for f, ok in ((frac, True), (OUT + frac * 0.1, False)):
        value = centre + sign * f * bound
        detail = _p()(Decoded("IMU_Accel", {**rest, signal: value}, 0.0))
        assert (detail is None) is ok, (f, detail)
        if not ok:
            assert detail is not None and f": {signal} " in detail


# ---- GPS ----------------------------------------------------------------------------------

def _vbox2(speed_m_s: float, lon: float, t: float) -> Decoded:
    return Decoded("VBOX_2", {"Longitude": lon, "Speed": speed_m_s / KNOT_M_S,
                              "Heading": 0.0}, t)


@given(st.floats(0.0, 40.0), unit, st.booleans())
def test_gps_speed_against_the_wheel_odometry(v: float, frac: float, up: bool) -> None:
    sign = 1 if up else -1
    for f, ok in ((frac, True), (OUT + frac, False)):
        p = _p()
        assert p(_vbox2(0.5 * v, 600.0, 0.0)) is None  # no odometry yet: bounded only
        p(_wheels(v / GEO.radius_front, 0.0))
        gps = max(v + sign * f * CFG.gps_speed_tol_m_s, 0.0)
        detail = p(_vbox2(gps, 600.0, 0.001))
        clipped = gps == 0.0 and v <= CFG.gps_speed_tol_m_s  # no speed below zero: |0 - v|
        assert (detail is None) is (ok or clipped), detail


def _lat(name: str, lat_min: float, t: float) -> Decoded:
    signal = "LatitudeRTK" if name == "VBOX_RTK_LAT" else "Latitude"
    extra = ({"PositionQuality": 0.0, "SolutionType": 4.0} if name == "VBOX_RTK_LAT"
             else {"Satellites": 12.0, "TimeSinceMidnight": 100.0 + t})
    return Decoded(name, {signal: lat_min, **extra}, t)


@given(st.sampled_from(("VBOX_RTK_LAT", "VBOX_1")), st.floats(0.0, 30.0), unit,
       st.booleans())
def test_latitude_moves_at_most_the_odometry_distance(name: str, v: float, frac: float,
                                                      up: bool) -> None:
    allowed_m = v * GPS_PERIOD + CFG.gps_position_tol_m
    sign = 1 if up else -1
    for f, ok in ((frac, True), (OUT + frac, False)):
        p = _p()
        lat0 = 48.0 * 60
        assert p(_lat(name, lat0, 0.0)) is None
        # no odometry: the move is bounded by the fastest the car goes
        fastest = CFG.speed_max_m_s * GPS_PERIOD + CFG.gps_position_tol_m
        moved = _lat(name, lat0 + sign * IN * fastest / MINUTE_M, GPS_PERIOD)
        assert p(moved) is None
        assert p(_lat(name, lat0 + sign * 1.0, 2 * GPS_PERIOD)) is not None  # 1.85 km
        base = lat0 + sign * IN * fastest / MINUTE_M
        p(_wheels(v / GEO.radius_front, 2 * GPS_PERIOD))
        nxt = _lat(name, base + sign * f * allowed_m / MINUTE_M, 2 * GPS_PERIOD)
        detail = p(nxt)
        assert (detail is None) is ok, (f, detail)
        if not ok:
            assert detail is not None and detail.startswith("gps_position: ")


@given(st.sampled_from(("VBOX_RTK_LON", "VBOX_2")), st.sampled_from(("VBOX_RTK_LAT", "VBOX_1")),
       st.floats(0.0, 30.0), unit)
def test_longitude_moves_at_most_the_odometry_distance(name: str, lat_name: str, v: float,
                                                       frac: float) -> None:
    lat_deg = 48.0
    scale = MINUTE_M * math.cos(math.radians(lat_deg))
    allowed_m = v * GPS_PERIOD + CFG.gps_position_tol_m
    signal = "LongitudeRTK" if name == "VBOX_RTK_LON" else "Longitude"

    def lon(x: float, t: float) -> Decoded:
        if name == "VBOX_2":
            return _vbox2(v, x, t)
        return Decoded(name, {signal: x, "PositionQuality": 0.0, "SolutionType": 4.0}, t)

    for f, ok in ((frac, True), (OUT + frac, False)):
        p = _p()
        p(_wheels(v / GEO.radius_front, 0.0))
        assert p(lon(100.0, 0.0)) is None
        assert p(lon(150.0, 0.005)) is None  # no latitude yet: the east scale is unknown
        p(_lat(lat_name, lat_deg * 60, 0.005))
        p(_wheels(v / GEO.radius_front, 0.005))
        p(_wheels(v / GEO.radius_front, 0.005 + GPS_PERIOD))
        detail = p(lon(150.0 + f * allowed_m / scale, 0.005 + GPS_PERIOD))
        assert (detail is None) is ok, (f, detail)


@given(st.sampled_from((("VBOX_1", "TimeSinceMidnight", 86400.0),
                        ("VBOX_TIME", "TimeOfWeek", 604800.0))), unit, st.booleans())
def test_logger_clock_advances_with_the_receive_time(clock: tuple[str, str, float],
                                                     frac: float, late: bool) -> None:
    name, signal, modulo = clock
    tol = CFG.gps_time_tol_s
    sign = 1 if late else -1

    def tick(x: float, t: float) -> Decoded:
        base = ({"Satellites": 12.0, "Latitude": 2880.0} if name == "VBOX_1"
                else {"GpsWeek": 2300.0})
        return Decoded(name, {**base, signal: x % modulo}, t)

    for f, ok in ((frac, True), (OUT + frac, False)):
        p = _p()
        assert p(tick(modulo - 0.02, 0.0)) is None
        # across midnight / the week's end: the clock wraps, the check does not trip
        detail = p(tick(modulo - 0.02 + GPS_PERIOD + sign * f * tol, GPS_PERIOD))
        assert (detail is None) is ok, (f, detail)
        if not ok:
            assert detail is not None and detail.startswith(f"gps_time: {signal} ")


@given(st.floats(0.0, 60.0), st.booleans())
def test_without_fresh_odometry_the_fastest_speed_bounds_the_gps(gps: float, rtk: bool) -> None:
    """Wheel speeds stale (lost under a flood): the GPS speed and a coordinate's move are
    held to `speed_max_m_s` instead of the odometry."""
    p = _p()
    detail = p(_vbox2(gps, 600.0, 0.0))
    assert (detail is None) is (gps <= CFG.speed_max_m_s), detail
    name = "VBOX_RTK_LAT" if rtk else "VBOX_1"
    q = _p()
    q(_wheels(10.0, 0.0))  # odometry, then stale by the fixes' time
    t0 = TIMEOUT + 1.0
    assert q(_lat(name, 2880.0, t0)) is None
    fastest = CFG.speed_max_m_s * GPS_PERIOD + CFG.gps_position_tol_m
    far = q(_lat(name, 2880.0 + OUT * fastest / MINUTE_M, t0 + GPS_PERIOD))
    assert far is not None and far.startswith("gps_position: ")
    assert q(_lat(name, 2880.0 + IN * fastest / MINUTE_M, t0 + 2 * GPS_PERIOD)) is None


# ---- switches, peaks, the receive path ------------------------------------------------------

def test_disabled_checks_accept_everything_and_unchecked_messages_pass() -> None:
    p = _p(replace(CFG, enabled=False))
    assert p(_wheels(30.0, 0.0)) is None and p(_wheels(150.0, PERIOD)) is None
    assert p.peak == {}
    q = _p()
    assert q(Decoded("VCU_TorqueRequest", midrange("VCU_TorqueRequest"), 0.0)) is None
    assert q.peak == {}


def test_peak_keeps_the_largest_usage_per_check() -> None:
    p = _p()
    p(Decoded("IMU_Accel", {"AccelLongitudinal": 7.5, "AccelLateral": 0.0,
                            "AccelVertical": 9.81}, 0.0))
    p(Decoded("IMU_Accel", {"AccelLongitudinal": 1.5, "AccelLateral": 0.0,
                            "AccelVertical": 9.81}, 0.01))
    assert p.peak["imu_longitudinal"] == pytest.approx(0.5)
    assert p.peak.get("imu_lateral", 0.0) == 0.0


def test_from_config_takes_the_model_geometry() -> None:
    cfg = load_config()
    p = from_config(cfg, TABLE)
    m = cfg.controller.model
    assert p.geo == Geometry(m.radius_front, m.radius_rear, m.gear_ratio)
    assert p.cfg is cfg.plausibility
    rx = rx_checker(cfg, CODEC)
    assert isinstance(rx.plausible, Plausibility) and rx.codec is CODEC


def _imu_frame(ax: float) -> dict[str, float]:
    return {"AccelLongitudinal": ax, "AccelLateral": 0.0, "AccelVertical": 9.81}


def test_an_implausible_frame_is_a_counted_bad_frame_and_is_not_stored() -> None:
    cfg: GatewayConfig = load_config()
    store = LatestValueStore(rx_checker(cfg, CODEC))
    good = store.put(frame("IMU_Accel", _imu_frame(1.0)), 0.0)
    assert isinstance(good, Decoded)
    bad = store.put(frame("IMU_Accel", _imu_frame(25.0)), 0.01)
    assert isinstance(bad, BadFrame) and bad.kind is FrameError.IMPLAUSIBLE
    assert bad.frame_id == TABLE.by_name["IMU_Accel"].frame_id and bad.name == "IMU_Accel"
    assert bad.detail.startswith("imu_longitudinal: AccelLongitudinal 25 > 15")
    assert store.get("IMU_Accel").decoded is good  # type: ignore[union-attr]
    assert store.take_bad() == {"IMU_Accel": FrameError.IMPLAUSIBLE}
    stats = store.checker.stats
    assert stats.bad[FrameError.IMPLAUSIBLE] == 1 and stats.good == 1 and stats.bad_total == 1


def test_a_stream_of_implausible_frames_leaves_the_input_stale() -> None:
    """Wheel speeds at 30 rad/s, then a stream jumping to 100 every period: the stored
    value ages past its timeout (the loop sees the input missing); after the timeout the
    first frame is held and the second, agreeing with it, is accepted."""
    store = LatestValueStore(rx_checker(load_config(), CODEC))
    jump = dict.fromkeys(WHEELS, 100.0)
    steady = frame("WheelSpeeds", dict.fromkeys(WHEELS, 30.0))
    assert store.put(steady, -PERIOD).kind is FrameError.UNCONFIRMED  # type: ignore[union-attr]
    assert isinstance(store.put(steady, 0.0), Decoded)
    k = 1
    while k * PERIOD <= TIMEOUT + 1e-9:
        res = store.put(frame("WheelSpeeds", jump), k * PERIOD)
        assert isinstance(res, BadFrame) and res.kind is FrameError.IMPLAUSIBLE
        k += 1
    assert k - 1 == round(TIMEOUT / PERIOD)
    assert not store.fresh("WheelSpeeds", (k - 1) * PERIOD + 1e-6)  # stale: zero correction
    assert store.get("WheelSpeeds").decoded.values["WheelSpeedFL"] == 30.0  # type: ignore[union-attr]
    held = store.put(frame("WheelSpeeds", jump), k * PERIOD)
    assert isinstance(held, BadFrame) and held.kind is FrameError.UNCONFIRMED
    assert not store.fresh("WheelSpeeds", k * PERIOD)
    res = store.put(frame("WheelSpeeds", jump), (k + 1) * PERIOD)
    assert isinstance(res, Decoded) and store.fresh("WheelSpeeds", (k + 1) * PERIOD)


# ---- a first frame is held until a second agrees ----------------------------------------

def test_a_first_frame_is_held_not_bad_and_the_next_agreeing_one_is_accepted() -> None:
    cfg = load_config()
    store = LatestValueStore(rx_checker(cfg, CODEC))
    for name in ("WheelSpeeds", "SuspensionTravel"):
        held = store.put(frame(name), 0.0)
        assert isinstance(held, BadFrame) and held.kind is FrameError.UNCONFIRMED
        assert held.detail == UNCONFIRMED and store.get(name) is None
    assert store.take_bad() == {}  # not a bad frame: no fault bit
    stats = store.checker.stats
    assert stats.unconfirmed == 2 and stats.bad_total == 0 and stats.good == 0
    for name in ("WheelSpeeds", "SuspensionTravel"):
        assert isinstance(store.put(frame(name), PERIOD), Decoded)
    # IMU_Accel has no history check: accepted at once
    assert isinstance(store.put(frame("IMU_Accel", _imu_frame(1.0)), 0.0), Decoded)
    assert stats.unconfirmed == 2 and stats.good == 3


@given(st.lists(st.floats(-150.0, 150.0), min_size=4, max_size=4), st.floats(-50.0, 50.0))
def test_a_random_frame_after_an_outage_never_reaches_the_store(noise: list[float],
                                                                 w: float) -> None:
    """The input went stale (frames lost); a random wheel-speed frame arrives, then the
    genuine stream resumes: the random frame is never stored, the genuine one is from its
    second frame on (the random candidate disagrees with it unless it is itself
    consistent with the stream)."""
    p = _p(replace(CFG, wheel_spread_m_s=400.0), confirm=True)
    t0 = 1.0
    random = Decoded("WheelSpeeds", dict(zip(WHEELS, noise, strict=True)), t0)
    genuine = [_wheels(w, t0 + k * PERIOD) for k in (1, 2, 3)]
    outcomes = [p(d) for d in (random, *genuine)]
    assert outcomes[0] == UNCONFIRMED
    agrees = all(abs(a - b) <= CFG.wheel_accel_max_rad_s2 * PERIOD
                 for a, b in zip(noise, genuine[0].values.values(), strict=True))
    assert outcomes[1] == (None if agrees else UNCONFIRMED)
    assert outcomes[2] is None and outcomes[3] is None


def test_a_candidate_is_dropped_after_its_timeout_and_absolute_checks_still_apply() -> None:
    p = _p(confirm=True)
    assert p(_wheels(30.0, 0.0)) == UNCONFIRMED
    # the candidate is older than the timeout: the next frame is a new candidate
    assert p(_wheels(30.0, TIMEOUT + 1e-6)) == UNCONFIRMED
    assert p(_wheels(30.0, TIMEOUT + PERIOD)) is None
    # with no fresh reference, a frame that fails a check needing no history is implausible
    q = _p(confirm=True)
    spread = dict(_wheels(30.0, 0.0).values)
    spread["WheelSpeedFL"] += 30.0
    detail = q(Decoded("WheelSpeeds", spread, 0.0))
    assert detail is not None and detail.startswith("wheel_spread: WheelSpeedFL")
    assert q(_wheels(30.0, PERIOD)) == UNCONFIRMED  # the rejected one was no candidate


def test_a_rejected_frame_drops_the_candidate() -> None:
    """During an outage (no fresh reference) in a flood of random frames: a random frame
    that passes the spread check is held; the random ones after it fail that check; a
    second random frame then agrees with the first within the wider bound of their longer
    interval. It is not accepted: only the frame right after a candidate confirms it."""
    p = _p(confirm=True)
    first = _wheels(90.0, 1.0)
    assert p(first) == UNCONFIRMED
    spread = dict(_wheels(90.0, 1.0 + PERIOD).values)
    spread["WheelSpeedFL"] = -90.0
    for k in (1, 2):  # rejected frames between the two
        detail = p(Decoded("WheelSpeeds", spread, 1.0 + k * PERIOD))
        assert detail is not None and detail.startswith("wheel_spread")
    # 15 rad/s apart over 2.5 periods: inside wheel_accel_max * dt, outside one period's
    later = _wheels(105.0, 1.0 + 2.5 * PERIOD)
    assert abs(105.0 - 90.0) <= CFG.wheel_accel_max_rad_s2 * 2.5 * PERIOD
    assert p(later) == UNCONFIRMED  # a new candidate, not accepted
    assert p(_wheels(105.0, 1.0 + 3.5 * PERIOD)) is None  # the next agreeing one is


def test_a_failing_check_is_implausible_not_an_exception() -> None:
    def broken(dec: Decoded) -> str | None:
        raise ZeroDivisionError("boom")

    rx = RxChecker(CODEC, plausible=broken)
    res = rx.check(frame("IMU_Accel", _imu_frame(0.0)), 0.0)
    assert isinstance(res, BadFrame) and res.kind is FrameError.IMPLAUSIBLE
    assert res.detail == "check error: boom"
