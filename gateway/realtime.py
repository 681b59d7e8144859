"""Real-time settings of the daemon's threads: scheduling policy and priority, CPU
affinity, memory locking, the interpreter's switch interval.

`apply(cfg)` runs in the thread that will run the control loop, before the loop and
before the receive thread is started. It first puts the calling thread at the listener's
settings (the policy at `priority - 1`), so that the receive thread started next inherits
them, and `raise_to_loop()` then lifts the calling thread to `priority`. Linux applies
`sched_setscheduler(0, ...)` and `sched_setaffinity(0, ...)` to the calling thread only,
and a new thread inherits its creator's policy, priority and affinity: that is how only
the loop gets the top priority (when the loop reads the bus itself, `loop.receive:
inline`, there is no receive thread, and the listener's priority is the loop's). What
the kernel refuses (no CAP_SYS_NICE and an RLIMIT_RTPRIO below the priority; no
CAP_IPC_LOCK and an RLIMIT_MEMLOCK below the process size; a core outside the allowed
set) is reported, never raised: the daemon runs on with what it was granted. `restore()`
puts the thread back as it was.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import sys
from dataclasses import dataclass, field
from typing import Any

from gateway.config import RealtimeConfig

POLICIES = {"fifo": os.SCHED_FIFO, "rr": os.SCHED_RR, "other": os.SCHED_OTHER}
_NAMES = {v: k for k, v in POLICIES.items()}
MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h>


@dataclass
class Granted:
    """What the kernel granted, what it refused (setting -> reason), and how to undo it."""

    policy: str = "other"
    priority: int = 0
    listener_priority: int = 0
    cpus: tuple[int, ...] = ()
    memory_locked: bool = False
    refused: dict[str, str] = field(default_factory=dict)
    _saved: tuple[int, int, set[int], float] | None = None

    def fields(self) -> dict[str, Any]:
        """The granted settings as log-line / JSON fields."""
        return {"sched": f"{self.policy}:{self.priority}",
                "listener_sched": f"{self.policy}:{self.listener_priority}",
                "cpus": ",".join(map(str, self.cpus)) or "all",
                "memory_locked": self.memory_locked}

    def refusal(self) -> str:
        """One line: every refused setting with the kernel's reason ('' when none)."""
        return "; ".join(f"{k} ({v})" for k, v in self.refused.items())

    def raise_to_loop(self, cfg: RealtimeConfig, receive_thread: bool = True) -> None:
        """Lift the calling thread from the listener's priority to the loop's; without a
        receive thread (the loop reads the bus itself) the listener is the loop."""
        if self.policy != "other" and "sched" not in self.refused:
            try:
                os.sched_setscheduler(0, POLICIES[self.policy], os.sched_param(cfg.priority))
                self.priority = cfg.priority
                if not receive_thread:
                    self.listener_priority = cfg.priority
            except OSError as exc:
                self.refused["sched"] = _why(exc, "CAP_SYS_NICE or RLIMIT_RTPRIO")

    def restore(self) -> None:
        """Put the calling thread back to the settings it had before `apply`."""
        if self._saved is None:
            return
        policy, prio, cpus, switch = self._saved
        self._saved = None
        try:
            os.sched_setscheduler(0, policy, os.sched_param(prio))
            os.sched_setaffinity(0, cpus)
        except OSError:
            pass
        if self.memory_locked:
            _libc().munlockall()
        sys.setswitchinterval(switch)


def apply(cfg: RealtimeConfig) -> Granted:
    """Set the calling thread to the listener's settings and lock memory, as far as
    permitted; call `raise_to_loop` once the receive thread has been started."""
    g = Granted(_saved=(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
                        os.sched_getaffinity(0), sys.getswitchinterval()))
    sys.setswitchinterval(cfg.switch_interval_ms / 1000.0)
    if cfg.cpus:
        try:
            os.sched_setaffinity(0, cfg.cpus)
        except OSError as exc:
            g.refused["cpus"] = _why(exc, f"cores {list(cfg.cpus)} in the allowed set "
                                          f"{sorted(os.sched_getaffinity(0))}")
    g.cpus = tuple(sorted(os.sched_getaffinity(0)))
    if cfg.policy != "other":
        try:
            os.sched_setscheduler(0, POLICIES[cfg.policy], os.sched_param(cfg.priority - 1))
            g.policy, g.priority = cfg.policy, cfg.priority - 1
            g.listener_priority = cfg.priority - 1
        except OSError as exc:
            g.refused["sched"] = _why(exc, "CAP_SYS_NICE or RLIMIT_RTPRIO")
    if cfg.lock_memory:
        libc = _libc()
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            g.memory_locked = True
        else:
            err = ctypes.get_errno()
            g.refused["lock_memory"] = _why(OSError(err, os.strerror(err) if err else "refused"),
                                            "CAP_IPC_LOCK or RLIMIT_MEMLOCK")
    return g


def current(tid: int = 0) -> dict[str, Any]:
    """The policy, priority and affinity the kernel has for thread `tid` (0: the calling
    one), and whether the process has locked memory (VmLck in /proc/self/status)."""
    locked = 0
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    locked = int(line.split()[1])
    except OSError:
        pass
    return {"policy": _NAMES.get(os.sched_getscheduler(tid), "other"),
            "priority": os.sched_getparam(tid).sched_priority,
            "cpus": sorted(os.sched_getaffinity(tid)), "memory_locked": locked > 0}


def set_thread(policy: str, priority: int) -> bool:
    """Put the calling thread at `policy`/`priority`; False when refused."""
    try:
        os.sched_setscheduler(0, POLICIES[policy], os.sched_param(
            priority if policy != "other" else 0))
    except OSError:
        return False
    return True


def _why(exc: OSError, needs: str) -> str:
    return f"{exc.strerror or exc}; needs {needs}"


@functools.cache
def _libc() -> Any:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
