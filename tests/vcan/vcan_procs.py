"""Processes of the vcan0 bench: start and stop in a process group, their environment,
the daemons' configuration files and the time-scale choice."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import pytest
from vcan_frames import DEFAULT_SCALES, PHASE_MARGIN_MS


@dataclass
class BackgroundProcess:
    """A process started in its own process group, stdout and stderr going to `log_path`."""

    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes]
    _log: IO[bytes] = field(repr=False)

    def read_log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM the whole process group, SIGKILL it after `timeout`; return the exit status."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout)
        else:
            # The leader is gone; anything it left in its group goes too.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGKILL)
        self._log.close()
        return self.proc.returncode


StartBackground = Callable[..., BackgroundProcess]


def start_process(argv: Sequence[object], log_path: Path, **kwargs: Any) -> BackgroundProcess:
    """Start `argv` in its own process group, stdout and stderr to `log_path`, no stdin."""
    args = [str(a) for a in argv]
    log = log_path.open("wb")
    proc = subprocess.Popen(
        args,
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        **kwargs,
    )
    return BackgroundProcess(args, log_path, proc, log)


def scale_choice(config: pytest.Config) -> tuple[float | None, tuple[float, ...]]:
    """(forced scale or None for auto, candidates) from the options or the environment."""
    forced = config.getoption("time_scale", default=None) or os.environ.get(
        "QUADGW_VCAN_TIME_SCALE")
    listed = config.getoption("vcan_scales", default=None) or os.environ.get("QUADGW_VCAN_SCALES")
    scales = tuple(float(x) for x in listed.split(",")) if listed else DEFAULT_SCALES
    if forced and str(forced).lower() != "auto":
        return float(forced), (float(forced),)
    return None, tuple(sorted(scales))


def write_daemon_configs(workdir: Path) -> None:
    """nmpc.yaml and passive.yaml for the bench's daemons: the packaged defaults (or the
    file named by QUADGW_VCAN_GATEWAY_CONFIG, to try a configuration on vcan0) with
    controller.kind set and, unless that file sets it, loop.phase_margin_ms =
    PHASE_MARGIN_MS."""
    import yaml

    base_path = os.environ.get("QUADGW_VCAN_GATEWAY_CONFIG")
    base: dict[str, Any] = {}
    if base_path:
        base = yaml.safe_load(Path(base_path).read_text()) or {}
    for kind in ("nmpc", "passive"):
        cfg = dict(base)
        cfg["controller"] = {**dict(base.get("controller") or {}), "kind": kind}
        cfg["loop"] = {"phase_margin_ms": PHASE_MARGIN_MS, **dict(base.get("loop") or {})}
        origin = base_path or "the packaged defaults"
        (workdir / f"{kind}.yaml").write_text(f"# quadgw run on vcan0 ({kind}): {origin}\n"
                                              + yaml.safe_dump(cfg, sort_keys=False))


def quadgw_command() -> list[str]:
    """The `quadgw` console script of this Python (the venv's), or `python -m gateway.cli`."""
    script = Path(sys.executable).with_name("quadgw")
    return [str(script)] if script.exists() else [sys.executable, "-m", "gateway.cli"]
