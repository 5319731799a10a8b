r"""``roial simulate``: run :func:`roial_torch.simulation.simulate` and print its summary."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from roial_torch.cli.common import EXIT_FILE, EXIT_OK, EXIT_USAGE, CLIError, configure_torch
from roial_torch.presets import get_preset

__all__ = ["cmd_simulate"]


def cmd_simulate(args: argparse.Namespace) -> int:
    configure_torch()
    from roial_torch.simulation import simulate

    try:  # the preset's acquisition unless one is named (roi-variance for the library's default, roial)
        acquisition = args.acquisition if args.acquisition is not None else get_preset(args.preset).acquisition
    except (ValueError, TypeError) as e:
        raise CLIError(str(e), EXIT_USAGE) from None
    print(f"Simulating {args.trials} trials of acquisition {acquisition} with preset {args.preset} on a "
          f"{args.dim}-D GP-prior landscape (seed {args.seed}) ...", file=sys.stderr)
    try:
        summary = simulate(
            dim=args.dim, trials=args.trials, seed=args.seed, acquisition=acquisition, grid=args.grid,
            preset=args.preset, hyperparameters=args.hyperparameters, progress=not args.quiet,
        )
    except (ValueError, TypeError) as e:
        raise CLIError(str(e), EXIT_USAGE) from None
    out_dir = Path(args.out)
    trial_log = summary.pop("trial_log")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with open(out_dir / "trials.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["trial", *[f"x{k + 1}" for k in range(args.dim)], "label", "preference", "true_label",
                        "acquisition_value", "roi_fallback"])
            for r in trial_log:
                value = r["acquisition_value"]
                w.writerow([r["trial"], *(repr(v) for v in r["action"]), "" if r["label"] is None else r["label"],
                            r["preference"] or "", r["true_label"], "" if value is None else repr(value),
                            r["roi_fallback"]])
        with open(out_dir / "summary.json", "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=2)
            fh.write("\n")
    except OSError as e:
        raise CLIError(f"{out_dir}: cannot write results: {e}", EXIT_FILE) from None
    print(f"Acquisition: {summary['acquisition']}, {summary['trials']} trials on {summary['num_actions']} actions "
          f"({summary['dim']}-D grid, {summary['grid']} per axis), seed {summary['seed']}, "
          f"{summary['seconds']:.1f} s")
    print(f"Preset: {summary['preset']} ({summary['preset_description']})")
    hp = summary["hyperparameters"]
    if hp["mode"] != "fixed":
        print(f"Hyperparameters: {hp['policy']} ({hp['mode']} of {', '.join(hp['learn'])}; queries {hp['queries']}), "
              f"{hp['refreshes']} refresh(es), {hp['seconds']:.1f} s")
    print(f"Held-out ordinal label error mean|y_pred - y_true| over {summary['num_test_actions']} "
          f"random actions: {summary['label_error']:.3f}")
    print(f"Visits to the true region of avoidance: {summary['visits_to_region_of_avoidance']} of "
          f"{summary['trials']} trials (it covers {100 * summary['true_region_of_avoidance_fraction']:.0f}% "
          "of the actions)")
    if summary["roi_fallbacks"]:
        print(f"ROI fallbacks (no candidate in the ROI): {summary['roi_fallbacks']}")
    print(f"Results: {out_dir / 'summary.json'}, {out_dir / 'trials.csv'}")
    return EXIT_OK
