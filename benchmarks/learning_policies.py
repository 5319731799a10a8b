"""Hyperparameter policies on a grid of simulated users: what the user sees, paired by function.

Every policy with fixed queries (``"fixed"``, ``"map"``, ``"posterior"``, and variants) chooses
the same actions as the fixed default, so one loop per (condition, function) serves all of them:
the loop runs with fixed hyperparameters and each policy's learner
(:class:`roial_torch.loop.learning.HyperparameterLearner`) is fed the same trials, exactly as
``ROIAL(space, hyperparameters=policy)`` would be (``tests/loop/test_learning.py`` checks that the
two agree). Policies whose queries change (``"map-queries"``) and the paper's method
(``preset="paper-simulation"``) get loops of their own.

Conditions (the loop is ``DEFAULT``: lengthscale 0.2, ROI-variance, lambda -0.45, M = 500):

- ``paper``: paper-3d functions (lengthscale 0.15), c~_o = 0.1, c~_p = 0.02;
- ``noisier`` / ``less-noisy`` / ``noiseless``: c~_o, c~_p x3, /3, and noiseless labels (c~_p 0.02);
- ``ls-half`` / ``ls-twice``: GP-prior users with lengthscale 0.1 / 0.4 (the model's 0.2);
- ``irrelevant``: lengthscales (0.2, 0.2, 5): the third parameter hardly matters;
- ``lambda+0.45``: paper-3d users, the loop with lambda = +0.45 (and ``"roial"``, as the docs advise).

Metrics at trial ``--trials``: label error (mean |predicted - true noiseless label| over all 8,000
actions) and visits to the region of avoidance (true label 0). Each unit's results are appended to
a JSON-lines file as it finishes (``--out``), so the script resumes where it stopped; the table is
printed from that file (``--table``).

Run: ``python benchmarks/learning_policies.py --functions 30 --conditions paper,noisier --workers 2``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

CONDITIONS = ("paper", "noisier", "less-noisy", "noiseless", "ls-half", "ls-twice", "irrelevant", "lambda+0.45")
#: Policies with fixed queries, evaluated on the fixed loop's trials.
SHARED = {
    "fixed": {"mode": "fixed"},
    "map": {"mode": "map"},
    "posterior": {"mode": "posterior"},
    "posterior-ls": {"mode": "posterior", "learn": ["ordinal_noise", "threshold_gaps", "preference_noise", "lengthscales"]},
    "map-ls": {"mode": "map", "learn": ["ordinal_noise", "threshold_gaps", "preference_noise", "lengthscales"]},
}
#: Loops of their own (``paper-method+map``: the paper's method with MAP-fitted predictions, on the
#: paper-method loop's trials).
OWN = ("map-queries", "paper-method", "paper-method+map")


def _benchmark(condition: str):
    from roial_torch.simulation.benchmarks import Benchmark, _gp_prior, get_benchmark

    base = get_benchmark("paper-3d")
    ls = {"ls-half": 0.1, "ls-twice": 0.4, "irrelevant": (0.2, 0.2, 5.0)}.get(condition)
    if ls is None:
        return base
    name = f"learning-{condition}"
    return Benchmark(name, base.space, _gp_prior(name, 3, ls), base.preset)


def _user_noise(condition: str) -> tuple[float, float]:
    return {"noisier": (0.3, 0.06), "less-noisy": (0.03, 0.006 + 0.0), "noiseless": (0.0, 0.02)}.get(condition, (0.1, 0.02))


def run_unit(condition: str, function: int, trials: int, policies: tuple[str, ...]) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    from roial_torch.loop import ROIAL
    from roial_torch.loop.learning import HyperparameterLearner
    from roial_torch.loop.seeds import derived_seed
    from roial_torch.loop.validation import predict_labels
    from roial_torch.presets import DEFAULT, PAPER_SIMULATION, HyperparameterPolicy
    from roial_torch.simulation.runner import function_truth, run_trials

    bench = _benchmark(condition)
    truth = function_truth(bench, function, 10)
    c_o, c_p = _user_noise(condition)
    preset = DEFAULT if condition != "lambda+0.45" else DEFAULT.replace(roi_lambda=0.45, acquisition="roial")
    seed = derived_seed(0, "learning-policies", condition, function)

    def user():
        return bench.user(function, seed=seed, ordinal_noise=c_o, preference_noise=c_p, thresholds=truth.thresholds)

    roi = truth.labels > 0

    def errors(model) -> dict:
        e = (predict_labels(model, truth.U) - truth.labels).abs().double()
        return {"label_error": float(e.mean()), "label_error_roi": float(e[roi].mean())}

    def run(loop, learners=None):
        roa, seconds = 0, 0.0
        for record in run_trials(loop, user(), trials, true_labels=truth.labels):
            seconds += record.seconds
            roa += record.true_label == 0
            for learner in (learners or {}).values():
                learner.note(loop.num_training_trials, loop.query_model, trial_index=loop.num_trials - 1)
        return roa, seconds

    rows = []
    shared = [p for p in policies if p in SHARED]
    if shared:
        loop = ROIAL(bench.space, preset=preset, hyperparameters="fixed", seed=seed)
        learners = {p: HyperparameterLearner(HyperparameterPolicy(**SHARED[p]), seed) for p in shared}
        roa, seconds = run(loop, learners)
        for p, learner in learners.items():
            start = time.perf_counter()
            model = learner.prediction_model(loop.query_model)
            err = errors(model)
            rows.append({"condition": condition, "function": function, "policy": p, **err, "roa": roa,
                         "loop_seconds": seconds, "refresh_seconds": sum(r["seconds"] for r in learner.refreshes),
                         "failed": sum("failed" in r for r in learner.refreshes),
                         "predict_seconds": time.perf_counter() - start})
    paper = [p for p in policies if p.startswith("paper-method")]
    if paper and condition == "paper":
        loop = ROIAL(bench.space, preset=PAPER_SIMULATION, seed=seed)
        learners = {"paper-method+map": HyperparameterLearner(HyperparameterPolicy(mode="map"), seed)}
        roa, seconds = run(loop, learners)
        models = {"paper-method": (loop.model, 0.0),
                  "paper-method+map": (learners["paper-method+map"].prediction_model(loop.query_model),
                                       sum(r["seconds"] for r in learners["paper-method+map"].refreshes))}
        for p in paper:
            model, refresh = models[p]
            rows.append({"condition": condition, "function": function, "policy": p, **errors(model),
                         "roa": roa, "loop_seconds": seconds, "refresh_seconds": refresh, "failed": 0,
                         "predict_seconds": 0.0})
    if "map-queries" in policies:
        loop = ROIAL(bench.space, preset=preset, hyperparameters="map-queries", seed=seed)
        roa, seconds = run(loop)
        report = loop.hyperparameter_report()
        rows.append({"condition": condition, "function": function, "policy": "map-queries",
                     **errors(loop.model), "roa": roa, "loop_seconds": seconds,
                     "refresh_seconds": report["seconds"], "failed": report["failed"], "predict_seconds": 0.0})
    return rows


def table(path: Path) -> str:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    out = []
    for condition in CONDITIONS:
        rs = [r for r in rows if r["condition"] == condition]
        if not rs:
            continue
        by = {}
        for r in rs:
            by.setdefault(r["policy"], {})[r["function"]] = r
        base = by.get("map", {})
        out.append(f"\n### {condition}\n")
        out.append("| policy | functions | label error | paired vs map (± se) | ROI label error | paired vs map | "
                   "ROA visits | paired ROA vs fixed | refresh s / study | failed refreshes |")
        out.append("|---|---|---|---|---|---|---|---|---|---|")
        for p in (*SHARED, *OWN):
            if p not in by:
                continue
            fs = sorted(by[p])
            e = [by[p][f]["label_error"] for f in fs]
            roa = [by[p][f]["roa"] for f in fs]
            common = [f for f in fs if f in base]
            d = [by[p][f]["label_error"] - base[f]["label_error"] for f in common]
            roi_fs = [f for f in common if "label_error_roi" in by[p][f] and "label_error_roi" in base[f]]
            d_roi = [by[p][f]["label_error_roi"] - base[f]["label_error_roi"] for f in roi_fs]
            e_roi = [by[p][f]["label_error_roi"] for f in fs if "label_error_roi" in by[p][f]]
            fixed = by.get("fixed", {})
            droa = [by[p][f]["roa"] - fixed[f]["roa"] for f in fs if f in fixed]

            def ms(v):
                if len(v) < 2:
                    return "n/a"
                m = sum(v) / len(v)
                se = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v))
                return f"{m:+.3f} ± {se:.3f}"

            roi_mean = f"{sum(e_roi) / len(e_roi):.3f} ({len(e_roi)})" if e_roi else "n/a"
            out.append(f"| {p} | {len(fs)} | {sum(e) / len(e):.3f} | {ms(d) if p != 'map' else '0'} | "
                       f"{roi_mean} | {ms(d_roi) if p != 'map' else '0'} | {sum(roa) / len(roa):.2f} | {ms(droa) if p != 'fixed' else '0'} | "
                       f"{sum(by[p][f]['refresh_seconds'] for f in fs) / len(fs):.1f} | "
                       f"{sum(by[p][f]['failed'] for f in fs)} |")
    return "\n".join(out)


def summary(paths: list[Path], metric: str = "label_error_roi") -> str:
    """One row per condition, one column per policy: mean ``metric`` and its paired difference
    from ``"map"`` (± one standard error, over the functions both have)."""
    rows = [json.loads(line) for path in paths if path.exists() for line in path.read_text().splitlines() if line]
    rows = [r for r in rows if metric in r]
    policies = [p for p in (*SHARED, *OWN) if any(r["policy"] == p for r in rows)]
    out = [f"| condition | {' | '.join(policies)} |", "|---" * (len(policies) + 1) + "|"]
    for condition in CONDITIONS:
        by: dict = {}
        for r in rows:
            if r["condition"] == condition:
                by.setdefault(r["policy"], {})[r["function"]] = r[metric]
        if not by:
            continue
        cells = []
        for p in policies:
            if p not in by:
                cells.append("")
                continue
            v = list(by[p].values())
            cell = f"{sum(v) / len(v):.3f}"
            if p != "map" and "map" in by:
                d = [by[p][f] - by["map"][f] for f in by[p] if f in by["map"]]
                if len(d) > 1:
                    m = sum(d) / len(d)
                    se = math.sqrt(sum((x - m) ** 2 for x in d) / (len(d) - 1) / len(d))
                    cell += f" ({m:+.3f} ± {se:.3f}, n={len(d)})"
            cells.append(cell)
        out.append(f"| {condition} | {' | '.join(cells)} |")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--conditions", default=",".join(CONDITIONS))
    parser.add_argument("--functions", type=int, default=30)
    parser.add_argument("--first", type=int, default=30, help="first function index (0..29 were used before)")
    parser.add_argument("--trials", type=int, default=80)
    parser.add_argument("--policies", default=",".join((*SHARED, *OWN)))
    parser.add_argument("--workers", type=int, default=max(os.cpu_count() or 1, 1))
    parser.add_argument("--out", default="benchmarks/results/learning_policies.jsonl")
    parser.add_argument("--table", action="store_true", help="only print the table of --out")
    parser.add_argument("--summary", nargs="*", metavar="JSONL",
                        help="only print the summary over these result files (default: --out)")
    args = parser.parse_args()
    out = Path(args.out)
    if args.summary is not None:
        paths = [Path(p) for p in args.summary] or [out]
        for metric in ("label_error_roi", "label_error", "roa"):
            print(f"\n{metric}: mean over functions (paired difference from map ± se, n functions)\n")
            print(summary(paths, metric))
        return
    if not args.table:
        out.parent.mkdir(parents=True, exist_ok=True)
        done = set()
        if out.exists():
            for line in out.read_text().splitlines():
                r = json.loads(line)
                done.add((r["condition"], r["function"], r["policy"]))
        policies = tuple(args.policies.split(","))
        units = []
        for c in args.conditions.split(","):
            for f in range(args.first, args.first + args.functions):
                todo = tuple(p for p in policies
                             if (c, f, p) not in done and not (p.startswith("paper-method") and c != "paper"))
                if todo:
                    units.append((c, f, args.trials, todo))
        with ProcessPoolExecutor(args.workers) as pool:
            futures = [pool.submit(run_unit, *u) for u in units]
            for fut in as_completed(futures):
                with out.open("a") as fh:
                    for r in fut.result():
                        fh.write(json.dumps(r) + "\n")
    print(table(out))


if __name__ == "__main__":
    main()
