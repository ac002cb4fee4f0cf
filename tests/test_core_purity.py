"""The coordination core stays sans-I/O (STYLE practice 1).

Reads the imports of every module of robot_agent/core (so the whole graph the core can
reach through its own modules) and fails if any imports something outside a small
allow-list of pure standard-library modules: no zenoh, asyncio, time, random, threading,
socket, os, subprocess, pydantic...
"""

from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parent.parent / "robot_agent" / "core"
ALLOWED = {
    "__future__",
    "abc",
    "bisect",
    "collections",
    "dataclasses",
    "enum",
    "functools",
    "heapq",
    "itertools",
    "math",
    "typing",
}
FORBIDDEN = {"zenoh", "asyncio", "time", "random", "threading", "socket", "os", "subprocess"}


def _imports(path: Path) -> set[str]:
    mods: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                raise AssertionError(f"{path.name}: use absolute imports in the core")
            mods.add(node.module or "")
    return mods


def _graph() -> dict[str, set[str]]:
    """Each core module (every file under robot_agent/core, so every module the core can
    reach through its own imports) mapped to the outside top-level modules it imports."""
    graph: dict[str, set[str]] = {}
    for path in sorted(CORE.rglob("*.py")):
        external = {
            mod.split(".")[0]
            for mod in _imports(path)
            if mod != "robot_agent.core" and not mod.startswith("robot_agent.core.")
        }
        graph[str(path.relative_to(CORE))] = external
    return graph


def test_core_imports_only_pure_stdlib() -> None:
    graph = _graph()
    assert len(graph) >= 8, "the walk should reach every core module"
    bad = {mod: sorted(ext - ALLOWED) for mod, ext in graph.items() if ext - ALLOWED}
    assert not bad, f"core modules import non-pure modules: {bad}"


def test_forbidden_modules_are_not_allowed() -> None:
    # Guard the guard: the allow-list must never grow to admit an I/O module.
    assert not FORBIDDEN & ALLOWED


def test_walker_sees_a_forbidden_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import time\nfrom zenoh import Session\n")
    assert {"time", "zenoh"} <= _imports(bad)
