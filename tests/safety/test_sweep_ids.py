"""Exhaustive id sweep, as panda's safety tests: only the DBC's standard ids are accepted.

Every 11-bit id goes through the receive path with the payload of a valid frame of every
DBC length; a DBC message's valid frame is accepted under its own id only. 29-bit ids (the
DBC ids as extended, each with bits above bit 10 set, the boundaries and a fixed random
sample) are all refused, as are error and remote frames and every wrong DLC.
"""

from __future__ import annotations

import random

from safety_support import CODEC, DB, frame, raw_frame

from gateway.common.codec import BadFrame, Decoded, FrameError, RxChecker
from gateway.store import LatestValueStore

DBC_IDS = {m.frame_id for m in DB.messages}
VALID = {m.frame_id: bytes(frame(m.name).data) for m in DB.messages}


def _store() -> LatestValueStore:
    return LatestValueStore(RxChecker(CODEC))


def _kind(res: Decoded | BadFrame) -> FrameError | None:
    return res.kind if isinstance(res, BadFrame) else None


def test_dbc_ids_are_standard_and_distinct() -> None:
    assert len(DBC_IDS) == len(DB.messages) and max(DBC_IDS) <= 0x7FF
    assert set(CODEC.table.by_id) == DBC_IDS


def test_every_11_bit_id() -> None:
    payloads = sorted(set(VALID.values()) | {bytes(n) for n in range(9)})
    accepted: set[int] = set()
    for fid in range(0x800):
        store = _store()
        for data in payloads:
            res = store.put(raw_frame(fid, data), 0.0)
            if fid not in DBC_IDS:
                assert _kind(res) is FrameError.UNKNOWN_ID and res.name is None, hex(fid)
                continue
            spec = CODEC.table.by_id[fid]
            if isinstance(res, Decoded):
                accepted.add(fid)
                assert len(data) == spec.dlc and (data == VALID[fid] or not spec.protected)
        if fid not in DBC_IDS:
            assert store.take_bad() == {} and store.checker.stats.good == 0
    assert accepted == DBC_IDS


def test_sample_of_29_bit_ids() -> None:
    store = _store()
    rnd = random.Random(29)
    ids = {0, 0x7FF, 0x800, 0x1FFFFFFF, *DBC_IDS}
    ids |= {fid | (1 << bit) for fid in DBC_IDS for bit in range(11, 29)}
    ids |= {rnd.randrange(0x20000000) for _ in range(20000)}
    for fid in sorted(ids):
        data = VALID.get(fid & 0x7FF, bytes(8))
        res = store.put(raw_frame(fid, data, extended=True), 0.0)
        assert _kind(res) is FrameError.UNKNOWN_ID, hex(fid)
    assert store.take_bad() == {} and store.checker.stats.good == 0
    assert store.checker.stats.bad[FrameError.UNKNOWN_ID] == len(ids)


def test_dbc_ids_only_with_their_dlc_and_as_data_frames() -> None:
    for fid, data in VALID.items():
        store = _store()
        for n in range(65):
            body = (data + bytes(64))[:n]
            res = store.put(raw_frame(fid, body), 0.0)
            if n == len(data):
                assert isinstance(res, Decoded), hex(fid)
            else:
                assert _kind(res) is FrameError.WRONG_DLC, (hex(fid), n)
        for flags in ({"error": True}, {"remote": True}):
            assert _kind(store.put(raw_frame(fid, data, **flags), 0.0)) is FrameError.NOT_DATA
