"""One benchmark function run on another checkout of the library, in a subprocess.

``call_in_checkout(path, script, "measure", 20)`` imports ``script`` (a benchmark file) in a fresh
interpreter whose ``PYTHONPATH`` is ``path`` (another checkout, e.g. the version before a change),
checks that ``roial_torch`` was imported from there, calls ``script``'s function with the
arguments (JSON values) on one torch thread, and returns its JSON result: the same public calls
timed on two versions in one run (``bench_mixture.py --baseline``, ``bench_learning_cost.py
--baseline``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

_WORKER = """
import json, sys, importlib.util
import torch
torch.set_num_threads(1)
spec = importlib.util.spec_from_file_location("benchmark", sys.argv[2])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
import roial_torch
assert roial_torch.__file__.startswith(sys.argv[1]), roial_torch.__file__
print(json.dumps(getattr(mod, sys.argv[3])(*json.loads(sys.argv[4]))))
"""


def call_in_checkout(path: str, script: str, function: str, *args: Any) -> Any:
    """``script.function(*args)`` with the library of the checkout at ``path``; its JSON result."""
    path = os.path.abspath(path)
    proc = subprocess.run(
        [sys.executable, "-c", _WORKER, path, os.path.abspath(script), function, json.dumps(args)],
        env=dict(os.environ, PYTHONPATH=path), cwd=path, capture_output=True, text=True, check=True,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])
