"""Hyperparameter fit by Laplace evidence maximisation: time and evidence before/after.

A 3-D utility from the GP prior (lengthscale 0.15), a simulated user with the paper's
threshold fractions (5 categories, c_o = 0.1, c_p = 0.02); the model starts from the
paper's values but with c_o, c_p and the lengthscales off by 2x, and
``fit_hyperparameters`` learns c_o, the gaps, c_p and the lengthscales (b_1, outputscale,
nugget fixed).

Run: ``python benchmarks/bench_fit.py [--threads 1] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.mlls import fit_hyperparameters
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.simulation import GPPriorLandscape, SimulatedUser

D = torch.float64


def make_data(num_points: int, num_trials: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    land = GPPriorLandscape(3, lengthscale=0.15, seed=seed)
    user = SimulatedUser(land, num_categories=5, ordinal_noise=0.1, preference_noise=0.02, seed=seed)
    X = torch.rand(num_points, 3, generator=g, dtype=D)
    # trials visit the datapoints in a random order, revisiting some (num_trials >= num_points)
    visits = torch.cat([torch.randperm(num_points, generator=g), torch.randint(0, num_points, (num_trials - num_points,), generator=g)])
    labels = torch.tensor([int(user.label(X[i])) for i in visits])
    comps = []
    for a, b in zip(visits[1:].tolist(), visits[:-1].tolist()):
        if a != b:
            comps.append([a, b] if user.prefer(X[a], X[b]) else [b, a])
    return X, visits, labels, torch.tensor(comps), user


def build(X, visits, labels, comps, user):
    ordinal = OrdinalLikelihood(torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D), torch.tensor(0.2, dtype=D))
    ordinal.thresholds = ordinal.thresholds.detach() - ordinal.thresholds[0].detach() + user.thresholds[0].to(D)
    pref = PreferenceLikelihood(torch.tensor(0.04, dtype=D))
    model = OrdinalPreferenceGP(X, visits, labels, comps, ordinal_likelihood=ordinal, preference_likelihood=pref)
    model.covar_module.base_kernel.lengthscale = torch.full((1, 3), 0.3, dtype=D)
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), float64\n")
    print("| datapoints n | trials (labels / preferences) | fit time median (min) | goal | log evidence before -> after | c_o, c_p after | MAP converged |")
    print("|---|---|---|---|---|---|---|")
    for n, trials, goal in [(30, 40, 1.0), (200, 260, 5.0)]:
        times = []
        for r in range(args.repeats):
            X, visits, labels, comps, user = make_data(n, trials, seed=r)
            model = build(X, visits, labels, comps, user)
            start = time.perf_counter()
            values = fit_hyperparameters(model)
            times.append(time.perf_counter() - start)
        print(
            f"| {n} | {trials} ({labels.numel()} / {comps.shape[0]}) | {statistics.median(times):.2f} s "
            f"({min(times):.2f} s) | < {goal:g} s | {values['log_evidence_before']:.1f} -> "
            f"{values['log_evidence_after']:.1f} | {values['ordinal_noise']:.3f}, {values['preference_noise']:.3f} "
            f"| {model.laplace_state().result.converged} |"
        )
    print("\n(evidence and fitted values shown for the last repeat; true c_o = 0.1, c_p = 0.02)")


if __name__ == "__main__":
    main()
