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
3. **per trial** (``--per-trial``): what the loop pays after each answer, for ``n`` from 10
   to 1,000 datapoints: ``condition_on_feedback`` (one new datapoint, its label and a
   comparison with the previous datapoint) + ``laplace_state()``, then the posterior pass
   over 8,000 candidates against the previous action (``predict_with_reference``, what the
   information gain needs; its first call builds the predictive matrix ``M``). With
   ``--baseline PATH`` the same public calls are timed, in the same run, on another
   checkout of the library (a subprocess with ``PYTHONPATH=PATH``), and the table gives
   both and their ratio; a breakdown of the current version's update follows, and
   ``--plot FILE`` draws the per-trial cost against ``n``;
4. **correctness sanity**: ``predict`` against ``posterior``, and the MAP / predictive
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

Run: ``python benchmarks/bench_model.py`` (about a minute; ``--help`` for options), and
``python benchmarks/bench_model.py --per-trial --baseline OLD_CHECKOUT --plot docs/benchmark-model-per-trial.png``
for the per-trial table (a few minutes).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import statistics
import subprocess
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


PER_TRIAL_SIZES = (10, 30, 80, 240, 500, 1000)
PER_TRIAL_CANDIDATES = 8_000


# ---------------------------------------------------------------------------- benchmarks
def per_trial_reps(n: int, scale: float) -> int:
    base = 30 if n <= 80 else 10 if n <= 240 else 5 if n <= 500 else 3
    return max(1, round(base * scale))


def per_trial_samples(n: int, reps: int) -> dict:
    """Wall times (ms) of one trial's model work after ``n`` datapoints, through public calls only.

    ``update``: ``condition_on_feedback`` + ``laplace_state()``; ``first_pass``: the first
    ``predict_with_reference`` over the candidates (it may build the predictive matrix);
    ``pass``: a later one; ``trial``: update + first pass. Works on any version of the
    library that has these calls (the baseline's worker runs it too).
    """
    X, _, labels, comps = make_data(n + 1)
    cand = torch.rand(PER_TRIAL_CANDIDATES, DIM, dtype=DTYPE, generator=torch.Generator().manual_seed(7))
    model = fit_model(X[:n], labels[:n], comps[: n - 1])
    out = {"update": [], "first_pass": [], "pass": [], "trial": []}
    for rep in range(reps + 1):  # the first repetition is a warm-up
        gc.collect()
        t0 = time.perf_counter()
        new = model.condition_on_feedback(X[n:], [n], labels[n:], comps[n - 1 :])
        state = new.laplace_state()
        t1 = time.perf_counter()
        with torch.no_grad():
            new.predict_with_reference(cand, X[n - 1])
            t2 = time.perf_counter()
            new.predict_with_reference(cand, X[n - 1])
            t3 = time.perf_counter()
        if rep:
            for key, dt in (("update", t1 - t0), ("first_pass", t2 - t1), ("pass", t3 - t2), ("trial", t2 - t0)):
                out[key].append(dt * 1e3)
    out["iterations"] = state.result.iterations
    out["factorizations"] = getattr(state.result, "factorizations", None)
    return out


_WORKER = """
import json, sys, importlib.util
import torch
torch.set_num_threads(int(sys.argv[2]))
spec = importlib.util.spec_from_file_location("bench_model", sys.argv[3])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
import roial_torch
assert roial_torch.__file__.startswith(sys.argv[1]), roial_torch.__file__
for line in sys.stdin:
    n, reps = map(int, line.split())
    print(json.dumps(mod.per_trial_samples(n, reps)), flush=True)
"""


class _Worker:
    """A subprocess timing :func:`per_trial_samples` on the library checkout at ``root``."""

    def __init__(self, root: str, threads: int) -> None:
        root = os.path.abspath(root)
        env = dict(os.environ, PYTHONPATH=root)
        # cwd=root: ``python -c`` puts the working directory first on sys.path
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _WORKER, root, str(threads), os.path.abspath(__file__)],
            env=env, cwd=root, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )

    def run(self, n: int, reps: int) -> dict:
        self.proc.stdin.write(f"{n} {reps}\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"benchmark worker exited with {self.proc.wait()}")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _merge(parts: list[dict]) -> dict:
    stats = lambda ts: (statistics.median(ts), min(ts))  # noqa: E731
    out = {k: stats([t for p in parts for t in p[k]]) for k in ("update", "first_pass", "pass", "trial")}
    out["iterations"], out["factorizations"] = parts[-1]["iterations"], parts[-1]["factorizations"]
    return out


def per_trial_breakdown(n: int, reps: int) -> dict:
    """Median (ms) of the current version's update, piece by piece (uses its internals)."""
    from roial_torch.models import laplace as lp

    X, _, labels, comps = make_data(n + 1)
    model = fit_model(X[:n], labels[:n], comps[: n - 1])
    new = model.condition_on_feedback(X[n:], [n], labels[n:], comps[n - 1 :])
    parent = new._parent
    out = {}
    with torch.no_grad():
        out["copy"] = timeit(model._copy, reps)
        L = new._extended_prior_factor(parent)
        out["extend_L"] = timeit(lambda: new._extended_prior_factor(parent), reps)
        out["fresh_chol_K"] = timeit(lambda: lp.prior_factor(new.prior_covariance()), reps)
        v0 = torch.cat([parent.state.v, parent.state.v.new_zeros(1)])
        metric = lp.bordered_metric(parent.state.C, parent.feedback.ordinal_indices.numel(), parent.feedback.comparisons.shape[0])
        args = (L, new.feedback, new.ordinal_likelihood, new.preference_likelihood, v0)
        out["newton"] = timeit(lambda: lp.newton_solve(*args, initial_metric=metric), reps)
        state = lp.laplace_state(*args, initial_metric=metric)
        out["M"] = timeit(lambda: lp.LaplaceState.M.func(state), reps)
        out["iterations"], out["factorizations"] = state.result.iterations, state.result.factorizations
    return out


def bench_per_trial(sizes, scale: float, baseline: str | None, threads: int, rounds: int = 3) -> tuple[list[str], dict]:
    """The per-trial table; with a baseline, both versions run in worker processes, interleaved.

    Each ``n`` is timed in ``rounds`` rounds; in each round both versions run their share of
    the repetitions, in alternating order, so that both see the same machine load.
    """
    cols = "| n | update, ms | + first pass (builds M), ms | trial, ms | later pass, ms | iters / factorisations |"
    sep = "|---:|---:|---:|---:|---:|---:|"
    if baseline:
        cols += " baseline update, ms | baseline trial, ms | baseline iters | update speed-up | trial speed-up |"
        sep += "---:|---:|---:|---:|---:|"
    rows, results = [cols, sep], {}
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    workers = {"new": _Worker(here, threads), "old": _Worker(baseline, threads)} if baseline else None
    try:
        for n in sizes:
            reps = per_trial_reps(n, scale)
            share = max(1, -(-reps // rounds))
            parts = {"new": [], "old": []}
            for r in range(rounds if workers else 1):
                order = ("new", "old") if r % 2 == 0 else ("old", "new")
                for version in order if workers else ("new",):
                    if workers:
                        parts[version].append(workers[version].run(n, share))
                    else:
                        parts[version].append(per_trial_samples(n, reps))
            new = _merge(parts["new"])
            results[n] = {"new": new}
            row = (
                f"| {n} | {fmt(new['update'])} | {fmt(new['first_pass'])} | {fmt(new['trial'])} | {fmt(new['pass'])} | "
                f"{new['iterations']} / {new['factorizations']} |"
            )
            if workers:
                old = results[n]["old"] = _merge(parts["old"])
                row += (
                    f" {fmt(old['update'])} | {fmt(old['trial'])} | {old['iterations']} | "
                    f"{old['update'][0] / new['update'][0]:.1f}x ({old['update'][1] / new['update'][1]:.1f}x) | "
                    f"{old['trial'][0] / new['trial'][0]:.1f}x ({old['trial'][1] / new['trial'][1]:.1f}x) |"
                )
            rows.append(row)
            print(f"  ... per-trial n={n} done", file=sys.stderr, flush=True)
    finally:
        if workers:
            for w in workers.values():
                w.close()
    return rows, results


def bench_breakdown(sizes, scale: float) -> list[str]:
    rows = [
        "| n | copy | kernel rows + extend L | (fresh chol K) | Newton (iters / fact.) | M (first pass) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for n in sizes:
        b = per_trial_breakdown(n, per_trial_reps(n, scale))
        rows.append(
            f"| {n} | {fmt(b['copy'])} | {fmt(b['extend_L'])} | {fmt(b['fresh_chol_K'])} | "
            f"{fmt(b['newton'])} ({b['iterations']} / {b['factorizations']}) | {fmt(b['M'])} |"
        )
    return rows


def plot_per_trial(results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = sorted(results)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for key, label, marker, color in (("update", "update", "o", "C0"), ("trial", "update + posterior pass", "s", "C2")):
        ax.plot(ns, [results[n]["new"][key][0] for n in ns], marker=marker, color=color, label=f"this version: {label}")
        if "old" in results[ns[0]]:
            ax.plot(ns, [results[n]["old"][key][0] for n in ns], marker=marker, color=color, alpha=0.5,
                    linestyle="--", label=f"baseline: {label}")
    big = [n for n in ns if n >= 100]  # a guide where O(n^3) work can dominate
    if len(big) > 1:
        ax.plot(big, [results[ns[-1]]["new"]["update"][0] * (n / ns[-1]) ** 3 for n in big], color="0.6",
                linewidth=0.8, linestyle=":", label="n^3 through this version's last point")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("datapoints n")
    ax.set_ylabel("ms per trial (median, 1 thread)")
    ax.set_title(f"OrdinalPreferenceGP: model work per trial ({PER_TRIAL_CANDIDATES:,} candidates)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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
    parser.add_argument("--per-trial", action="store_true", help="only the per-trial table (and breakdown)")
    parser.add_argument("--per-trial-sizes", type=int, nargs="+", default=list(PER_TRIAL_SIZES))
    parser.add_argument("--baseline", metavar="PATH", help="another checkout to time beside this one (per-trial)")
    parser.add_argument("--plot", metavar="FILE", help="write the per-trial plot (PNG) here")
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

    if args.per_trial:
        rows, res = bench_per_trial(args.per_trial_sizes, args.reps_scale, args.baseline, args.threads)
        print("## Per-trial model work\n")
        caption = (
            f"One trial after n datapoints: update = `condition_on_feedback(x_new, label, comparison with "
            f"datapoint n - 1)` + `laplace_state()`; pass = `predict_with_reference` over "
            f"{PER_TRIAL_CANDIDATES:,} random candidates against datapoint n - 1 (the information gain's "
            "posterior pass); trial = update + first pass (which builds M where M is built lazily)."
        )
        if args.baseline:
            caption += (
                f" Baseline: the library at `{args.baseline}`, timed in the same run with the same calls: both "
                "versions in worker processes, interleaved in 3 rounds per n. Speed-ups: ratio of medians "
                "(ratio of minima)."
            )
        print(caption + "\n")
        print("\n".join(rows) + "\n")
        print("### Where this version's update goes\n")
        print("Medians (min) in ms, each piece timed alone; the fresh Cholesky of K is what the update no longer does.\n")
        print("\n".join(bench_breakdown(args.per_trial_sizes, args.reps_scale)) + "\n")
        if args.plot:
            plot_per_trial(res, args.plot)
            print(f"Plot: `{args.plot}`\n")
        wall = time.perf_counter() - start
        print(f"Total benchmark time: {wall:.0f} s wall; load average at end: {_loadavg()}")
        return

    fit_rows, fit_res = bench_fit(args.sizes, args.reps_scale, not args.no_pairwise)
    print("## Table 1: fit latency\n")
    caption = (
        "Fit = `OrdinalPreferenceGP(...)` + `.laplace_state()` on n labels and n - 1 comparisons. "
        "Update = `condition_on_feedback(x_new, label, comparison with the previous datapoint)` + "
        "`.laplace_state()`, warm-started from the n-point model (this version builds the predictive matrix M "
        "at the first prediction instead: see the per-trial table, `--per-trial`)."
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
