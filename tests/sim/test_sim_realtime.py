"""The real-time runner and the `plant` subcommand."""

from __future__ import annotations

import argparse
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import can
import pytest

from gateway.common.codec import Codec, Decoded, RxChecker
from sim.cli import add_subparser
from sim.params import PlantParams
from sim.realtime import run_realtime
from sim.scenario import DriverPhase, ScenarioSpec, build_scenario, load_scenario

_IDS = itertools.count()
ROOT = Path(__file__).resolve().parents[2]


def buses(n: int) -> list[can.BusABC]:
    channel = f"sim-rt-{next(_IDS)}"
    opts: dict[str, Any] = {"interface": "virtual", "channel": channel,
                            "receive_own_messages": False}
    return [can.Bus(**opts) for _ in range(n)]


def test_runs_on_wall_clock_deadlines(params: PlantParams) -> None:
    plant, mon = buses(2)
    try:
        t0 = time.monotonic()
        stats = run_realtime(params, load_scenario("step"), plant, time_scale=0.2,
                             duration=0.5)
        wall = time.monotonic() - t0
        frames = []
        while (m := mon.recv(0)) is not None:
            frames.append(m)
    finally:
        plant.shutdown()
        mon.shutdown()
    assert stats.sim_s == pytest.approx(0.5)
    assert stats.steps == 51 and stats.laps == 1
    assert 0.5 * 0.2 <= wall < 0.5 * 0.2 + 1.0  # not faster than the schedule
    assert stats.frames_sent == len(frames) > 0
    counts = Counter(m.arbitration_id for m in frames)
    assert counts[0x200] == 51  # WheelSpeeds every 10 ms, t = 0 .. 0.5


def test_loop_restarts_with_continuing_counters(params: PlantParams) -> None:
    spec = ScenarioSpec(name="short", duration_s=0.2, event_start_m=0.0, event_end_m=1.0,
                        driver=(DriverPhase(torque_nm=5.0),), initial_speed_kmh=20.0)
    plant, mon = buses(2)
    try:
        stats = run_realtime(params, build_scenario(spec), plant, time_scale=0.05,
                             duration=0.5, loop=True)
        frames = []
        while (m := mon.recv(0)) is not None:
            frames.append(m)
    finally:
        plant.shutdown()
        mon.shutdown()
    assert stats.laps == 3
    assert stats.sim_s == pytest.approx(0.5)
    rx = RxChecker(Codec())
    results = [rx.check(m, i * 1e-4) for i, m in enumerate(frames)]
    assert all(isinstance(r, Decoded) for r in results)


def test_stop_event_ends_a_loop(params: PlantParams) -> None:
    plant, mon = buses(2)
    stop = threading.Event()
    first: list[float] = []

    def stop_later() -> None:  # 0.3 s into the loop (the warm-up sends nothing)
        if mon.recv(30.0) is not None:
            first.append(time.monotonic())
        time.sleep(0.3)
        stop.set()

    threading.Thread(target=stop_later, daemon=True).start()
    try:
        stats = run_realtime(params, load_scenario("step"), plant, loop=True, stop=stop)
        assert first and time.monotonic() - first[0] < 2.0
    finally:
        plant.shutdown()
        mon.shutdown()
    assert 0.1 < stats.sim_s < 2.0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadgw")
    add_subparser(p.add_subparsers(dest="command"))
    return p


def test_help_lists_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        parser().parse_args(["plant", "--help"])
    out = capsys.readouterr().out
    for opt in ("--scenario", "--time-scale", "--plant-params", "--seed", "--duration",
                "--loop", "--channel", "zebra-bump"):
        assert opt in out


def test_cli_runs_a_short_scenario_on_the_virtual_bus() -> None:
    args = parser().parse_args(["plant", "--interface", "virtual", "--channel",
                                f"sim-rt-{next(_IDS)}", "--scenario", "step",
                                "--duration", "0.2", "--time-scale", "0.1"])
    assert args.func(args) == 0


_MAIN = ("import argparse, sys; from sim.cli import add_subparser; "
         "p = argparse.ArgumentParser(); add_subparser(p.add_subparsers()); "
         "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_process_exits_0_on_signal(sig: int) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.Popen(
        [sys.executable, "-c", _MAIN, "plant", "--interface", "virtual", "--channel",
         "sim-rt-proc", "--scenario", "zebra-bump", "--loop"],
        cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        deadline = time.monotonic() + 60.0
        for line in proc.stderr:
            if "plant running" in line or time.monotonic() > deadline:
                break
        time.sleep(0.3)
        proc.send_signal(sig)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.vcan
def test_plant_on_vcan0(params: PlantParams) -> None:
    plant = can.Bus(interface="socketcan", channel="vcan0")
    mon = can.Bus(interface="socketcan", channel="vcan0")
    try:
        stats = run_realtime(params, load_scenario("zebra-bump"), plant, duration=0.3)
        frames = []
        while (m := mon.recv(0.05)) is not None:
            frames.append(m)
    finally:
        plant.shutdown()
        mon.shutdown()
    assert stats.send_errors == 0
    assert len(frames) == stats.frames_sent > 100
    rx = RxChecker(Codec())
    assert all(isinstance(rx.check(m, m.timestamp), Decoded) for m in frames)
