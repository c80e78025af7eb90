"""The layout of the house (docs/architecture.md §2), read from the import graph.

Services meet only on keys: no module of ``services/<a>/`` imports ``services.<b>``;
only the CLI (``services/cli.py``) and the offline composition package
(``services/offline/``) chain several services. ``common/`` imports no service. No two
packages import each other, however indirectly. Cores compute and shells move data: a
core imports neither zenoh nor asyncio, not even through a module it imports (at the
top or inside a function). The graph is built from the source with ``ast``, so a test
of the rule never depends on what happens to be imported already.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support import REPO

#: the modules that may talk to the network or run an event loop
SHELLS = {
    "common.bus",
    "common.service",
    "services.cli",
    "services.up",
    "services.recorder.replay",
    "services.scenario_bridge.outbox",  # the bridge's socket writer
    "services.scenario_bridge.console",  # the console's API: asks the bus on request
}
COMPOSITION = ("services.cli", "services.offline")
FORBIDDEN_IN_CORES = {"zenoh", "asyncio", "websockets"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    files = [*(REPO / "common").rglob("*.py"), *(REPO / "services").rglob("*.py")]
    return {_module_name(p): p for p in files}


MODULES = _modules()


def _is_shell(mod: str) -> bool:
    leaf = mod.rsplit(".", 1)[-1]
    return mod in SHELLS or leaf in ("service", "__main__")


def _imported(path: Path) -> Iterator[str]:
    """Every module name an import statement anywhere in ``path`` names (absolute)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    here = _module_name(path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                pkg = here.split(".") if path.name == "__init__.py" else here.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join([*pkg, base] if base else pkg)
            yield base
            yield from (f"{base}.{a.name}" for a in node.names)  # `from pkg import module`


def _internal_edges(mod: str) -> set[str]:
    """The repository's modules that importing ``mod`` runs (its packages' __init__ too)."""
    out: set[str] = set()
    for name in _imported(MODULES[mod]):
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            prefix = ".".join(parts[:i])
            if prefix in MODULES and prefix != mod:
                out.add(prefix)
    return out


def _external(mod: str) -> set[str]:
    return {n.split(".")[0] for n in _imported(MODULES[mod])} - {"common", "services"}


GRAPH = {mod: _internal_edges(mod) for mod in MODULES}


def _package(mod: str) -> str:
    parts = mod.split(".")
    if parts[0] == "common":
        return "common"
    return ".".join(parts[:2])


def test_the_graph_is_read() -> None:
    """The graph has every service and the edges a known import makes (the test sees)."""
    assert {"services.acquisition", "services.offline", "services.scenario_bridge"} <= {
        _package(m) for m in MODULES
    }
    assert "common.game_protocol" in GRAPH["services.sim_game.game"]
    assert "services.haptics.controller" in GRAPH["services.offline.station"]


def test_no_service_imports_another() -> None:
    """Only services/cli.py and services/offline/ import several services' modules."""
    offenders = []
    for mod, deps in GRAPH.items():
        pkg = _package(mod)
        if not pkg.startswith("services.") or mod.startswith(COMPOSITION):
            continue
        for dep in deps:
            if dep.startswith("services.") and _package(dep) != pkg and dep != "services":
                offenders.append(f"{mod} -> {dep}")
    assert not offenders, "\n".join(sorted(offenders))


def test_common_imports_no_service() -> None:
    """common/ is what services share: it never imports one of them."""
    offenders = [f"{m} -> {d}" for m, deps in GRAPH.items() if m.startswith("common")
                 for d in deps if d.startswith("services")]  # fmt: skip
    assert not offenders, offenders


def test_no_package_cycle() -> None:
    """No two packages import each other, directly or through others."""
    pkgs: dict[str, set[str]] = {}
    for mod, deps in GRAPH.items():
        pkgs.setdefault(_package(mod), set()).update(
            _package(d) for d in deps if _package(d) != _package(mod)
        )
    pkgs.pop("services", None)

    def reach(start: str) -> set[str]:
        seen: set[str] = set()
        todo = [start]
        while todo:
            for nxt in pkgs.get(todo.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    cycles = sorted(p for p in pkgs if p in reach(p))
    assert not cycles, cycles


def _closure(mod: str) -> set[str]:
    seen: set[str] = set()
    todo = [mod]
    while todo:
        for dep in GRAPH[todo.pop()]:
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


CORES = sorted(m for m in MODULES if not _is_shell(m) and not m.startswith(COMPOSITION[0]))


@pytest.mark.parametrize("core", CORES)
def test_cores_reach_neither_zenoh_nor_asyncio(core: str) -> None:
    """A core imports no shell, zenoh, asyncio or websockets, directly or indirectly."""
    reached = _closure(core) | {core}
    shells = sorted(m for m in reached if _is_shell(m))
    network = sorted(set().union(*(_external(m) for m in reached)) & FORBIDDEN_IN_CORES)
    assert not shells and not network, f"{core} reaches shells {shells}, imports {network}"
