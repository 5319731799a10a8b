"""Every notebook in tutorials/ runs top to bottom without an error (in a temporary copy).

The notebooks run in their quick mode (``ROIAL_TUTORIAL_QUICK=1`` in the kernel's
environment: fewer trials, seeds and answers), so that the suite stays fast; the outputs saved
in the notebooks come from full mode (``python tutorials/execute.py``).
"""

import os
import shutil
from pathlib import Path

import pytest

TUTORIALS = Path(__file__).resolve().parents[1] / "tutorials"
NOTEBOOKS = sorted(TUTORIALS.glob("*.ipynb"))
CELL_TIMEOUT = 120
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
