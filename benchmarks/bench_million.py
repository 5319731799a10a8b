"""One ROIAL trial on a 10^6-action 6-D grid: time and memory of each candidate policy.

Usage::

    python benchmarks/bench_million.py                    # both presets, three policies, 80 trials
    python benchmarks/bench_million.py --policies exhaustive --random-trials 75 --trials 80
    python benchmarks/bench_million.py --values 5 --trials 20   # a quick smoke run (15,625 actions)

The space is ``unit_grid(6, 10)`` (10 values per axis, 10^6 actions). The simulated user has a
GP-prior utility (``GPPriorLandscape``, lengthscale 0.2, the seed of the run) with the
paper's simulated-user thresholds (fractions of its range on 20,000 random actions of the
grid), c_o = 0.1, c_p = 0.02. For each preset (``roial``: :data:`~roial_torch.presets.DEFAULT`,
``paper-simulation``: :data:`~roial_torch.presets.PAPER_SIMULATION`) and each policy:

- ``default``: the preset's own candidate setting (DEFAULT: ``subset_size="all"``, which on a
  space above ``DEFAULT_MAX_CANDIDATES`` is that many random actions plus the tried ones;
  PAPER_SIMULATION: 500 random actions);
- ``subset-500``: 500 random unsampled actions plus the tried ones;
- ``exhaustive``: every one of the 10^6 actions (``AcquisitionStep(max_candidates=None)``,
  scored by blocks of the grid's index range; before that option existed the script asked
  for ``max_candidates=space.size``, the whole grid materialised);

a fresh process runs the loop for ``--trials`` trials: the first ``--random-trials`` at random
actions (answered by the user; the cost of a trial depends on the number of datapoints, not
on how they were chosen), the others the loop's own suggestions, each timed as ``observe``
(the answer to the previous suggestion) + ``suggest``. The table gives the median and the
slowest of the last ``--timed`` trials, and memory from the kernel's counters of the child
process: ``peak RSS`` is ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` over the whole run
(imports, space, user, every trial), ``trial peak`` the peak resident set during the timed
trials above the resident set just before them (the peak is reset through
``/proc/self/clear_refs`` before the timed trials; Linux only). One torch thread unless
``--threads`` says otherwise; the load average is printed beside the table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

POLICIES = ("default", "subset-500", "exhaustive")
PRESETS = ("roial", "paper-simulation")


def _status_kib(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _strategy(policy: str, space):
    from roial_torch.loop import AcquisitionStep, GenerationStrategy, RandomStep

    if policy == "default":
        return None, {}
    if policy == "subset-500":
        return None, {"subset_size": 500}
    import inspect

    # max_candidates=None (scored by blocks) where the library has it, else the whole space
    accepts_none = "None" in str(inspect.signature(AcquisitionStep).parameters["max_candidates"].annotation)
    step = AcquisitionStep("roial", subset_size="all", max_candidates=None if accepts_none else space.size)
    return GenerationStrategy([RandomStep(1), step]), {}


def run_one(args: argparse.Namespace) -> dict:
    import torch

    torch.set_num_threads(args.threads)
    from roial_torch.loop import ROIAL
    from roial_torch.simulation import GPPriorLandscape, SimulatedUser, default_threshold_fractions
    from roial_torch.spaces import unit_grid

    space = unit_grid(6, args.values)
    utility = GPPriorLandscape(6, lengthscale=0.2, seed=args.seed)
    # the paper's threshold fractions of the utility's range on 20,000 random actions, computed
    # in chunks here (SimulatedUser would hold 20,000 x 2,048 random features at once)
    R = space.normalize(space.sample(min(20_000, space.size), generator=args.seed))
    f = torch.cat([utility(c) for c in R.split(1000)])
    lo, hi = float(f.min()), float(f.max())
    thresholds = [lo + q * (hi - lo) for q in default_threshold_fractions(5)]
    user = SimulatedUser(utility, seed=args.seed, space=space, thresholds=thresholds)
    strategy, settings = _strategy(args.policy, space)
    t0 = time.perf_counter()
    loop = ROIAL(space, preset=args.preset, seed=args.seed, strategy=strategy, **settings)
    t_init = time.perf_counter() - t0
    X = space.sample(args.random_trials, generator=args.seed) if args.random_trials else None
    prev, times, scored = None, [], []
    s = None
    before_timed = None
    for n in range(args.trials):
        if n == args.trials - args.timed:
            before_timed = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, _status_kib("VmRSS"), _reset_peak())
        if n < args.random_trials:
            x = X[n]
            loop.observe(x, ordinal=user.label(x), preference=None if prev is None else
                         ("better" if user.prefer(x, prev) else "worse"))
            prev = x
            continue
        t0 = time.perf_counter()
        if s is not None:  # the answer to the previous suggestion
            x = s.action
            label, pref = user.answer(x, prev)  # no preference when the suggestion repeats the previous action
            loop.observe(x, ordinal=label, preference=pref)
            prev = x
        s = loop.suggest()
        times.append(time.perf_counter() - t0)
        scored.append(s.num_candidates)
    peak_before, rss_before, reset = before_timed if before_timed is not None else (None, None, False)
    peak_timed = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # since the reset, if it worked
    timed = times[-args.timed:]
    return {
        "preset": args.preset,
        "policy": args.policy,
        "size": space.size,
        "trials": args.trials,
        "random_trials": args.random_trials,
        "timed": len(timed),
        "init_s": t_init,
        "median_s": statistics.median(timed) if timed else float("nan"),
        "max_s": max(timed) if timed else float("nan"),
        "scored": statistics.median(scored[-args.timed:]) if scored else 0,
        "peak_rss_mib": max(peak_before or 0, peak_timed) / 1024,
        "trial_peak_mib": (peak_timed - rss_before) / 1024 if reset and rss_before is not None else None,
        "rss_before_timed_mib": None if rss_before is None else rss_before / 1024,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    ap.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    ap.add_argument("--trials", type=int, default=80)
    ap.add_argument("--random-trials", type=int, default=1,
                    help="trials at random actions before the loop's own suggestions (default 1, the loop's own)")
    ap.add_argument("--timed", type=int, default=10, help="last trials summarised (default 10)")
    ap.add_argument("--values", type=int, default=10, help="values per axis (default 10: 10^6 actions)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--preset", help=argparse.SUPPRESS)
    ap.add_argument("--policy", help=argparse.SUPPRESS)
    args = ap.parse_args()
    args.random_trials = max(1, min(args.random_trials, args.trials))
    args.timed = max(1, min(args.timed, args.trials - args.random_trials))
    if args.child:
        print(json.dumps(run_one(args)), flush=True)
        return
    import torch

    print(f"torch {torch.__version__}, {args.threads} thread(s), {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs; unit_grid(6, {args.values}) = {args.values ** 6:,} actions; {args.trials} trials "
          f"({args.random_trials} random), last {args.timed} timed")
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print("| preset | policy | actions scored | trial median (s) | slowest (s) | peak RSS (MiB) | trial peak (MiB) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for preset in args.presets:
        for policy in args.policies:
            cmd = [sys.executable, __file__, "--child", "--preset", preset, "--policy", policy,
                   "--trials", str(args.trials), "--random-trials", str(args.random_trials),
                   "--timed", str(args.timed), "--values", str(args.values), "--threads", str(args.threads),
                   "--seed", str(args.seed)]
            out = subprocess.run(cmd, capture_output=True, text=True)
            if out.returncode != 0:
                print(f"| {preset} | {policy} | failed: {out.stderr.strip().splitlines()[-1:]} |||||", flush=True)
                continue
            r = json.loads(out.stdout.strip().splitlines()[-1])
            trial_peak = "n/a" if r["trial_peak_mib"] is None else f"{r['trial_peak_mib']:.0f}"
            print(f"| {preset} | {policy} | {r['scored']:,.0f} | {r['median_s']:.3f} | {r['max_s']:.3f} | "
                  f"{r['peak_rss_mib']:.0f} | {trial_peak} |", flush=True)
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
