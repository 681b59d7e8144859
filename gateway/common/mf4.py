"""python-can's MF4 trace support, loaded only by a process that reads or writes MF4.

`import can` imports python-can's MF4 reader and writer, and with them asammdf and
pandas: about 0.5 s of a 1.9 s daemon start-up here, and tens of seconds in the
emulated test VM of the vcan0 tier. `defer()`, called by the console script before
anything imports python-can, makes that import of asammdf fail, so that python-can loads
without MF4 (it allows for asammdf being absent). `require()`, called before an .mf4
trace is opened, undoes it and re-runs python-can's MF4 module in place: its reader and
writer classes, which python-can's `Logger` and `LogReader` already hold, then find
asammdf as if it had been imported from the start. Where asammdf is not installed,
python-can's own error stays what it was.
"""

from __future__ import annotations

import importlib
import sys

_PACKAGE = "asammdf"


def defer() -> bool:
    """Keep asammdf out of this process until `require()`; True when it took effect
    (python-can and asammdf not imported yet)."""
    if "can" in sys.modules or _PACKAGE in sys.modules:
        return False
    sys.modules[_PACKAGE] = None  # type: ignore[assignment]  # an import of it fails
    return True


def deferred() -> bool:
    """True while asammdf is kept out by `defer()` (None in `sys.modules`)."""
    return _PACKAGE in sys.modules and sys.modules[_PACKAGE] is None


def require() -> None:
    """Give python-can its MF4 reader and writer (a no-op unless `defer()` took effect)."""
    if not deferred():
        return
    del sys.modules[_PACKAGE]
    module = sys.modules.get("can.io.mf4")
    if module is not None:  # python-can was imported without asammdf: run its MF4 again
        importlib.reload(module)


def require_for(path: object) -> None:
    """`require()` when `path` names an .mf4 file."""
    if str(path).lower().endswith(".mf4"):
        require()
