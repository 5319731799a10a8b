"""Per-trial latency of the ROIAL loop (observe + suggest) on the paper's 3-D 8,000-action grid.

Usage::

    python benchmarks/bench_loop.py [--threads 1] [--checkpoints 10 40 80 240] [--repeats 5] [--subset-size 500]

For each checkpoint ``n`` the loop is first given ``n`` trials (random actions answered by a
simulated user with the paper's settings: GP-prior utility, lengthscale 0.15, 5 categories,
c_o = 0.1, c_p = 0.02; filling the history with random actions keeps the benchmark short, and
the cost of a trial depends on the number of datapoints, not on how they were chosen), then
``repeats`` further trials are timed, each one ``observe`` (the answer to the previous
suggestion) followed by ``suggest`` scoring all 8,000 actions (ROI, then information gain on
the actions inside it). The table reports the median and the slowest trial, and the median of
each part. ``--subset-size M`` scores ``M`` random untried actions plus the tried ones instead
(the paper's device). Goal: under 30 ms per trial at 80 trials (the reference code: ~0.6 s
with 500 candidates).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import torch

from roial_torch.loop import ROIAL
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import unit_grid


def make_loop(space, seed: int, roi: bool = True, subset_size="all", acquisition="roial") -> ROIAL:
    return ROIAL(
        space,
        acquisition=acquisition,
        thresholds=(-0.5, -0.1, 0.3, 0.7),
        ordinal_noise=0.1,
        preference_noise=0.02,
        lengthscales=0.15,
        utility_noise=0.01,
        roi_lambda=-0.45 if roi else None,
        subset_size=subset_size,
        seed=seed,
    )


def bench(n: int, repeats: int, seed: int = 0, roi: bool = True, subset_size="all",
          acquisition="roial") -> dict[str, float]:
    space = unit_grid(3, 20)
    user = SimulatedUser(GPPriorLandscape(3, lengthscale=0.15, seed=seed), seed=seed, space=space)
    loop = make_loop(space, seed, roi, subset_size, acquisition)
    X = space.sample(n, generator=seed)
    prev = None
    for x in X:
        loop.observe(x, ordinal=user.label(x), preference=None if prev is None else
                     ("better" if user.prefer(x, prev) else "worse"))
        prev = x
    s = loop.suggest()  # warm-up (first call builds caches)
    t_obs, t_sug, t_all = [], [], []
    for _ in range(repeats):
        x = s.action
        y, p = user.answer(x, prev)  # no preference when the suggestion repeats the previous action
        t0 = time.perf_counter()
        loop.observe(x, ordinal=y, preference=p)
        t1 = time.perf_counter()
        s = loop.suggest()
        t2 = time.perf_counter()
        prev = x
        t_obs.append(t1 - t0)
        t_sug.append(t2 - t1)
        t_all.append(t2 - t0)
    return {
        "n": n,
        "median": statistics.median(t_all),
        "max": max(t_all),
        "observe": statistics.median(t_obs),
        "suggest": statistics.median(t_sug),
        "candidates": s.num_candidates,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--checkpoints", type=int, nargs="+", default=[10, 40, 80, 240])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--subset-size", type=int, default=None,
                    help="M random untried actions plus the tried ones per trial (default: all 8,000)")
    ap.add_argument("--acquisition", default="roial",
                    help="the loop's acquisition (default: 'roial', the paper's ROI information gain; "
                         "'roi-variance' is the library's default)")
    ap.add_argument("--no-roi", action="store_true",
                    help="no region of interest: the information gain of all 8,000 actions every trial")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    subset = "all" if args.subset_size is None else args.subset_size
    print(f"torch {torch.__version__}, {args.threads} thread(s), {platform.processor() or platform.machine()}, "
          f"{'no ROI' if args.no_roi else 'ROI lambda = -0.45'}, acquisition {args.acquisition!r}, candidates: "
          f"{'all 8,000' if subset == 'all' else f'{subset} random + tried'}; "
          f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print("| trials | observe + suggest, median (ms) | slowest (ms) | observe (ms) | suggest (ms) | "
          "actions scored |")
    print("|---:|---:|---:|---:|---:|---:|")
    for n in args.checkpoints:
        r = bench(n, args.repeats, args.seed, roi=not args.no_roi, subset_size=subset, acquisition=args.acquisition)
        print(f"| {r['n']} | {1e3 * r['median']:.1f} | {1e3 * r['max']:.1f} | {1e3 * r['observe']:.1f} | "
              f"{1e3 * r['suggest']:.1f} | {r['candidates']} |", flush=True)
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
