"""The import rule of docs/architecture.md, read from the source (every import statement,
at module level or inside a function: a deferred import is still a dependency).

    hil.cli  ->  hil.harness  ->  service | sim_ecu  ->  the library (the rest of hil)

Each layer imports only the layers below it; the two nodes never import each other; the
nodes' runtime never reaches the training, evaluation or simulation code.
"""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hil", "service", "sim_ecu")
APPLICATIONS = ("hil.cli", "hil.harness", "hil.__main__")
#: What a node's process must never load: training, evaluation, the simulator's runs.
OFFLINE = ("hil.model.train", "hil.model.evaluate", "hil.model.data", "hil.model.reference",
           "hil.model.report", "hil.model.plots", "hil.dataset", "hil.sim.run",
           "hil.sim.scenario")
NODE_ENTRIES = ("service.daemon", "service.api.app", "sim_ecu.node")


def _within(module: str, prefixes: tuple[str, ...] | str) -> bool:
    prefixes = (prefixes,) if isinstance(prefixes, str) else prefixes
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def layer(module: str) -> str:
    if _within(module, "hil.cli") or module == "hil.__main__":
        return "cli"
    if _within(module, "hil.harness"):
        return "harness"
    if _within(module, "service"):
        return "service"
    if _within(module, "sim_ecu"):
        return "sim_ecu"
    return "library"


#: What each layer may import (itself included).
ALLOWED = {
    "library": {"library"},
    "service": {"service", "library"},
    "sim_ecu": {"sim_ecu", "library"},
    "harness": {"harness", "service", "sim_ecu", "library"},
    "cli": {"cli", "harness", "service", "sim_ecu", "library"},
}


def modules(root: Path) -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            name = ".".join(path.relative_to(root).with_suffix("").parts)
            found[name.removesuffix(".__init__")] = path
    return found


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports (``from a import b`` counts ``a.b`` when that
    is a module, else ``a``)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{a.name}" for a in node.names
                         if f"{target}.{a.name}" in known)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def graph(root: Path) -> dict[str, set[str]]:
    known = modules(root)
    return {name: imports(name, path, known) for name, path in known.items()}


def violations(root: Path) -> list[str]:
    edges = graph(root)
    bad = [f"{src} imports {dst} ({layer(src)} may not import {layer(dst)})"
           for src, targets in sorted(edges.items()) for dst in sorted(targets)
           if layer(dst) not in ALLOWED[layer(src)]]
    for entry in NODE_ENTRIES:
        seen, todo, parent = {entry}, [entry], {}
        while todo:
            here = todo.pop()
            for there in edges.get(here, ()):
                if there not in seen:
                    seen.add(there)
                    parent[there] = here
                    todo.append(there)
        for reached in sorted(m for m in seen if _within(m, OFFLINE)):
            chain = [reached]
            while chain[-1] in parent:
                chain.append(parent[chain[-1]])
            bad.append(f"{entry} reaches offline code {reached}: "
                       + " <- ".join(chain))
    return bad


def test_the_source_keeps_the_import_rule():
    assert violations(ROOT) == []


def test_every_application_module_is_in_the_harness_or_the_cli():
    """A new application module at the library's root would escape the rule unseen."""
    loose = {f"hil.{n}" for n in ("demo", "bus_demo", "soak", "loop", "bench", "bench_suite",
                                  "restart")}
    assert not [m for m in modules(ROOT) if ".".join(m.split(".")[:2]) in loose]
    assert layer("hil.harness.loop.closed_loop") == "harness"
    assert layer("hil.node.inputs") == "library"


@pytest.mark.parametrize(("module", "planted", "expected"), [
    ("hil/canbus/codec.py", "import service.daemon", "library may not import service"),
    ("hil/node/align.py", "from hil.harness import demo", "library may not import harness"),
    ("sim_ecu/inputs.py", "from service.frames import OutputEncoder",
     "sim_ecu may not import service"),
    ("service/predictor.py", "from sim_ecu.modes import DamperMode",
     "service may not import sim_ecu"),
    ("hil/harness/demo.py", "from hil.cli import main", "harness may not import cli"),
    ("hil/model/runner.py", "def f():\n    from hil.model.train import train",
     "reaches offline code hil.model.train"),
])
def test_a_planted_back_import_is_found(tmp_path, module, planted, expected):
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__", "*.onnx", "*.pt"))
    target = tmp_path / module
    target.write_text(target.read_text() + "\n" + planted + "\n")
    found = violations(tmp_path)
    assert any(expected in v for v in found), found
