"""Compile CasADi functions to C once, cache the shared objects, fall back to interpretation.

Used by the NMPC (prediction, residuals, Jacobians) and by the plant (its integrator step):
a function is generated and compiled the first time its settings are seen, keyed on a hash
of the generated C source, and loaded from the cache afterwards. Where no C compiler is
available the interpreted function is returned and a warning is logged once. Threads of
one process that ask for the same function compile it once (a lock per shared object);
processes that race write their own temporary files and the last rename wins.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import casadi as ca

from gateway.common.log import progress

_LOG = logging.getLogger("quadgw.build")
_WARNED: set[str] = set()
_LOCKS: dict[Path, threading.Lock] = {}
_LOCKS_GUARD = threading.Lock()


def _lock_for(path: Path) -> threading.Lock:
    with _LOCKS_GUARD:
        return _LOCKS.setdefault(path, threading.Lock())


def default_cache_dir() -> Path:
    """The per-user cache folder for compiled functions."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "quadgw" / "casadi"


def compiler() -> str | None:
    """Path of the C compiler used for code generation, or None when there is none."""
    for name in ("gcc", "cc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


def compiled(fn: ca.Function, cache_dir: Path | None = None, enable: bool = True) -> ca.Function:
    """Return `fn` compiled to a shared object (cached), or `fn` itself if that is impossible."""
    if not enable:
        return fn
    cc = compiler()
    if cc is None:
        _warn_once(fn.name(), "no C compiler found; using the interpreted CasADi function")
        return fn
    cache = cache_dir or default_cache_dir()
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{fn.name()}.c"
        gen = ca.CodeGenerator(cname, {"with_header": False})
        gen.add(fn)
        src_path = Path(gen.generate(tmp + os.sep))
        source = src_path.read_bytes()
        key = hashlib.sha256(source + str(ca.CasadiMeta.version()).encode()).hexdigest()[:16]
        so_path = cache / f"{fn.name()}_{key}.so"
        with _lock_for(so_path):
            if not so_path.exists() and not _compile(fn, cc, src_path, so_path, len(source)):
                return fn
    try:
        return ca.external(fn.name(), str(so_path))
    except RuntimeError as exc:
        _warn_once(fn.name(), f"loading {so_path.name} failed ({exc}); interpreting instead")
        return fn


def _compile(fn: ca.Function, cc: str, src_path: Path, so_path: Path, size: int) -> bool:
    """Compile `src_path` to `so_path` through a temporary file of this call's own; False
    (with a warning) when the compiler fails."""
    so_path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{so_path.name}.", suffix=".tmp",
                                    dir=so_path.parent)
    os.close(fd)
    tmp_so = Path(tmp_name)
    cmd = [cc, "-O2", "-fPIC", "-shared", str(src_path), "-o", str(tmp_so), "-lm"]
    progress(f"compiling {fn.name()} to C ({size // 1024} kB; once, then cached in "
             f"{so_path.parent}) ...")
    t0 = time.monotonic()
    try:
        subprocess.run(cmd, check=True, capture_output=True, timeout=600)
        os.chmod(tmp_so, 0o755)
        os.replace(tmp_so, so_path)
    except (OSError, subprocess.SubprocessError) as exc:
        tmp_so.unlink(missing_ok=True)
        _warn_once(fn.name(), f"compilation failed ({exc}); using the interpreted function")
        return False
    progress(f"compiled {fn.name()} in {time.monotonic() - t0:.0f} s")
    return True


def _warn_once(name: str, text: str) -> None:
    if name not in _WARNED:
        _WARNED.add(name)
        _LOG.warning("%s: %s", name, text)
