"""Start-up cost: what the daemon and the plant import, and MF4 traces loaded on demand.

Each case runs in a fresh interpreter (what a process of the console script sees).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

HEAVY = ("asammdf", "pandas", "scipy")


def _run(code: str, cwd: Path) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=120, cwd=cwd, check=False)
    assert out.returncode == 0, out.stderr
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_daemon_and_plant_start_without_scipy_or_asammdf(tmp_path: Path) -> None:
    got = _run(f"""
        import json, sys
        from gateway.common import mf4
        took = mf4.defer()
        import gateway.daemon, gateway.assemble, sim.realtime, sim.node
        loaded = [m for m in {HEAVY!r} if sys.modules.get(m) is not None]
        print(json.dumps({{"took": took, "loaded": loaded}}))
        """, tmp_path)
    assert got == {"took": True, "loaded": []}


def test_without_defer_python_can_loads_asammdf(tmp_path: Path) -> None:
    """The reason for `defer`: python-can's MF4 support imports asammdf at `import can`."""
    got = _run("""
        import json, sys
        import can
        print(json.dumps({"asammdf": "asammdf" in sys.modules}))
        """, tmp_path)
    assert got == {"asammdf": True}


def test_an_mf4_trace_after_defer_is_written_and_read_back(tmp_path: Path) -> None:
    got = _run("""
        import json, sys
        from gateway.common import mf4
        mf4.defer()
        import can
        from gateway.trace import TraceRecorder
        from gateway.tools.analyze import iter_frames
        before = sys.modules.get("asammdf") is not None
        rec = TraceRecorder("t.mf4")
        for k in range(5):
            rec.record(can.Message(arbitration_id=0x100 + k, data=bytes([k] * 8),
                                   is_extended_id=False, timestamp=1.0 + 0.01 * k))
        rec.stop()
        frames = [(m.arbitration_id, bytes(m.data).hex()) for m in iter_frames("t.mf4")]
        after = sys.modules.get("asammdf") is not None
        print(json.dumps({"before": before, "after": after, "deferred": mf4.deferred(),
                          "frames": frames}))
        """, tmp_path)
    assert got["before"] is False and got["after"] is True and got["deferred"] is False
    assert got["frames"] == [[0x100 + k, bytes([k] * 8).hex()] for k in range(5)]


def test_online_identification_loads_scipy_when_built(tmp_path: Path) -> None:
    """A daemon with identification pays for SciPy at start-up, not in its first fit."""
    got = _run("""
        import json, sys
        from gateway.ident import IdentSettings, OnlineIdentifier
        before = "scipy.optimize" in sys.modules
        OnlineIdentifier(IdentSettings(), 0.01)
        print(json.dumps({"before": before, "after": "scipy.optimize" in sys.modules}))
        """, tmp_path)
    assert got == {"before": False, "after": True}


def test_the_console_script_defers_mf4_for_a_plant_run(tmp_path: Path) -> None:
    """`quadgw plant` through the console script's entry point: python-can without MF4."""
    got = _run(f"""
        import json, sys
        import gateway.cli
        first = "can" in sys.modules  # the entry module must not import python-can
        rc = gateway.cli.main(["plant", "--interface", "virtual", "--channel", "imports",
                               "--duration", "0.02", "--log-level", "error"])
        print(json.dumps({{"first": first, "rc": rc,
                          "loaded": [m for m in {HEAVY!r} if sys.modules.get(m) is not None]}}))
        """, tmp_path)
    assert got == {"first": False, "rc": 0, "loaded": []}


def test_the_packaged_controller_does_not_build_the_single_shooting_graph(
        tmp_path: Path) -> None:
    """The daemon's NMPC runs the compact compiled functions; the whole graph (seconds of
    SX construction) is built only when something asks for it, such as `predict`."""
    got = _run("""
        import json
        import numpy as np
        from gateway.assemble import make_controller
        from gateway.config import load_config
        cfg = load_config()
        ctrl = make_controller(cfg, 0.01)
        rti = ctrl.solver
        built = "_graph" in vars(rti.ocp)
        rti.predict(np.zeros(rti.n_controls), *[np.zeros(s) for s in (
            rti.ocp.layout.x0.stop, rti.preview_shape, rti.n_pending)], 0.0)
        print(json.dumps({"built": built, "after_predict": "_graph" in vars(rti.ocp)}))
        """, tmp_path)
    assert got == {"built": False, "after_predict": True}
