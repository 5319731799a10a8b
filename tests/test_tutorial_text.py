"""Every number the tutorials' text states is one their saved outputs print (or the code sets).

The tutorials are read as executed notebooks (JSON, nothing is run). Each number in a markdown
cell must be found, at the precision the text gives it, in

* the printed outputs (streams and plain-text results) of the code cells near it: the
  ``BEFORE`` code cells above the markdown cell and the ``AFTER`` below it (the text is about
  the outputs around it, not about any number anywhere in the notebook), or
* the source of any code cell of the notebook (a setting the text repeats: ``TRIALS = 50``), or
* the notebook's entry in ``ELSEWHERE``: the few numbers that come from outside the notebook
  (the paper, a docs page), each with where it comes from.

"At the precision the text gives it": the text's ``0.041`` matches a printed ``0.04145``
(``|0.04145 - 0.041| <= 0.0005``), ``1,369`` matches ``1369``, ``48%`` matches ``48%`` or a
printed fraction ``0.48`` (or ``0.4817``). A range ``50-60%`` is two percentages. Signs are
ignored (``9-12`` is a range, and the text writes ``-0.45`` and ``+0.5`` as the code does).
Headings, link targets, inline code, code blocks (commands, not claims) and cross-references
("tutorial 05", "Fig. 3b", "Algorithm 1") are not read.

``python tests/test_tutorial_text.py`` lists every number that is not found, notebook by
notebook, with the sentence it is in.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

TUTORIALS = Path(__file__).resolve().parents[1] / "tutorials"
NOTEBOOKS = sorted(TUTORIALS.glob("*.ipynb"))

BEFORE, AFTER = 6, 2  # code cells whose outputs a markdown cell may quote

# Numbers a tutorial's text takes from outside the notebook: {notebook stem: {number: source}}.
_PAPER_FUNCTIONS = "the paper: its simulation figures average 50 functions in 3-D"
_PAPER_IMPORTANCES = "the paper's permutation importances of its first participant, (0.20, 0.30, 0.33, 0.27)"
_COVERAGE = "docs/hyperparameter-posterior.md, coverage of the 90% intervals: laplace 0.64, metropolis 0.78"
_PAPER_3D_ROA = "docs/simulation-study.md: the true ROA of paper-3d's functions covers 6-31% of the grid"
ELSEWHERE: dict[str, dict[str, str]] = {
    "02_roial_loop_simulation": {"50": _PAPER_FUNCTIONS},
    "04_custom_acquisition": {"50": _PAPER_FUNCTIONS},
    "05_evidence_maximisation": {"0.06": "the paper's simulated c_p range, 0.02-0.06"},
    "06_analysing_a_study": {"0.20": _PAPER_IMPORTANCES, "0.30": _PAPER_IMPORTANCES, "0.33": _PAPER_IMPORTANCES,
                             "0.27": _PAPER_IMPORTANCES},
    "07_one_dimensional_illustration": {"50": _PAPER_FUNCTIONS},
    "08_reproducing_a_paper_figure": {
        "6%": _PAPER_3D_ROA, "31%": _PAPER_3D_ROA,
        "8,000": "the 20^3 grid's size, printed by the notebook's first benchmark cell, far above the text",
        "1,000": "the paper's 1,000 random test actions, and the metrics' 1,000 fixed pairs (docs/simulation-study.md)",
    },
    "09_how_noisy_is_this_participant": {"64%": _COVERAGE, "78%": _COVERAGE},
}

# A number in prose: 1,750 / 0.041 / 30 / .5, optionally 48% or 3.6x. Not part of a word or a
# name (b_1, x1, Hartmann3, 05_evidence, 3b).
_TEXT_NUMBER = re.compile(
    r"(?<![\w.,])(?P<num>\d{1,3}(?:,\d{3})+(?![\d.])|\d+(?:\.\d+)?|\.\d+)(?P<suffix>%|x(?![A-Za-z]))?(?![A-Za-z_\d])"
)
# Any number in printed output (names such as gap_1 included: their digits are harmless).
_OUTPUT_NUMBER = re.compile(r"\d{1,3}(?:,\d{3})+(?![\d.])|\d+(?:\.\d+)?(?:[eE][-+]?\d+)?|\.\d+")
_LINK_TARGET = re.compile(r"\]\([^)]*\)")
_HTML_COMMENT = re.compile(r"<!--.*?-->", re.S)
_CODE_BLOCK = re.compile(r"```.*?```", re.S)
_INLINE_CODE = re.compile(r"`[^`\n]*`")
# Cross-references, not claims: "tutorial 05", "Fig. 3b", "Figs. 3 and 5", "Algorithm 1", "issue 18".
_REFERENCE = re.compile(
    r"\b(?:[Tt]utorials?|Fig(?:ure)?s?\.?|Algorithm|[Ii]ssues?|[Ss]ections?)\s+\d+[a-z]?(?:\s*(?:,|and|-)\s*\d+[a-z]?)*"
)
_PERCENT_RANGE = re.compile(r"(\d)(?=-\d+(?:\.\d+)?%)")  # 50-60%: the 50 is a percentage too


@dataclass(frozen=True)
class Claim:
    """A number the text states: its digits as written, value and decimals."""

    text: str
    value: float
    decimals: int
    percent: bool
    context: str

    def matches(self, printed: float) -> bool:
        tol = 0.5 * 10.0 ** -self.decimals * (1 + 1e-9) + 1e-12
        candidates = (printed, printed * 100) if self.percent else (printed,)
        return any(abs(c - self.value) <= tol for c in candidates)


def _cell_text(cell: dict) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else src


def _output_text(cell: dict) -> str:
    parts = []
    for out in cell.get("outputs", []):
        if out.get("output_type") == "stream":
            parts.append(_cell_text({"source": out.get("text", "")}))
        elif out.get("output_type") in ("execute_result", "display_data"):
            plain = out.get("data", {}).get("text/plain")
            if plain is not None and "image/png" not in out.get("data", {}):
                parts.append(_cell_text({"source": plain}))
    return "\n".join(parts)


def claims(markdown: str) -> list[Claim]:
    """The numbers stated in a markdown cell (headings and link targets left out)."""
    text = _INLINE_CODE.sub(" ", _CODE_BLOCK.sub(" ", _HTML_COMMENT.sub(" ", markdown)))
    text = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    text = _PERCENT_RANGE.sub(r"\1%", _REFERENCE.sub(" ", _LINK_TARGET.sub("]", text)))
    found = []
    for m in _TEXT_NUMBER.finditer(text):
        num = m.group("num")
        digits = num.replace(",", "")
        decimals = len(digits.split(".")[1]) if "." in digits else 0
        start, end = max(0, m.start() - 60), min(len(text), m.end() + 60)
        context = " ".join(text[start:end].split())
        found.append(Claim(num + (m.group("suffix") or ""), float(digits), decimals, m.group("suffix") == "%",
                           context))
    return found


def printed_numbers(text: str) -> list[float]:
    return [float(t.replace(",", "")) for t in _OUTPUT_NUMBER.findall(text)]


def unmatched_claims(nb: dict, elsewhere: dict[str, str] | None = None) -> list[tuple[int, Claim]]:
    """``(cell index, claim)`` for every number of the markdown that nothing backs."""
    cells = nb["cells"]
    code = [i for i, c in enumerate(cells) if c["cell_type"] == "code"]
    sources = printed_numbers("\n".join(_cell_text(cells[i]) for i in code))
    elsewhere = elsewhere or {}
    missing = []
    for i, cell in enumerate(cells):
        if cell["cell_type"] != "markdown":
            continue
        above = [j for j in code if j < i][-BEFORE:]
        below = [j for j in code if j > i][:AFTER]
        outputs = printed_numbers("\n".join(_output_text(cells[j]) for j in above + below))
        for claim in claims(_cell_text(cell)):
            if claim.text in elsewhere or claim.text.rstrip("%x") in elsewhere:
                continue
            if any(claim.matches(v) for v in outputs) or any(claim.matches(v) for v in sources):
                continue
            missing.append((i, claim))
    return missing


def stale_claims(saved: dict, fresh: dict, elsewhere: dict[str, str] | None = None) -> list[tuple[int, Claim]]:
    """``(cell index, claim)`` for every number of the text that the saved outputs back and the
    outputs of a fresh run of the same notebook (``fresh``, executed now) do not: the saved
    outputs, and the prose, are older than the code's results."""
    backed_before = set(unmatched_claims(saved, elsewhere))
    return [m for m in unmatched_claims(fresh, elsewhere) if m not in backed_before]


def _read(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


# ---------------------------------------------------------------------- the tutorials
def test_there_are_notebooks_to_read():
    assert len(NOTEBOOKS) >= 8


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_every_number_in_the_text_is_printed(notebook):
    missing = unmatched_claims(_read(notebook), ELSEWHERE.get(notebook.stem))
    assert not missing, f"{notebook.name}: numbers in the text that no nearby output prints:\n" + "\n".join(
        f"  cell {i}: {c.text!r} in '...{c.context}...'" for i, c in missing
    )


def test_every_elsewhere_number_is_still_in_its_notebook():
    """An ELSEWHERE entry the text no longer states is stale: remove it."""
    for stem, numbers in ELSEWHERE.items():
        (path,) = [p for p in NOTEBOOKS if p.stem == stem]
        stated = {c.text for cell in _read(path)["cells"] if cell["cell_type"] == "markdown"
                  for c in claims(_cell_text(cell))}
        stated |= {t.rstrip("%x") for t in stated}
        assert set(numbers) <= stated, f"{stem}: {set(numbers) - stated} no longer in the text"


def test_saved_figures_are_at_least_100_dpi():
    """Every PNG saved in a tutorial declares at least 100 dots per inch (its pHYs chunk)."""
    import base64
    import struct

    for path in NOTEBOOKS:
        for k, cell in enumerate(_read(path)["cells"]):
            for out in cell.get("outputs", []):
                png = out.get("data", {}).get("image/png")
                if png is None:
                    continue
                data = base64.b64decode(png if isinstance(png, str) else "".join(png))
                at, dpi = 8, None
                while at < len(data):
                    (size,) = struct.unpack(">I", data[at:at + 4])
                    if data[at + 4:at + 8] == b"pHYs":
                        x, _, unit = struct.unpack(">IIB", data[at + 8:at + 17])
                        dpi = x * 0.0254 if unit == 1 else None
                    at += 12 + size
                assert dpi is not None and dpi >= 99.5, f"{path.name} cell {k}: a figure at {dpi} dpi"


# ---------------------------------------------------------------------- the check itself
def _notebook(*cells: tuple[str, str, str]) -> dict:
    """A notebook of ``(kind, source, printed output)`` cells."""
    out = []
    for kind, source, printed in cells:
        cell = {"cell_type": kind, "source": source, "metadata": {}}
        if kind == "code":
            cell["outputs"] = [{"output_type": "stream", "name": "stdout", "text": printed}] if printed else []
        out.append(cell)
    return {"cells": out, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}


def test_a_number_no_output_prints_is_caught():
    nb = _notebook(
        ("code", "TRIALS = 50\nprint(error)", "label error 0.04145 after 50 trials; 1369 of 1750 in the ROI\n"),
        ("markdown", "After 50 trials the error is 0.041 and 1,369 of 1,750 gaits are in the ROI (78%).", ""),
    )
    (missing,) = unmatched_claims(nb)
    assert missing[1].text == "78%"
    nb["cells"][0]["outputs"][0]["text"] += "share 0.7823\n"
    assert unmatched_claims(nb) == []  # 78% is the printed fraction 0.7823
    nb["cells"][1]["source"] = "The error is 0.05 (the table: 0.04145)."  # 0.05 is not 0.04145 to 2 decimals
    assert [c.text for _, c in unmatched_claims(nb)] == ["0.05"]
    nb["cells"][1]["source"] = "The error is 0.04 and 3 of 12 pairs are covered."
    assert [c.text for _, c in unmatched_claims(nb)] == ["3", "12"]


def test_numbers_are_read_as_prose_writes_them():
    texts = [c.text for c in claims(
        "# 4. A heading\n$b_1 = -0.5$, x1 and Hartmann3, `gap_1/c_o` 9-12 [5-22], 3.6x apart, 1,750 gaits, "
        "(0.20, 0.30), [tutorial 05](05_evidence_maximisation.ipynb), 64% of 90% intervals, 50-60% equal, "
        "`max_actions=400`, \n```\nroial sweep --workers 8\n```\nTutorial 07 and the paper's Figs. 3 and 5, Fig. 1b."
    )]
    assert texts == ["0.5", "9", "12", "5", "22", "3.6x", "1,750", "0.20", "0.30", "64%", "90%", "50%", "60%"]


def test_a_fresh_run_that_prints_other_numbers_than_the_text_is_caught():
    # tutorial 02's case: the text quoted 0.229 / 0.235, a run of its code printed 0.246 / 0.246
    saved = _notebook(("code", "print(errors)", "ROIAL: final label error 0.229, random 0.235; 383 in the ROI\n"),
                      ("markdown", "The error after 60 trials: 0.229 against 0.235; 383 actions in the ROI.", ""))
    fresh = json.loads(json.dumps(saved))
    assert stale_claims(saved, fresh) == []
    fresh["cells"][0]["outputs"][0]["text"] = "ROIAL: final label error 0.246, random 0.246; 408 in the ROI\n"
    assert [c.text for _, c in stale_claims(saved, fresh)] == ["0.229", "0.235", "383"]
    fresh["cells"][0]["outputs"][0]["text"] = "ROIAL: final label error 0.2291, random 0.2347; 383 in the ROI\n"
    assert stale_claims(saved, fresh) == []  # the same at the text's precision


def test_only_nearby_outputs_back_a_claim():
    far = [("code", "x = 1", "ROIAL error 0.417\n")] + [("code", "y = 2", "")] * BEFORE
    nb = _notebook(*far, ("markdown", "The error is 0.417.", ""))
    assert [c.text for _, c in unmatched_claims(nb)] == ["0.417"]
    assert unmatched_claims(nb, {"0.417": "the paper's Table 1"}) == []


if __name__ == "__main__":
    failed = 0
    for path in NOTEBOOKS:
        for i, c in unmatched_claims(_read(path), ELSEWHERE.get(path.stem)):
            failed += 1
            print(f"{path.stem} cell {i}: {c.text!r} in '...{c.context}...'")
    print(f"{failed} numbers not found")
    sys.exit(1 if failed else 0)
