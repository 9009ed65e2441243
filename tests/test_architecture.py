"""The house's rules, read from the source (issue #21): no import cycle, the core knows no domain.

Every ``import`` of every module of ``orchestrator`` is read with :mod:`ast`, at any depth
(an import inside a function is a dependency too), except those under ``if TYPE_CHECKING:``
(type hints only, never executed). From them:

* the graph of the project's modules has no cycle;
* no module of ``orchestrator.core`` imports ``orchestrator.auv``, ``orchestrator.study``,
  ``orchestrator.interop``, the front ends (``cli``, ``api``, ``run``) or the AUV components;
  of ``fmus`` it may import only ``fmus.python_host`` (pythonfmu's interpreter hygiene, which
  any host of pythonfmu FMUs needs);
* every module opens with a docstring saying what it is for.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, Iterator, List, Set

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("orchestrator", "components", "fmus")
CORE = "orchestrator.core"
CORE_MAY_IMPORT = ("orchestrator.core", "fmus.python_host")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> Dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if "bundled" not in path.parts:
                found[_module_name(path)] = path
    return found


MODULES = _modules()


def _type_checking_nodes(tree: ast.AST) -> Set[int]:
    """ids of the nodes inside ``if TYPE_CHECKING:`` blocks."""
    skip: Set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            for child in node.body:
                skip.update(id(n) for n in ast.walk(child))
    return skip


def _imports(name: str, path: Path) -> Iterator[str]:
    """The project modules ``name`` imports (resolved to the longest known module name)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_nodes(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        targets: List[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        for target in targets:
            parts = target.split(".")
            for n in range(len(parts), 0, -1):
                candidate = ".".join(parts[:n])
                if candidate in MODULES:
                    if candidate != name:
                        yield candidate
                    break


GRAPH = {name: sorted(set(_imports(name, path))) for name, path in MODULES.items()}


def _cycle() -> List[str]:
    """One import cycle as a list of modules, or []."""
    state: Dict[str, int] = {}
    stack: List[str] = []

    def visit(node: str) -> List[str]:
        state[node] = 1
        stack.append(node)
        for dep in GRAPH.get(node, ()):
            if dep.startswith(node + ".") or node.startswith(dep + "."):
                continue  # a package and its own modules (an __init__ importing them)
            if state.get(dep) == 1:
                return stack[stack.index(dep):] + [dep]
            if dep not in state:
                found = visit(dep)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return []

    for node in sorted(GRAPH):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return []


def test_the_reader_sees_the_imports():
    """The graph is not empty by mistake: known edges are found (lazy imports included)."""
    assert "orchestrator.core.master" in GRAPH["orchestrator.run"]
    assert "orchestrator.auv.metrics" in GRAPH["orchestrator.run"]
    assert "orchestrator.core.scenario" in GRAPH["orchestrator.auv.verdict"]
    assert "fmus.python_host" in GRAPH["orchestrator.core.signals"]
    # an import under TYPE_CHECKING is not an edge: the observer interface names the master
    assert "orchestrator.core.master" not in GRAPH["orchestrator.core.observer"]


def test_the_import_graph_has_no_cycle():
    assert _cycle() == []


def test_a_cycle_would_be_found(monkeypatch):
    """The cycle finder itself: an added back edge is reported."""
    monkeypatch.setitem(GRAPH, "orchestrator.core.observer",
                        GRAPH["orchestrator.core.observer"] + ["orchestrator.core.master"])
    cycle = _cycle()
    assert cycle and cycle[0] == cycle[-1]
    assert {"orchestrator.core.master", "orchestrator.core.observer"} <= set(cycle)


@pytest.mark.parametrize("name", sorted(n for n in MODULES if n.startswith(CORE)))
def test_the_core_imports_no_domain(name):
    outside = [d for d in GRAPH[name]
               if not any(d == a or d.startswith(a + ".") for a in CORE_MAY_IMPORT)]
    assert outside == [], f"{name} imports {outside}"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_says_what_it_is_for(name):
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    doc = ast.get_docstring(tree)
    assert doc and len(doc.split()) >= 5, f"{name}: no module docstring"
