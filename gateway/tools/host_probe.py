"""The host's own wake-up latency, measured beside a `quadgw bench latency --hog` run.

A real-time loop can only be as punctual as the kernel and the machine under it let any
thread be. Beside each run of `--hog`, one small process per allowed CPU, pinned to it at
SCHED_FIFO `PRIORITY` (below everything of the daemon's, above the `--hog` processes),
sleeps to an absolute deadline every millisecond and keeps how late it woke, as
`cyclictest` from rt-tests does. A wake more than `LATE_MS` late is a stall of that CPU
that no scheduling setting of the daemon's can prevent: a kernel section that holds the
CPU, or, in a virtual machine, the hypervisor running something else on that virtual
CPU (seen on 2-core virtual machines with both CPUs busy: a CPU gone for about 10 ms
every half second; a real-time thread woken onto it waits for it). `summary()` gives the
counts beside the latency, as `host` in the bench's JSON. Each process costs about 2 % of
a CPU.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from typing import Any

import numpy as np

from gateway import realtime

PERIOD_S = 0.001  # one wake a millisecond, as `cyclictest -i 1000`
LATE_MS = 2.0  # a wake later than this is counted as a stall (the latency target)
PRIORITY = 1  # SCHED_FIFO 1: above the hogs (normal priority), below the daemon's threads
START_S = 30.0  # a probe process's start-up, at most

_PROBE = "from gateway.tools.host_probe import probe_main; probe_main({cpu})"


def probe_main(cpu: int) -> None:
    """One probe on `cpu` until SIGTERM: "ready", then at the end one JSON line."""
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    os.sched_setaffinity(0, {cpu})
    policy = "fifo" if realtime.set_thread("fifo", PRIORITY) else "other"
    print("ready", flush=True)
    late: list[float] = []
    target = time.monotonic()
    while not stop[0]:
        target += PERIOD_S
        time.sleep(max(target - time.monotonic(), 0.0))
        now = time.monotonic()
        late.append(now - target)
        if now - target > PERIOD_S:  # after a stall: the next wake a period on, no burst
            target = now
    a = 1e3 * np.asarray(late or [0.0])
    print(json.dumps({"cpu": cpu, "policy": policy, "wakes": len(late),
                      "late_over_2ms": int((a > LATE_MS).sum()),
                      "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}),
          flush=True)


class HostProbe:
    """One probe process per CPU of `cpus` while the context is open; `summary()` after
    (a probe that cannot start leaves the run unmeasured, not failed)."""

    def __init__(self, cpus: list[int]) -> None:
        self.cpus = cpus
        self.procs: list[subprocess.Popen[str]] = []
        self.results: list[dict[str, Any]] = []

    def __enter__(self) -> HostProbe:
        for cpu in self.cpus:
            p = subprocess.Popen([sys.executable, "-c", _PROBE.format(cpu=cpu)], text=True,
                                 stdin=subprocess.DEVNULL, stdout=subprocess.PIPE)
            self.procs.append(p)
        for p in self.procs:
            assert p.stdout is not None  # stdout=PIPE
            ready, _, _ = select.select([p.stdout], [], [], START_S)
            if not ready or p.stdout.readline().strip() != "ready":
                self.__exit__()  # measured without it: `policy` "none" in the summary
                self.results = []
                break
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                out, _ = p.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                out, _ = p.communicate()
            line = out.strip().splitlines()[-1:] if out else []
            if line and line[0].startswith("{"):
                self.results.append(json.loads(line[0]))
        self.procs = []

    def summary(self) -> dict[str, Any]:
        """`wakes`, `late_over_2ms` (summed), `p99_ms` and `max_ms` (the worst CPU's),
        `policy`, and `per_cpu`."""
        r = self.results
        if not r:
            return {"wakes": 0, "late_over_2ms": 0, "p99_ms": float("nan"),
                    "max_ms": float("nan"), "policy": "none", "per_cpu": []}
        return {"wakes": sum(x["wakes"] for x in r),
                "late_over_2ms": sum(x["late_over_2ms"] for x in r),
                "p99_ms": max(x["p99_ms"] for x in r), "max_ms": max(x["max_ms"] for x in r),
                "policy": "fifo" if all(x["policy"] == "fifo" for x in r) else "other",
                "per_cpu": r}
