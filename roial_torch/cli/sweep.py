r"""``roial sweep`` and ``roial figures``: run a simulation sweep, draw its figures (parsing and printing only)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from roial_torch.cli.common import EXIT_FILE, EXIT_OK, EXIT_USAGE, CLIError, configure_torch

__all__ = ["cmd_figures", "cmd_sweep"]


def _int_list(text: str | None, what: str) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CLIError(f"{what} must be comma-separated integers, got {text!r}", EXIT_USAGE) from None


def cmd_sweep(args: argparse.Namespace) -> int:
    configure_torch()
    from roial_torch.simulation.sweep import Sweep, SweepError, run_sweep

    try:
        sweep = Sweep.from_toml(args.sweep)
    except SweepError as e:
        raise CLIError(str(e), EXIT_USAGE) from None
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise CLIError(f"--workers must be >= 1, got {workers}", EXIT_USAGE)
    path = Path(args.sweep)
    out = Path(args.out) if args.out else path.with_name(f"{path.stem}-results")
    where = f"Dask scheduler {args.scheduler}" if args.scheduler else (
        "this process" if workers == 1 else f"{workers} local worker processes")
    cells = sweep.studies()
    print(f"Sweep {path}: {len(cells)} cells ({sweep.benchmark}, {len(sweep.functions)} function(s) x "
          f"{len(sweep.seeds)} seed(s), {sweep.trials} trials each) on {where} -> {out}", file=sys.stderr)
    try:
        table = run_sweep(sweep, out, workers=workers, scheduler=args.scheduler, progress=not args.quiet,
                          csv=args.csv)
    except OSError as e:
        raise CLIError(f"{out}: {e}", EXIT_FILE) from None
    run = table.attrs["run"]
    wall, trials = run["wall_seconds"], run["trials_run"]
    rate = f", {trials / wall:.1f} trials/s" if wall > 0 and trials else ""
    print(f"{run['cells']} cells: {run['cells_run']} run, {run['cells_skipped']} already done; "
          f"{trials} trials in {wall:.1f} s{rate}")
    print(f"Results: {out / 'results.parquet'}" + (f", {out / 'results.csv'}" if args.csv else "")
          + f" ({len(table)} rows); draw them with: roial figures {out}")
    return EXIT_OK


def cmd_figures(args: argparse.Namespace) -> int:
    from roial_torch.simulation.figures import draw_figures
    from roial_torch.simulation.sweep import load_results

    try:
        table = load_results(args.results)
    except FileNotFoundError as e:
        raise CLIError(str(e), EXIT_FILE) from None
    except (OSError, ValueError) as e:
        raise CLIError(f"{args.results}: cannot read the results table: {e}", EXIT_FILE) from None
    src = Path(args.results)
    out = Path(args.out) if args.out else (src if src.is_dir() else src.parent) / "figures"
    formats = [f.strip().lower() for f in args.format.split(",") if f.strip()]
    try:
        files = draw_figures(table, out, formats=formats, prefix=args.prefix, at=_int_list(args.at, "--at"),
                             reference=args.reference)
    except ValueError as e:
        raise CLIError(str(e), EXIT_USAGE) from None
    for f in files:
        print(f)
    return EXIT_OK
