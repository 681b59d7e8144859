"""Receive path under hypothesis: arbitrary frames through RxChecker and the store.

Frames are arbitrary (standard and extended ids, DLC 0-8 and beyond, any payload, error and
remote flags), or DBC frames with random payloads and a fixed-up CRC, or valid frames with
a chosen counter step, or valid frames with one bit flipped. An independent model built
from cantools and crccheck (not from the code under test) says what each frame must be.
Properties: `put` never raises; a frame is `Decoded` exactly when the model accepts it,
that is only if the id is a standard DBC id, the DLC and length match, and for protected
messages the CRC matches and the counter is the successor (or the first after a timeout)
with the wrong-counter score below its limit; decoded values are the DBC's and inside its
ranges; the store holds the last good value, flags the named bad frames and is fresh
exactly within the table timeout.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can
from hypothesis import given
from hypothesis import strategies as st
from safety_support import CODEC, DB, dbc_values, fuzz, raw_frame, resign

from gateway.common.codec import BadFrame, Decoded, FrameError, RxChecker
from gateway.common.e2e import crc8_reference
from gateway.store import LatestValueStore

# Specification values (openpilot's MAX_WRONG_COUNTERS and its clamp), not imported.
SCORE_LIMIT, SCORE_MAX, MODULO = 5, 10, 15
DBC_IDS = {m.frame_id: m for m in DB.messages}
NAMES = [m.name for m in DB.messages]
TOL = 1e-9


def _protected(frame_id: int) -> bool:
    names = {s.name for s in DB.get_message_by_frame_id(frame_id).signals}
    return {"CRC", "AliveCounter"} <= names


PROTECTED = {fid for fid in DBC_IDS if _protected(fid)}


@dataclass
class RxModel:
    """What the receive path must do, from the DBC and the specification alone."""

    last: dict[str, int | None] = field(default_factory=dict)
    score: dict[str, int] = field(default_factory=dict)
    last_rx: dict[str, float] = field(default_factory=dict)
    good_at: dict[str, float] = field(default_factory=dict)
    pending: dict[str, FrameError] = field(default_factory=dict)

    def classify(self, msg: can.Message, now: float) -> tuple[FrameError | None, str | None]:
        """The expected class of `msg` (None: accepted) and the message it names."""
        fid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame:
            return FrameError.NOT_DATA, None
        if msg.is_extended_id or fid not in DBC_IDS:
            return FrameError.UNKNOWN_ID, None
        m = DBC_IDS[fid]
        data = bytes(msg.data)
        if msg.dlc != m.length or len(data) != m.length:
            return FrameError.WRONG_DLC, m.name
        if fid in PROTECTED and data[0] != crc8_reference(fid, data):
            return FrameError.BAD_CRC, m.name
        values = dbc_values(fid, data)
        for s in m.signals:
            v = values[s.name]
            if ((s.minimum is not None and v < s.minimum - TOL)
                    or (s.maximum is not None and v > s.maximum + TOL)):
                return FrameError.OUT_OF_RANGE, m.name
        if fid not in PROTECTED:
            return None, m.name
        return self._counter(m.name, int(values["AliveCounter"]), now,
                             3 * (m.cycle_time or 0) / 1000), m.name

    def _counter(self, name: str, counter: int, now: float, timeout: float
                 ) -> FrameError | None:
        if name in self.last_rx and now - self.last_rx[name] > timeout:
            self.last[name] = None
        self.last_rx[name] = now
        last, score = self.last.get(name), self.score.get(name, 0)
        good = last is None or counter == (last + 1) % MODULO
        self.score[name] = max(score - 1, 0) if good else min(score + 1, SCORE_MAX)
        self.last[name] = counter
        if not good:
            return FrameError.COUNTER_REPEATED if counter == last else FrameError.COUNTER_JUMPED
        return FrameError.COUNTER_JUMPED if self.score[name] >= SCORE_LIMIT else None


@dataclass(frozen=True)
class Recipe:
    """How to build one frame; counters are chosen relative to the model's last one."""

    kind: str
    frame_id: int = 0
    data: bytes = b""
    dlc: int | None = None
    extended: bool = False
    error: bool = False
    remote: bool = False
    fractions: tuple[float, ...] = ()
    counter_step: int = 1
    flip: tuple[int, int, bool] = (0, 0, False)  # byte, bit, fix the CRC up afterwards
    dt: float = 0.01
    take_bad: bool = False


DTS = st.sampled_from([0.0, 0.001, 0.01, 0.01, 0.01, 0.02, 0.031, 0.2, 1.0])
DBC_ID = st.sampled_from(sorted(DBC_IDS))
COUNTER_STEP = st.sampled_from([1, 1, 1, 1, 1, 1, 0, 2, 14, 7])


@st.composite
def recipes(draw: st.DrawFn) -> Recipe:
    """One step of a receive sequence."""
    kind = draw(st.sampled_from(["garbage", "dbc_raw", "valid", "valid", "valid", "flipped"]))
    dt, take_bad = draw(DTS), draw(st.booleans())
    if kind == "garbage":
        extended = draw(st.booleans())
        fid = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
        data = draw(st.binary(max_size=8))
        return Recipe(kind, fid, data, draw(st.none() | st.integers(0, 15)), extended,
                      error=draw(st.integers(0, 9)) == 0, remote=draw(st.integers(0, 19)) == 0,
                      dt=dt, take_bad=take_bad)
    fid = draw(DBC_ID)
    length = DBC_IDS[fid].length
    if kind == "dbc_raw":
        data = draw(st.binary(min_size=length, max_size=length))
        if fid in PROTECTED and draw(st.integers(0, 4)):
            data = resign(fid, data)
        dlc = draw(st.none() | st.integers(0, 8)) if draw(st.integers(0, 4)) == 0 else None
        return Recipe(kind, fid, data, dlc, dt=dt, take_bad=take_bad)
    n = len(DBC_IDS[fid].signals)
    fractions = tuple(draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n)))
    flip = (draw(st.integers(0, length - 1)), draw(st.integers(0, 7)), draw(st.booleans()))
    return Recipe(kind, fid, fractions=fractions, counter_step=draw(COUNTER_STEP), flip=flip,
                  dt=dt, take_bad=take_bad)


def build(r: Recipe, model: RxModel) -> can.Message:
    """The frame of recipe `r` given the model's counter state."""
    if r.kind in ("garbage", "dbc_raw"):
        return raw_frame(r.frame_id, r.data, extended=r.extended, dlc=r.dlc, error=r.error,
                         remote=r.remote)
    m = DBC_IDS[r.frame_id]
    values: dict[str, float] = {}
    for s, frac in zip(m.signals, r.fractions, strict=True):
        assert s.minimum is not None and s.maximum is not None
        raw = round((s.minimum + (s.maximum - s.minimum) * frac - s.offset) / s.scale)
        values[s.name] = min(max(raw * s.scale + s.offset, s.minimum), s.maximum)
    counter = None
    if r.frame_id in PROTECTED:
        last = model.last.get(m.name)
        counter = ((0 if last is None else last) + r.counter_step) % MODULO
    msg = CODEC.encode(m.name, values, counter=counter)
    if r.kind == "flipped":
        data = bytearray(msg.data)
        data[r.flip[0]] ^= 1 << r.flip[1]
        msg.data = bytearray(resign(r.frame_id, data) if r.flip[2] and counter is not None
                             else data)
    return msg


def check_step(store: LatestValueStore, model: RxModel, msg: can.Message, now: float) -> None:
    """Put `msg` and compare everything observable with the model."""
    expected, name = model.classify(msg, now)
    res = store.put(msg, now)
    if expected is None:
        assert isinstance(res, Decoded), (res, msg)
        # the brief's property, written out: DBC id, DLC, CRC, ranges
        m = DBC_IDS[msg.arbitration_id]
        assert not (msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame)
        assert msg.dlc == len(msg.data) == m.length and res.name == m.name
        if msg.arbitration_id in PROTECTED:
            assert msg.data[0] == crc8_reference(msg.arbitration_id, msg.data)
        assert dict(res.values) == dbc_values(msg.arbitration_id, msg.data)
        for s in m.signals:
            assert s.minimum - TOL <= res.values[s.name] <= s.maximum + TOL  # type: ignore[operator]
        model.good_at[m.name] = now
        sample = store.get(m.name)
        assert sample is not None and sample.decoded is res and sample.rx_time == now
    else:
        assert isinstance(res, BadFrame) and res.kind is expected, (res, expected, msg)
        assert res.name == name and res.frame_id == msg.arbitration_id and res.timestamp == now
        if name is not None:
            model.pending[name] = expected


@fuzz(300)
@given(steps=st.lists(recipes(), min_size=1, max_size=50))
def test_receive_path_matches_the_model(steps: list[Recipe]) -> None:
    store, model, now = LatestValueStore(RxChecker(CODEC)), RxModel(), 0.0
    good = 0
    for r in steps:
        now = round(now + r.dt, 9)
        msg = build(r, model)
        check_step(store, model, msg, now)
        good = store.checker.stats.good
        if r.take_bad:
            assert store.take_bad() == model.pending
            model.pending.clear()
        for name in NAMES:
            t = model.good_at.get(name)
            timeout = CODEC.table.by_name[name].timeout_s
            assert store.fresh(name, now) is (t is not None and now - t <= timeout)
    stats = store.checker.stats
    assert good + stats.bad_total == len(steps)


@fuzz(200)
@given(frame_id=st.integers(-1, 2**32), data=st.binary(max_size=64),
       dlc=st.none() | st.integers(-1, 64), extended=st.booleans(), error=st.booleans(),
       remote=st.booleans(), fd=st.booleans())
def test_any_frame_object_never_raises_and_is_never_valid_unless_it_is(
        frame_id: int, data: bytes, dlc: int | None, extended: bool, error: bool,
        remote: bool, fd: bool) -> None:
    """Even frames python-can would refuse (negative ids, oversize, FD) come back classified."""
    msg = can.Message(arbitration_id=frame_id, data=data, dlc=dlc, is_extended_id=extended,
                      is_error_frame=error, is_remote_frame=remote, is_fd=fd, check=False)
    store = LatestValueStore(RxChecker(CODEC))
    res = store.put(msg, 0.0)
    expected, _ = RxModel().classify(msg, 0.0)
    assert isinstance(res, Decoded) is (expected is None)
    if isinstance(res, BadFrame):
        assert res.kind is expected
