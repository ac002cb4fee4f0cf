"""The packages sit in layers (docs/design.md, "Layers"; the contracts are in pyproject.toml).

- import-linter's contracts hold: developer tools and the lab on top; the services (the
  commander, the fault injector, the world, the router) and the drivers (the simulator, the
  agent) below them, the services independent of each other and of the core; the protocol
  below those; the core at the bottom.
- The protocol imports only the core's model and messages.
- Every module of the project is in one of the layers, so a new one cannot slip past them.
"""

from __future__ import annotations

import functools
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("robot_agent", "services", "mission_commander", "netem")


def _layers() -> list[list[str]]:
    """The layers contract of pyproject.toml, top to bottom, each as its module prefixes."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = (c for c in config["contracts"] if c["id"] == "layers")
    return [re.split(r"\s*[:|]\s*", layer.strip()) for layer in contract["layers"]]


PACKAGE_ROOTS = {"robot_agent", "services", "mission_commander", "netem"}  # their __init__s
PROTOCOL_MAY_IMPORT = {"robot_agent.core.model", "robot_agent.core.messages"}


@functools.cache
def _graph() -> grimp.ImportGraph:
    return grimp.build_graph(*PACKAGES, cache_dir=None)


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def test_import_linter_contracts_hold() -> None:
    linter = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run(
        [str(linter), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout, proc.stdout


def test_protocol_imports_only_the_cores_model_and_messages() -> None:
    graph = _graph()
    reached = {
        imported
        for module in graph.find_descendants("services.protocol")
        for imported in graph.find_modules_directly_imported_by(module)
        if _within(imported, "robot_agent")
    }
    assert reached <= PROTOCOL_MAY_IMPORT, sorted(reached - PROTOCOL_MAY_IMPORT)


def test_every_module_is_in_a_layer() -> None:
    graph = _graph()
    prefixes = [p for layer in _layers() for p in layer]
    unplaced = sorted(
        m
        for m in graph.modules
        if m.split(".")[0] in PACKAGES
        and m not in PACKAGE_ROOTS
        and not any(_within(m, p) for p in prefixes)
    )
    assert not unplaced, f"modules in no layer (add them to a layer in pyproject.toml): {unplaced}"
