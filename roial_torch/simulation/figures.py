r"""The paper's simulation figures and a Markdown summary, drawn from a sweep's results table.

A *condition* is one combination of the settings that vary in the table (strategy, lambda,
subset size ``M``, the user's noise); its *units* are the (function, seed) pairs it ran on.
Every statistic is over units: the mean and its standard error (``ddof = 1`` standard
deviation over :math:`\sqrt{n}`), and, against a reference condition, the mean *paired*
difference over the units both ran on, with its standard error (the same functions and users
for every condition, so pairing removes the spread between functions).

- :func:`plot_curves`: the learning curves, one panel per metric (cumulative ROA visits,
  label and preference errors over the whole space and in the true ROI, the paper's
  Error(N) per ROI action), one line and standard-error band per condition: with lambda varying
  it is the paper's Fig. 5a, with ``M`` its Fig. 3b-c, with the noise its Fig. 6;
- :func:`plot_confusion_grid`: the 5 x 5 confusion matrices (true label rows, predicted label
  columns, column-normalised, summed over units) at chosen checkpoints, the ROI block
  outlined: the paper's Fig. 5b;
- :func:`summary_markdown`: the statistics at chosen checkpoints as Markdown tables;
- :func:`plot_illustration_1d`: the paper's Fig. 1, a 1-D study's posterior after 1, 3, 5
  and 20 trials (it runs the study: 1-D trials take milliseconds);
- :func:`draw_figures`: all of them into a folder (what ``roial figures RESULTS`` runs).

**Populations.** A sweep of simulated populations (``[population]``,
:mod:`roial_torch.simulation.sweep`) adds the conditions' columns ``earlier_participants``
(``P``), ``population_share`` (``s``) and ``newcomer``; its paired differences compare each
condition with the reference *strategy* (default the first, e.g. ``alone``) on the same new
participants: the same ``population_share`` and ``newcomer`` and the same (function, seed) units.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from roial_torch.plotting import plot_confusion_matrix, plot_learning_curves, plot_posterior_1d

__all__ = [
    "CONDITION_COLUMNS",
    "CURVE_METRICS",
    "PARTICIPANT_COLUMNS",
    "conditions",
    "draw_figures",
    "paired_differences",
    "plot_confusion_grid",
    "plot_illustration_1d",
    "plot_curves",
    "summary_markdown",
    "summary_table",
]

#: Columns whose combinations are the conditions compared.
CONDITION_COLUMNS = ("strategy", "roi_lambda", "subset_size", "ordinal_noise", "preference_noise",
                     "earlier_participants", "population_share", "newcomer")
#: Condition columns that say who the participant is (a population's): a paired difference is
#: taken between conditions that agree on them.
PARTICIPANT_COLUMNS = ("population_share", "newcomer")
#: Columns identifying a unit (the same function and user across conditions).
UNIT_COLUMNS = ("function", "seed")
#: Metric -> axis label, in panel order.
CURVE_METRICS = {
    "roa_visits": "visits to the true ROA (cumulative)",
    "label_error": "label error, whole space",
    "label_error_roi": "label error, true ROI",
    "preference_error": "preference error, whole space",
    "preference_error_roi": "preference error, true ROI",
    "utility_error_roi": "Error(N) / |ROI| (model units)",
}
#: Columns of the summary table (metric -> header).
SUMMARY_METRICS = {
    "roa_visits": "ROA visits",
    "label_error": "label error",
    "label_error_roi": "label error (ROI)",
    "preference_error": "pref. error",
    "preference_error_roi": "pref. error (ROI)",
    "roi_accuracy": "ROI accuracy",
    "seconds_per_trial": "s / trial",
}


def _fmt_value(column: str, v: Any) -> str:
    if column == "roi_lambda":
        return "none" if v == math.inf else f"{v:g}"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


_SHORT = {"roi_lambda": "λ", "subset_size": "M", "ordinal_noise": "c_o", "preference_noise": "c_p",
          "earlier_participants": "P", "population_share": "s"}


def conditions(table: Any) -> tuple[list[str], Any]:
    """The varying condition columns and a Series of condition labels, one per row.

    Returns:
        ``(columns, labels)``: the columns of :data:`CONDITION_COLUMNS` that take more than
        one value in ``table``, and each row's label such as ``"roial λ=-0.45"`` (the strategy
        name, then ``name=value`` for the other varying columns; ``λ=none``: no ROI).
    """
    import pandas as pd

    varying = [c for c in CONDITION_COLUMNS if c in table.columns and table[c].nunique(dropna=False) > 1]
    if not varying:
        return [], pd.Series([str(table["strategy"].iloc[0])] * len(table), index=table.index)

    def label(row) -> str:
        parts = []
        for c in varying:
            text = _fmt_value(c, row[c])
            parts.append(text if c in ("strategy", "newcomer") else f"{_SHORT[c]}={text}")
        return " ".join(parts)

    return varying, table.apply(label, axis=1)


def _with_conditions(table: Any) -> Any:
    t = table.copy()
    t["condition"] = conditions(t)[1]
    return t


def _checkpoints_at(table: Any, at: Sequence[int] | None) -> list[int]:
    trials = sorted(int(v) for v in table["trial"].unique())
    if at is None:
        last = trials[-1]
        return [t for t in (80, last) if t in trials and (t != 80 or last > 80)] or [last]
    missing = sorted(set(at) - set(trials))
    if missing:
        raise ValueError(f"no checkpoint at trial(s) {missing}; the table has {trials}.")
    return list(at)


def _sem(values: np.ndarray) -> float:
    v = values[~np.isnan(values)]
    return float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan


def summary_table(table: Any, *, at: Sequence[int] | None = None) -> Any:
    """Mean and standard error over units of each summary metric, per benchmark, condition
    and checkpoint (a tidy :class:`pandas.DataFrame`: ``n``, ``<metric>`` and ``<metric>_se``).

    Args:
        table: A results table (:func:`~roial_torch.simulation.sweep.run_sweep`).
        at: Checkpoints (default: 80 and the last one, as the paper's confusion matrices).
    """
    import pandas as pd

    t = _with_conditions(table)
    rows = []
    order = list(dict.fromkeys(t["condition"]))
    for (bench, trial), g in t[t["trial"].isin(_checkpoints_at(t, at))].groupby(["benchmark", "trial"], sort=True):
        for cond in order:
            c = g[g["condition"] == cond]
            if c.empty:
                continue
            row = {"benchmark": bench, "trial": int(trial), "condition": cond, "n": len(c)}
            for m in SUMMARY_METRICS:
                vals = c[m].to_numpy(dtype=float)
                row[m] = float(np.nanmean(vals)) if np.isfinite(vals).any() else math.nan
                row[f"{m}_se"] = _sem(vals)
            rows.append(row)
    return pd.DataFrame(rows)


def paired_differences(table: Any, *, reference: str | None = None, at: Sequence[int] | None = None,
                       metrics: Sequence[str] = ("roa_visits", "label_error", "label_error_roi",
                                                 "preference_error_roi")) -> Any:
    """Mean paired difference (condition minus reference) over shared units, with its standard error.

    Args:
        table: A results table.
        reference: The reference condition's label (default: the first condition); for a
            population sweep, the reference strategy's name (default: the first strategy),
            each condition compared with that strategy's condition of the same participants
            (:data:`PARTICIPANT_COLUMNS`).
        at: Checkpoints (as :func:`summary_table`).
        metrics: The metrics compared.

    Returns:
        A :class:`pandas.DataFrame`: ``benchmark``, ``trial``, ``condition``, ``reference``,
        ``n`` (shared units), and for each metric ``<metric>_diff``, ``<metric>_se``,
        ``<metric>_lower`` and ``<metric>_higher`` (the fractions of units where the condition
        is lower, higher; the rest are ties).
    """
    import pandas as pd

    t = _with_conditions(table)
    order = list(dict.fromkeys(t["condition"]))
    references = _references(t, order, reference)
    rows = []
    for (bench, trial), g in t[t["trial"].isin(_checkpoints_at(t, at))].groupby(["benchmark", "trial"], sort=True):
        for cond in order:
            ref = references[cond]
            if cond == ref:
                continue
            base = g[g["condition"] == ref].set_index(list(UNIT_COLUMNS))
            other = g[g["condition"] == cond].set_index(list(UNIT_COLUMNS))
            shared = base.index.intersection(other.index)
            if shared.empty:
                continue
            row = {"benchmark": bench, "trial": int(trial), "condition": cond, "reference": ref, "n": len(shared)}
            for m in metrics:
                d = other.loc[shared, m].to_numpy(dtype=float) - base.loc[shared, m].to_numpy(dtype=float)
                row[f"{m}_diff"] = float(np.nanmean(d)) if np.isfinite(d).any() else math.nan
                row[f"{m}_se"] = _sem(d)
                ok = d[~np.isnan(d)]
                row[f"{m}_lower"] = float(np.mean(ok < 0)) if ok.size else math.nan
                row[f"{m}_higher"] = float(np.mean(ok > 0)) if ok.size else math.nan
            rows.append(row)
    return pd.DataFrame(rows)


def _references(t: Any, order: list[str], reference: str | None) -> dict[str, str]:
    """Each condition's reference condition: ``reference`` (default the first condition), or for a
    population table the reference strategy's condition of the same participants (itself when
    it is one, or when there is none)."""
    people = [c for c in PARTICIPANT_COLUMNS if c in t.columns]
    if not people:
        ref = order[0] if reference is None else reference
        if ref not in order:
            raise ValueError(f"no condition {ref!r}; the conditions are {order}.")
        return {c: ref for c in order}
    strategies = list(dict.fromkeys(t["strategy"]))
    strategy = strategies[0] if reference is None else reference
    if strategy not in strategies:
        raise ValueError(f"no strategy {strategy!r}; the strategies are {strategies} (a population sweep's reference "
                         "is a strategy, compared on the same participants).")
    first = t.drop_duplicates("condition").set_index("condition")
    key = lambda c: tuple(first.loc[c, people])  # noqa: E731
    own = {key(c): c for c in order if first.loc[c, "strategy"] == strategy}
    return {c: own.get(key(c), c) for c in order}


def _pm(mean: float, se: float, digits: int) -> str:
    if math.isnan(mean):
        return "–"
    return f"{mean:.{digits}f}" if math.isnan(se) else f"{mean:.{digits}f} ± {se:.{digits}f}"


def summary_markdown(table: Any, *, at: Sequence[int] | None = None, reference: str | None = None) -> str:
    """Markdown tables of :func:`summary_table` and :func:`paired_differences` (mean ± standard error)."""
    s = summary_table(table, at=at)
    lines = []
    for bench, g in s.groupby("benchmark", sort=False):
        units = table[table["benchmark"] == bench]
        lines.append(f"### {bench}: {units['function'].nunique()} function(s) x {units['seed'].nunique()} seed(s)")
        lines.append("")
        lines.append("Mean ± standard error over (function, seed) units.")
        lines.append("")
        head = ["trials", "condition", "n", *SUMMARY_METRICS.values()]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join("---:" if h not in ("condition",) else "---" for h in head) + "|")
        for _, r in g.iterrows():
            cells = [str(r["trial"]), r["condition"], str(r["n"])]
            for m in SUMMARY_METRICS:
                digits = 1 if m == "roa_visits" else (4 if m == "seconds_per_trial" else 3)
                cells.append(_pm(r[m], r[f"{m}_se"], digits))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        d = paired_differences(table[table["benchmark"] == bench], at=at, reference=reference)
        if not d.empty:
            refs = list(dict.fromkeys(d["reference"]))
            against = f"**{refs[0]}**" if len(refs) == 1 else "the reference strategy's condition of the same " \
                "participants (**" + "**, **".join(refs) + "**)"
            lines.append(f"Paired differences, condition minus {against} over the same units "
                         "(mean ± standard error; in brackets the fractions of units where the condition is "
                         "lower | higher, the rest are ties):")
            lines.append("")
            metrics = [c[: -len("_diff")] for c in d.columns if c.endswith("_diff")]
            head = ["trials", "condition", "n", *(SUMMARY_METRICS.get(m, m) for m in metrics)]
            lines.append("| " + " | ".join(head) + " |")
            lines.append("|" + "|".join("---:" if h != "condition" else "---" for h in head) + "|")
            for _, r in d.iterrows():
                cells = [str(r["trial"]), r["condition"], str(r["n"])]
                for m in metrics:
                    digits = 2 if m == "roa_visits" else 3
                    cells.append(f"{_pm(r[m + '_diff'], r[m + '_se'], digits)} "
                                 f"[{r[m + '_lower']:.2f} \\| {r[m + '_higher']:.2f}]")
                lines.append("| " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


def plot_curves(table: Any, *, metrics: Sequence[str] | None = None, fig: Any = None) -> Any:
    """Learning curves of one benchmark: a panel per metric, a line and standard-error band per condition.

    Args:
        table: Results of one benchmark.
        metrics: Columns to plot (default :data:`CURVE_METRICS`).
        fig: A matplotlib figure to draw on (default: a new one).

    Returns:
        The figure; each panel's lines have gids ``"mean_<condition>"`` and bands
        ``"sem_<condition>"`` (:func:`~roial_torch.plotting.plot_learning_curves`).
    """
    import matplotlib.pyplot as plt

    metrics = list(CURVE_METRICS) if metrics is None else list(metrics)
    t = _with_conditions(table)
    order = list(dict.fromkeys(t["condition"]))
    trials = sorted(int(v) for v in t["trial"].unique())
    ncols = 2 if len(metrics) == 4 else min(3, len(metrics))
    nrows = math.ceil(len(metrics) / ncols)
    if fig is None:
        fig = plt.figure(figsize=(4.2 * ncols, 3.1 * nrows + 0.5))
    axes = fig.subplots(nrows, ncols, squeeze=False).reshape(-1)
    for ax, m in zip(axes, metrics):
        results = {}
        for cond in order:
            wide = t[t["condition"] == cond].pivot_table(index=list(UNIT_COLUMNS), columns="trial", values=m,
                                                         dropna=False)
            results[cond] = wide.reindex(columns=trials).to_numpy(dtype=float)
        plot_learning_curves(results, trials=trials, ylabel=CURVE_METRICS.get(m, m), band="sem",
                             count_label="units", ax=ax)
        ax.get_legend().remove()
        ax.grid(alpha=0.3)
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    handles, labels = axes[0].get_legend_handles_labels()
    width, height = fig.get_size_inches()
    per_row = max(1, min(len(labels), int(width // (0.5 + 0.07 * max(len(t) for t in labels)))))
    fig.legend(handles, labels, loc="upper center", ncol=per_row, fontsize="small", frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.22 / height * (1 + math.ceil(len(labels) / per_row))))
    return fig


def plot_confusion_grid(table: Any, *, at: Sequence[int] | None = None, max_conditions: int = 6,
                        fig: Any = None) -> Any:
    """Column-normalised confusion matrices (summed over units), a row per condition, a column per checkpoint.

    Args:
        table: Results of one benchmark.
        at: Checkpoints (default: 80 and the last one).
        max_conditions: Draw at most this many conditions (the first ones).
        fig: A figure to draw on.
    """
    import matplotlib.pyplot as plt

    t = _with_conditions(table)
    order = list(dict.fromkeys(t["condition"]))[:max_conditions]
    at = _checkpoints_at(t, at)
    cols = sorted((c for c in t.columns if c.startswith("confusion_")), key=lambda c: (int(c[10:-1]), int(c[-1])))
    r = math.isqrt(len(cols))
    if fig is None:
        fig = plt.figure(figsize=(3.6 * len(at), 3.5 * len(order)))
    axes = fig.subplots(len(order), len(at), squeeze=False)
    for i, cond in enumerate(order):
        for j, trial in enumerate(at):
            rows = t[(t["condition"] == cond) & (t["trial"] == trial)]
            C = rows[cols].to_numpy(dtype=float).sum(0).reshape(r, r)
            ax = axes[i, j]
            plot_confusion_matrix(C, normalize="column", ax=ax)
            for text in ax.texts:  # summed counts are large: the fractions only
                text.set_text(text.get_text().split("\n")[0])
            B = np.array([[C[0, 0], C[0, 1:].sum()], [C[1:, 0].sum(), C[1:, 1:].sum()]])
            ax.set_ylabel("true label")
            ax.set_title(f"{cond}, {trial} trials\nROI accuracy {(B[0, 0] + B[1, 1]) / B.sum():.3f} ({len(rows)} units)",
                         fontsize="small")
    fig.tight_layout()
    return fig


def plot_illustration_1d(
    function: int = 0, trials: Sequence[int] = (1, 3, 5, 20), *, benchmark: str = "illustration-1d", seed: int = 0,
    fig: Any = None,
) -> Any:
    r"""The paper's Fig. 1: the posterior of a 1-D study after each of ``trials`` trials.

    Runs :class:`~roial_torch.simulation.runner.SimulatedStudy` ``(benchmark, function, seed)``
    with the benchmark's settings (``illustration-1d``: lambda = 0.5) and draws, per panel, the
    posterior mean, the band :math:`\mu \pm \lambda\sigma`, the estimated ROI, the queried
    actions and the true utility in the model's units
    (:func:`~roial_torch.simulation.metrics.to_model_scale`, so the true and the model's
    :math:`b_1` coincide).
    """
    import matplotlib.pyplot as plt

    from roial_torch.simulation.benchmarks import get_benchmark
    from roial_torch.simulation.metrics import to_model_scale
    from roial_torch.simulation.runner import SimulatedStudy, function_truth, loop_for, run_trials, user_for

    study = SimulatedStudy(benchmark=benchmark, function=function, seed=seed, trials=max(trials),
                           checkpoints=(max(trials),)).resolved()
    bench = get_benchmark(benchmark)
    if bench.space.dim != 1:
        raise ValueError(f"plot_illustration_1d needs a 1-D benchmark, {benchmark!r} has {bench.space.dim} parameters.")
    truth = function_truth(bench, function, study.num_pairs)
    user, loop = user_for(study, bench), loop_for(study, bench)
    if fig is None:
        fig = plt.figure(figsize=(3.6 * len(trials), 3.2))
    axes = fig.subplots(1, len(trials), squeeze=False)[0]
    done = 0
    for ax, n in zip(axes, sorted(trials)):
        for _ in run_trials(loop, user, n - done, true_labels=truth.labels):
            pass
        done = n
        f = to_model_scale(truth.utility, truth.thresholds, loop.thresholds)
        plot_posterior_1d(loop, truth.X, true_utility=f, ax=ax)
        ax.set_title(f"trial {n}", fontsize="medium")
        if ax is not axes[0]:
            ax.get_legend().remove()
    fig.tight_layout()
    return fig


def draw_figures(table: Any, out: str | os.PathLike, *, formats: Sequence[str] = ("png",), prefix: str = "",
                 at: Sequence[int] | None = None, reference: str | None = None, dpi: int = 90) -> list[Path]:
    """Draw :func:`plot_curves` and :func:`plot_confusion_grid` per benchmark, and ``summary.md``.

    Args:
        table: A results table.
        out: Folder for the files (created).
        formats: File formats (``"png"``, ``"pdf"``, ``"svg"``).
        prefix: Prefix of every file name.
        at: Checkpoints of the confusion matrices and the summary.
        reference: The reference condition of the paired differences.
        dpi: Resolution of raster formats.

    Returns:
        The files written: ``<prefix><benchmark>-curves.<fmt>``,
        ``<prefix><benchmark>-confusion.<fmt>`` and ``<prefix>summary.md``.
    """
    import matplotlib.pyplot as plt

    bad = sorted(set(formats) - {"png", "pdf", "svg"})
    if bad:
        raise ValueError(f"unknown figure format(s) {bad}; use png, pdf or svg.")
    if table.empty:
        raise ValueError("the results table is empty.")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for bench, g in table.groupby("benchmark", sort=False):
        for kind, draw in (("curves", lambda: plot_curves(g)), ("confusion", lambda: plot_confusion_grid(g, at=at))):
            fig = draw()
            for fmt in formats:
                path = out / f"{prefix}{bench}-{kind}.{fmt}"
                fig.savefig(path, dpi=dpi)
                written.append(path)
            plt.close(fig)
    md = out / f"{prefix}summary.md"
    md.write_text(summary_markdown(table, at=at, reference=reference) + "\n", encoding="utf-8")
    written.append(md)
    return written
