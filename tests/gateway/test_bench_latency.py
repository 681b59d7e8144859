"""`quadgw bench latency`: the JSON it prints, on very short runs."""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import replace
from typing import Any

import pytest

from gateway import realtime
from gateway.cli import main
from gateway.config import load_config
from gateway.tools.bench_latency import _fresh, bench_latency

KEYS = ("p50_ms", "p99_ms", "max_ms", "median_ms")


def _check_stats(d: dict[str, Any]) -> None:
    assert set(KEYS) <= set(d)
    assert 0.0 < d["p50_ms"] <= d["p99_ms"] <= d["max_ms"] < 1000.0
    assert d["median_ms"] == d["p50_ms"]


def _passive() -> Any:
    cfg = load_config()
    return replace(cfg, controller=replace(cfg.controller, kind="passive"))


def test_latency_beside_the_echo() -> None:
    out = bench_latency(_passive(), duration=1.8)
    _check_stats(out["latency"])
    _check_stats(out["echo"])
    _check_stats(out["cycle"])  # the cycle's own part of the latency
    # the last input frame's wait to be read: a part of the latency, before the cycle
    _check_stats(out["input_wait"])
    assert out["input_wait"]["p50_ms"] < out["latency"]["p50_ms"]
    assert out["ratio_p99"] == pytest.approx(out["latency"]["p99_ms"] / out["echo"]["p99_ms"])
    assert out["cycles"] > 100 and "latency_no_rt" not in out
    assert 0 <= out["stale_cycles"] < out["cycles"] / 10  # the plant sent all along
    assert out["realtime"]["policy"] == "other" and out["realtime"]["listener_policy"] == "other"
    assert out["plant"] == "process"  # the plant in a process of its own, gone after the run
    assert not [c for c in _children() if "plant_main" in c]
    assert "host" not in out  # the host probe disturbs a calm run: with --hog only


def _check_host(host: dict[str, Any]) -> None:
    """The host's wake-up latency beside a run: a probe on each allowed CPU, about 1 kHz."""
    cpus = sorted(os.sched_getaffinity(0))
    assert [c["cpu"] for c in host["per_cpu"]] == cpus
    assert all(c["wakes"] > 500 for c in host["per_cpu"])  # runs of more than a second
    assert host["wakes"] == sum(c["wakes"] for c in host["per_cpu"])
    assert 0 <= host["late_over_2ms"] <= host["wakes"]
    assert 0.0 <= host["p99_ms"] <= host["max_ms"]
    assert host["policy"] in ("fifo", "other")


def test_a_host_probe_that_cannot_start_leaves_the_run_unmeasured(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from gateway.tools import host_probe

    monkeypatch.setattr(host_probe, "_PROBE", "print('not ready')")
    with host_probe.HostProbe([0]) as probe:
        pass
    assert probe.summary()["policy"] == "none" and probe.summary()["wakes"] == 0


def _children() -> list[str]:
    """The command lines of this process's children."""
    me, out = os.getpid(), []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat", encoding="ascii") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid == me:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    out.append(f.read().decode(errors="replace"))
        except OSError:
            continue
    return out


def test_without_a_multicast_bus_the_plant_runs_as_a_thread(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from gateway.tools import bench_latency as bl

    monkeypatch.setattr(bl, "MULTICAST_GROUP", "no-such-group.invalid")
    out = bench_latency(_passive(), duration=1.6)
    assert out["plant"] == "thread" and out["cycles"] > 100
    _check_stats(out["latency"])


def test_hog_measures_with_and_without_the_real_time_settings() -> None:
    before = realtime.current()
    out = bench_latency(_passive(), duration=1.6, hog=1)
    for key in ("latency", "latency_no_rt", "echo", "echo_no_rt", "input_wait", "input_wait_no_rt"):
        _check_stats(out[key])
    assert out["hog"] == 1 and math.isfinite(out["ratio_p99"])
    _check_host(out["host"])
    _check_host(out["host_no_rt"])
    assert not [c for c in _children() if "probe_main" in c]  # gone after the run
    assert 0 <= out["stale_cycles_no_rt"] < out["cycles"] / 10
    assert out["realtime_no_rt"]["policy"] == "other"
    rt = out["realtime"]
    ok: list[bool] = []
    probe = threading.Thread(target=lambda: ok.append(realtime.set_thread("fifo", 1)))
    probe.start()
    probe.join()
    if ok[0]:  # permitted here: granted
        # the packaged loop reads the bus itself (`loop.receive: inline`): no receive thread
        assert out["receive"] == "inline"
        assert (rt["policy"], rt["priority"], rt["listener_priority"]) == ("fifo", 40, 40)
        assert rt["memory_locked"]
    assert realtime.current() == before  # the calling thread is put back


@pytest.mark.parametrize("argv", [["--hog", "-1"], ["--duration", "0.5"]])
def test_bad_arguments_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "latency", "--json", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--hog" in err


def test_hogs_run_at_normal_priority_and_end_with_the_run() -> None:
    from gateway.tools.bench_latency import _Hogs

    with _Hogs(2) as hogs:
        time.sleep(0.3)
        assert all(p.poll() is None for p in hogs.procs) and len(hogs.procs) == 2
        for p in hogs.procs:
            assert realtime.current(p.pid)["policy"] == "other"
        busy = [_cpu_s(p.pid) for p in hogs.procs]
        time.sleep(0.3)
        assert all(_cpu_s(p.pid) > b for p, b in zip(hogs.procs, busy, strict=True))
    assert all(p.poll() is not None for p in hogs.procs)


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process `pid` (/proc/PID/stat)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_cycles_without_a_new_frame_are_left_out() -> None:
    sent = [0.0005, 0.0105, 0.0205, 0.0905]  # a pause (the plant's lap reset) after 0.0205
    cycles = [(0.001, 1.0, 0.1), (0.011, 2.0, 0.2), (0.021, 3.0, 0.3), (0.031, 13.0, 1.3),
              (0.041, 23.0, 2.3), (0.091, 4.0, 0.4), (0.0, 9.0, 0.9)]
    assert _fresh(cycles, sent, 0.01) == [(0.001, 1.0, 0.1), (0.011, 2.0, 0.2),
                                           (0.021, 3.0, 0.3), (0.091, 4.0, 0.4)]
