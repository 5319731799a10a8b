"""What learning the participant costs per trial, side by side with the fixed default, in one run.

A study as a lab runs it: after every answer the user looks at the predictions (here, predicted
labels of every action of the paper's 20^3 grid, what ``roial status`` and the live page show),
so every due refresh is computed. Per policy: mean seconds per trial over ``--trials`` trials
(suggestion + answer + predictions), the refreshes' share, and the ratio to ``"fixed"`` measured in
the same process on the same trials' answers (paper-3d function ``--function``, the paper's user).
Also: the seconds from an answer to its acknowledgement (``observe`` returning), which never
include a refresh.

With ``--baseline PATH`` each policy also runs on another checkout of the library (a subprocess
with ``PYTHONPATH=PATH``, the two checkouts alternating policy by policy, so that both see the
same load), and the table gains its columns: the ratio of the two versions' seconds per trial.

Run: ``python benchmarks/bench_learning_cost.py [--trials 80] [--function 30] [--policies fixed,map,posterior]
[--baseline OLD_CHECKOUT]``.
"""

from __future__ import annotations

import argparse
import os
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


def _in_checkout(path: str, policy: str, trials: int, function: int) -> dict:
    """:func:`run` of ``policy`` on the library at ``path`` (a subprocess importing it from there)."""
    from checkouts import call_in_checkout

    return call_in_checkout(path, __file__, "run", policy, trials, function)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=80)
    parser.add_argument("--function", type=int, default=30)
    parser.add_argument("--policies", default="fixed,map,posterior")
    parser.add_argument("--baseline", default=None, help="another checkout of the library, run in the same session")
    args = parser.parse_args()
    policies = args.policies.split(",")
    if "fixed" not in policies:  # before minutes of runs, not after
        parser.error(f"--policies must include fixed (the ratios are to it), got {args.policies!r}")
    torch.set_num_threads(1)
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    rows, old = [], {}
    for p in policies:
        if args.baseline:
            rows.append(_in_checkout(here, p, args.trials, args.function))
            old[p] = _in_checkout(args.baseline, p, args.trials, args.function)
        else:
            rows.append(run(p, args.trials, args.function))
    base = next(r["per_trial"] for r in rows if r["policy"] == "fixed")
    print(f"paper-3d function {args.function}, {args.trials} trials, predictions of all 8,000 actions after every "
          "answer, one thread\n")
    extra = " baseline s / trial | baseline of which refreshes | baseline ratio to fixed | baseline / this |" if old else ""
    print("| policy | s / trial | of which refreshes | refreshes | ratio to fixed | longest observe (s) |" + extra)
    print("|---|---|---|---|---|---|" + ("---|---|---|---|" if old else ""))
    for r in rows:
        row = (f"| {r['policy']} | {r['per_trial']:.3f} | {r['refresh']:.3f} | {r['refreshes']} | "
               f"{r['per_trial'] / base:.2f} | {r['observe_max']:.3f} |")
        if old:
            o, o_base = old[r["policy"]], old["fixed"]["per_trial"]
            row += (f" {o['per_trial']:.3f} | {o['refresh']:.3f} | {o['per_trial'] / o_base:.2f} | "
                    f"{o['per_trial'] / r['per_trial']:.2f} |")
        print(row)


if __name__ == "__main__":
    main()
