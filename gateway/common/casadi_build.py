"""Compile CasADi functions to C once, cache the shared objects, fall back to interpretation.

Used by the NMPC (prediction, residuals, Jacobians) and by the plant (its integrator step):
a function is generated and compiled the first time its settings are seen, keyed on a hash
of the generated C source, and loaded from the cache afterwards. Where no C compiler is
available the interpreted function is returned and a warning is logged once.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

from gateway.common.log import progress

_LOG = logging.getLogger("quadgw.build")
_WARNED: set[str] = set()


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
        if not so_path.exists():
            cache.mkdir(parents=True, exist_ok=True)
            tmp_so = cache / f".{so_path.name}.{os.getpid()}.tmp"
            cmd = [cc, "-O2", "-fPIC", "-shared", str(src_path), "-o", str(tmp_so), "-lm"]
            progress(f"compiling {fn.name()} to C ({len(source) // 1024} kB; once, then "
                     f"cached in {cache}) ...")
            t0 = time.monotonic()
            try:
                subprocess.run(cmd, check=True, capture_output=True, timeout=600)
            except (OSError, subprocess.SubprocessError) as exc:
                _warn_once(fn.name(), f"compilation failed ({exc}); using the interpreted function")
                return fn
            os.replace(tmp_so, so_path)
            progress(f"compiled {fn.name()} in {time.monotonic() - t0:.0f} s")
    try:
        return ca.external(fn.name(), str(so_path))
    except RuntimeError as exc:
        _warn_once(fn.name(), f"loading {so_path.name} failed ({exc}); interpreting instead")
        return fn


def _warn_once(name: str, text: str) -> None:
    if name not in _WARNED:
        _WARNED.add(name)
        _LOG.warning("%s: %s", name, text)
