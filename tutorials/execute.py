"""Execute every tutorial notebook in place, saving the outputs.

Usage (from the repository root, with the virtual environment active)::

    python tutorials/execute.py                 # all notebooks in tutorials/
    python tutorials/execute.py tutorials/02_roial_loop_simulation.ipynb

Needs ``nbclient``, ``nbformat`` and ``ipykernel``. Each notebook runs with its own folder
as the working directory; a cell that raises stops that notebook and the script exits 1.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def execute(path: Path, *, timeout: int = 120, save: bool = True) -> float:
    """Run ``path`` top to bottom (in its own folder) and, with ``save``, write it back."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    start = time.perf_counter()
    client = NotebookClient(
        nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    elapsed = time.perf_counter() - start
    if save:
        nbformat.write(nb, path)
    return elapsed


def main(argv: list[str]) -> int:
    paths = [Path(p) for p in argv] or sorted(HERE.glob("*.ipynb"))
    for p in paths:
        try:
            seconds = execute(p)
        except Exception as e:  # report which notebook failed, then stop
            print(f"FAILED {p}: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        print(f"executed {p} in {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
