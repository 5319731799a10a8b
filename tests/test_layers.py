"""The package's layers: each module imports only modules of its layer or below, and no circle.

Lazy imports (inside functions) count: they hide a dependency, they do not remove it.
"""

from __future__ import annotations

import ast
import pathlib

import roial_torch

#: Bottom to top (docs/architecture.md). The package's ``__init__`` holds only the version.
LAYERS = {
    "roial_torch": 0, "checks": 0, "vocabulary": 0, "presets": 0,
    "likelihoods": 1, "spaces": 1,
    "models": 2,
    "mlls": 3,
    "acquisition": 4,
    "optim": 5,
    "loop": 6,
    "studies": 7, "simulation": 7, "analysis": 7, "plotting": 7,
    "cli": 8,
}
ROOT = pathlib.Path(roial_torch.__file__).parent


def _imports() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in ROOT.rglob("*.py"):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        name = ".".join(parts)
        found = graph.setdefault(name, set())
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("roial_torch"):
                if node.module == "roial_torch":
                    found.update(f"roial_torch.{a.name}" for a in node.names if a.name != "__version__")
                else:
                    found.add(node.module)
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names if a.name.startswith("roial_torch"))
    return graph


def _layer(module: str) -> int:
    parts = module.split(".")
    return LAYERS[parts[1] if len(parts) > 1 else parts[0]]


def test_every_module_has_a_layer():
    assert {m for m in _imports() if (m.split(".") + [""])[1] not in LAYERS and m != "roial_torch"} == set()


def test_no_module_imports_a_higher_layer():
    upward = sorted(
        f"{m} -> {t}" for m, targets in _imports().items() for t in targets if _layer(t) > _layer(m)
    )
    assert upward == []


def test_no_import_circle():
    graph = _imports()
    state: dict[str, int] = {}
    circles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if t not in graph:  # an attribute imported from a package, e.g. "roial_torch.mlls"
                continue
            if state.get(t) == 1:
                circles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert circles == []
