"""Draw the figures and print the tables of docs/simulation-study.md from the sweeps' results.

Run the sweeps first (``benchmarks/sweeps/*.toml``, see the page), then::

    python benchmarks/simulation_study.py --results DIR --out docs/simulation-study

where ``DIR`` holds one results folder per sweep (``paper-lambda``, ``paper-noise``,
``paper-subset``, ``hartmann3-subset``; missing ones are skipped). Prints Markdown tables: the
paired comparisons the page quotes and each sweep's throughput (from its ``runs.jsonl``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

from roial_torch.simulation.figures import (  # noqa: E402
    conditions,
    paired_differences,
    plot_confusion_grid,
    plot_curves,
    plot_illustration_1d,
    summary_markdown,
)
from roial_torch.simulation.sweep import load_results  # noqa: E402

#: sweep -> (reference condition, checkpoints, curve panels)
SWEEPS = {
    "paper-lambda": ("λ=none", [40, 80, 160, 240], None),
    "paper-noise": (None, [50, 100], ["roa_visits", "label_error", "label_error_roi", "preference_error_roi"]),
    "paper-subset": ("M=all", [50, 100], ["roa_visits", "label_error", "label_error_roi", "preference_error",
                                          "preference_error_roi", "utility_error_roi"]),
    "hartmann3-subset": ("M=all", [50, 100], ["roa_visits", "label_error", "label_error_roi", "preference_error",
                                              "preference_error_roi", "utility_error_roi"]),
}
METRICS = ("roa_visits", "label_error", "label_error_roi", "preference_error_roi", "roi_accuracy")


def save(fig, path: Path, dpi: int) -> None:
    """Save a PNG with a 128-colour palette (a third of the size, for the repository)."""
    from PIL import Image

    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    Image.open(path).convert("RGB").quantize(colors=128).save(path, optimize=True)


def _pm(m: float, s: float, digits: int) -> str:
    return "–" if math.isnan(m) else f"{m:+.{digits}f} ± {s:.{digits}f}"


def paired_markdown(table, reference: str, at, title: str) -> str:
    d = paired_differences(table, reference=reference, at=at, metrics=METRICS)
    head = ["trials", "condition", "n", "ROA visits", "label error", "label error (ROI)", "pref. error (ROI)",
            "ROI accuracy"]
    lines = [f"**{title}** (condition minus {reference}, mean ± SE over paired units; [fraction lower | higher])", "",
             "| " + " | ".join(head) + " |", "|" + "|".join("---" if h == "condition" else "---:" for h in head) + "|"]
    for _, r in d.iterrows():
        cells = [str(r["trial"]), r["condition"], str(r["n"])]
        for m in METRICS:
            digits = 1 if m == "roa_visits" else 3
            cells.append(f"{_pm(r[m + '_diff'], r[m + '_se'], digits)} [{r[m + '_lower']:.2f} \\| {r[m + '_higher']:.2f}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def throughput(folder: Path) -> str:
    runs = [json.loads(line) for line in (folder / "runs.jsonl").read_text().splitlines() if line.strip()]
    trials = sum(r["trials_run"] for r in runs)
    wall = sum(r["wall_seconds"] for r in runs)
    workers = runs[-1]["workers"]
    return (f"{folder.name}: {runs[-1]['cells']} cells, {trials} trials run in {len(runs)} run(s), {wall:.0f} s wall, "
            f"{trials / wall:.2f} trials/s, {trials / wall / workers:.2f} trials/s per worker ({workers} workers)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", required=True, help="folder of the sweeps' results folders")
    p.add_argument("--out", required=True, help="folder for the figures (e.g. docs/simulation-study)")
    p.add_argument("--dpi", type=int, default=72)
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    save(plot_illustration_1d(0, trials=(1, 3, 5, 20)), out / "illustration-1d.png", args.dpi)
    for name, (reference, at, panels) in SWEEPS.items():
        folder = Path(args.results) / name
        if not (folder / "results.parquet").exists():
            print(f"<!-- {name}: no results -->")
            continue
        table = load_results(folder)
        save(plot_curves(table, metrics=panels), out / f"{name}-curves.png", args.dpi)
        if name == "paper-lambda":
            save(plot_confusion_grid(table[table["roi_lambda"] == -0.45], at=[80, 240]), out / f"{name}-confusion.png",
                 args.dpi)
        print(f"## {name}\n")
        print(throughput(folder) + "\n")
        if name == "paper-noise":  # lambda -0.45 against no ROI at each noise level, then noise against c_o = 0.1
            for co, g in table.groupby("ordinal_noise"):
                print(paired_markdown(g, "λ=none", at, f"c_o = {co:g}"))
            for lam, g in table.groupby("roi_lambda"):
                ref = next(c for c in dict.fromkeys(conditions(g)[1]) if "c_o=0.1 " in c + " ")
                print(paired_markdown(g, ref, at, f"noise, λ = {'none' if lam == math.inf else lam}"))
        else:
            print(paired_markdown(table, reference, at, name))
        (out / f"{name}-summary.md").write_text(summary_markdown(table, at=at, reference=reference) + "\n")


if __name__ == "__main__":
    main()
