"""The lockstep's in-process bus delivers what python-can's virtual bus delivers."""

from __future__ import annotations

import can

from gateway.tools.lockstep import LockstepBus


def _frames(bus: can.BusABC) -> list[tuple[object, ...]]:
    out: list[tuple[object, ...]] = []
    while (msg := bus.recv(0)) is not None:
        out.append((msg.arbitration_id, bytes(msg.data), msg.timestamp, msg.is_rx, msg.dlc,
                    msg.channel))
    return out


def _exchange(plant: can.BusABC, gw: can.BusABC,
              ) -> tuple[list[tuple[object, ...]], list[tuple[object, ...]]]:
    for k in range(5):
        plant.send(can.Message(arbitration_id=0x200 + k, data=bytes([k] * 8),
                               is_extended_id=False, timestamp=0.01 * k))
        if k % 2:
            gw.send(can.Message(arbitration_id=0x120, data=bytes([9, k]), is_extended_id=False,
                                timestamp=0.01 * k + 0.005))
    return _frames(plant), _frames(gw)


def test_lockstep_bus_matches_virtual_bus() -> None:
    virtual = (can.Bus(interface="virtual", channel="lsb-ref", preserve_timestamps=True),
               can.Bus(interface="virtual", channel="lsb-ref", preserve_timestamps=True,
                       receive_own_messages=True))
    nodes: list[LockstepBus] = []
    fast = (LockstepBus("lsb-ref", nodes), LockstepBus("lsb-ref", nodes,
                                                        receive_own_messages=True))
    try:
        ref, got = _exchange(*virtual), _exchange(*fast)
    finally:
        for bus in (*virtual, *fast):
            bus.shutdown()
    assert got == ref
    plant_rx, gw_rx = got
    assert len(plant_rx) == 2 and len(gw_rx) == 7  # the gateway also sees its own two
    assert [f[3] for f in gw_rx].count(False) == 2
    assert nodes == []  # shut down: left the bus


def test_lockstep_bus_copies_for_each_receiver() -> None:
    nodes: list[LockstepBus] = []
    plant, gw = LockstepBus("c", nodes), LockstepBus("c", nodes, receive_own_messages=True)
    sent = can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=False)
    gw.send(sent)
    a, b = plant.recv(0), gw.recv(0)
    assert a is not None and b is not None and a is not b and a is not sent
    a.data[0] = 7  # a receiver changing its frame changes nobody else's
    assert b.data[0] == 0 and sent.data[0] == 0
    assert plant.recv(0) is None
    for bus in (plant, gw):
        bus.shutdown()
