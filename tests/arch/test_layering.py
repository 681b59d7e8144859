"""The import directions of the architecture, checked on the source (an AST walk).

- `gateway` (outside `common` and `tools`) is the program that runs in the car. It imports
  only itself, `gateway.common`, `nmpc` and `dbc`: never the plant (`sim`), the offline tools
  (`gateway.tools`), nor the plotting and cluster libraries.
- `gateway.common` (the bus, config loading, logging, clocks, route map, enveloping filter)
  imports only itself and `dbc`, so the plant and the tools can use it without the runtime.
- `nmpc` imports only itself, `gateway.common` and `dbc`: never the plant.
- `sim` (the plant) imports only itself, `gateway.common` and `dbc`: it knows nothing of the
  controller or the tools.
- `gateway.tools` may import anything of the project.
- No import cycles between the project's modules, counting imports inside functions.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("gateway", "nmpc", "sim", "dbc")
FOREIGN_HEAVY = ("matplotlib", "distributed", "dask")

# layer -> project layers it may import
ALLOWED = {
    "runtime": {"runtime", "common", "nmpc", "dbc"},
    "common": {"common", "dbc"},
    "nmpc": {"nmpc", "common", "dbc"},
    "sim": {"sim", "common", "dbc"},
    "dbc": {"dbc"},
    "tools": {"runtime", "common", "nmpc", "sim", "dbc", "tools"},
}
HEAVY_ALLOWED = {"tools"}


def layer(module: str) -> str | None:
    """The architectural layer of a project module name, None for a foreign one."""
    parts = module.split(".")
    top = parts[0]
    if top == "gateway":
        if len(parts) > 1 and parts[1] in ("common", "tools"):
            return parts[1]
        return "runtime"
    return top if top in PACKAGES else None


def module_sources(root: Path = ROOT) -> dict[str, str]:
    """Module name -> source text of every module of the project's packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path.read_text(encoding="utf-8")
    return out


def imports_of(module: str, source: str, known: Iterable[str]) -> set[str]:
    """Every module `source` imports (top level and inside functions), resolved to the
    longest known project module or the foreign top-level name."""
    known = set(known)
    is_pkg = False
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_pkg else module.split(".")[:-1]
                pkg = pkg[:len(pkg) - node.level + 1]
                base = ".".join([*pkg, base] if base else pkg)
            names = [f"{base}.{a.name}" for a in node.names] + [base]
        for name in names:
            parts = name.split(".")
            for n in range(len(parts), 0, -1):
                cand = ".".join(parts[:n])
                if cand in known:
                    found.add(cand)
                    break
            else:
                found.add(parts[0])
    found.discard(module)
    return found


def violations(sources: Mapping[str, str]) -> list[str]:
    """Every import that breaks the layering rules, as 'importer -> imported' lines."""
    out = []
    for mod, src in sources.items():
        own = layer(mod)
        assert own is not None
        for imp in sorted(imports_of(mod, src, sources)):
            other = layer(imp)
            if other is not None and other not in ALLOWED[own]:
                out.append(f"{mod} -> {imp} ({own} may not import {other})")
            if imp in FOREIGN_HEAVY and own not in HEAVY_ALLOWED:
                out.append(f"{mod} -> {imp} (only the offline tools may import {imp})")
    return out


def cycles(sources: Mapping[str, str]) -> list[list[str]]:
    """The import cycles between project modules (strongly connected components > 1)."""
    graph = {m: sorted(i for i in imports_of(m, s, sources) if i in sources)
             for m, s in sources.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            # a package importing its own submodules is not a cycle of the architecture
            real = [c for c in comp if not any(o.startswith(c + ".") for o in comp)]
            if len(real) > 1:
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_the_project_follows_the_import_directions() -> None:
    assert violations(module_sources()) == []


def test_the_project_has_no_import_cycles() -> None:
    assert cycles(module_sources()) == []


@pytest.mark.parametrize(("module", "line"), [
    ("gateway.core", "from sim.params import PlantParams"),
    ("gateway.daemon", "import gateway.tools.demo"),
    ("gateway.safety", "import matplotlib.pyplot"),
    ("nmpc.solver", "from sim import vehicle"),
    ("sim.node", "from gateway.core import GatewayCore"),
    ("sim.road", "from nmpc.model import ModelParams"),
    ("gateway.common.codec", "from gateway.config import GatewayConfig"),
])
def test_a_forbidden_import_is_caught(module: str, line: str) -> None:
    sources = module_sources()
    sources[module] += f"\n\ndef _late() -> None:\n    {line}\n"
    assert any(v.startswith(f"{module} -> ") for v in violations(sources))


def test_a_cycle_is_caught() -> None:
    sources = module_sources()
    sources["gateway.common.e2e"] += "\nfrom gateway.common import codec\n"
    assert ["gateway.common.codec", "gateway.common.e2e"] in cycles(sources)
