r"""``roial sweep``: run a simulation sweep (parsing and printing only)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from roial_torch.cli.common import EXIT_FILE, EXIT_OK, EXIT_USAGE, CLIError, configure_torch

__all__ = ["cmd_sweep"]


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
          + f" ({len(table)} rows)")
    return EXIT_OK
