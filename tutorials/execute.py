"""Execute every tutorial notebook in place, saving the outputs.

Usage (from the repository root, with the virtual environment active)::

    python tutorials/execute.py                 # all notebooks in tutorials/, full mode, saved
    python tutorials/execute.py tutorials/02_roial_loop_simulation.ipynb
    python tutorials/execute.py --quick         # the test suite's quick mode, timed, not saved

Needs ``nbclient``, ``nbformat`` and ``ipykernel``. Each notebook runs with its own folder
as the working directory; a cell that raises stops that notebook and the script exits 1.

Quick mode sets ``ROIAL_TUTORIAL_QUICK=1`` in the kernel's environment: the notebooks that
read it run fewer trials, seeds and answers (what ``tests/test_tutorials.py`` does). The saved
outputs are those of full mode, so ``--quick`` never writes the notebooks back.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
QUICK_VARIABLE = "ROIAL_TUTORIAL_QUICK"


def execute(path: Path, *, timeout: int = 600, save: bool = True, quick: bool = False) -> float:
    """Run ``path`` top to bottom (in its own folder) and, with ``save``, write it back."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    env = dict(os.environ)
    env.pop(QUICK_VARIABLE, None)
    if quick:
        env[QUICK_VARIABLE] = "1"
    start = time.perf_counter()
    client = NotebookClient(
        nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute(env=env)
    elapsed = time.perf_counter() - start
    if save:
        nbformat.write(nb, path)
    return elapsed


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    paths = [Path(p) for p in argv if p != "--quick"] or sorted(HERE.glob("*.ipynb"))
    total = 0.0
    for p in paths:
        try:
            seconds = execute(p, save=not quick, quick=quick)
        except Exception as e:  # report which notebook failed, then stop
            print(f"FAILED {p}: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        total += seconds
        print(f"executed {p} in {seconds:.1f} s{' (quick mode, not saved)' if quick else ''}")
    if len(paths) > 1:
        print(f"total {total:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
