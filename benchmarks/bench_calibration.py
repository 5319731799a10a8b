"""Calibration of the importance intervals (issue 18's acceptance): do the 90% intervals contain the truth?

Simulated participants whose truth is in the model's units: the utility is a GP-prior draw
(outputscale 1, squared-exponential with ARD lengthscales ``(0.15, 0.4, 5.0)`` in the unit cube,
so the third parameter hardly matters), the thresholds are the default model's
(``b_1 = -0.5``, gaps 0.4), ``c_o = 0.1`` and ``c_p = 0.02``, and the labels and preferences come
from the model's own (logit) likelihoods. Each answers 40 trials of the default loop
(``ROIAL(space, seed=s)``: its gauge, b_1 and the outputscale, is the truth's) on a 12^3 grid.

Then, per participant, the 90% intervals (5%-95% of ``--samples`` posterior function samples)
of the first-order and total Sobol indices and of the permutation importances (three
parameters each) are checked against the truth's value (``sobol_indices(user)``,
``permutation_importance(user)`` on the same actions and permutations), for:

- ``default``: the loop's own model (``sobol_indices(loop)``): under the default policy
  ``"learn-all"`` its model average of 8 members (the preset's lengthscales kept or learned);
- ``fixed``: the loop's query model with the preset's hyperparameters (``hyperparameters="fixed"``);
- ``laplace K=8``: the query model with ``hyperparameters="posterior"`` (8 Laplace samples of the
  posterior of every hyperparameter, lengthscales included);
- ``importance K=8``: a fully Bayesian model of 8 importance-sampling draws (64 proposals).

The hyperparameter rows: the fraction of participants whose 90% interval of ``c_o`` and of the
three gap-to-``c_o`` ratios (from 256 draws of the same posterior and seed: for ``default`` the
model average, :func:`~roial_torch.mlls.sample_model_average`) contains the truth (0.1 and
4.0). Costs are the wall seconds of one analysis call (the machine may be shared).

``--lengthscale-prior hc`` replaces the model's lengthscale prior by a half-Cauchy on the inverse lengthscale
(``benchmarks/learning_lengthscales.py``'s ``hc``: log-space tails of rate 1 instead of the default's 2),
``bp`` by its ``bp`` (rate 2 towards short lengthscales, 1 towards long ones), both centred on the preset's
lengthscale, in every model analysed (the loop's, before its first answer).

Run: ``python benchmarks/bench_calibration.py [--users 8] [--trials 40] [--samples 64] [--lengthscale-prior hc]``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import torch

from roial_torch.analysis import permutation_importance, sobol_indices
from roial_torch.loop import ROIAL
from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters, sample_model_average
from roial_torch.models import LaplaceConvergenceWarning, load_hyperparameter_samples
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.simulation.runner import run_trials
from roial_torch.spaces import unit_grid

D = torch.float64
LENGTHSCALES = (0.15, 0.4, 5.0)
THRESHOLDS = (-0.5, -0.1, 0.3, 0.7)
C_O, C_P = 0.1, 0.02


def participant(seed: int, space) -> SimulatedUser:
    land = GPPriorLandscape(3, lengthscale=LENGTHSCALES, seed=seed)
    return SimulatedUser(land, thresholds=THRESHOLDS, ordinal_noise=C_O, preference_noise=C_P, space=space,
                         seed=seed)


def covers(imp_samples: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    q = torch.quantile(imp_samples, torch.tensor([0.05, 0.95], dtype=D), dim=0)
    return ((q[0] <= truth) & (truth <= q[1])).double()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--users", type=int, default=8)
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--grid", type=int, default=12)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--lengthscale-prior", choices=("default", "hc", "bp"), default="default")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore", LaplaceConvergenceWarning)
    space = unit_grid(3, args.grid)
    S = args.samples
    modes = ("default", "fixed", "laplace K=8", "importance K=8")
    hits = {m: {"Sobol first": torch.zeros(3), "Sobol total": torch.zeros(3), "permutation": torch.zeros(3)}
            for m in modes}
    seconds = {m: 0.0 for m in modes}
    hyper = {m: torch.zeros(4) for m in ("default", "laplace K=8", "importance K=8")}
    kept = []  # the default's posterior probability of the preset's lengthscales, per participant
    loop_seconds = 0.0
    for s in range(args.users):
        user = participant(s, space)
        loop = ROIAL(space, seed=s)
        if args.lengthscale_prior != "default":
            from learning_lengthscales import set_lengthscale_prior  # the grid's priors (benchmarks/ on sys.path)

            set_lengthscale_prior(loop._setup.covar_module, args.lengthscale_prior)
        t0 = time.perf_counter()
        for _ in run_trials(loop, user, args.trials):
            pass
        loop_seconds += time.perf_counter() - t0
        model = loop.query_model  # the single model on every answer (the preset's hyperparameters)
        n = model.num_datapoints
        max_actions = (4096 - n) // (1 + 3 * 4)  # permutation_importance's default with samples
        true_sobol = sobol_indices(user)
        true_perm = permutation_importance(user, max_actions=max_actions, seed=s)
        for mode in modes:
            t0 = time.perf_counter()
            if mode == "default":
                sob = sobol_indices(loop, num_samples=S, seed=s)
                perm = permutation_importance(loop, num_samples=S, max_actions=max_actions, seed=s)
            elif mode == "importance K=8":
                fb = load_hyperparameter_samples(model, sample_hyperparameters(
                    model, 8, method="importance", generator=s))
                sob = sobol_indices(fb, space, num_samples=S, seed=s)
                perm = permutation_importance(fb, space, num_samples=S, max_actions=max_actions, seed=s)
            else:
                h = "fixed" if mode == "fixed" else "posterior"
                sob = sobol_indices(model, space, num_samples=S, hyperparameters=h, seed=s)
                perm = permutation_importance(model, space, num_samples=S, max_actions=max_actions,
                                              hyperparameters=h, seed=s)
            seconds[mode] += time.perf_counter() - t0
            hits[mode]["Sobol first"] += covers(sob.samples, true_sobol.value)
            hits[mode]["Sobol total"] += covers(sob.total_samples, true_sobol.total)
            hits[mode]["permutation"] += covers(perm.samples, true_perm.value)
        for mode in hyper:
            if mode == "default":
                policy = loop.policy
                hs = sample_model_average(model, 256, fixed_or_learned=policy.fixed_or_learned, names=policy.names,
                                          method=policy.method, generator=s)
                kept.append(hs.diagnostics["fixed_probability"])
            else:
                hs = sample_hyperparameters(model, 256, method=mode.split()[0], generator=s)
            c_o = hs.values["ordinal_noise"].reshape(-1, 1)
            ratios = hs.values["threshold_gaps"] / c_o
            gaps = torch.tensor(THRESHOLDS, dtype=D).diff()
            hyper[mode] += covers(torch.cat([c_o, ratios], -1), torch.cat([torch.tensor([C_O], dtype=D), gaps / C_O]))
        print(f"participant {s}: truth Sobol first {[round(v, 3) for v in true_sobol.value.tolist()]}, "
              f"permutation {[round(v, 3) for v in true_perm.value.tolist()]}", flush=True)
    U = args.users
    print(f"\nlengthscale prior: {args.lengthscale_prior}")
    print(f"\n{U} participants, {args.trials} trials of the default loop on a {args.grid}^3 grid "
          f"({loop_seconds / U:.1f} s a participant), {S} function samples, torch {torch.__version__}, "
          f"{torch.get_num_threads()} thread(s)\n")
    print("| hyperparameters | Sobol first x1, x2, x3 | Sobol total x1, x2, x3 | permutation x1, x2, x3 "
          "| all importances | s per analysis (Sobol + permutation) |")
    print("|---|---|---|---|---|---|")
    for mode in modes:
        cells = [", ".join(f"{v / U:.2f}" for v in hits[mode][k].tolist()) for k in hits[mode]]
        total = sum(h.sum().item() for h in hits[mode].values()) / (9 * U)
        print(f"| {mode} | {' | '.join(cells)} | {total:.2f} | {seconds[mode] / U:.2f} |")
    print("\n| posterior (256 draws) | c_o | gap1 / c_o | gap2 / c_o | gap3 / c_o |")
    print("|---|---|---|---|---|")
    for mode, h in hyper.items():
        print(f"| {mode.split()[0]} | " + " | ".join(f"{v / U:.2f}" for v in h.tolist()) + " |")
    print(f"\nThe default's posterior probability of the preset's lengthscales, per participant: "
          f"{', '.join(f'{p:.2f}' for p in kept)}")


if __name__ == "__main__":
    main()
