"""Record the suggestions of the pre-redesign ROIAL (commit 9c47e3c) on fixed answer sequences.

Kept for provenance: it ran against that version's API (``method=``, ``refit_every=``, tensor
actions), which the redesigned loop no longer has; tests/loop/test_regression.py replays its
output, loop_regression.json. Run from the repository root of that commit.
"""

import json

import torch

from roial_torch.loop import ROIAL
from roial_torch.spaces import BoxSpace, Parameter, unit_grid

torch.set_num_threads(1)

def answers(n):
    # fixed, loop-independent answers: labels cycle, preferences alternate, some declined
    out = []
    for i in range(n):
        y = [2, 0, 3, 1, 4, None, 2, 3][i % 8]
        p = None if i == 0 else (["better", "worse", None, "better", "worse"][i % 5])
        out.append((y, p))
    return out

PAPER = dict(thresholds=(-0.5, -0.1, 0.3, 0.7), ordinal_noise=0.1, preference_noise=0.02,
             lengthscales=0.15, utility_noise=0.01, roi_lambda=-0.45)
cases = {
    "grid_default": (lambda: unit_grid(2, 12), dict(seed=3), 14),
    "grid_paper": (lambda: unit_grid(3, 8), dict(seed=5, **PAPER), 14),
    "grid_subset": (lambda: unit_grid(2, 20), dict(seed=1, subset_size=40), 12),
    "grid_refit": (lambda: unit_grid(2, 10), dict(seed=2, refit_every=4, **PAPER), 10),
    "grid_no_roi": (lambda: unit_grid(2, 10), dict(seed=4, roi_lambda=None), 10),
    "validation": (lambda: unit_grid(2, 9), dict(seed=6, training_trials=8, validation_trials=4), 12),
    "box": (lambda: BoxSpace([Parameter("a", 0.0, 2.0), Parameter("b", -1.0, 1.0)]), dict(seed=0, subset_size=128, lengthscales=(0.4, 0.4)), 6),
    "random": (lambda: unit_grid(2, 10), dict(seed=9, method="random"), 6),
}
out = {}
for name, (mk, kw, n) in cases.items():
    loop = ROIAL(mk(), **kw)
    rec = []
    for i, (y, p) in enumerate(answers(n)):
        s = loop.suggest()
        rec.append({"action": s.action.tolist(), "kind": s.kind, "index": s.index,
                    "acquisition_value": s.acquisition_value, "roi_fallback": s.roi_fallback,
                    "num_candidates": s.num_candidates, "num_in_roi": s.num_in_roi,
                    "predicted_label": s.predicted_label, "label": y, "preference": p})
        loop.observe(s.action, ordinal=y, preference=p)
    out[name] = {"settings": {k: v for k, v in kw.items()}, "trials": rec}
    print(name, [r["index"] for r in rec])
json.dump(out, open("tests/data/loop_regression.json", "w"), indent=1)
