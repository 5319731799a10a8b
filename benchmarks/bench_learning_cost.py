"""What learning the participant costs per trial, side by side with the fixed default, in one run.

A study as a lab runs it: after every answer the user looks at the predictions (here, predicted
labels of every action of the paper's 20^3 grid, what ``roial status`` and the live page show),
so every due refresh is computed. Per policy: mean seconds per trial over ``--trials`` trials
(suggestion + answer + predictions), the refreshes' share, and the ratio to ``"fixed"`` measured in
the same process on the same trials' answers (paper-3d function ``--function``, the paper's user).
Also: the seconds from an answer to its acknowledgement (``observe`` returning), which never
include a refresh.

Run: ``python benchmarks/bench_learning_cost.py [--trials 80] [--function 30] [--policies fixed,map,posterior]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch


def run(policy: str, trials: int, function: int) -> dict:
    from roial_torch.loop import ROIAL
    from roial_torch.presets import DEFAULT
    from roial_torch.simulation.benchmarks import get_benchmark

    bench = get_benchmark("paper-3d")
    user = bench.user(function, seed=1)
    loop = ROIAL(bench.space, preset=DEFAULT, hyperparameters=policy, seed=1)
    X = bench.space.candidates()
    per_trial, observe, prev = [], [], None
    for _ in range(trials):
        start = time.perf_counter()
        s = loop.suggest()
        x = s.as_tensor()
        label, pref = user.answer(x, prev)
        t0 = time.perf_counter()
        loop.observe(x, ordinal=label, preference=pref, trial_index=s.trial_index)
        observe.append(time.perf_counter() - t0)
        loop.predict_labels(X)
        per_trial.append(time.perf_counter() - start)
        prev = x
    report = loop.hyperparameter_report()
    return {"policy": policy, "per_trial": statistics.fmean(per_trial), "refresh": report["seconds"] / trials,
            "refreshes": report["refreshes"], "observe_max": max(observe)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=80)
    parser.add_argument("--function", type=int, default=30)
    parser.add_argument("--policies", default="fixed,map,posterior")
    args = parser.parse_args()
    policies = args.policies.split(",")
    if "fixed" not in policies:  # before minutes of runs, not after
        parser.error(f"--policies must include fixed (the ratios are to it), got {args.policies!r}")
    torch.set_num_threads(1)
    rows = [run(p, args.trials, args.function) for p in policies]
    base = next(r["per_trial"] for r in rows if r["policy"] == "fixed")
    print(f"paper-3d function {args.function}, {args.trials} trials, predictions of all 8,000 actions after every "
          "answer, one thread\n")
    print("| policy | s / trial | of which refreshes | refreshes | ratio to fixed | longest observe (s) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['policy']} | {r['per_trial']:.3f} | {r['refresh']:.3f} | {r['refreshes']} | "
              f"{r['per_trial'] / base:.2f} | {r['observe_max']:.3f} |")


if __name__ == "__main__":
    main()
