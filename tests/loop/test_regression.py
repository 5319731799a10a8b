"""The redesigned loop makes exactly the suggestions of the pre-redesign ``ROIAL``.

``tests/data/loop_regression.json`` holds the suggestions that ``ROIAL`` of commit 9c47e3c
(before generation strategies and acquisitions as a parameter) made on fixed answer sequences;
``tests/data/make_loop_regression.py`` is the script that recorded them with that version.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from roial_torch.loop import ROIAL, RefitPolicy
from roial_torch.spaces import BoxSpace, Parameter, unit_grid

DATA = json.loads((Path(__file__).parent.parent / "data" / "loop_regression.json").read_text())

SPACES = {
    "grid_default": lambda: unit_grid(2, 12),
    "grid_paper": lambda: unit_grid(3, 8),
    "grid_subset": lambda: unit_grid(2, 20),
    "grid_refit": lambda: unit_grid(2, 10),
    "grid_no_roi": lambda: unit_grid(2, 10),
    "validation": lambda: unit_grid(2, 9),
    "box": lambda: BoxSpace([Parameter("a", 0.0, 2.0), Parameter("b", -1.0, 1.0)]),
}


def _arguments(settings: dict) -> dict:
    kw = dict(settings)
    if "refit_every" in kw:
        kw["refit"] = RefitPolicy(every=kw.pop("refit_every"))
    if isinstance(kw.get("lengthscales"), list):
        kw["lengthscales"] = tuple(kw["lengthscales"])
    return kw


@pytest.mark.parametrize("case", sorted(SPACES))
def test_roial_acquisition_reproduces_the_previous_suggestions(case):
    recorded = DATA[case]
    loop = ROIAL(SPACES[case](), acquisition="roial", **_arguments(recorded["settings"]))
    for k, r in enumerate(recorded["trials"]):
        s = loop.suggest()
        assert s.kind == r["kind"], (case, k)
        if case == "box":  # a continuous optimiser: equal to rounding
            torch.testing.assert_close(torch.tensor(s.action), torch.tensor(r["action"]), rtol=0, atol=1e-9)
        else:
            assert list(s.action) == r["action"], (case, k)
            assert s.index == r["index"], (case, k)
            # the same suggestion; its value to rounding (a faster solver may change the last bits)
            if r["acquisition_value"] is None:
                assert s.acquisition_value is None, (case, k)
            else:
                assert s.acquisition_value == pytest.approx(r["acquisition_value"], rel=1e-9, abs=1e-12), (case, k)
        assert s.roi_fallback == r["roi_fallback"] and s.num_candidates == r["num_candidates"], (case, k)
        assert s.num_in_roi == r["num_in_roi"] and s.predicted_label == r["predicted_label"], (case, k)
        loop.observe(s.action, ordinal=r["label"], preference=r["preference"])
