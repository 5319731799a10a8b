r"""Latency benchmark for :class:`roial_torch.models.OrdinalPreferenceGP` (CPU, float64).

Measures

1. **fit**: ``OrdinalPreferenceGP(...)`` followed by ``.laplace_state()`` (construct the
   model and solve the Laplace MAP with the Newton solver), with the Newton iteration
   count; the warm-started per-trial update ``model.condition_on_feedback(x_new, ...)``
   followed by ``.laplace_state()``; and, next to it, BoTorch's ``PairwiseGP`` on the same
   preference data (construction, which finds its MAP with ``scipy.optimize.fsolve``, and
   the first ``posterior`` call, which builds its predictive factor);
2. **posterior**: mean and variance at 1e3, 1e4 and 4e4 actions through ``model.predict(X)``
   (``N x d``) and through ``model.posterior(X.unsqueeze(-2))`` (a batch of ``q = 1``
   joint posteriors, reading ``.mean`` and ``.variance``), under ``torch.no_grad()``;
3. **correctness sanity**: ``predict`` against ``posterior``, and the MAP / predictive
   mean and variance of a preference-only probit model with ``c_p = sqrt(2)`` against
   ``PairwiseGP`` (whose ``PairwiseProbitLikelihood`` is ``Phi((f_w - f_l) / sqrt(2))``).

Data (3-D, unit cube): ``n`` uniform random datapoints; the true utility is a draw from a
GP prior with a squared-exponential kernel (lengthscale 0.2, outputscale 1, random Fourier
features, :class:`roial_torch.simulation.landscapes.GPPriorLandscape`); one ordinal label
per datapoint sampled from the paper's 5-category logistic likelihood (thresholds
``(-0.5, -0.1, 0.3, 0.7)``, ``c_o = 0.1``) and one preference between each pair of
consecutive datapoints sampled from the logistic preference likelihood with ``c_p = 0.02``
(``n - 1`` comparisons). The model uses its defaults: exactly these likelihoods and an RBF
kernel with lengthscale 0.2 and outputscale 1.

Small CPU tensor ops are dominated by dispatch overhead, and with more than one intra-op
thread each op can pay a thread hand-off of several milliseconds when the other cores are
busy, so the thread count is an argument (default 1) and is printed.

Run: ``python benchmarks/bench_model.py`` (about a minute; ``--help`` for options).
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import statistics
import sys
import time
import warnings
from collections.abc import Callable

import numpy as np
import torch

import botorch
from botorch.exceptions import InputDataWarning
import gpytorch
from botorch.models import PairwiseGP
from gpytorch.kernels import RBFKernel, ScaleKernel

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.simulation.landscapes import GPPriorLandscape

DTYPE = torch.float64
DIM = 3
THRESHOLDS = (-0.5, -0.1, 0.3, 0.7)
C_O = 0.1
C_P = 0.02
LENGTHSCALE = 0.2

FIT_SIZES = (10, 30, 80, 100, 300, 1000)
POSTERIOR_SIZES = (30, 80)
NUM_ACTIONS = (1_000, 10_000, 40_000)

GOAL_FIT_N, GOAL_FIT_MS = 80, 10.0
GOAL_POST_N, GOAL_POST_ACTIONS, GOAL_POST_MS = 30, 40_000, 100.0


# ---------------------------------------------------------------------------- data
def make_data(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(X, f, labels, comparisons)``: ``n`` points, true utility, one label each, ``n - 1`` preferences."""
    gen = torch.Generator().manual_seed(seed)
    landscape = GPPriorLandscape(DIM, lengthscale=LENGTHSCALE, seed=seed + 1)
    X = torch.rand(n, DIM, dtype=DTYPE, generator=gen)
    f = landscape(X)
    ordinal = OrdinalLikelihood(torch.tensor(THRESHOLDS, dtype=DTYPE), torch.tensor(C_O, dtype=DTYPE))
    preference = PreferenceLikelihood(torch.tensor(C_P, dtype=DTYPE))
    torch.manual_seed(seed)  # torch.distributions sample from the global generator
    with torch.no_grad():
        labels = ordinal(f).sample()
        first_wins = torch.bernoulli(preference(torch.stack([f[:-1], f[1:]], -1)).probs, generator=gen).bool()
    i = torch.arange(n - 1)
    comparisons = torch.stack([torch.where(first_wins, i, i + 1), torch.where(first_wins, i + 1, i)], -1)
    return X, f, labels, comparisons


def rbf_scale_kernel() -> ScaleKernel:
    """RBF kernel, lengthscale 0.2 (all dimensions), in a ScaleKernel with outputscale 1."""
    kernel = ScaleKernel(RBFKernel(ard_num_dims=DIM)).to(DTYPE)
    kernel.base_kernel.lengthscale = torch.full((1, DIM), LENGTHSCALE, dtype=DTYPE)
    kernel.outputscale = torch.tensor(1.0, dtype=DTYPE)
    return kernel


# ---------------------------------------------------------------------------- timing
def timeit(fn: Callable[[], object], reps: int, warmup: int = 1) -> tuple[float, float]:
    """``(median, min)`` wall time of ``fn()`` in milliseconds over ``reps`` runs."""
    for _ in range(warmup):
        fn()
    gc.collect()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, min(times) * 1e3


def fmt(t: tuple[float, float]) -> str:
    med, lo = t
    digits = 2 if med < 10 else 1 if med < 1000 else 0
    return f"{med:.{digits}f} ({lo:.{digits}f})"


def fit_reps(n: int, scale: float) -> int:
    base = 40 if n <= 100 else 10 if n <= 300 else 3
    return max(1, round(base * scale))


def pairwise_reps(n: int, scale: float) -> int:
    base = 20 if n <= 100 else 5 if n <= 300 else 2
    return max(1, round(base * scale))


def posterior_reps(num: int, scale: float) -> int:
    base = 40 if num <= 1_000 else 15 if num <= 10_000 else 10
    return max(1, round(base * scale))


# ---------------------------------------------------------------------------- benchmarks
def fit_model(X, labels, comparisons) -> OrdinalPreferenceGP:
    model = OrdinalPreferenceGP(X, torch.arange(X.shape[0]), labels, comparisons)
    model.laplace_state()
    return model


def time_pairwise(X, comparisons, reps: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((median, min) construct, (median, min) construct + first posterior)`` in ms, same runs."""
    construct, total = [], []
    for rep in range(reps + 1):  # the first run is a warm-up
        gc.collect()
        t0 = time.perf_counter()
        model = PairwiseGP(X, comparisons, covar_module=rbf_scale_kernel())
        t1 = time.perf_counter()
        with torch.no_grad():
            model.posterior(X[:1]).mean
        t2 = time.perf_counter()
        if rep:
            construct.append(t1 - t0)
            total.append(t2 - t0)
    stats = lambda ts: (statistics.median(ts) * 1e3, min(ts) * 1e3)  # noqa: E731
    return stats(construct), stats(total)


def bench_fit(sizes, scale: float, pairwise: bool) -> tuple[list[str], dict]:
    header = (
        "| n | labels / comparisons | fit: construct + MAP, ms | Newton iters | "
        "update: +1 trial (warm), ms | warm iters |"
    )
    sep = "|---:|---:|---:|---:|---:|---:|"
    if pairwise:
        header += " PairwiseGP construct (MAP), ms | PairwiseGP + 1st posterior, ms |"
        sep += "---:|---:|"
    rows, results = [header, sep], {}
    for n in sizes:
        X, _, labels, comps = make_data(n + 1)
        # The model is fitted on the first n datapoints (n labels, n - 1 comparisons); the
        # update adds datapoint n with its label and its comparison with datapoint n - 1.
        Xn, labn, compn = X[:n], labels[:n], comps[: n - 1]
        reps = fit_reps(n, scale)
        t_fit = timeit(lambda: fit_model(Xn, labn, compn), reps, warmup=1)
        model = fit_model(Xn, labn, compn)
        iters = model.laplace_state().result.iterations
        assert model.laplace_state().result.converged

        def update():
            new = model.condition_on_feedback(X[n:], [n], labels[n:], comps[n - 1 :])
            return new.laplace_state()

        t_upd = timeit(update, reps, warmup=1)
        upd_iters = update().result.iterations
        row = (
            f"| {n} | {labn.numel()} / {compn.shape[0]} | {fmt(t_fit)} | {iters} | "
            f"{fmt(t_upd)} | {upd_iters} |"
        )
        results[n] = {"fit": t_fit, "update": t_upd}
        if pairwise:
            preps = pairwise_reps(n, scale)
            np.random.seed(0)  # PairwiseGP perturbs its initial guess with numpy's RNG
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", category=InputDataWarning)
                t_pc, t_pp = time_pairwise(Xn, compn, preps)
            row += f" {fmt(t_pc)} | {fmt(t_pp)} |"
            results[n]["pairwise"] = t_pp
        rows.append(row)
        print(f"  ... fit n={n} done", file=sys.stderr, flush=True)
    return rows, results


def bench_posterior(sizes, actions, scale: float) -> tuple[list[str], dict]:
    rows = [
        "| n | actions | `predict(X)` mean+var, ms | `posterior(X.unsqueeze(-2))` .mean+.variance, ms |",
        "|---:|---:|---:|---:|",
    ]
    results = {}
    gen = torch.Generator().manual_seed(1234)
    for n in sizes:
        X, _, labels, comps = make_data(n)
        model = fit_model(X, labels, comps)
        for num in actions:
            Xs = torch.rand(num, DIM, dtype=DTYPE, generator=gen)
            reps = posterior_reps(num, scale)

            def via_predict():
                return model.predict(Xs)

            def via_posterior():
                post = model.posterior(Xs.unsqueeze(-2))
                return post.mean, post.variance

            with torch.no_grad():
                t_pred = timeit(via_predict, reps, warmup=2)
                t_post = timeit(via_posterior, reps, warmup=2)
            results[(n, num)] = {"predict": t_pred, "posterior": t_post}
            rows.append(f"| {n} | {num:,} | {fmt(t_pred)} | {fmt(t_post)} |")
        print(f"  ... posterior n={n} done", file=sys.stderr, flush=True)
    return rows, results


def sanity() -> list[str]:
    lines = []
    gen = torch.Generator().manual_seed(99)
    for n in POSTERIOR_SIZES:
        X, _, labels, comps = make_data(n)
        model = fit_model(X, labels, comps)
        Xs = torch.rand(50, DIM, dtype=DTYPE, generator=gen)
        with torch.no_grad():
            mean, var = model.predict(Xs)
            post = model.posterior(Xs.unsqueeze(-2))
            dm = (post.mean.reshape(-1) - mean).abs().max().item()
            dv = (post.variance.reshape(-1) - var).abs().max().item()
        lines.append(
            f"- `predict` vs `posterior` (n = {n}, 50 random actions): "
            f"max |mean diff| = {dm:.1e}, max |variance diff| = {dv:.1e}"
        )
    # Preference-only probit model with c_p = sqrt(2) against BoTorch's PairwiseGP.
    n = 30
    X, _, _, comps = make_data(n)
    ours = OrdinalPreferenceGP(
        X,
        comparisons=comps,
        preference_likelihood=PreferenceLikelihood(torch.tensor(math.sqrt(2.0), dtype=DTYPE), link="probit"),
        covar_module=rbf_scale_kernel(),
        utility_noise=1e-12,
    )
    np.random.seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=InputDataWarning)
        theirs = PairwiseGP(X, comps, covar_module=rbf_scale_kernel())
    Xs = torch.rand(50, DIM, dtype=DTYPE, generator=gen)
    with torch.no_grad():
        d_map = (ours.utility - theirs.utility).abs().max().item()
        mean, var = ours.predict(Xs)
        post = theirs.posterior(Xs.unsqueeze(-2))
        dm = (post.mean.reshape(-1) - mean).abs().max().item()
        dv = (post.variance.reshape(-1) - var).abs().max().item()
    lines.append(
        f"- ours (probit, c_p = sqrt(2), utility_noise = 1e-12, preferences only) vs `PairwiseGP` "
        f"(n = {n}, {comps.shape[0]} comparisons): max |MAP diff| at the datapoints = {d_map:.1e}; "
        f"at 50 random actions max |mean diff| = {dm:.1e}, max |variance diff| = {dv:.1e}"
    )
    return lines


def goal_line(label: str, measured: tuple[float, float], goal_ms: float) -> str:
    med, lo = measured
    verdict = "met" if med < goal_ms else ("met by the minimum only" if lo < goal_ms else "NOT met")
    return f"- {label}: goal < {goal_ms:g} ms; measured median {med:.2f} ms (min {lo:.2f} ms) -> **{verdict}**"


# ---------------------------------------------------------------------------- main
def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    parser.add_argument(
        "--sizes", type=int, nargs="+", default=list(FIT_SIZES), help="datapoint counts for the fit table"
    )
    parser.add_argument("--posterior-sizes", type=int, nargs="+", default=list(POSTERIOR_SIZES))
    parser.add_argument("--actions", type=int, nargs="+", default=list(NUM_ACTIONS))
    parser.add_argument("--reps-scale", type=float, default=1.0, help="multiply every repetition count")
    parser.add_argument("--no-pairwise", action="store_true", help="skip BoTorch's PairwiseGP columns")
    parser.add_argument("--no-posterior", action="store_true", help="skip the posterior table")
    parser.add_argument("--no-sanity", action="store_true", help="skip the correctness checks")
    parser.add_argument(
        "--no-thread-check",
        action="store_true",
        help="skip the fit at n=80 re-measured with 2 threads (with 1 if --threads 2)",
    )
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    print("# OrdinalPreferenceGP latency benchmark\n")
    print(
        f"- torch {torch.__version__}, gpytorch {gpytorch.__version__}, botorch {botorch.__version__}, "
        f"Python {platform.python_version()}, {platform.machine()}, os.cpu_count() = {os.cpu_count()}"
    )
    print(f"- torch threads: **{torch.get_num_threads()}** (`--threads {args.threads}`); dtype float64; CPU")
    print(
        f"- data: 3-D unit cube, GP-prior utility (lengthscale {LENGTHSCALE}), one label per datapoint "
        f"(5 categories, thresholds {THRESHOLDS}, c_o = {C_O}, logit), preferences between consecutive "
        f"datapoints (c_p = {C_P}, logit); kernel RBF lengthscale {LENGTHSCALE}, outputscale 1"
    )
    print(f"- load average at start (1/5/15 min): {_loadavg()}")
    print("- every cell: median (min) wall time over repeated runs, in milliseconds\n")
    cpu_start = time.process_time()

    fit_rows, fit_res = bench_fit(args.sizes, args.reps_scale, not args.no_pairwise)
    print("## Table 1: fit latency\n")
    caption = (
        "Fit = `OrdinalPreferenceGP(...)` + `.laplace_state()` on n labels and n - 1 comparisons. "
        "Update = `condition_on_feedback(x_new, label, comparison with the previous datapoint)` + "
        "`.laplace_state()`, warm-started from the n-point model."
    )
    if not args.no_pairwise:
        caption += (
            " PairwiseGP (BoTorch) is fit on the **preference data only** (n - 1 comparisons, no labels) "
            "with its **probit** likelihood Phi((f_w - f_l)/sqrt(2)) and the same kernel "
            "(RBF lengthscale 0.2, outputscale 1): construction finds its MAP (scipy fsolve), and the first "
            "`posterior` call builds its predictive factor. It solves a different (easier: no ordinal "
            "labels, much flatter likelihood) problem, so compare orders of magnitude only."
        )
    print(caption + "\n")
    print("\n".join(fit_rows) + "\n")

    post_res = {}
    if not args.no_posterior:
        post_rows, post_res = bench_posterior(args.posterior_sizes, args.actions, args.reps_scale)
        print("## Table 2: posterior mean + variance latency\n")
        print(
            "Under `torch.no_grad()`, model already fitted (MAP cached). `predict(X)` takes `N x d`; "
            "`posterior(X.unsqueeze(-2))` builds `N` joint posteriors of `q = 1` and reads `.mean` and "
            "`.variance`.\n"
        )
        print("\n".join(post_rows) + "\n")

    print("## Goals\n")
    if GOAL_FIT_N in fit_res:
        print(goal_line(f"fit at n = {GOAL_FIT_N}", fit_res[GOAL_FIT_N]["fit"], GOAL_FIT_MS))
    key = (GOAL_POST_N, GOAL_POST_ACTIONS)
    if key in post_res:
        label = f"posterior mean + variance at {GOAL_POST_ACTIONS:,} actions, n = {GOAL_POST_N}"
        print(goal_line(label + ", `predict`", post_res[key]["predict"], GOAL_POST_MS))
        print(goal_line(label + ", `posterior`", post_res[key]["posterior"], GOAL_POST_MS))
    print()

    if not args.no_thread_check:
        other = 2 if args.threads != 2 else 1
        torch.set_num_threads(other)
        X, _, labels, comps = make_data(GOAL_FIT_N)
        t = timeit(lambda: fit_model(X, labels, comps), max(3, round(10 * args.reps_scale)), warmup=1)
        torch.set_num_threads(args.threads)
        print("## Thread sensitivity\n")
        mine = f"; with {args.threads}: {fmt(fit_res[GOAL_FIT_N]['fit'])} ms" if GOAL_FIT_N in fit_res else ""
        print(f"- fit at n = {GOAL_FIT_N} with torch threads = {other}: {fmt(t)} ms{mine}\n")

    if not args.no_sanity:
        print("## Correctness sanity\n")
        print("\n".join(sanity()) + "\n")

    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    print(
        f"Total benchmark time: {wall:.0f} s wall, {cpu:.0f} s CPU of this process "
        f"(CPU/wall = {cpu / wall:.2f}; well below 1 with 1 thread means other work took the cores); "
        f"load average at end: {_loadavg()}"
    )


def _loadavg() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except (AttributeError, OSError):
        return "n/a"


if __name__ == "__main__":
    main()
