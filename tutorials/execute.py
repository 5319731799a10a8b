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

**The defaults a notebook was executed with.** A full run records in the notebook's metadata
(``metadata["roial_torch"]["defaults"]``) a fingerprint of what its outputs depend on besides its
own code: the library's defaults (:func:`library_defaults`: the presets, the named hyperparameter
policies, the built-in acquisitions, the candidate counts, the default model's priors, the
hyperparameters a posterior samples), one short hash per part. ``tests/test_tutorial_freshness.py``
fails, naming the notebook, the parts that changed and this command, when a notebook's
fingerprint is not the current one: after a change of the defaults, re-execute the notebooks
(``python tutorials/execute.py``) and rewrite the prose whose numbers changed
(``python tests/test_tutorial_text.py`` lists them).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
QUICK_VARIABLE = "ROIAL_TUTORIAL_QUICK"
#: The notebook metadata key of what :func:`execute` records.
METADATA_KEY = "roial_torch"


def _plain(value: Any) -> Any:
    """``value`` with every float at 10 significant digits (the same text on every platform)."""
    if isinstance(value, float):
        return float(f"{value:.10g}")
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def library_defaults() -> dict[str, Any]:
    """What a tutorial's outputs depend on besides its own code, as plain values by part.

    ``presets`` (every :data:`~roial_torch.presets.PRESETS` entry's settings), ``policies``
    (:data:`~roial_torch.presets.HYPERPARAMETER_POLICIES`), ``acquisitions`` (each built-in name's
    factory, options and flags), ``candidates`` (the loop's candidate and reference counts),
    ``priors`` (the registered priors of a default :class:`~roial_torch.models.OrdinalPreferenceGP`)
    and ``posterior`` (the hyperparameters a posterior samples by default).
    """
    import torch

    from roial_torch.acquisition.factory import BUILTIN
    from roial_torch.loop import candidates
    from roial_torch.mlls.hyperparameter_posterior import DEFAULT_NAMES
    from roial_torch.models import OrdinalPreferenceGP
    from roial_torch.presets import HYPERPARAMETER_POLICIES, PRESETS

    model = OrdinalPreferenceGP(torch.zeros(1, 2, dtype=torch.float64))
    priors = {name: [type(prior).__name__, {k: getattr(prior, k).tolist() for k in sorted(prior.arg_constraints)}]
              for name, _, prior, _, _ in model.named_priors()}
    acquisitions = {
        name: [getattr(factory, "__qualname__", type(factory).__name__), getattr(getattr(factory, "cls", None),
               "__name__", None), dict(getattr(factory, "options", {}) or {}), uses_roi, differentiable]
        for name, (factory, uses_roi, differentiable) in BUILTIN.items()
    }
    return _plain({
        "presets": {name: preset.to_dict() for name, preset in PRESETS.items()},
        "policies": {name: policy.to_dict() for name, policy in HYPERPARAMETER_POLICIES.items()},
        "acquisitions": acquisitions,
        "candidates": {"max_candidates": candidates.DEFAULT_MAX_CANDIDATES, "box": candidates.BOX_CANDIDATES,
                       "reference_points": candidates.REFERENCE_POINTS},
        "priors": priors,
        "posterior": list(DEFAULT_NAMES),
    })


def fingerprint(defaults: dict[str, Any] | None = None) -> dict[str, str]:
    """Part -> the first 16 hex digits of the SHA-256 of its canonical JSON (:func:`library_defaults`)."""
    defaults = library_defaults() if defaults is None else defaults
    return {part: hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:16]
            for part, value in sorted(defaults.items())}


def recorded_fingerprint(nb: Any) -> dict[str, str] | None:
    """The fingerprint a notebook's last full run recorded (``None``: none recorded)."""
    meta = nb.get("metadata", {}) if isinstance(nb, dict) else nb.metadata
    return (meta.get(METADATA_KEY) or {}).get("defaults")


def stale_parts(nb: Any, current: dict[str, str] | None = None) -> list[str]:
    """The parts of the defaults that changed since the notebook's last full run (every part
    when it recorded none); empty when it is up to date."""
    current = fingerprint() if current is None else current
    recorded = recorded_fingerprint(nb) or {}
    return sorted(part for part in set(current) | set(recorded) if recorded.get(part) != current.get(part))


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
        nb.metadata[METADATA_KEY] = {"defaults": fingerprint(),
                                     "command": f"python tutorials/execute.py tutorials/{path.name}"}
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
