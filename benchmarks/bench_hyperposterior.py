"""The hyperparameter posterior: cost and accuracy of each method, coverage, and the c_p case of issue 18.

Data: the paper's 3-D benchmark (``paper-3d``, function ``k``; the paper's simulated user,
c~_o = 0.1, c~_p = 0.02), ``n`` trials at distinct random actions of the 20^3 grid, each an
ordinal label and a preference against the previous trial. The model is the library's default
(its priors: LogNormal(log 0.1, 0.5) on c_o, LogNormal(log 0.4, 0.5) on each gap,
LogNormal(log 0.02, 0.5) on c_p, LogNormal(log 0.2, 0.75) on each lengthscale).

1. **Cost and accuracy** (table 1): each method's seconds per refresh (cold: MAP search from
   the model's values; warm: from the previous refresh's mode, as a loop refreshing every 5
   trials would) and its error against a long random-walk Metropolis chain on the same exact
   density: per log-hyperparameter, the error of the mean and of the 5 % and 95 % quantiles,
   in units of the reference's standard deviation (the largest over the 8 coordinates).
2. **Coverage** (table 2): users whose truth is in the model's units (utility a GP-prior draw
   with ARD lengthscales, thresholds, c_o and c_p all drawn from the model's priors; labels and
   preferences from the model's own likelihoods): the fraction of 90 % intervals that contain
   the truth, per hyperparameter.
3. **Issue 18's c_p case** (table 3): a paper-3d user with c~_p = 0.1, 60 trials, a model started
   at c_p = 0.02: what a MAP fit and the posterior say.
4. **The default priors** (table 4): where the posterior mode of each hyperparameter falls in
   its prior on the paper's users (8 functions, 80 trials), and how much narrower the posterior is.

Run: ``python benchmarks/bench_hyperposterior.py [--functions 1] [--steps 3000] [--users 8]`` (about 40 CPU
minutes; ``--steps 0`` measures the costs without the reference, ``--skip`` leaves tables out).
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import torch

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.mlls import HyperparameterWarning, fit_hyperparameters
from roial_torch.mlls.diagnostics import prior_entry
from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters
from roial_torch.models import LaplaceConvergenceWarning, OrdinalPreferenceGP
from roial_torch.simulation import GPPriorLandscape
from roial_torch.simulation.benchmarks import get_benchmark

D = torch.float64
LABELS = ["log c_o", "log gap1", "log gap2", "log gap3", "log c_p", "log l1", "log l2", "log l3"]


def paper_data(k: int, n: int, seed: int = 0, preference_noise: float | None = None):
    bench = get_benchmark("paper-3d")
    user = bench.user(k, seed=seed, preference_noise=preference_noise)
    g = torch.Generator().manual_seed(seed)
    A = bench.evaluation_actions()
    X = A[torch.randperm(A.shape[0], generator=g)[:n]]
    labels = torch.tensor([int(user.label(x)) for x in X])
    comps = torch.tensor([[i, i - 1] if user.prefer(X[i], X[i - 1]) else [i - 1, i] for i in range(1, n)])
    return X, labels, comps


def quantile_errors(theta: torch.Tensor, reference: torch.Tensor) -> tuple[float, float, float]:
    """Largest |error| of the mean, the 5 % and the 95 % quantile, in reference standard deviations."""
    sd = reference.std(0)
    q = torch.tensor([0.05, 0.95], dtype=D)
    qa, qr = torch.quantile(theta, q, dim=0), torch.quantile(reference, q, dim=0)
    mean = ((theta.mean(0) - reference.mean(0)).abs() / sd).max().item()
    lo, hi = ((qa - qr).abs() / sd).max(-1).values.tolist()
    return mean, lo, hi


def log_theta(samples) -> torch.Tensor:
    return torch.cat([v.log() for v in samples.values.values()], -1)


def table_cost_accuracy(functions: int, steps: int) -> None:
    print("## 1. Cost per refresh and accuracy against a long Metropolis chain\n")
    print(f"reference: random-walk Metropolis, {steps} steps after 300 of warm-up, from the MAP, proposal "
          "2.38^2/D x the Laplace covariance; errors in reference standard deviations, the largest over the "
          "8 log-hyperparameters; K = 64 samples for the accuracy columns; cost in CPU seconds of this process "
          "(the machine is shared, so wall time is longer); warm: MAP search started at the mode of the "
          "refresh 5 trials earlier\n")
    print("| paper-3d function | n | method | CPU s/refresh cold | CPU s/refresh warm | density evaluations (warm) "
          "| mean err | 5% err | 95% err | diagnostics |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for k in range(functions):
        for n in (20, 40, 80):
            X, y, c = paper_data(k, n)
            model = OrdinalPreferenceGP(X, torch.arange(n), y, c)
            reference = None
            if steps > 0:  # --steps 0: the cost columns alone
                reference = sample_hyperparameters(model, 400, method="metropolis", generator=100 + k,
                                                   num_steps=steps, warmup_steps=300)
            # the warm start: the mode of a refresh 5 trials earlier
            Xp, yp, cp = X[: n - 5], y[: n - 5], c[c.max(-1).values < n - 5]
            previous = sample_hyperparameters(OrdinalPreferenceGP(Xp, torch.arange(n - 5), yp, cp), 1, generator=0)
            for method, kwargs in (("laplace", {}), ("importance", {"num_proposals": 64}),
                                   ("importance", {"num_proposals": 256})):
                t0 = time.process_time()
                cold = sample_hyperparameters(model, 64, method=method, generator=k, **kwargs)
                t1 = time.process_time()
                warm = sample_hyperparameters(model, 64, method=method, generator=k, start=previous.mode, **kwargs)
                t2 = time.process_time()
                err = quantile_errors(log_theta(cold), log_theta(reference)) if reference else (math.nan,) * 3
                diag = ", ".join(f"{a} {b:.2f}" for a, b in cold.diagnostics.items() if a != "evaluations")
                label = method if method == "laplace" else f"{method} ({kwargs['num_proposals']})"
                print(f"| {k} | {n} | {label} | {t1 - t0:.2f} | {t2 - t1:.2f} | {warm.diagnostics['evaluations']} "
                      f"| {err[0]:.2f} | {err[1]:.2f} | {err[2]:.2f} | {diag} |")
            if reference is not None:
                print(f"| {k} | {n} | reference | | | {reference.diagnostics['evaluations']} | | | | "
                      f"acceptance {reference.diagnostics['acceptance']:.2f} |")


def model_units_user(seed: int, n: int):
    """A user whose truth is a draw from the default model's priors, answering by the model's likelihoods."""
    template = OrdinalPreferenceGP(torch.zeros(1, 3, dtype=D))
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    truth = {}
    for name, module, prior, closure, _ in template.named_priors():
        if "first_threshold" in name or "outputscale" in name or "utility_noise" in name:
            continue
        value = closure(module)
        truth[name] = prior.sample(value.shape) if prior.batch_shape.numel() == 1 else prior.sample()
    c_o = truth["ordinal_likelihood.noise_prior"].reshape(1)
    gaps = truth["ordinal_likelihood.threshold_gaps_prior"].reshape(-1)
    c_p = truth["preference_likelihood.noise_prior"].reshape(1)
    ls = truth["covar_module.base_kernel.lengthscale_prior"].reshape(-1)
    b = torch.cat([torch.tensor([-0.5], dtype=D), -0.5 + gaps.cumsum(0)])
    land = GPPriorLandscape(3, lengthscale=ls.tolist(), seed=g.initial_seed())
    X = torch.rand(n, 3, generator=g, dtype=D)
    f = land(X)
    ordinal = OrdinalLikelihood(b, c_o)
    pref = PreferenceLikelihood(c_p)
    labels = ordinal(f).sample()
    first = pref(torch.stack([f[1:], f[:-1]], -1)).sample().bool()
    idx = torch.arange(1, n)
    comps = torch.where(first.unsqueeze(-1), torch.stack([idx, idx - 1], -1), torch.stack([idx - 1, idx], -1))
    true_theta = torch.cat([c_o.log(), gaps.log(), c_p.log(), ls.log()])
    return X, labels, comps, true_theta


def table_coverage(users: int, n: int, methods: list[str]) -> None:
    print(f"\n## 2. Coverage of 90% intervals, {users} users drawn from the model's priors, n = {n}\n")
    print("| method | " + " | ".join(LABELS) + " | all |")
    print("|---|" + "---|" * (len(LABELS) + 1))
    for method in methods:
        hits = torch.zeros(len(LABELS))
        for s in range(users):
            X, y, c, truth = model_units_user(1000 + s, n)
            samples = sample_hyperparameters(OrdinalPreferenceGP(X, torch.arange(n), y, c), 256, method=method,
                                             generator=s, num_proposals=256, num_steps=2560, warmup_steps=300)
            theta = log_theta(samples)
            q = torch.quantile(theta, torch.tensor([0.05, 0.95], dtype=D), dim=0)
            hits += ((q[0] <= truth) & (truth <= q[1])).double()
        cells = " | ".join(f"{h / users:.2f}" for h in hits.tolist())
        print(f"| {method} | {cells} | {hits.sum().item() / (users * len(LABELS)):.2f} |")


def table_preference_noise_case() -> None:
    print("\n## 3. Issue 18's case: paper-3d user with c~_p = 0.1, 60 trials, model started at c_p = 0.02\n")
    print("The user's c~_p and the model's c_p are in different units (the user's utility spans several units, "
          "the model's gauge fixes b_1 and the outputscale); the ratio c_p / c_o is free of the unit, and is "
          "1.0 for this user (c~_o = 0.1, c~_p = 0.1).\n")
    print("| function | MAP fit c_o, c_p (default learn) | MAP c_p / c_o | HyperparameterWarning "
          "| posterior c_p median [5%, 95%] | posterior c_p / c_o median [5%, 95%] |")
    print("|---|---|---|---|---|---|")
    q = torch.tensor([0.05, 0.5, 0.95], dtype=D)
    for k in range(4):
        X, y, c = paper_data(k, 60, preference_noise=0.1)
        model = OrdinalPreferenceGP(X, torch.arange(60), y, c)
        samples = sample_hyperparameters(model, 256, generator=k)
        cp = samples.values["preference_noise"].reshape(-1)
        ratio = cp / samples.values["ordinal_noise"].reshape(-1)
        a, r = torch.quantile(cp, q).tolist(), torch.quantile(ratio, q).tolist()
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always", HyperparameterWarning)
            values = fit_hyperparameters(model)
        said = [str(w.message) for w in record if issubclass(w.category, HyperparameterWarning)]
        print(f"| {k} | {values['ordinal_noise']:.4f}, {values['preference_noise']:.4f} "
              f"| {values['preference_noise'] / values['ordinal_noise']:.2f} | {'; '.join(said) or 'none'} "
              f"| {a[1]:.4f} [{a[0]:.4f}, {a[2]:.4f}] | {r[1]:.2f} [{r[0]:.2f}, {r[2]:.2f}] |")


def table_prior_check(functions: int, n: int) -> None:
    print(f"\n## 4. The default priors against the paper's users: prior CDF at the posterior median, n = {n}\n")
    print("Each cell: where the Laplace posterior's median (its mode) of that hyperparameter falls in the "
          "model's default prior (0.5 = the prior's median; below 0.05 or above 0.95: the data put it where "
          "the prior hardly goes). Last rows: the posterior's 90% interval width over the prior's, in log space "
          "(below 1: the data say more than the prior).\n")
    print("| paper-3d function | " + " | ".join(LABELS) + " |")
    print("|---|" + "---|" * len(LABELS))
    template = OrdinalPreferenceGP(torch.zeros(1, 3, dtype=D))
    sizes = {"ordinal_noise": 1, "threshold_gaps": 3, "preference_noise": 1, "lengthscales": 3}
    locs, scales = [], []
    for name, size in sizes.items():  # the default priors are log-normal: normal in log space
        _, prior, _ = prior_entry(template, name)
        locs.append(prior.loc.reshape(-1).expand(size))
        scales.append(prior.scale.reshape(-1).expand(size))
    loc, scale = torch.cat(locs), torch.cat(scales)
    normal = torch.distributions.Normal(loc, scale)
    ratios = []
    for k in range(functions):
        X, y, c = paper_data(k, n)
        samples = sample_hyperparameters(OrdinalPreferenceGP(X, torch.arange(n), y, c), 2, generator=k)
        cells = " | ".join(f"{v:.2f}" for v in normal.cdf(samples.mode).tolist())
        ratios.append(samples.covariance.diag().sqrt() / scale)
        print(f"| {k} | {cells} |")
    ratio = torch.stack(ratios)
    print("| width ratio, median | " + " | ".join(f"{v:.2f}" for v in ratio.median(0).values.tolist()) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--functions", type=int, default=1)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--users", type=int, default=8)
    parser.add_argument("--coverage-methods", nargs="*", default=["laplace", "importance", "metropolis"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--skip", nargs="*", default=[], choices=["cost", "coverage", "cp", "priors"])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore", LaplaceConvergenceWarning)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), float64\n")
    if "cost" not in args.skip:
        table_cost_accuracy(args.functions, args.steps)
    if "coverage" not in args.skip:
        table_coverage(args.users, 40, args.coverage_methods)
    if "cp" not in args.skip:
        table_preference_noise_case()
    if "priors" not in args.skip:
        table_prior_check(max(args.functions, 8), 80)


if __name__ == "__main__":
    main()
