"""The exploration behind docs/learning.md: strategies and refit policies on 12 development functions.

Each configuration runs the loop for 80 trials against a simulated user on one of the
development functions (GP-prior draws, lengthscale 0.15, seeds 100..111, the 20 x 20 x 20 grid;
user noise c_o = 0.1, c_p = 0.02; the paper's model settings, PAPER_SIMULATION) and scores the
ROI label error from the loop's own predictions (``ROIAL.predict_labels``) at 40 and 80 trials.
These functions are not those of the ``paper-3d`` benchmark, so the sweep
``benchmarks/sweeps/learning.toml`` (functions 0..29 of ``paper-3d``) is a held-out check of
what was chosen here.

Results are cached, one JSON line per (configuration, function), so an interrupted run resumes:

    python benchmarks/learning_exploration.py                 # every configuration (hours on 2 cores)
    python benchmarks/learning_exploration.py paper ivr       # some of them
    python benchmarks/learning_exploration.py --report        # the table from the cache
"""

from __future__ import annotations

import argparse
import json
import math
import statistics as st
import time
from pathlib import Path

import torch
from torch.distributions import Normal

from roial_torch.acquisition.variance import ROIExpectedLabelErrorReduction, ROIIntegratedVarianceReduction
from roial_torch.likelihoods import OrdinalLikelihood
from roial_torch.loop import ROIAL, AcquisitionStep, RandomStep, RefitPolicy
from roial_torch.presets import PAPER_SIMULATION as P
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import unit_grid

SPACE = unit_grid(3, 20)
X_ALL = SPACE.candidates()
FUNCTIONS = range(100, 112)
GC = ("ordinal_noise", "threshold_gaps")
IVR = ROIIntegratedVarianceReduction
EER = ROIExpectedLabelErrorReduction
EQUAL_PROBABILITY = tuple(Normal(0.0, 1.0).icdf(torch.tensor([0.2, 0.4, 0.6, 0.8], dtype=torch.float64)).tolist())


def make_user(k: int) -> SimulatedUser:
    return SimulatedUser(GPPriorLandscape(3, lengthscale=0.15, seed=k), num_categories=5, ordinal_noise=0.1,
                         preference_noise=0.02, seed=k, space=SPACE)


def loop(k: int, **kw) -> ROIAL:
    return ROIAL(SPACE, preset=P, seed=k, **kw)


def oracle(k: int, **kw) -> ROIAL:
    """The model told the user's true thresholds (a ceiling for what threshold learning can give)."""
    return loop(k, thresholds=tuple(make_user(k).thresholds.tolist()), **kw)


def wide_first_threshold(k: int) -> ROIAL:
    """b_1, the gaps and c_o refit with wide priors (sd 1 on the logs / on b_1)."""
    from gpytorch.priors import LogNormalPrior, NormalPrior

    t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    b = t(P.thresholds)
    gaps = b[1:] - b[:-1]
    lik = OrdinalLikelihood(
        b, t(0.1), learn_first_threshold=True,
        noise_prior=LogNormalPrior(t([math.log(0.1)]), t([1.0])),
        threshold_gaps_prior=LogNormalPrior(gaps.log(), torch.ones_like(gaps)),
        first_threshold_prior=NormalPrior(b[:1].clone(), torch.ones(1, dtype=torch.float64)),
    )
    return loop(k, ordinal_likelihood=lik,
                refit=refit(10, 20, learn=("first_threshold", "threshold_gaps", "ordinal_noise")))


def refit(every: int, start_after: int = 0, learn=GC) -> RefitPolicy:
    return RefitPolicy(every=every, start_after=start_after, learn=learn)


CONFIGS = {
    # the paper's method and other acquisitions at fixed hyperparameters
    "paper": lambda k: loop(k),
    "paper-all": lambda k: loop(k, subset_size="all"),
    "information-gain (no ROI restriction)": lambda k: loop(k, acquisition="information-gain"),
    "roi-uncertainty": lambda k: loop(k, acquisition="roi-uncertainty"),
    "random": lambda k: loop(k, acquisition="random"),
    "5 random trials first": lambda k: loop(k, strategy=[RandomStep(5), AcquisitionStep("roial")]),
    "ivr": lambda k: loop(k, acquisition=IVR),
    "eer (128 references)": lambda k: loop(k, acquisition=EER, acquisition_options={"num_reference": 128}),
    # fixed model settings other than the paper's
    "paper, nugget 1e-4": lambda k: loop(k, utility_noise=1e-4),
    "ivr, nugget 1e-4": lambda k: loop(k, acquisition=IVR, utility_noise=1e-4),
    "paper, c_o 0.04": lambda k: loop(k, ordinal_noise=0.04),
    "paper, c_o 0.04, c_p 0.008": lambda k: loop(k, ordinal_noise=0.04, preference_noise=0.008),
    "paper, outputscale 0.2": lambda k: loop(k, outputscale=0.2),
    "paper, outputscale 0.2, c_o 0.04, c_p 0.008": lambda k: loop(k, outputscale=0.2, ordinal_noise=0.04,
                                                                  preference_noise=0.008),
    "paper, equal-probability thresholds": lambda k: loop(k, thresholds=EQUAL_PROBABILITY),
    # oracle thresholds (not available in a real study)
    "oracle thresholds": lambda k: oracle(k),
    "oracle thresholds, nugget 1e-4": lambda k: oracle(k, utility_noise=1e-4),
    "oracle thresholds + ivr": lambda k: oracle(k, acquisition=IVR),
    # refit policies
    "refit c_o every 10": lambda k: loop(k, refit=refit(10, learn=("ordinal_noise",))),
    "refit outputscale every 10": lambda k: loop(k, refit=refit(10, learn=("outputscale",))),
    "refit outputscale, c_o every 10": lambda k: loop(k, refit=refit(10, learn=("outputscale", "ordinal_noise"))),
    "refit c_o, gaps every 10": lambda k: loop(k, refit=refit(10)),
    "refit c_o, gaps every 10 from 30": lambda k: loop(k, refit=refit(10, 30)),
    "refit c_o, gaps every 5 from 30": lambda k: loop(k, refit=refit(5, 30)),
    "refit gaps every 5 from 30": lambda k: loop(k, refit=refit(5, 30, learn=("threshold_gaps",))),
    "refit b_1, c_o, gaps (wide priors) every 10 from 20": wide_first_threshold,
    "equal-probability thresholds + refit c_o, gaps every 10 from 30": lambda k: loop(
        k, thresholds=EQUAL_PROBABILITY, refit=refit(10, 30)),
    # look-ahead acquisitions with refits
    "ivr + refit c_o, gaps every 10 from 20": lambda k: loop(k, acquisition=IVR, refit=refit(10, 20)),
    "ivr + refit c_o, gaps every 10 from 30": lambda k: loop(k, acquisition=IVR, refit=refit(10, 30)),
    "ivr + refit c_o, gaps every 5 from 20": lambda k: loop(k, acquisition=IVR, refit=refit(5, 20)),
    "ivr + refit c_o, gaps every 5 from 30": lambda k: loop(k, acquisition=IVR, refit=refit(5, 30)),
    "ivr + refit gaps every 5 from 30": lambda k: loop(k, acquisition=IVR, refit=refit(5, 30, learn=("threshold_gaps",))),
    "ivr-all + refit c_o, gaps every 10 from 30": lambda k: loop(k, acquisition=IVR, subset_size="all",
                                                                 refit=refit(10, 30)),
    "ivr-all + refit c_o, gaps every 5 from 30": lambda k: loop(k, acquisition=IVR, subset_size="all",
                                                                refit=refit(5, 30)),
    "eer (128 references) + refit c_o, gaps every 10 from 30": lambda k: loop(
        k, acquisition=EER, acquisition_options={"num_reference": 128}, refit=refit(10, 30)),
}


def run(k: int, make_loop, trials: int = 80, checkpoints=(40, 80)) -> dict:
    user = make_user(k)
    y_true = user.true_label(X_ALL)
    roi = y_true > 0
    lp = make_loop(k)
    prev, visits, out = None, 0, {}
    t0 = time.perf_counter()
    for t in range(1, trials + 1):
        x = lp.suggest().as_tensor()
        label, pref = user.answer(x, prev)
        visits += int(user.true_label(x.unsqueeze(0))[0] == 0)
        lp.observe(x, ordinal=label, preference=pref)
        prev = x
        if t in checkpoints:
            err = (lp.predict_labels(X_ALL) - y_true).abs().double()
            out[str(t)] = {"roi_err": err[roi].mean().item(), "err": err.mean().item(), "visits": visits}
    out["sec"] = time.perf_counter() - t0
    return out


def load(cache: Path) -> dict:
    done = {}
    if cache.exists():
        for line in cache.read_text().splitlines():
            r = json.loads(line)
            done[(r["config"], r["k"])] = r
    return done


def report(done: dict, names, base: str = "paper", at: str = "80") -> None:
    se = lambda x: st.stdev(x) / len(x) ** 0.5 if len(x) > 1 else math.nan  # noqa: E731
    print(f"| configuration | functions | ROI label error @{at} | paired difference vs {base} | ratio | ROA visits |")
    print("|---|---|---|---|---|---|")
    for name in names:
        rows = [(done[(name, k)], done.get((base, k))) for k in FUNCTIONS if (name, k) in done]
        if not rows:
            continue
        e = [r[at]["roi_err"] for r, _ in rows]
        d = [r[at]["roi_err"] - b[at]["roi_err"] for r, b in rows if b is not None]
        ratio = st.mean(e) / st.mean(b[at]["roi_err"] for _, b in rows if b is not None) if d else math.nan
        v = [r[at]["visits"] for r, _ in rows]
        print(f"| {name} | {len(e)} | {st.mean(e):.3f} ± {se(e):.3f} | {st.mean(d):+.3f} ± {se(d):.3f} | "
              f"{ratio:.3f} | {st.mean(v):.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("configs", nargs="*", help=f"configuration names (default: all {len(CONFIGS)})")
    parser.add_argument("--cache", type=Path, default=Path("learning-exploration.jsonl"))
    parser.add_argument("--report", action="store_true", help="print the table from the cache and stop")
    args = parser.parse_args()
    names = args.configs or list(CONFIGS)
    unknown = sorted(set(names) - set(CONFIGS))
    if unknown:
        parser.error(f"unknown configuration(s) {unknown}; choose from {list(CONFIGS)}")
    torch.set_num_threads(1)
    done = load(args.cache)
    if not args.report:
        for name in ["paper", *[n for n in names if n != "paper"]]:
            for k in FUNCTIONS:
                if (name, k) not in done:
                    rec = {"config": name, "k": k, **run(k, CONFIGS[name])}
                    with args.cache.open("a") as fh:
                        fh.write(json.dumps(rec) + "\n")
                    done[(name, k)] = rec
    report(done, names)


if __name__ == "__main__":
    main()
