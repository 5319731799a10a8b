"""The tables of docs/learning.md from a sweep's results: each strategy against a reference, paired.

    python benchmarks/learning_report.py learning-results --at 40 80
    python benchmarks/learning_report.py learning-grid-results --at 80 --by roi_lambda ordinal_noise
    python benchmarks/learning_report.py learning-grid-results --at 80 --by roi_lambda ordinal_noise \
        --pair paper=paper+refit-gc-5-from30 --pair ivr=ivr+refit-gc-5-from30

For every checkpoint (and every setting named by ``--by``), each strategy's mean ROI label
error, its paired difference from the reference strategy over the same functions and seeds
(mean ± standard error), the ratio of the means, the label error over every action, the
ROA visits and their paired difference, and the mean share of the estimated ROI.
"""

from __future__ import annotations

import argparse

import numpy as np

from roial_torch.simulation.sweep import load_results

UNIT = ["benchmark", "function", "seed"]


def _mean_se(values, digits: int = 3, *, signed: bool = False) -> str:
    """``"mean ± standard error"`` of ``values`` (with the sign for a difference)."""
    v = np.asarray(values, dtype=float)
    se = v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else float("nan")
    return f"{v.mean():{'+' if signed else ''}.{digits}f} ± {se:.{digits}f}"


def _pm(values, digits: int = 3) -> str:
    return _mean_se(values, digits, signed=True)


def report(table, *, reference: str, at, by=()) -> str:
    lines = []
    settings = list(by)
    header = "| " + " | ".join([*settings, "trials", "strategy", "n", "ROI label error", "difference", "ratio",
                                "label error (all)", "difference (all)", "ROA visits", "difference",
                                "estimated ROI share"]) + " |"
    lines += [header, "|" + "---|" * (header.count("|") - 1)]
    keys = settings + ["trial"]
    for key, g in table[table["trial"].isin(at)].groupby(keys, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        base = g[g["strategy"] == reference].set_index(UNIT)
        for strategy in dict.fromkeys(g["strategy"]):
            s = g[g["strategy"] == strategy].set_index(UNIT)
            common = s.index.intersection(base.index)
            s, b = s.loc[common], base.loc[common]
            d_roi = s["label_error_roi"] - b["label_error_roi"]
            d_all = s["label_error"] - b["label_error"]
            d_vis = s["roa_visits"] - b["roa_visits"]
            same = strategy == reference
            cells = [*(str(k) for k in key), _mean_se(s["label_error_roi"]),
                     "" if same else _pm(d_roi),
                     "" if same else f"{s['label_error_roi'].mean() / b['label_error_roi'].mean():.3f}",
                     _mean_se(s["label_error"]), "" if same else _pm(d_all),
                     _mean_se(s["roa_visits"], 1), "" if same else _pm(d_vis, 1), f"{s['roi_fraction'].mean():.2f}"]
            cells.insert(len(key), strategy)
            cells.insert(len(key) + 1, str(len(common)))
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pairs(table, *, pairs, at, by=()) -> str:
    """One row per setting and pair ``base=other``: ``other - base``, paired (e.g. a refit's effect)."""
    settings = list(by)
    header = "| " + " | ".join([*settings, "trials", "base", "other", "n", "base ROI label error",
                                "difference (ROI)", "difference (all)", "difference (ROA visits)"]) + " |"
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for key, g in table[table["trial"].isin(at)].groupby(settings + ["trial"], sort=True):
        key = key if isinstance(key, tuple) else (key,)
        for base_name, other_name in pairs:
            b = g[g["strategy"] == base_name].set_index(UNIT)
            o = g[g["strategy"] == other_name].set_index(UNIT)
            common = o.index.intersection(b.index)
            b, o = b.loc[common], o.loc[common]
            lines.append("| " + " | ".join([
                *(str(k) for k in key), base_name, other_name, str(len(common)), _mean_se(b["label_error_roi"]),
                _pm(o["label_error_roi"] - b["label_error_roi"]), _pm(o["label_error"] - b["label_error"]),
                _pm(o["roa_visits"] - b["roa_visits"], 1),
            ]) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("results", help="a sweep's results folder or results.parquet")
    parser.add_argument("--reference", default="paper", help="the reference strategy (default: paper)")
    parser.add_argument("--at", type=int, nargs="+", default=[80], help="checkpoints (default: 80)")
    parser.add_argument("--by", nargs="*", default=[],
                        help="setting columns to split by (e.g. roi_lambda ordinal_noise)")
    parser.add_argument("--pair", action="append", default=[], metavar="BASE=OTHER",
                        help="instead of the table against --reference: OTHER minus BASE, paired (repeatable)")
    args = parser.parse_args()
    table = load_results(args.results)
    missing = sorted(set(args.at) - set(table["trial"]))
    if missing:
        parser.error(f"no checkpoint(s) {missing} in the results; they have {sorted(set(table['trial']))}")
    if args.reference not in set(table["strategy"]):
        parser.error(f"no strategy {args.reference!r}; the strategies are {sorted(set(table['strategy']))}")
    if args.pair:
        chosen = [tuple(p.split("=", 1)) for p in args.pair]
        bad = [p for p, c in zip(args.pair, chosen) if len(c) != 2 or not set(c) <= set(table["strategy"])]
        if bad:
            parser.error(f"--pair needs BASE=OTHER with two strategies of the results, got {bad}")
        print(pairs(table, pairs=chosen, at=args.at, by=args.by))
    else:
        print(report(table, reference=args.reference, at=args.at, by=args.by))


if __name__ == "__main__":
    main()
