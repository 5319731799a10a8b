r"""What the fully Bayesian model costs against one model (CPU, float64, one thread).

The K = 8 posterior of issue 27: the marginals (mean and variance of the mixture) over the 8,000
actions of the paper's 20^3 grid at 80 trials, against one model's, with the lengthscales shared
(only the noises and gaps sampled: the members share the kernel and the prior's factor) and
sampled (each member its own kernel); the members' marginals (what the label probabilities
need); the Newton solve of the K members at once against one model's solve and against K
separate solves; a trial's update (``condition_on_feedback`` + the solve). The predictions are
timed three ways: a repeated call on one model (its cross-covariance to the grid cached: the
kernel is not evaluated again), ``cold`` (the cache emptied before each call: the kernel at every
datapoint) and ``after an answer`` (a model conditioned on one more answer, solved, then its first
prediction: the kernel at the new datapoint only, as the live page predicts after each answer).
With
``--baseline PATH`` the same public calls are timed on another checkout (a subprocess with
``PYTHONPATH=PATH``, e.g. the list of K copies before the batched model) in the same run.

Data: one label per datapoint and a preference between consecutive datapoints from the paper's
logistic likelihoods on a GP-prior utility (``bench_model.make_data``), at 80 distinct actions of
the grid; the samples are ``sample_hyperparameters(model, 8)`` of the default model (Laplace
method), with and without the lengthscales.

Run: ``python benchmarks/bench_mixture.py [--reps 20] [--baseline OLD_CHECKOUT]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
N_TRIALS, K, SIDE = 80, 8, 20


def _data(seed: int = 0):
    from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
    from roial_torch.simulation.landscapes import GPPriorLandscape
    from roial_torch.spaces import unit_grid

    grid = unit_grid(3, SIDE).candidates().to(torch.float64)  # 8,000 actions
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(grid.shape[0], generator=g)[: N_TRIALS + 1]
    X = grid[idx]
    f = GPPriorLandscape(3, lengthscale=0.2, seed=seed + 1)(X)
    ordinal = OrdinalLikelihood(torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=torch.float64), torch.tensor(0.1, dtype=torch.float64))
    preference = PreferenceLikelihood(torch.tensor(0.02, dtype=torch.float64))
    torch.manual_seed(seed)
    with torch.no_grad():
        labels = ordinal(f).sample()
        first = torch.bernoulli(preference(torch.stack([f[:-1], f[1:]], -1)).probs, generator=g).bool()
    i = torch.arange(N_TRIALS)
    comps = torch.stack([torch.where(first, i, i + 1), torch.where(first, i + 1, i)], -1)
    return grid, X, labels, comps


def _time(fn, reps: int, setup=None) -> float:
    """Median wall ms of ``fn(setup())`` (``fn()`` without ``setup``), the setup untimed."""
    args = () if setup is None else (setup(),)
    fn(*args)
    out = []
    for _ in range(reps):
        args = () if setup is None else (setup(),)
        t0 = time.perf_counter()
        fn(*args)
        out.append(time.perf_counter() - t0)
    return statistics.median(out) * 1e3


def _cold(model):
    model._cross_cache = ()  # a version without the cache ignores it
    return model


def _answered(model, new):
    """``model`` conditioned on one more answer, solved (its first prediction is what is timed)."""
    def setup():
        child = model.condition_on_feedback(*new)
        _solve(child)
        return child
    return setup


def measure(reps: int) -> dict[str, float]:
    """Median wall milliseconds of each call (public calls only: runs on any version)."""
    from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters
    from roial_torch.models import OrdinalPreferenceGP, load_hyperparameter_samples
    from roial_torch.models.fully_bayesian import set_hyperparameters

    grid, X, labels, comps = _data()
    n = N_TRIALS

    def single():
        return OrdinalPreferenceGP(X[:n], torch.arange(n), labels[:n], comps[: n - 1])

    base = single()
    base.laplace_state()
    sampled = sample_hyperparameters(base, K, generator=0)
    noises = sample_hyperparameters(base, K, generator=0, names=("ordinal_noise", "threshold_gaps", "preference_noise"))
    out: dict[str, float] = {}
    with torch.no_grad():
        new = (X[n:], [n], labels[n:], comps[n - 1:])
        out["one: predict"] = _time(lambda: base.predict(grid), reps)
        out["one: predict, cold"] = _time(lambda m: m.predict(grid), reps, lambda: _cold(base))
        out["one: predict after an answer"] = _time(lambda m: m.predict(grid), reps, _answered(base, new))
        out["one: solve"] = _time(lambda: single().laplace_state(), reps)
        out["one: update"] = _time(lambda: base.condition_on_feedback(*new).laplace_state(), reps)
        for name, samples in (("shared", noises), ("sampled", sampled)):
            fb = load_hyperparameter_samples(base, samples)
            _solve(fb)
            out[f"{name}: mixture predict"] = _time(lambda: fb.predict(grid), reps)
            out[f"{name}: mixture predict, cold"] = _time(lambda m: m.predict(grid), reps, lambda: _cold(fb))
            out[f"{name}: mixture predict after an answer"] = _time(lambda m: m.predict(grid), reps,
                                                                    _answered(fb, new))
            if hasattr(fb, "predict_members"):
                out[f"{name}: members predict"] = _time(lambda: fb.predict_members(grid), reps)
                out[f"{name}: members predict, cold"] = _time(lambda m: m.predict_members(grid), reps,
                                                              lambda: _cold(fb))
                out[f"{name}: members predict after an answer"] = _time(lambda m: m.predict_members(grid), reps,
                                                                        _answered(fb, new))
            out[f"{name}: solve"] = _time(lambda: _solve(load_hyperparameter_samples(single(), samples)), reps)
            out[f"{name}: update"] = _time(lambda: _solve(fb.condition_on_feedback(*new)), reps)

            def separate():
                for k in range(K):
                    m = single()
                    set_hyperparameters(m, {key: v[k] for key, v in samples.values.items()})
                    m.laplace_state()

            out[f"{name}: {K} separate solves"] = _time(separate, max(3, reps // 4))
    return out


def _solve(model):
    if hasattr(model, "models"):  # a list of copies
        return [m.laplace_state() for m in model.models]
    return model.laplace_state()


def main() -> None:
    from checkouts import call_in_checkout

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=20)
    parser.add_argument("--baseline", default=None, help="another checkout of the library, timed in the same run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    root = os.path.dirname(HERE)
    runs = {"this": None, "baseline": None}
    order = ["this", "baseline"] if args.baseline else ["this"]
    for which in order:
        path = root if which == "this" else os.path.abspath(args.baseline)
        runs[which] = call_in_checkout(path, __file__, "measure", args.reps)
    this, old = runs["this"], runs["baseline"]
    one = this["one: predict"]
    print(f"K = {K} members, {N_TRIALS} trials, marginals over the {SIDE}^3 = {SIDE ** 3:,} grid actions; "
          f"float64, torch threads 1; median ms of {args.reps} calls\n")
    header = "| call | this version, ms | x one model's (the same way) |" + (" baseline, ms | baseline / this |" if old else "")
    print(header)
    print("|---|---:|---:|" + ("---:|---:|" if old else ""))
    refs = {"solve": this["one: solve"], "update": this["one: update"]}
    for key, value in this.items():
        if "predict" in key:  # against one model's prediction the same way (repeated, cold, after an answer)
            how = key.split("predict", 1)[1]
            ref = this[f"one: predict{how}"]
        else:
            ref = refs["update" if "update" in key else "solve"]
        row = f"| {key} | {value:.1f} | {value / ref:.2f} |"
        if old:
            o = old.get(key)
            row += f" {o:.1f} | {o / value:.2f} |" if o is not None else " | |"
        print(row)
    flops = 2 * N_TRIALS**2 * SIDE**3
    print(f"\nOne member's variances cost 2 n^2 N = {flops / 1e6:.0f} MFLOP (n = {N_TRIALS}, N = {SIDE ** 3}); "
          f"K members' {K * flops / 1e6:.0f} MFLOP. One model's predict here: {one:.1f} ms.")


if __name__ == "__main__":
    main()
