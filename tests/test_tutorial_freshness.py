"""The saved tutorials were executed with the library's current defaults.

``python tutorials/execute.py`` records in each notebook's metadata a fingerprint of the
library's defaults its outputs depend on (``tutorials/execute.py``: ``library_defaults``, one
hash per part). A notebook whose fingerprint is not the current one was executed before the
defaults changed, so its saved outputs, and the prose that quotes them, may not be what its code
prints now (tutorial 02 once said 0.229 / 0.235 after ``DEFAULT`` began to learn, where the code
printed 0.246 / 0.246). Nothing is executed here but a one-cell notebook.

The notebooks whose quick run is their full run (they do not read ``ROIAL_TUTORIAL_QUICK``) are
also compared, number by number, with what they print now: ``tests/test_tutorials.py`` executes
them and checks the numbers their text states against the fresh outputs.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import pytest

from roial_torch import presets

TUTORIALS = Path(__file__).resolve().parents[1] / "tutorials"
NOTEBOOKS = sorted(TUTORIALS.glob("*.ipynb"))


def _load_execute():
    spec = importlib.util.spec_from_file_location("tutorials_execute", TUTORIALS / "execute.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


execute = _load_execute()


def stale_message(path: Path, nb: dict, current: dict[str, str]) -> str | None:
    """Why ``nb`` (the notebook at ``path``) is stale, or ``None`` when it is up to date."""
    parts = execute.stale_parts(nb, current)
    if not parts:
        return None
    why = ("it records no fingerprint of the library's defaults" if execute.recorded_fingerprint(nb) is None else
           f"the library's defaults changed since it was executed: {', '.join(parts)}")
    return (f"tutorials/{path.name}: {why}, so its saved outputs may not be what its code prints now. Re-execute it: "
            f"python tutorials/execute.py tutorials/{path.name} (then rewrite the prose whose numbers changed: "
            "python tests/test_tutorial_text.py lists them).")


@pytest.fixture(scope="module")
def current():
    return execute.fingerprint()


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_every_notebook_was_executed_with_the_current_defaults(notebook, current):
    message = stale_message(notebook, json.loads(notebook.read_text(encoding="utf-8")), current)
    assert message is None, message


def test_the_fingerprint_catches_the_default_that_made_tutorial_02_stale(monkeypatch, current):
    # tutorial 02 was executed when DEFAULT kept the preset's hyperparameters; DEFAULT then began
    # to learn them (hyperparameters="map"), and its outputs changed
    nb = {"cells": [], "metadata": {"roial_torch": {"defaults": dict(current)}}}
    path = TUTORIALS / "02_roial_loop_simulation.ipynb"
    assert stale_message(path, nb, current) is None
    before = presets.DEFAULT.replace(hyperparameters="fixed")
    monkeypatch.setattr(presets, "PRESETS", {**presets.PRESETS, "roial": before})
    then = execute.fingerprint()
    assert execute.stale_parts({"metadata": {"roial_torch": {"defaults": then}}}, current) == ["presets"]
    message = stale_message(path, {"metadata": {"roial_torch": {"defaults": then}}}, current)
    assert message == (
        "tutorials/02_roial_loop_simulation.ipynb: the library's defaults changed since it was executed: presets, so "
        "its saved outputs may not be what its code prints now. Re-execute it: python tutorials/execute.py "
        "tutorials/02_roial_loop_simulation.ipynb (then rewrite the prose whose numbers changed: python "
        "tests/test_tutorial_text.py lists them).")
    # a policy's default, a built-in acquisition's option and a prior's scale are parts too
    monkeypatch.setattr(presets, "PRESETS", {**presets.PRESETS, "roial": presets.DEFAULT})
    policies = {**presets.HYPERPARAMETER_POLICIES, "map": dataclasses.replace(presets.HYPERPARAMETER_POLICIES["map"],
                                                                              every=5)}
    monkeypatch.setattr(presets, "HYPERPARAMETER_POLICIES", policies)
    assert "policies" in execute.stale_parts({"metadata": {"roial_torch": {"defaults": execute.fingerprint()}}},
                                             current)
    assert "records no fingerprint" in stale_message(path, {"cells": [], "metadata": {}}, current)


def test_the_fingerprint_is_plain_text_of_the_defaults():
    defaults = execute.library_defaults()
    assert set(defaults) == {"presets", "policies", "acquisitions", "candidates", "priors", "posterior"}
    assert defaults["presets"]["roial"]["hyperparameters"] == presets.DEFAULT.policy.name
    assert defaults["acquisitions"]["roi-label-error"][1:3] == ["ROIExpectedLabelErrorReduction", {"num_reference": 128}]
    assert defaults["priors"]["ordinal_likelihood.noise_prior"][0] == "LogNormalPrior"
    text = json.dumps(defaults)
    assert " at 0x" not in text  # no object addresses: the same on every machine and run


def test_a_full_run_records_the_fingerprint(tmp_path):
    for module in ("nbclient", "nbformat", "ipykernel"):
        pytest.importorskip(module)
    import nbformat

    path = tmp_path / "one_cell.ipynb"
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("print(6 * 7)")])
    nbformat.write(nb, path)
    execute.execute(path, timeout=120)
    saved = json.loads(path.read_text(encoding="utf-8"))
    assert "".join(saved["cells"][0]["outputs"][0]["text"]) == "42\n"
    assert execute.recorded_fingerprint(saved) == execute.fingerprint()
    assert saved["metadata"]["roial_torch"]["command"] == "python tutorials/execute.py tutorials/one_cell.ipynb"
    saved["metadata"].pop("roial_torch")
    path.write_text(json.dumps(saved), encoding="utf-8")
    execute.execute(path, timeout=120, save=False, quick=True)  # a quick run is not saved: nothing recorded
    assert execute.recorded_fingerprint(json.loads(path.read_text(encoding="utf-8"))) is None
