"""Docstrings and comments say what the code does, not the story of how it came to be."""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

from roial_torch.presets import DEFAULT

PACKAGE = Path(__file__).resolve().parents[1] / "roial_torch"

#: Phrases that tell a story (what the code was, what changed, where it was decided) rather
#: than what the code does.
STORY = re.compile(
    r"\b(previously|formerly|used to (be|do|take|give)|the old (code|version|default|behaviou?r|API|layout|name|way)"
    r"|we (changed|replaced|removed|added|decided)|was (changed|replaced|renamed)|(issue|PR) #?\d+"
    r"|measured in (a|the|this) session|costs? what it did|before the redesign|the former)\b",
    re.IGNORECASE,
)


def texts(source: str) -> list[tuple[int, str]]:
    """``(line, text)`` of every docstring and comment of a module's source."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc is not None:
                out.append((node.body[0].lineno, doc))
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            out.append((tok.start[0], tok.string))
    return out


def story_lines(source: str) -> list[str]:
    hits = []
    for line, text in texts(source):
        for m in STORY.finditer(" ".join(text.split())):
            hits.append(f"{line}: ...{m.group(0)}...")
    return hits


def test_the_reader_finds_story_phrases_in_docstrings_and_comments_only():
    source = (
        '"""Reads a study. Previously it wrote one too."""\n'
        "def f():\n"
        '    """Costs what it did (issue 23)."""\n'
        "    x = 'previously'  # the old default was 3\n"
        "    return x  # the factor is the old factor updated\n"
    )
    assert [h.split(":")[0] for h in story_lines(source)] == ["1", "3", "3", "4"]


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_docstring_or_comment_tells_a_story(path):
    hits = story_lines(path.read_text(encoding="utf-8"))
    assert not hits, f"{path.relative_to(PACKAGE)}: say what the code does, not how it came to be:\n" + "\n".join(hits)


def test_the_comment_over_default_states_its_candidates():
    lines = (PACKAGE / "presets.py").read_text(encoding="utf-8").splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("DEFAULT = "))
    comment = []
    for line in reversed(lines[:at]):
        if not line.startswith("#:"):
            break
        comment.insert(0, line[2:].strip())
    text = " ".join(comment)
    assert DEFAULT.subset_size == 500 and f"{DEFAULT.subset_size} random" in text, text
    assert "every action" not in text, text
