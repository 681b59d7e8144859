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
    """Each node sends fresh frames it never touches again."""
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
    other: list[LockstepBus] = []
    handing = (LockstepBus("lsb-ho", other, hand_over=True),
               LockstepBus("lsb-ho", other, receive_own_messages=True, hand_over=True))
    try:
        ref, got, handed = _exchange(*virtual), _exchange(*fast), _exchange(*handing)
    finally:
        for bus in (*virtual, *fast, *handing):
            bus.shutdown()
    assert got == ref
    # a frame handed over arrives as a copy would, with its channel set for the receiver
    assert [[f[:5] for f in side] for side in handed] == [[f[:5] for f in side] for side in ref]
    assert {f[5] for side in handed for f in side} == {"lsb-ho"}
    plant_rx, gw_rx = got
    assert len(plant_rx) == 2 and len(gw_rx) == 7  # the gateway also sees its own two
    assert [f[3] for f in gw_rx].count(False) == 2
    assert nodes == [] and other == []  # shut down: left the bus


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


def test_lockstep_bus_hands_over_to_the_last_receiver_only() -> None:
    nodes: list[LockstepBus] = []
    plant = LockstepBus("h", nodes, hand_over=True)
    gw = LockstepBus("h", nodes, receive_own_messages=True, hand_over=True)
    sent = can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=False)
    gw.send(sent)
    a, b = plant.recv(0), gw.recv(0)
    assert a is not None and b is not None
    assert a is not sent and b is sent  # a copy for the plant, the frame itself for the last
    assert (a.is_rx, b.is_rx, a.channel, b.channel) == (True, False, "h", "h")
    a.data[0] = 7
    assert b.data[0] == 0
    sent = can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False)
    plant.send(sent)  # one receiver: handed over, no copy
    got = gw.recv(0)
    assert got is sent and got.is_rx and plant.recv(0) is None
    for bus in (plant, gw):
        bus.shutdown()


def test_lockstep_bus_follows_nodes_that_join_and_leave() -> None:
    """The receivers are worked out once per join or leave: a node that left hears
    nothing, one that joined later hears what is sent after."""
    nodes: list[LockstepBus] = []
    a, b = LockstepBus("j", nodes), LockstepBus("j", nodes)
    msg = can.Message(arbitration_id=0x100, data=bytes(2), is_extended_id=False)
    a.send(msg)
    c = LockstepBus("j", nodes, hand_over=True)
    c.send(msg)
    assert [m.arbitration_id for m in (b.recv(0), b.recv(0))] == [0x100, 0x100]
    assert a.recv(0) is not None and c.recv(0) is None  # c joined after a's frame
    b.shutdown()
    a.send(msg)
    got = c.recv(0)
    assert got is not None and got.is_rx and b.recv(0) is None
    c.send(msg)
    assert a.recv(0) is msg  # the only receiver left: handed the frame itself
    a.shutdown()
    c.send(msg)
    assert c.recv(0) is None
    c.shutdown()
