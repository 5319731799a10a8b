"""Timing and accuracy of the ROI information gain, against a baseline revision (CPU).

Run: ``python benchmarks/bench_information.py [--threads 1] [--repeats 7] [--baseline REV]``

The model is the loop's own after ``n`` trials at random actions of the paper's 3-D
8,000-action grid (``unit_grid(3, 20)``), answered by a simulated user (GP-prior utility,
lengthscale 0.15, 5 categories, c_o = 0.1, c_p = 0.02; ``benchmarks/bench_loop.py``'s
setting), with the last trial's action as the previous action (both feedbacks). For each
``n`` and each candidate set (500 random actions, all 8,000) it times

- ``forward``: ``ROIInformationGain(model, x_prev)(X)``, every value;
- ``maximize``: ``ROIInformationGain(model, x_prev).discrete_argmax(X, roi=RegionOfInterest(-0.45))``, the
  exact discrete maximiser the loop uses;
- the joint posterior alone (``joint_posterior``, the model's part of both),

for this checkout and for the baseline revision's ``information.py`` (loaded with ``git
show``; the same posterior, the same ROI rule, its numerics). Medians and minima over
``repeats`` runs after a warm-up (which builds the entropy tables once), and the ratio of
the medians, measured in the same process. Then the accuracy of both against
scrambled-Sobol Monte Carlo (``tests/acquisition/test_information.py``).
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import platform
import statistics
import subprocess
import tempfile
import time
import types

import torch

import roial_torch.acquisition.information as current
from roial_torch.acquisition import RegionOfInterest, ROIInformationGain
from roial_torch.loop import ROIAL
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import unit_grid

ROOT = pathlib.Path(__file__).parents[1]
#: The last revision before the tables and the own orthant (issue 12).
BASELINE = "9c47e3c"


def load_baseline(rev: str) -> types.ModuleType:
    """The baseline revision's ``information.py``, imported from a temporary copy."""
    source = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:roial_torch/acquisition/information.py"],
        capture_output=True, text=True, check=True,
    ).stdout
    path = pathlib.Path(tempfile.mkdtemp()) / f"information_at_{rev}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def loop_model(n: int, seed: int = 0):
    """The loop's model after ``n`` random trials, its 8,000 unit-cube actions and x_prev."""
    space = unit_grid(3, 20)
    user = SimulatedUser(GPPriorLandscape(3, lengthscale=0.15, seed=seed), seed=seed, space=space)
    loop = ROIAL(
        space, thresholds=(-0.5, -0.1, 0.3, 0.7), ordinal_noise=0.1, preference_noise=0.02,
        lengthscales=0.15, utility_noise=0.01, roi_lambda=-0.45, subset_size="all", seed=seed,
    )
    prev = None
    for x in space.sample(n, generator=seed):
        pref = None if prev is None else ("better" if user.prefer(x, prev) else "worse")
        loop.observe(x, ordinal=user.label(x), preference=pref)
        prev = x
    return loop.model, space.normalize(space.candidates()), loop._history.previous_unit().unsqueeze(0)


def timed(fn, repeats: int) -> tuple[float, float]:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3, min(ts) * 1e3


def numerics_args(acq: ROIInformationGain, mean, cov):
    o, p = acq.model.ordinal_likelihood, acq.model.preference_likelihood
    return (mean, cov, o.thresholds, o.noise.reshape(()), p.noise.reshape(())), {
        "ordinal_link": o.link, "preference_link": p.link,
    }


def baseline_forward(module, acq, X):
    mean, cov = acq.joint_posterior(X.unsqueeze(-2))
    args, kw = numerics_args(acq, mean, cov)
    return module.ordinal_preference_information(*args, **kw)


def baseline_maximize(module, acq, X, roi):
    """``ROIInformationGain.discrete_argmax`` with the baseline's numerics (same posterior and ROI)."""
    mean, cov = acq.joint_posterior(X.unsqueeze(-2))
    inside = (roi.margin(acq.model, mean[..., 0], cov[..., 0, 0]) > 0).nonzero().flatten()
    args, kw = numerics_args(acq, mean[inside], cov[inside])
    best, value = module.argmax_ordinal_preference_information(*args, **kw)
    return int(inside[best]), float(value), int(inside.numel())


def speed_table(baseline, trials, repeats) -> None:
    print("| n | candidates | in ROI | posterior ms | forward ms (base) | forward ms (new) | ratio | "
          "maximize ms (base) | maximize ms (new) | ratio |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    g = torch.Generator().manual_seed(1)
    for n in trials:
        model, U, x_prev = loop_model(n)
        free = ROIInformationGain(model, x_prev)
        roi = RegionOfInterest(-0.45)
        for X in (U[torch.randperm(U.shape[0], generator=g)[:500]], U):
            with torch.no_grad():
                new_best = free.discrete_argmax(X, roi=roi)
                post = timed(lambda a=free, X=X: a.joint_posterior(X.unsqueeze(-2)), repeats)
                fb = timed(lambda a=free, X=X: baseline_forward(baseline, a, X), repeats)
                fn = timed(lambda a=free, X=X: a(X.unsqueeze(-2)), repeats)
                mb = timed(lambda a=free, X=X: baseline_maximize(baseline, a, X, roi), repeats)
                mn = timed(lambda a=free, X=X: a.discrete_argmax(X, roi=roi), repeats)
            print(f"| {n} | {X.shape[0]} | {new_best[2]} | {post[0]:.1f} | {fb[0]:.1f} (min {fb[1]:.1f}) | "
                  f"{fn[0]:.1f} (min {fn[1]:.1f}) | {fb[0] / fn[0]:.1f}x | {mb[0]:.1f} (min {mb[1]:.1f}) | "
                  f"{mn[0]:.1f} (min {mn[1]:.1f}) | {mb[0] / mn[0]:.1f}x |")


def accuracy(baseline) -> None:
    path = ROOT / "tests" / "acquisition" / "test_information.py"
    spec = importlib.util.spec_from_file_location("_t", path)
    t = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(t)
    mean, cov = t._posteriors(24, seed=123)
    for case in sorted(t.CASES):
        b, co, cp = t.CASES[case]
        for link in ("logit", "probit"):
            ref, _, _ = t.monte_carlo(mean, cov, b, co, cp, link, link)
            kw = {"ordinal_link": link, "preference_link": link}
            args = (mean, cov, b, torch.tensor(co, dtype=b.dtype), torch.tensor(cp, dtype=b.dtype))
            err_new = (current.ordinal_preference_information(*args, **kw) - ref).abs().max()
            err_old = (baseline.ordinal_preference_information(*args, **kw) - ref).abs().max()
            print(f"| {case} | {link} | {err_old:.2e} | {err_new:.2e} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--baseline", default=BASELINE)
    parser.add_argument("--trials", type=int, nargs="+", default=[30, 80, 240])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    baseline = load_baseline(args.baseline)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {platform.machine()}, "
          f"baseline {args.baseline}, median of {args.repeats}")
    speed_table(baseline, args.trials, args.repeats)
    print("\nmax |error| vs QMC (2^20 samples, 24 posteriors), nats:")
    print("| case | link | baseline | new |")
    print("|---|---|---:|---:|")
    accuracy(baseline)


if __name__ == "__main__":
    main()
