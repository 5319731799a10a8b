"""The redesigned loop makes the suggestions of the pre-redesign ``ROIAL``.

``tests/data/loop_regression.json`` holds the suggestions that ``ROIAL`` of commit 9c47e3c
(before generation strategies and acquisitions as a parameter) made on fixed answer sequences;
``tests/data/make_loop_regression.py`` is the script that recorded them with that version.

The loop is driven with the recorded actions and answers. At commit 592f92d (the redesign)
every suggestion was identical, value for value. The faster information numerics since then
(tabulated expected entropies, error below 6e-7 nats) change values by up to about 3e-7 nats
and break *exact* ties differently: with a single datapoint, candidates at the same distance
from it have the same information in exact arithmetic, and the old code's choice among them was
decided by its rounding. So a suggestion must equal the recorded one, or tie with it exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from roial_torch.acquisition import ROIInformationGain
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
    kw.setdefault("subset_size", "all")  # the default when the suggestions were recorded
    if "refit_every" in kw:
        kw["refit"] = RefitPolicy(every=kw.pop("refit_every"))
    if isinstance(kw.get("lengthscales"), list):
        kw["lengthscales"] = tuple(kw["lengthscales"])
    return kw


@pytest.mark.parametrize("case", sorted(SPACES))
def test_roial_acquisition_reproduces_the_previous_suggestions(case, monkeypatch):
    recorded = DATA[case]
    if recorded["settings"].get("refit_every"):
        # the refit learns the lengthscales: under the recorded version's prior, LogNormal(log 0.2, 0.75)
        # whatever the preset's lengthscale (the default prior is centred on the preset's since issue 27)
        import math

        from gpytorch.priors import LogNormalPrior

        import roial_torch.models.ordinal_preference_gp as gp_module

        monkeypatch.setattr(gp_module, "InverseSquaredHalfCauchyPrior", lambda ls: LogNormalPrior(math.log(0.2), 0.75))
    space = SPACES[case]()
    loop = ROIAL(space, acquisition="roial", **_arguments(recorded["settings"]))
    ties = 0
    for k, r in enumerate(recorded["trials"]):
        s = loop.suggest()
        assert s.kind == r["kind"], (case, k)
        assert s.roi_fallback == r["roi_fallback"] and s.num_candidates == r["num_candidates"], (case, k)
        assert s.num_in_roi == r["num_in_roi"] and s.predicted_label == r["predicted_label"], (case, k)
        if r["acquisition_value"] is None:
            assert s.acquisition_value is None and list(s.action) == r["action"], (case, k)
        elif case == "box":  # a continuous optimiser from the same starts
            torch.testing.assert_close(torch.tensor(s.action), torch.tensor(r["action"]), rtol=0, atol=1e-6)
            assert s.acquisition_value == pytest.approx(r["acquisition_value"], abs=1e-6), (case, k)
        else:
            # after a refit the hyperparameters agree to the fit's tolerance, the values less closely
            tol = 1e-4 if loop.refits else 1e-6
            assert s.acquisition_value == pytest.approx(r["acquisition_value"], abs=tol), (case, k)
            if list(s.action) != r["action"]:
                ties += 1
                prev = space.normalize(loop.trials[-1].as_tensor()).unsqueeze(0)
                acq = ROIInformationGain(loop.model, prev)
                U = space.normalize(torch.tensor([r["action"]], dtype=torch.float64)).unsqueeze(-2)
                with torch.no_grad():
                    value_of_recorded = float(acq(U)[0])
                assert value_of_recorded == pytest.approx(s.acquisition_value, abs=1e-12), (case, k)
        loop.observe(r["action"], ordinal=r["label"], preference=r["preference"])
    assert ties <= 2, (case, ties)
