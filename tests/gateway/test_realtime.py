"""Real-time settings: applied to the loop thread (a receive thread one priority below;
none when the loop reads the bus itself) when permitted, refused with one warning and a
running daemon, restored after the run."""

from __future__ import annotations

import ctypes
import errno
import logging
import multiprocessing
import os
import resource
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest

from gateway import realtime
from gateway.assemble import build_core
from gateway.common.clock import ScaledClock
from gateway.common.codec import Codec, RxChecker
from gateway.common.schema import ConfigError
from gateway.config import GatewayConfig, RealtimeConfig, load_config
from gateway.daemon import CycleTiming, Daemon
from gateway.store import LatestValueStore
from sim.scenario import load_scenario


def _may_rt() -> bool:
    """True when this process may use SCHED_FIFO (tried in a throwaway thread)."""
    ok: list[bool] = []
    t = threading.Thread(target=lambda: ok.append(realtime.set_thread("fifo", 1)))
    t.start()
    t.join()
    return ok[0]


class _Tap:
    """A trace recorder stand-in: reads the receive thread's settings from inside it."""

    def __init__(self) -> None:
        self.seen: dict[str, Any] | None = None
        self.thread = 0

    def record(self, msg: can.Message) -> None:
        if self.seen is None:
            self.seen = realtime.current()
            self.thread = threading.get_native_id()

    def stop(self) -> None:
        pass


def _run(cfg: GatewayConfig, seconds: float = 0.6) -> tuple[list[dict[str, Any]], _Tap, int]:
    """Run the passive daemon for `seconds`, a sender feeding its bus; return the loop
    thread's settings read in each cycle, the receive thread's, and the cycles run."""
    channel = f"quadgw-test-rt-{os.getpid()}-{threading.get_native_id()}"
    cfg = replace(cfg, bus=replace(cfg.bus, channel=channel),
                  controller=replace(cfg.controller, kind="passive"))
    codec = Codec()
    core = build_core(cfg, codec, LatestValueStore(RxChecker(codec)),
                      load_scenario("zebra-bump").route)
    loop_seen: list[dict[str, Any]] = []

    def observe(t: CycleTiming) -> None:
        loop_seen.append(realtime.current())

    tap = _Tap()
    sender = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def feed() -> None:
        while not stop.wait(0.01):
            sender.send(can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False))

    feeder = threading.Thread(target=feed, daemon=True)
    daemon = Daemon(cfg, core, can.Bus(interface="virtual", channel=channel), ScaledClock(),
                    recorder=tap, on_cycle=observe)
    feeder.start()
    try:
        assert daemon.run(seconds) == 0
    finally:
        stop.set()
        feeder.join(2)
        sender.shutdown()
    return loop_seen, tap, core.counters.cycles


@pytest.mark.skipif(not _may_rt(), reason="SCHED_FIFO not permitted here")
@pytest.mark.parametrize("receive", ["thread", "inline"])
def test_settings_applied_in_the_loop_and_receive_threads(
        receive: str, caplog: pytest.LogCaptureFixture) -> None:
    core_id = min(os.sched_getaffinity(0))
    before = realtime.current()
    cfg = load_config()
    cfg = replace(cfg, loop=replace(cfg.loop, receive=receive),
                  realtime=RealtimeConfig(policy="fifo", priority=23, cpus=(core_id,),
                                          lock_memory=True, switch_interval_ms=1.0))
    with caplog.at_level("INFO", logger="quadgw.daemon"):
        loop_seen, tap, cycles = _run(cfg, 1.0)  # locking a large test process takes a while
    assert cycles > 5 and len(loop_seen) == cycles
    assert {(s["policy"], s["priority"]) for s in loop_seen} == {("fifo", 23)}
    assert all(s["cpus"] == [core_id] and s["memory_locked"] for s in loop_seen)
    assert tap.seen is not None
    rx_priority = 22 if receive == "thread" else 23  # inline: frames are read by the loop
    assert (tap.seen["policy"], tap.seen["priority"], tap.seen["cpus"]) == (
        "fifo", rx_priority, [core_id])
    assert (tap.thread == threading.get_native_id()) is (receive == "inline")
    started = [r.getMessage() for r in caplog.records if r.getMessage().startswith("started")]
    assert len(started) == 1
    assert f"receive={receive} " in started[0]
    assert (f"sched=fifo:23 listener_sched=fifo:{rx_priority} cpus={core_id} "
            "memory_locked=True") in started[0]
    assert not [r for r in caplog.records if "not granted" in r.getMessage()]
    assert realtime.current() == before  # the calling thread is put back after the run


def test_defaults_keep_normal_scheduling(caplog: pytest.LogCaptureFixture) -> None:
    before = realtime.current()
    with caplog.at_level("INFO", logger="quadgw.daemon"):
        loop_seen, tap, _ = _run(load_config(), 0.3)
    assert {(s["policy"], s["priority"]) for s in loop_seen} == {(before["policy"],
                                                                 before["priority"])}
    assert tap.seen is not None and tap.seen["policy"] == before["policy"]
    # the packaged loop reads the bus itself, a trace recorder there or not
    assert tap.thread == threading.get_native_id()
    assert [r for r in caplog.records if r.getMessage().startswith("started")
            and " receive=inline " in r.getMessage()]
    assert not [r for r in caplog.records if "not granted" in r.getMessage()]


def test_refused_settings_give_one_warning_and_a_running_daemon(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    class NoLock:
        def mlockall(self, flags: int) -> int:
            ctypes.set_errno(errno.EPERM)
            return -1

        def munlockall(self) -> int:  # pragma: no cover - never locked
            return 0

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime, "_libc", NoLock)
    cfg = replace(load_config(), realtime=RealtimeConfig(policy="rr", lock_memory=True,
                                                         cpus=(4096 - 1,)))
    with caplog.at_level("INFO", logger="quadgw.daemon"):
        loop_seen, _, cycles = _run(cfg, 0.4)
    assert cycles > 10 and loop_seen
    warn = [r.getMessage() for r in caplog.records
            if r.levelno == logging.WARNING and r.name == "quadgw.daemon"]
    assert len(warn) == 1 and warn[0].startswith("realtime settings not granted")
    for part in ("sched (Operation not permitted; needs CAP_SYS_NICE",
                 "lock_memory (Operation not permitted; needs CAP_IPC_LOCK", "cpus ("):
        assert part in warn[0]
    started = [r.getMessage() for r in caplog.records if r.getMessage().startswith("started")]
    assert "sched=other:0" in started[0] and "memory_locked=False" in started[0]


def _refused_child(out: Any) -> None:
    """In a forked child without the permissions: no RT priority, no memory lock, nobody."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))
    if os.getuid() == 0:
        os.setuid(65534)
    records: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda r: records.append(r.getMessage())  # type: ignore[method-assign]
    log = logging.getLogger("quadgw.daemon")
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    cfg = replace(load_config(), realtime=RealtimeConfig(policy="fifo", priority=50,
                                                         lock_memory=True))
    loop_seen, _, cycles = _run(cfg, 0.4)
    out.put((records, loop_seen[-1] if loop_seen else None, cycles))


@pytest.mark.skipif(os.getuid() != 0, reason="dropping the permission needs root first")
def test_refused_by_the_kernel_without_the_permission() -> None:
    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    child = ctx.Process(target=_refused_child, args=(out,))
    child.start()
    records, last, cycles = out.get(timeout=60)
    child.join(10)
    assert child.exitcode == 0 and cycles > 10
    warn = [r for r in records if r.startswith("realtime settings not granted")]
    assert len(warn) == 1 and "sched (" in warn[0] and "lock_memory (" in warn[0]
    assert last is not None and last["policy"] == "other" and not last["memory_locked"]


def test_restore_without_apply_and_set_thread() -> None:
    realtime.Granted().restore()  # nothing saved: nothing to undo
    assert realtime.set_thread("other", 0)


@pytest.mark.parametrize(("text", "receive"), [
    ("{}\n", "inline"),  # the packaged default, with a trace or without
    ("loop: {receive: inline}\n", "inline"), ("loop: {receive: thread}\n", "thread")])
def test_who_reads_the_bus(tmp_path: Path, text: str, receive: str) -> None:
    path = tmp_path / "gateway.yaml"
    path.write_text(text)
    assert load_config(path).loop.receive == receive


def test_who_reads_the_bus_is_checked(tmp_path: Path) -> None:
    path = tmp_path / "gateway.yaml"
    path.write_text("loop: {receive: notifier}\n")
    with pytest.raises(ConfigError, match=r"loop\.receive"):
        load_config(path)
