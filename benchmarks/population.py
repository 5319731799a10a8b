"""A new participant's study with and without a population of earlier ones, paired.

Simulated populations on the paper's 3-D grid (``paper-3d``'s space, evaluation actions, label
scale and link; :class:`~roial_torch.simulation.population.SimulatedPopulation`): participant
``k``'s utility is ``sqrt(s) g + sqrt(1 - s) h_k`` with GP-prior draws of lengthscale 0.15,
thresholds at the paper's fractions of their own range, ``c_o = 0.1``, ``c_p = 0.02``; the
shared part ``s`` of the variance is 0.5, 0.6, 0.7, 0.8 for populations 0, 1, 2, 3 (then again).

For each population: six earlier participants run 40 trials each with today's default loop
(``ROIAL(space)``), then :meth:`Population.fit <roial_torch.population.Population.fit>` learns
from them. New participants, each run alone (``ROIAL(space)``) and informed
(``ROIAL(space, population=population)``) with the same user and seeds:

- ``sharing``: participants 6, 7, 8 of the population (their share is the population's);
- ``stranger``: participants 9, 10, 11 with share 0 (a landscape of their own alone).

After every answer the loop predicts the labels of all 8,000 actions (as the live page does), so
every due refresh runs, and that time is part of the trial's (the loop's time: suggestion,
observation and predictions; the simulated user's answer is not counted). The two modes of a
participant run one after the other in one process, in alternating order. Measured: the ROI label error
(mean |predicted - true label| over the actions whose true label is above 0) after 20 and 40
trials, visits to the region of avoidance (true label 0) in the first 20 and 40 trials, seconds
per trial, and the population fit's seconds.

Results are appended to ``--out`` as JSON lines as they finish (the earlier participants' trials
too), so a run resumes where it stopped; ``--report`` prints the tables from the file.

Run::

    python benchmarks/population.py --populations 4 --out benchmarks/results/population.jsonl
    python benchmarks/population.py --out benchmarks/results/population.jsonl --report
    python benchmarks/population.py --out benchmarks/results/population.jsonl --report --populations 2   # 0 and 1
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path
from typing import Any

import torch

SHARES = (0.5, 0.6, 0.7, 0.8)
EARLIER, TRIALS, CHECKPOINTS = 6, 40, (20, 40)
GROUPS = {"sharing": (6, 7, 8), "stranger": (9, 10, 11)}


def _read(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _append(path: Path, row: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")


def simulated(population: int):
    from roial_torch.simulation.population import SimulatedPopulation

    return SimulatedPopulation(share=SHARES[population % len(SHARES)], seed=1000 + population)


def earlier_trials(population: int, rows: list[dict[str, Any]], out: Path) -> list[list[dict[str, Any]]]:
    """The six earlier participants' trials (run with the default loop, or read back)."""
    from roial_torch.loop import ROIAL
    from roial_torch.loop.seeds import derived_seed
    from roial_torch.simulation.runner import run_trials

    sim = simulated(population)
    done = {r["participant"]: r["trials"] for r in rows if r["kind"] == "earlier" and r["population"] == population}
    out_trials = []
    for k in range(EARLIER):
        if k not in done:
            loop = ROIAL(sim.space, seed=derived_seed(population, "earlier", k))
            for _ in run_trials(loop, sim.user(k), TRIALS):
                pass
            done[k] = [{"action": list(t.action), "label": t.label, "preference": t.preference} for t in loop.trials]
            _append(out, {"kind": "earlier", "population": population, "participant": k, "trials": done[k]})
        out_trials.append(done[k])
    return out_trials


def fit_population(population: int, trials: list[list[dict[str, Any]]], variant: str):
    from roial_torch.population import ParticipantData, Population
    from roial_torch.presets import DEFAULT
    from roial_torch.vocabulary import Trial

    sim = simulated(population)
    data = [ParticipantData(f"participant {k}", sim.space, DEFAULT, tuple(
        Trial(i, "training", t["action"], t["label"], t["preference"]) for i, t in enumerate(ts)))
        for k, ts in enumerate(trials)]
    options = {"hierarchical": {"learn_population": True}}.get(variant, {})
    start = time.perf_counter()
    pop = Population.fit(data, progress=False, **options)
    return pop, time.perf_counter() - start


def run_participant(sim, participant: int, share: float | None, mode: str, population: Any, seed: int,
                    variant: str, predict_every_answer: bool = True) -> dict[str, Any]:
    from roial_torch.loop import ROIAL

    user = sim.user(participant, share=share)
    X = sim.space.candidates()
    truth = user.true_label(X)
    roi = truth > 0
    kwargs: dict[str, Any] = {}
    if mode == "population":
        kwargs["population"] = population
        if variant == "fixed-share":
            kwargs["hyperparameters"] = "map"
        elif variant == "share-only":
            from dataclasses import replace

            kwargs["hyperparameters"] = replace(population.policy, learn=("population_share",))
        elif variant == "lambda-1":
            kwargs["roi_lambda"] = -1.0
        elif variant == "learn-noises":
            from dataclasses import replace

            kwargs["hyperparameters"] = replace(population.policy, learn=(
                "population_share", "first_threshold", "ordinal_noise", "threshold_gaps", "preference_noise"))
    loop = ROIAL(sim.space, seed=seed, **kwargs)
    if variant == "random-first" and mode == "population":
        from roial_torch.loop.strategy import roial_strategy

        loop.strategy = roial_strategy(loop.settings.acquisition, initial_random=1)
    previous, visits, seconds, errors = None, [], [], {}
    for i in range(1, TRIALS + 1):
        start = time.perf_counter()
        s = loop.suggest()
        asked = time.perf_counter()
        x = s.as_tensor()
        label, pref = user.answer(x, previous)  # the simulated user's time is not the loop's
        answered = time.perf_counter()
        loop.observe(x, ordinal=label, preference=pref, trial_index=s.trial_index)
        if predict_every_answer or i in CHECKPOINTS:
            predicted = loop.predict_labels(X)  # the live page's predictions after each answer
        seconds.append(asked - start + time.perf_counter() - answered)
        visits.append(int(truth[s.index] == 0))
        previous = x
        if i in CHECKPOINTS:
            errors[i] = float((predicted[roi] - truth[roi]).abs().double().mean())
    report = loop.hyperparameter_report()
    return {
        "label_error_roi": errors, "roa_visits": {c: sum(visits[:c]) for c in CHECKPOINTS},
        "seconds_per_trial": statistics.fmean(seconds), "first_trial": visits[0],
        "share": (report["query"] or {}).get("population_share"),
        "first_trial_kind": getattr(loop.population_prior, "first_trial", None),
        "policy": loop.policy.name,
    }


def alone_again(args) -> None:
    """The new participants' alone loops again under today's default policy (the stored rows ran under the
    default of their day), predicting at the checkpoints only (a refresh depends on the answers up to it
    alone, so the label errors are those of a loop predicting after every answer; its time is not measured)."""
    from roial_torch.loop.seeds import derived_seed

    out = Path(args.out)
    torch.set_num_threads(1)
    rows = _read(out)
    done = {(r["population"], r["group"], r["participant"]) for r in rows if r["kind"] == "alone-again"}
    for r in rows:
        if r["kind"] != "new" or r["variant"] != "default" or r["population"] not in range(args.first, args.populations):
            continue
        p, g, k = r["population"], r["group"], r["participant"]
        if (p, g, k) in done:
            continue
        a = run_participant(simulated(p), k, 0.0 if g == "stranger" else None, "alone", None,
                            derived_seed(p, "new", k), "default", predict_every_answer=False)
        del a["seconds_per_trial"]
        _append(out, {"kind": "alone-again", "population": p, "group": g, "participant": k, "alone": a})
        print(f"  {g} {k} of population {p} ({a['policy']}): ROI error @20 {r['alone']['label_error_roi']['20']:.3f} "
              f"-> {a['label_error_roi'][20]:.3f}, @40 {r['alone']['label_error_roi']['40']:.3f} -> "
              f"{a['label_error_roi'][40]:.3f}; ROA@20 {r['alone']['roa_visits']['20']} -> {a['roa_visits'][20]}",
              flush=True)


def report_alone_again(args) -> None:
    """Informed (stored) against alone under the stored default and under today's, paired."""
    rows = [r for r in _read(Path(args.out)) if r.get("population") in range(args.first, args.populations)]
    again = {(r["population"], r["group"], r["participant"]): r["alone"] for r in rows if r["kind"] == "alone-again"}
    new = [r for r in rows if r["kind"] == "new" and r["variant"] == "default"
           and (r["population"], r["group"], r["participant"]) in again]
    policies = sorted({a["policy"] for a in again.values()})
    print(f"alone again under {', '.join(policies)}\n")
    print("| group | n | alone @20 (then, now) | alone @40 (then, now) | informed @20 - alone @40 (then, now) | "
          "informed @20 - alone @20 (now) | informed @40 - alone @40 (now) | ROA@20 alone (then, now) |")
    print("|---|---|---|---|---|---|---|---|")
    e = lambda a, c: a["label_error_roi"][str(c)]  # noqa: E731
    for g in GROUPS:
        sel = [r for r in new if r["group"] == g]
        if not sel:
            continue
        now = [again[(r["population"], g, r["participant"])] for r in sel]
        print(f"| {g} | {len(sel)} | {_mean_se([e(r['alone'], 20) for r in sel])}, {_mean_se([e(a, 20) for a in now])} | "
              f"{_mean_se([e(r['alone'], 40) for r in sel])}, {_mean_se([e(a, 40) for a in now])} | "
              f"{_mean_se([e(r['informed'], 20) - e(r['alone'], 40) for r in sel])}, "
              f"{_mean_se([e(r['informed'], 20) - e(a, 40) for r, a in zip(sel, now)])} | "
              f"{_mean_se([e(r['informed'], 20) - e(a, 20) for r, a in zip(sel, now)])} | "
              f"{_mean_se([e(r['informed'], 40) - e(a, 40) for r, a in zip(sel, now)])} | "
              f"{_mean_se([r['alone']['roa_visits']['20'] for r in sel])}, "
              f"{_mean_se([a['roa_visits']['20'] for a in now])} |")


def _fit_row(p: int, variant: str, pop: Any, seconds: float) -> dict[str, Any]:
    return {"kind": "fit", "population": p, "variant": variant, "seconds": seconds,
            "iterations": pop.fit_report["iterations"], "share": pop.share, "shares": pop.shares.tolist(),
            "true_share": SHARES[p % len(SHARES)], "distributions": pop.distributions(),
            "lengthscales": pop.lengthscales()}


def fits(args) -> None:
    """Only the population fits, default and hierarchical, with what each learned."""
    out = Path(args.out)
    torch.set_num_threads(1)
    for p in range(args.populations):
        trials = earlier_trials(p, _read(out), out)
        for variant in ("default", "hierarchical"):
            pop, seconds = fit_population(p, trials, variant)
            _append(out, {**_fit_row(p, variant, pop, seconds), "kind": "fit-only"})
            print(f"population {p} {variant}: {seconds:.1f} s, share {pop.share:.3f}", flush=True)


def run(args) -> None:
    from roial_torch.loop.seeds import derived_seed

    out = Path(args.out)
    torch.set_num_threads(1)
    for p in range(args.first, args.populations):
        rows = _read(out)
        trials = earlier_trials(p, rows, out)
        key = lambda r: (r.get("population"), r.get("variant"), r.get("group"), r.get("participant"))  # noqa: E731
        done = {key(r) for r in rows if r["kind"] == "new"}
        todo = [(g, k) for g, ks in GROUPS.items() for k in ks if (p, args.variant, g, k) not in done]
        if not todo:
            continue
        pop, fit_seconds = fit_population(p, trials, args.variant)
        _append(out, _fit_row(p, args.variant, pop, fit_seconds))
        print(f"population {p}: fitted in {fit_seconds:.1f} s, share {pop.share:.2f} "
              f"(true {SHARES[p % len(SHARES)]})", flush=True)
        sim = simulated(p)
        for group, k in todo:
            share = 0.0 if group == "stranger" else None
            seed = derived_seed(p, "new", k)
            # alternate the order so that neither mode always runs first (timings side by side)
            modes = ("alone", "population") if k % 2 else ("population", "alone")
            result = {m: run_participant(sim, k, share, m, pop, seed, args.variant) for m in modes}
            a, b = result["alone"], result["population"]
            _append(out, {"kind": "new", "population": p, "variant": args.variant, "group": group,
                          "participant": k, "alone": a, "informed": b})
            print(f"  {group} {k}: ROI error @20 {a['label_error_roi'][20]:.3f} -> {b['label_error_roi'][20]:.3f}, "
                  f"@40 {a['label_error_roi'][40]:.3f} -> {b['label_error_roi'][40]:.3f}; ROA@20 "
                  f"{a['roa_visits'][20]} -> {b['roa_visits'][20]}; s/trial {a['seconds_per_trial']:.3f} -> "
                  f"{b['seconds_per_trial']:.3f}", flush=True)


def _mean_se(values: list[float]) -> str:
    m = statistics.fmean(values)
    se = statistics.stdev(values) / math.sqrt(len(values)) if len(values) > 1 else float("nan")
    return f"{m:.3f} ± {se:.3f}"


def report(args) -> None:
    """The tables, over the populations ``--first`` to ``--populations - 1``."""
    rows = [r for r in _read(Path(args.out)) if r.get("population") in range(args.first, args.populations)]
    new = [r for r in rows if r["kind"] == "new"]
    fits = [r for r in rows if r["kind"] == "fit"]
    variants = sorted({r["variant"] for r in new}, key=lambda v: (v != "default", v))
    print("| variant | group | n | alone @20 | alone @40 | population @20 | population @40 | "
          "population @20 - alone @40 | population @20 - alone @20 | ROA@20 alone | ROA@20 population | "
          "ROA@20 difference | ROA ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for v in variants:
        for g in GROUPS:
            sel = [r for r in new if r["variant"] == v and r["group"] == g]
            if not sel:
                continue
            e = lambda r, m, c: r[m]["label_error_roi"][str(c)]  # noqa: E731
            roa = lambda r, m: r[m]["roa_visits"]["20"]  # noqa: E731
            ra = [roa(r, "alone") for r in sel]
            rp = [roa(r, "informed") for r in sel]
            ratio = statistics.fmean(rp) / statistics.fmean(ra) if statistics.fmean(ra) else float("nan")
            print(f"| {v} | {g} | {len(sel)} | {_mean_se([e(r, 'alone', 20) for r in sel])} | "
                  f"{_mean_se([e(r, 'alone', 40) for r in sel])} | {_mean_se([e(r, 'informed', 20) for r in sel])} | "
                  f"{_mean_se([e(r, 'informed', 40) for r in sel])} | "
                  f"{_mean_se([e(r, 'informed', 20) - e(r, 'alone', 40) for r in sel])} | "
                  f"{_mean_se([e(r, 'informed', 20) - e(r, 'alone', 20) for r in sel])} | "
                  f"{_mean_se(ra)} | {_mean_se(rp)} | {_mean_se([b - a for a, b in zip(ra, rp)])} | {ratio:.2f} |")
    print()
    print("| variant | group | n | population @40 - alone @40 | ROA@40 alone | ROA@40 population | s / trial alone | "
          "s / trial population | ratio (per participant, mean) | learned share (end) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for v in variants:
        for g in GROUPS:
            sel = [r for r in new if r["variant"] == v and r["group"] == g]
            if not sel:
                continue
            ta = [r["alone"]["seconds_per_trial"] for r in sel]
            tp = [r["informed"]["seconds_per_trial"] for r in sel]
            shares = [r["informed"]["share"] for r in sel if r["informed"]["share"] is not None]
            d40 = [r['informed']['label_error_roi']['40'] - r['alone']['label_error_roi']['40'] for r in sel]
            print(f"| {v} | {g} | {len(sel)} | {_mean_se(d40)}"
                  f" | {_mean_se([r['alone']['roa_visits']['40'] for r in sel])} | "
                  f"{_mean_se([r['informed']['roa_visits']['40'] for r in sel])} | {_mean_se(ta)} | {_mean_se(tp)} | "
                  f"{_mean_se([b / a for a, b in zip(ta, tp)])} | {_mean_se(shares) if shares else '-'} |")
    print()
    print("| variant | population | true share | fitted mean share | fit seconds | iterations |")
    print("|---|---|---|---|---|---|")
    for r in fits:
        print(f"| {r['variant']} | {r['population']} | {r['true_share']} | {r['share']:.3f} | {r['seconds']:.1f} | "
              f"{r['iterations']} |")
    only = [r for r in rows if r["kind"] == "fit-only"]
    if only:
        print()
        print("| fit | population | true share | mean share | c_o median [90%] | c_p median [90%] | gaps median | "
              "shared lengthscales | personal lengthscales | seconds | iterations |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        f = lambda v: "[" + ", ".join(f"{x:.3g}" for x in v) + "]"  # noqa: E731
        for r in only:
            d = r["distributions"]
            print(f"| {r['variant']} | {r['population']} | {r['true_share']} | {r['share']:.3f} | "
                  f"{d['ordinal_noise']['median']:.3g} {f(d['ordinal_noise']['interval'])} | "
                  f"{d['preference_noise']['median']:.3g} {f(d['preference_noise']['interval'])} | "
                  f"{f(d['threshold_gaps']['median'])} | {f(r['lengthscales']['shared'])} | "
                  f"{f(r['lengthscales']['personal'])} | {r['seconds']:.1f} | {r['iterations']} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--populations", type=int, default=4)
    parser.add_argument("--first", type=int, default=0, help="start at this population (run ranges in parallel "
                                                              "processes with separate --out files, then concatenate)")
    parser.add_argument("--variant", default="default",
                        help="default | fixed-share (no share learning) | learn-noises (the share, c_o, the gaps "
                             "and c_p learned too) | share-only (the share alone, not b_1) | lambda-1 (roi_lambda -1 "
                             "for the informed loop) | random-first | hierarchical")
    parser.add_argument("--out", default="benchmarks/results/population.jsonl")
    parser.add_argument("--report", action="store_true")
    parser.add_argument("--fits", action="store_true", help="only the population fits, default and hierarchical")
    parser.add_argument("--alone-again", action="store_true",
                        help="the new participants' alone loops again under today's default (with --report: the "
                             "table of informed against both)")
    args = parser.parse_args()
    if args.alone_again:
        (report_alone_again if args.report else alone_again)(args)
        return
    (report if args.report else fits if args.fits else run)(args)


if __name__ == "__main__":
    main()
