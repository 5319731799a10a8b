"""The package's structure: layers, no import circle, no module looked up in ``sys.modules``,
nothing that reads the call stack.

Every ``import`` of a ``roial_torch`` module is read from the source (module level, inside
functions and under ``TYPE_CHECKING`` alike: a lazy import hides a circle from the
interpreter, not from a reader), then two rules are checked:

* **Layers.** A module imports only from its own layer or the layers below it, in this order
  (docs/architecture.md draws it): settings, vocabulary and the hyperparameters' table; likelihoods and spaces; models;
  mlls; acquisition; optimisers; the loop and the package's own ``__init__`` (which re-exports
  ``ROIAL`` and what lies below it: ``from roial_torch import ROIAL``); studies, simulation,
  analysis and plotting; the server; the CLI (``roial serve`` starts the server, so the server
  may not import the CLI).
* **No circle.** The graph of imports between files has no cycle (a package's
  ``__init__`` counts as a file).

A module taken from ``sys.modules`` (``sys.modules.get(name)``, ``sys.modules[name]``) is an
import the two rules above cannot see, so none is allowed; asking whether a module is
loaded (``"torch" in sys.modules``) is not a lookup and is allowed.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "roial_torch"

#: Each top-level part of the package and its layer (0 is the bottom).
LAYERS: dict[str, int] = {
    "": 6,  # roial_torch/__init__.py: re-exports the loop and the layers below (lazily, without torch)
    "presets": 0,
    "vocabulary": 0,
    "checks": 0,
    "hyperparameters": 0,
    "likelihoods": 1,
    "spaces": 1,
    "models": 2,
    "mlls": 3,
    "acquisition": 4,
    "optim": 5,
    "loop": 6,
    "studies": 7,
    "simulation": 7,
    "population": 7,
    "analysis": 7,
    "plotting": 7,
    "server": 8,
    "cli": 9,
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def resolve(name: str, known: dict[str, Path]) -> str | None:
    """The longest prefix of a dotted name that is a module of the package."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in known:
            return candidate
        parts.pop()
    return None


def imports_of(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            # ``from a.b import c`` imports the module a.b.c when there is one, else names of a.b.
            targets = [f"{stem}.{alias.name}" for alias in node.names] or [stem]
        for target in targets:
            if target.split(".")[0] != "roial_torch":
                continue
            resolved = resolve(target, known)
            if resolved is not None and resolved != name:
                found.add(resolved)
    return found


def layer(name: str) -> int:
    parts = name.split(".")
    top = parts[1] if len(parts) > 1 else ""
    assert top in LAYERS, f"{name}: a new part of the package; give it a layer in tests/test_structure.py"
    return LAYERS[top]


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports_of(name, path, known) for name, path in known.items()}


def test_the_reader_finds_imports_of_every_kind(tmp_path):
    # The checker itself: absolute, relative, lazy and TYPE_CHECKING imports are all edges.
    known = {"roial_torch.loop.roial": Path(), "roial_torch.models": Path(), "roial_torch.loop": Path(),
             "roial_torch.loop.refit": Path(), "roial_torch.presets": Path()}
    src = tmp_path / "roial.py"
    src.write_text(
        "from typing import TYPE_CHECKING\n"
        "from .refit import RefitPolicy\n"
        "import roial_torch.models\n"
        "if TYPE_CHECKING:\n    from roial_torch.presets import Preset\n"
        "def f():\n    from .. import loop\n",
        encoding="utf-8",
    )
    # A file named roial.py standing for roial_torch.loop.roial.
    found = imports_of("roial_torch.loop.roial", src, known)
    assert found == {"roial_torch.loop.refit", "roial_torch.models", "roial_torch.presets", "roial_torch.loop"}


def test_the_layer_rule_catches_a_low_layer_importing_the_package_front_door(tmp_path):
    # roial_torch/__init__.py re-exports ROIAL: a module below the loop that imported it (for
    # __version__, say) would depend on the loop
    known = {"roial_torch": Path(), "roial_torch.models.laplace": Path(), "roial_torch.loop": Path()}
    src = tmp_path / "laplace.py"
    src.write_text("from roial_torch import __version__\n", encoding="utf-8")
    edges = {"roial_torch.models.laplace": imports_of("roial_torch.models.laplace", src, known)}
    assert upward_imports(edges) == ["roial_torch.models.laplace (layer 2) imports roial_torch (layer 6)"]


def upward_imports(edges: dict[str, set[str]]) -> list[str]:
    return sorted(
        f"{a} (layer {layer(a)}) imports {b} (layer {layer(b)})"
        for a, targets in edges.items()
        for b in targets
        if layer(b) > layer(a)
    )


def test_no_module_imports_from_a_higher_layer():
    upward = upward_imports(graph())
    assert not upward, "imports from a higher layer:\n" + "\n".join(upward)


def test_the_layer_rule_catches_the_server_importing_the_cli(tmp_path):
    # server/app.py once imported the CLI's error descriptions: that import is an upward one
    known = {"roial_torch.server.app": Path(), "roial_torch.cli.common": Path(), "roial_torch.studies.errors": Path()}
    src = tmp_path / "app.py"
    src.write_text("from roial_torch.cli.common import describe_library_error\n"
                   "from roial_torch.studies.errors import describe_study_error\n", encoding="utf-8")
    edges = {"roial_torch.server.app": imports_of("roial_torch.server.app", src, known)}
    assert upward_imports(edges) == [
        "roial_torch.server.app (layer 8) imports roial_torch.cli.common (layer 9)"]


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a list of nodes, or ``None`` (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for root in sorted(edges):
        if state.get(root):
            continue
        path, stack = [root], [iter(sorted(edges[root]))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(edges.get(nxt, ()))))
    return None


def test_cycle_finder_finds_a_cycle_and_accepts_a_tree():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_circle():
    cycle = find_cycle(graph())
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def module_lookups(source: str) -> list[int]:
    """The lines of ``source`` that take a module out of ``sys.modules`` (any use of it but the
    right side of ``in`` / ``not in``), or import ``modules`` from ``sys``."""
    tree = ast.parse(source)
    allowed: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare) and all(isinstance(op, (ast.In, ast.NotIn)) for op in node.ops):
            allowed.update(id(c) for c in node.comparators)
    lines = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and node.attr == "modules" and isinstance(node.value, ast.Name)
                and node.value.id == "sys" and id(node) not in allowed):
            lines.append(node.lineno)
        elif isinstance(node, ast.ImportFrom) and node.module == "sys" and any(a.name == "modules" for a in node.names):
            lines.append(node.lineno)
    return sorted(lines)


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_is_looked_up_in_sys_modules(path):
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    hits = [f"{path.name}:{i}: {lines[i - 1].strip()}" for i in module_lookups(text)]
    assert not hits, "a module taken from sys.modules (import it instead):\n" + "\n".join(hits)


def test_the_sys_modules_rule_catches_a_lookup_and_allows_a_membership_test():
    # cli/common.py once reached StudyReplayError this way
    old = ('session = sys.modules.get("roial_torch.studies.session")  # loaded (with torch) if it raised\n'
           "if session is not None and isinstance(err, session.StudyReplayError):\n    pass\n")
    assert module_lookups("import sys\n" + old) == [2]
    assert module_lookups("import sys\nm = sys.modules['torch']\n") == [2]
    assert module_lookups("from sys import modules\n") == [1]
    assert module_lookups("import sys\nloaded = dict(sys.modules)\n") == [2]
    assert module_lookups("import sys\nif 'torch' not in sys.modules:\n    pass\n") == []
    assert module_lookups("import sys\nheavy = [m for m in ('torch',) if m in sys.modules]\n") == []


CALL_STACK = re.compile(r"sys\._getframe|inspect\.(stack|currentframe|getouterframes|trace)\b|\.f_back\b|"
                        r"traceback\.(extract_stack|walk_stack|format_stack|print_stack)")


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_code_reads_the_call_stack(path):
    hits = [f"{path.name}:{i}: {line.strip()}"
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if CALL_STACK.search(line)]
    assert not hits, "code that reads the call stack:\n" + "\n".join(hits)


def test_call_stack_pattern_matches_what_it_must():
    for line in ("frame = sys._getframe(1)", "for f in inspect.stack():", "f = f.f_back",
                 "traceback.extract_stack()"):
        assert CALL_STACK.search(line), line
    assert not CALL_STACK.search("inspect.signature(fn)")
