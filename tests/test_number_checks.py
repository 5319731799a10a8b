"""Integers and numbers are checked only through ``roial_torch/checks.py``.

The rule "an integer is an ``int`` that is not a ``bool``" (and its sibling for numbers) is
written once, in :mod:`roial_torch.checks`; this test reads every other module of the package
and fails on an ``isinstance`` (or ``type(x) is``) test against ``int`` or ``bool`` written by
hand. Tests against ``float`` or ``str`` alone are dispatches, not the rule, and pass.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import torch

from roial_torch.checks import as_integer, as_number

PACKAGE = Path(__file__).resolve().parents[1] / "roial_torch"
RULED = {"int", "bool", "Integral"}


def _names(node: ast.AST) -> set[str]:
    """The type names an ``isinstance`` second argument (or a ``type(x) is`` operand) names."""
    if isinstance(node, ast.Tuple):
        return set().union(*(_names(e) for e in node.elts)) if node.elts else set()
    if isinstance(node, ast.Name):
        return {node.id}
    if isinstance(node, ast.Attribute):  # numbers.Integral, builtins.int
        return {node.attr}
    return set()


def hand_written_number_checks(source: str) -> list[str]:
    """``line: code`` of each hand-written integer or bool test in ``source``."""
    tree = ast.parse(source)
    lines = source.splitlines()
    hits = []
    for node in ast.walk(tree):
        ruled = False
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in (
            "isinstance", "issubclass"
        ) and len(node.args) == 2:
            ruled = bool(_names(node.args[1]) & RULED)
        elif isinstance(node, ast.Compare) and isinstance(node.left, ast.Call) and isinstance(
            node.left.func, ast.Name
        ) and node.left.func.id == "type":
            ruled = any(isinstance(op, (ast.Is, ast.IsNot, ast.Eq, ast.NotEq)) for op in node.ops) and any(
                _names(c) & RULED for c in node.comparators
            )
        if ruled:
            hits.append(f"{node.lineno}: {lines[node.lineno - 1].strip()}")
    return sorted(set(hits))


def test_the_reader_finds_the_hand_written_patterns_and_only_them():
    source = (
        "def f(x, v, seed):\n"
        "    if isinstance(x, bool) or not isinstance(x, int):\n"
        "        raise TypeError\n"
        "    ok = isinstance(v, (int, float)) and not isinstance(v, bool)\n"
        "    exact = type(seed) is int\n"
        "    n = isinstance(seed, numbers.Integral)\n"
        "    text = isinstance(x, str) or isinstance(v, float) or isinstance(v, (str, bytes))\n"
        "    return is_integer(x)\n"
    )
    assert [h.split(":")[0] for h in hand_written_number_checks(source)] == ["2", "4", "5", "6"]


@pytest.mark.parametrize(
    "path", [p for p in sorted(PACKAGE.rglob("*.py")) if p.name != "checks.py" or p.parent != PACKAGE],
    ids=lambda p: str(p.relative_to(PACKAGE)),
)
def test_no_module_checks_integers_or_bools_by_hand(path):
    hits = hand_written_number_checks(path.read_text(encoding="utf-8"))
    assert not hits, (
        f"{path.relative_to(PACKAGE)}: integer/bool checks written by hand; use roial_torch.checks "
        "(is_integer, is_number, check_integer, check_number, as_integer, as_number):\n" + "\n".join(hits)
    )


def test_as_integer_and_as_number_read_numpy_and_torch_scalars_and_refuse_bools():
    for value, expected in ((3, 3), (np.int64(3), 3), (torch.tensor(3), 3), (torch.tensor([3]), 3)):
        assert as_integer(value) == expected and type(as_integer(value)) is int
    for value in (True, np.bool_(True), torch.tensor(True), torch.tensor([True]), 2.0, np.float64(2.0),
                  torch.tensor(2.0), torch.tensor([1, 2]), "2", None):
        assert as_integer(value) is None, value
    for value, expected in ((0.5, 0.5), (2, 2.0), (np.float32(0.5), 0.5), (torch.tensor(-0.45), -0.45)):
        assert as_number(value) == pytest.approx(expected)
    for value in (True, torch.tensor(False), np.bool_(False), "0.5", None, torch.tensor([1.0, 2.0]), 1j):
        assert as_number(value) is None, value
