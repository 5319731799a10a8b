"""Why the default's 90% intervals of c_o miss the truth (issue 27's calibration): the same simulated
participants as ``bench_calibration.py`` (truth in the model's units: lengthscales (0.15, 0.4, 5), c_o 0.1,
gaps 0.4, c_p 0.02), each after 40 trials of the default loop, and four posteriors of c_o on the same answers:

- ``default``: the loop's model average (:func:`~roial_torch.mlls.sample_model_average`, 256 draws);
- ``noises | true ls``: the Laplace posterior of c_o, the gaps and c_p with the lengthscales at the truth's;
- ``c_o | rest true``: c_o alone, every other hyperparameter at the truth's, on a grid of 61 values of
  log c_o (the Laplace evidence plus the log prior, exact in one dimension);
- and the learned model's mode (M2: every hyperparameter learned), whose lengthscales say what the answers
  made of the irrelevant third parameter.

Run: ``python benchmarks/calibration_c_o.py [--users 8] [--trials 40]``.
"""

from __future__ import annotations

import argparse
import math
import warnings

import torch

from bench_calibration import C_O, C_P, LENGTHSCALES, THRESHOLDS, participant
from roial_torch.hyperparameters import prior_of, set_positive_values
from roial_torch.loop import ROIAL
from roial_torch.mlls import LaplaceMarginalLogLikelihood
from roial_torch.mlls.hyperparameter_posterior import (
    LogHyperparameterPosterior,
    sample_hyperparameters,
    sample_model_average,
)
from roial_torch.simulation.runner import run_trials
from roial_torch.spaces import unit_grid

D = torch.float64
NOISES = ("ordinal_noise", "threshold_gaps", "preference_noise")
Q = torch.tensor([0.05, 0.95], dtype=D)


def grid_interval(model, grid):
    """The 90% interval of c_o's 1-D posterior (the others at the model's values) on ``grid`` (log c_o)."""
    log_post = []
    for t in grid:
        set_positive_values(model, {"ordinal_noise": t.exp().reshape(1)})
        with torch.no_grad():
            evidence = LaplaceMarginalLogLikelihood(model).log_evidence_value().item()
        prior, value = prior_of(model, "ordinal_noise")
        log_post.append(evidence + prior.log_prob(value).sum().item() + t.item())  # + the Jacobian of exp
    cdf = torch.softmax(torch.tensor(log_post, dtype=D), 0).cumsum(0)
    lo, hi = torch.searchsorted(cdf, Q).clamp_max(len(grid) - 1).tolist()
    return grid[lo].exp().item(), grid[hi].exp().item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--users", type=int, default=8)
    parser.add_argument("--trials", type=int, default=40)
    args = parser.parse_args()
    torch.set_num_threads(1)
    space = unit_grid(3, 12)
    grid = torch.linspace(math.log(0.005), math.log(2.0), 61, dtype=D)
    truth = {"lengthscales": torch.tensor(LENGTHSCALES, dtype=D), "preference_noise": torch.tensor([C_P], dtype=D),
             "threshold_gaps": torch.tensor(THRESHOLDS, dtype=D).diff()}
    hits = {"default": 0, "noises | true ls": 0, "c_o | rest true": 0}
    print("| participant | default | noises given the true lengthscales | c_o alone, the rest true "
          "| learned mode: c_o, lengthscales |")
    print("|---|---|---|---|---|")
    for s in range(args.users):
        user, loop = participant(s, space), ROIAL(space, seed=s)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in run_trials(loop, user, args.trials):
                pass
        model = loop.query_model
        policy = loop.policy
        average = sample_model_average(model, 256, fixed_or_learned=policy.fixed_or_learned, names=policy.names,
                                       method=policy.method, generator=s)
        at_truth = model._copy()
        set_positive_values(at_truth, truth)
        noises = sample_hyperparameters(at_truth, 256, names=NOISES, generator=s)
        intervals = {
            "default": tuple(torch.quantile(average.values["ordinal_noise"].reshape(-1), Q).tolist()),
            "noises | true ls": tuple(torch.quantile(noises.values["ordinal_noise"].reshape(-1), Q).tolist()),
            "c_o | rest true": grid_interval(at_truth, grid),
        }
        for key, (lo, hi) in intervals.items():
            hits[key] += lo <= C_O <= hi
        post = LogHyperparameterPosterior(model, policy.names)
        mode = post.split(post.mode())
        cells = " | ".join(f"{lo:.3f}-{hi:.3f}" for lo, hi in intervals.values())
        print(f"| {s} | {cells} | {mode['ordinal_noise'].item():.3f}, "
              f"{', '.join(f'{v:.3f}' for v in mode['lengthscales'].reshape(-1).tolist())} |", flush=True)
    print(f"\n{args.users} participants, {args.trials} trials; the 90% intervals containing c_o = {C_O}: "
          + ", ".join(f"{k} {v}/{args.users}" for k, v in hits.items()))


if __name__ == "__main__":
    main()
