"""Lockstep: the plant and the gateway in one process on an in-process virtual bus.

The bus (`LockstepBus`) is a python-can bus with the semantics of python-can's `virtual`
interface (tested against it) but without its per-receiver deep copies and queue locks,
which took about a fifth of a lockstep run.

Deterministic and faster than real time: simulated time advances in steps of the
gateway's period; each step the plant integrates and sends its sensor frames (stamped
with simulated time), the gateway reads them, runs one cycle and sends its frames, which
the plant's inverter reads on its next step (one period of transport, as on the bus). The
gateway's bus also receives its own frames, so it sees every frame in bus order for the
trace (its own are not fed back to its store). Same seed, same trace, byte for byte.

Laps (`laps` > 1): the scenario restarts from its beginning after `lap_gap_s` of silence
(no frames, no gateway cycles: the gateway sees its inputs go stale and the vehicle
reappear at the start, as with `quadgw plant --loop`), while the gateway keeps running;
the plant's frames are stamped with the run's time (`LockstepResult.extra["laps"]` gives
each lap's start and end).
"""

from __future__ import annotations

import collections
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import can

from gateway.assemble import build_core
from gateway.common.codec import Codec
from gateway.config import GatewayConfig
from gateway.core import Controller, CycleRecord, GatewayCore
from gateway.plausibility import rx_checker
from gateway.safety import FaultBit
from gateway.store import LatestValueStore

if TYPE_CHECKING:
    from sim.params import PlantParams
    from sim.scenario import Scenario


_CHANNELS = itertools.count()
LOCKSTEP_BUDGET_MS = 1e4


def _copy(msg: can.Message, channel: str, is_rx: bool) -> can.Message:
    """A receiver's own copy of `msg` (what python-can's virtual bus makes with deepcopy,
    at a tenth of its cost: the payload is copied, the rest is immutable)."""
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, channel=channel, dlc=msg.dlc,
                       data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=is_rx,
                       bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator, check=False)


class LockstepBus(can.BusABC):
    """One node's end of the lockstep's in-process bus: the python-can virtual bus's
    semantics (each frame to every other node, and to the sender with
    `receive_own_messages`, in send order, timestamps kept, `is_rx` set) without its
    locks and deep copies (`hand_over`: none for the last receiver either). Not
    thread-safe: lockstep runs in one thread."""

    def __init__(self, channel: str, nodes: list[LockstepBus],
                 receive_own_messages: bool = False, hand_over: bool = False) -> None:
        self.channel_info = channel
        self._name, self._nodes, self._own = channel, nodes, receive_own_messages
        self._hand_over = hand_over
        self._queue: collections.deque[can.Message] = collections.deque()
        # (receiver, its is_rx) in bus order, and the one handed the frame itself: the
        # same until a node joins or leaves (`_rewire`)
        self._copies: list[tuple[LockstepBus, bool]] = []
        self._last: tuple[LockstepBus, bool] | None = None
        nodes.append(self)
        self._rewire()
        super().__init__(channel)

    def _rewire(self) -> None:
        """Recompute every node's receivers (a node joined or left)."""
        for node in self._nodes:
            receivers = [(n, n is not node) for n in node._nodes if n is not node or node._own]
            node._last = receivers.pop() if node._hand_over and receivers else None
            node._copies = receivers

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue a copy of `msg` for every receiver; with `hand_over` (a sender that never
        touches a frame once sent) the last receiver gets `msg` itself."""
        name = self._name
        for node, is_rx in self._copies:
            node._queue.append(_copy(msg, name, is_rx))
        if self._last is not None:
            node, is_rx = self._last
            msg.channel, msg.is_rx = name, is_rx
            node._queue.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, or None at once when there is none (simulated time does not
        wait)."""
        return self._queue.popleft() if self._queue else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False

    def shutdown(self) -> None:
        """Leave the bus."""
        if self in self._nodes:
            self._nodes.remove(self)
            self._copies, self._last = [], None
            if self._nodes:
                self._nodes[0]._rewire()
        super().shutdown()


@dataclass
class LockstepResult:
    """Everything a lockstep run produced."""

    frames: list[can.Message]
    records: list[CycleRecord]
    truth: Any
    core: GatewayCore
    sim_s: float
    wall_s: float
    gateway_wall_s: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")


def run_lockstep(cfg: GatewayConfig, scenario: Scenario, plant_params: PlantParams, seed: int = 0,
                 controller: Controller | None = None, duration: float | None = None,
                 record: Callable[[can.Message], object] | None = None,
                 progress: Callable[[float, float], None] | None = None,
                 hook: Callable[[float, GatewayCore, Any], FaultBit | None] | None = None,
                 tamper: Callable[[float, can.Message], can.Message | None] | None = None,
                 route: Any = None, laps: int = 1, lap_gap_s: float = 0.5,
                 ) -> LockstepResult:
    """Run `scenario` with the plant and the gateway in lockstep; return the run's data.

    `record` receives every frame in bus order (a trace writer); `hook(t, core, plant)` is
    called before each gateway cycle and may return extra fault bits for it; `tamper(t,
    msg)` sees every frame on its way into the gateway and may change or drop it (fault
    injection in tests). The solver's wall-clock
    budget is lifted (simulated time does not wait for it), so that a run depends on its
    inputs only; budget overruns are tested on purpose elsewhere. `route`, if given, is
    the gateway's route map instead of the scenario's (a surveyed map on the true road).
    """
    from sim.node import PlantNode

    cfg = replace(cfg, controller=replace(
        cfg.controller, nmpc=replace(cfg.controller.nmpc, budget_ms=LOCKSTEP_BUDGET_MS)))

    channel = f"quadgw-lockstep-{next(_CHANNELS)}"
    nodes: list[LockstepBus] = []
    # neither the plant nor this loop touches a frame once it is sent
    plant_bus = LockstepBus(channel, nodes, hand_over=True)
    gw_bus = LockstepBus(channel, nodes, receive_own_messages=True, hand_over=True)
    try:
        codec = Codec()
        store = LatestValueStore(rx_checker(cfg, codec))
        core = build_core(cfg, codec, store, scenario.route if route is None else route,
                          controller)
        core.report_solver_time = False  # the trace depends on the inputs only
        plant = PlantNode(plant_params, scenario, plant_bus, seed=seed)
        period = core.period
        end = scenario.duration_s if duration is None else duration
        n = round(end / period)
        frames: list[can.Message] = []
        records: list[CycleRecord] = []
        own = {s.frame_id for s in codec.table.sent_by("GW")}

        def _keep(msg: can.Message) -> None:
            msg.channel = "lockstep"
            frames.append(msg)
            if record is not None:
                record(msg)

        gw_wall = 0.0
        t_start = time.perf_counter()
        offset = 0.0
        lap_spans: list[tuple[float, float]] = []
        truths: list[Any] = []
        t = 0.0
        for lap in range(laps):
            if lap:
                truths.append(plant.truth)
                plant.reset(seed)
                offset = round(t + lap_gap_s, 9)
            for k in range(1, n + 1):
                t = round(offset + k * period, 9)
                plant.step_to(round(t - offset, 9))
                w0 = time.perf_counter()
                while (msg := gw_bus.recv(0)) is not None:
                    if offset and msg.arbitration_id not in own:
                        msg.timestamp = round(msg.timestamp + offset, 9)
                    _keep(msg)
                    if msg.arbitration_id in own:
                        continue
                    if tamper is not None and (msg := tamper(t, msg)) is None:
                        continue
                    store.put(msg, t)
                extra = hook(t, core, plant) if hook is not None else None
                for out in core.cycle(t, extra or FaultBit.NONE):
                    gw_bus.send(out)
                core.prepare()  # as the daemon does once its frames are sent
                gw_wall += time.perf_counter() - w0
                records.append(core.last)
                if progress is not None and k % 100 == 0:
                    progress(t, end * laps)
            lap_spans.append((offset, t))
        wall = time.perf_counter() - t_start
        truths.append(plant.truth)
        result = LockstepResult(frames, records, plant.truth, core, n * period * laps, wall,
                                gw_wall)
        if laps > 1:
            result.extra.update(laps=lap_spans, lap_truths=truths)
        return result
    finally:
        for bus in (plant_bus, gw_bus):
            bus.shutdown()
