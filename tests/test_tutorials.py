"""Every notebook in tutorials/ runs top to bottom without an error (in a temporary copy).

The notebooks run in their quick mode (``ROIAL_TUTORIAL_QUICK=1`` in the kernel's
environment: fewer trials, seeds and answers), so that the suite stays fast; the outputs saved
in the notebooks come from full mode (``python tutorials/execute.py``).

A notebook that does not read ``ROIAL_TUTORIAL_QUICK`` runs here exactly as in full mode, so its
fresh outputs must back every number its text states that the saved outputs back
(``test_tutorial_text.stale_claims``, at the text's precision): otherwise the saved outputs and
the prose are older than what the code prints now. The other notebooks are tied to the library's
defaults by ``tests/test_tutorial_freshness.py``.
"""

import json
import os
import shutil
from pathlib import Path

import pytest

TUTORIALS = Path(__file__).resolve().parents[1] / "tutorials"
NOTEBOOKS = sorted(TUTORIALS.glob("*.ipynb"))
CELL_TIMEOUT = 300  # seconds a cell may run in quick mode (02, whose numbers are checked, has no quick mode)
QUICK_VARIABLE = "ROIAL_TUTORIAL_QUICK"


def _missing() -> str | None:
    for module in ("nbclient", "nbformat", "ipykernel"):
        try:
            __import__(module)
        except ImportError:
            return f"{module} is not installed (a dev dependency): cannot execute the tutorials"
    return None


def test_there_are_tutorials():
    assert len(NOTEBOOKS) >= 8, f"expected the tutorial notebooks in {TUTORIALS}"


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_tutorial_executes(notebook, tmp_path):
    reason = _missing()
    if reason:
        pytest.skip(reason)
    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    copy = tmp_path / notebook.name
    shutil.copy(notebook, copy)
    nb = nbformat.read(copy, as_version=4)
    client = NotebookClient(
        nb, timeout=CELL_TIMEOUT, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    try:
        client.execute(env={**os.environ, QUICK_VARIABLE: "1"})
    except CellExecutionError as e:  # the message holds the failing cell and its traceback
        pytest.fail(f"{notebook.name} failed:\n{e}")
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, f"{notebook.name}: error outputs {[(o.ename, o.evalue) for o in errors]}"
    if QUICK_VARIABLE not in notebook.read_text(encoding="utf-8"):  # this run is the full run
        from test_tutorial_text import ELSEWHERE, stale_claims

        saved = json.loads(notebook.read_text(encoding="utf-8"))
        stale = stale_claims(saved, json.loads(nbformat.writes(nb)), ELSEWHERE.get(notebook.stem))
        assert not stale, (
            f"tutorials/{notebook.name}: executed now, it no longer prints numbers its text states (the saved outputs "
            f"and the prose are stale): " + "; ".join(f"cell {i}: {c.text!r} in '...{c.context}...'" for i, c in stale)
            + f". Re-execute it: python tutorials/execute.py tutorials/{notebook.name}, then rewrite the prose "
            "(python tests/test_tutorial_text.py lists what no output backs)."
        )
