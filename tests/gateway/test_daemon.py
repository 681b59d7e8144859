"""The real-time daemon: sd_notify, shutdown frame, SIGTERM, rate keeper, phase following."""

from __future__ import annotations

import gc
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import can
import pytest

from gateway.assemble import build_core
from gateway.common.clock import GcWatch, RateKeeper, ScaledClock
from gateway.common.codec import Codec, Decoded, RxChecker
from gateway.config import load_config
from gateway.daemon import Daemon
from gateway.store import LatestValueStore
from sim.params import load_params
from sim.realtime import run_realtime
from sim.scenario import load_scenario


class FakeWall:
    """A wall clock that only moves when told to (time.sleep is not used by it)."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_gc_watch_counts_and_times_collections() -> None:
    with GcWatch() as watch:
        junk = [[i] for i in range(200_000)]
        gc.collect()
        del junk
    assert watch not in gc.callbacks
    assert watch.pauses >= 1 and 0.0 < watch.max_s <= watch.total_s
    n = watch.pauses
    gc.collect()
    assert watch.pauses == n  # uninstalled


def test_rate_keeper_counts_overruns_and_skips(monkeypatch: pytest.MonkeyPatch) -> None:
    wall = FakeWall()
    monkeypatch.setattr(time, "sleep", lambda s: setattr(wall, "t", wall.t + s))
    clock = ScaledClock(2.0, wall)
    rk = RateKeeper(clock, 0.01, max_lag_periods=5)
    assert rk.wait() == pytest.approx(0.01)
    assert wall.t == pytest.approx(100.02)  # 10 ms of scaled time = 20 ms of wall time
    wall.t += 0.05  # 15 ms scaled late: an overrun
    rk.wait()
    assert rk.stats.overruns == 1 and rk.lagging
    wall.t += 0.2  # 100 ms scaled late: lagging, the missed cycles are skipped
    rk.wait()
    assert rk.stats.skipped >= 9
    deadline = rk.wait()
    assert deadline == pytest.approx(rk.next_t - 0.01) and not rk.lagging


def test_daemon_notifies_and_ends_with_a_zero_frame(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(0.1)
    monkeypatch.setenv("NOTIFY_SOCKET", str(sock_path))
    monkeypatch.setenv("WATCHDOG_USEC", "200000")
    channel = f"quadgw-test-daemon-{os.getpid()}"
    cfg = load_config()
    cfg = replace(cfg, bus=replace(cfg.bus, channel=channel))
    sc = load_scenario("zebra-bump")
    codec = Codec()
    store = LatestValueStore(RxChecker(codec))
    core = build_core(cfg, codec, store, sc.route)
    monitor = can.Bus(interface="virtual", channel=channel)
    plant_bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    plant = threading.Thread(target=run_realtime, args=(load_params(), sc, plant_bus),
                             kwargs={"stop": stop, "loop": True}, daemon=True)
    daemon = Daemon(cfg, core, can.Bus(interface="virtual", channel=channel), ScaledClock())
    prepared: list[int] = []  # the NMPC's preparation, once per cycle after its frames
    prepare = core.prepare
    monkeypatch.setattr(core, "prepare", lambda: (prepared.append(core.counters.cycles),
                                                  prepare())[1])
    got: list[str] = []
    done = threading.Event()

    def listen() -> None:  # systemd reads as they come; the socket queues only ~10
        while not done.is_set():
            try:
                got.append(sock.recv(64).decode())
            except TimeoutError:
                continue

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    plant.start()
    threading.Timer(2.0, daemon.request_stop).start()
    gc.unfreeze()
    try:
        assert daemon.run() == 0
        assert gc.get_freeze_count() > 10_000  # start-up objects out of the loop's collections
    finally:
        gc.unfreeze()
        stop.set()
        plant.join(5)
        plant_bus.shutdown()
        time.sleep(0.3)
        done.set()
        listener.join(2)
        sock.close()
    assert got[0] == "READY=1" and got[-1] == "STOPPING=1"
    assert got.count("WATCHDOG=1") >= 5  # every 0.1 s for 2 s
    corrections = []
    while (msg := monitor.recv(0)) is not None:
        dec = codec.decode(msg)
        if isinstance(dec, Decoded) and dec.name == "GW_TorqueCorrection":
            corrections.append(dec.values)
    monitor.shutdown()
    assert len(corrections) > 150
    assert corrections[-1]["TorqueCorrection"] == 0.0
    assert corrections[-1]["CorrectionActive"] == 0.0
    assert core.counters.active_cycles > 0  # it did reach the active state
    assert prepared == list(range(1, core.counters.cycles + 1))


def test_sigterm_exit_code_and_complete_trace(tmp_path: Path) -> None:
    route = tmp_path / "route.csv"
    load_scenario("zebra-bump").route.save(route)
    trace = tmp_path / "run.log"
    cfg = tmp_path / "gw.yaml"
    cfg.write_text("controller: {kind: passive}\nbus: {channel: quadgw-sigterm}\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway.cli", "run", "--config", str(cfg), "--route", str(route),
         "--trace", str(trace)], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (trace.exists() and trace.stat().st_size > 0):
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline
            time.sleep(0.2)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read() if proc.stderr else ""
    assert "stopped" in err
    frames = list(can.LogReader(str(trace)))
    codec = Codec()
    last = [codec.decode(m) for m in frames if m.arbitration_id == 0x120][-1]
    assert isinstance(last, Decoded) and last.values["TorqueCorrection"] == 0.0
    lines = trace.read_text().splitlines()
    assert lines and all(line.startswith("(") for line in lines)  # no torn last line


def test_daemon_sizes_its_receive_queue_and_logs_kernel_drops(
        caplog: pytest.LogCaptureFixture, udp_pair: tuple[socket.socket, ...]) -> None:
    """The SocketCAN wiring, on a UDP socket standing in for the bus's raw socket (the
    vcan0 tier checks the same on a CAN socket)."""
    rx, tx = udp_pair
    bus = can.Bus(interface="virtual", channel=f"quadgw-test-rxq-{os.getpid()}")
    bus.socket = rx  # type: ignore[attr-defined]  # as python-can's SocketcanBus has it
    cfg = load_config()
    cfg = replace(cfg, bus=replace(cfg.bus, rx_buffer_bytes=2048))
    codec = Codec()
    core = build_core(cfg, codec, LatestValueStore(RxChecker(codec)),
                      load_scenario("zebra-bump").route)
    try:
        daemon = Daemon(cfg, core, bus, ScaledClock())
        assert daemon.rx_buffer == rx.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        for _ in range(300):
            tx.send(bytes(100))
        with caplog.at_level("WARNING", logger="quadgw.daemon"):
            daemon._watch_drops()
            daemon._watch_drops()  # nothing new: nothing logged
    finally:
        bus.shutdown()
    lines = [r.getMessage() for r in caplog.records if "receive queue overflow" in r.getMessage()]
    assert len(lines) == 1 and daemon.drops.total > 0
    assert lines[0].endswith(f"total={daemon.drops.total}")
