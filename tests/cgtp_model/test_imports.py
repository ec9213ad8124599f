"""The import graph of cgtp_model: no cycles, and the baselines build on the model's parts, never the reverse."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "cgtp_model"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _import_graph() -> dict[str, set[str]]:
    """Module -> the cgtp_model modules it imports anywhere (module level or inside functions, TYPE_CHECKING too)."""
    files = sorted(PACKAGE.rglob("*.py"))
    modules = {_module_name(p) for p in files}
    graph: dict[str, set[str]] = {}
    for path in files:
        name = _module_name(path)
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
            for t in targets:
                if t in modules and t != name and not name.startswith(t + "."):  # skip a package's own parents
                    deps.add(t)
        graph[name] = deps
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state and (found := visit(d)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


@pytest.mark.unit
def test_cgtp_model_has_no_import_cycle() -> None:
    graph = _import_graph()
    assert "cgtp_model.losses" in graph and "cgtp_model.registry" in graph
    assert _cycle(graph) is None, " -> ".join(_cycle(graph) or [])


@pytest.mark.unit
def test_model_parts_never_import_the_baselines() -> None:
    graph = _import_graph()
    below = [m for m in graph if m in ("cgtp_model.model", "cgtp_model.losses", "cgtp_model.outputs")
             or m.startswith("cgtp_model.modules")]
    for m in below:
        bad = sorted(d for d in graph[m] if d.startswith("cgtp_model.baselines"))
        assert not bad, f"{m} imports {bad}"
