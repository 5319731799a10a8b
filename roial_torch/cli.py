r"""The ``roial`` command line: create, run, inspect and export studies; simulate the loop.

Subcommands::

    roial init STUDY.toml [--db PATH]      create a study database (default STUDY.db)
    roial run STUDY.db                     interactive trials (stop with q / Ctrl-C / EOF, resume any time)
    roial status STUDY.db                  progress, last trial, ROI size, predicted label counts
    roial export STUDY.db --csv OUT.csv | --json OUT.json [--overwrite]
    roial simulate [--dim 2] [--trials 60] [--seed 0] [--method roial|random] [--out DIR]

``run`` commits every answer to the database before the next suggestion is computed, and
records every suggestion before it is shown, so that a run stopped at any point (even
killed) resumes with all answered trials and shows the same pending suggestion. Exit codes:
0 success (or stopped by the user), 1 unusable study file, 2 bad arguments or study file
(TOML), 3 study locked by another process, 130 interrupted by Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import torch

from roial_torch.loop import DEFAULT_THRESHOLDS, ROIAL
from roial_torch.session import StudyReplayError, StudySession, loop_from_store
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import unit_grid
from roial_torch.studies import (
    StudyConfigError,
    StudyFileError,
    StudyLockedError,
    StudyStore,
    load_study_file,
)

__all__ = ["main"]

EXIT_OK = 0
EXIT_FILE = 1
EXIT_USAGE = 2
EXIT_LOCKED = 3
EXIT_INTERRUPTED = 130

_QUIT = {"q", "quit", "exit"}
_SKIP = {"n", "none", "skip", "s", "-"}
_BETTER = {"b", "better", "+"}
_WORSE = {"w", "worse"}


class CLIError(Exception):
    """An error shown to the user as one line, with an exit code (no traceback)."""

    def __init__(self, message: str, code: int = EXIT_FILE) -> None:
        super().__init__(message)
        self.code = code


class _Quit(Exception):
    """The user asked to stop (q or EOF)."""


# ---------------------------------------------------------------------- helpers
def _open_store(path: str, *, writable: bool) -> StudyStore:
    try:
        return StudyStore.open(path, writable=writable)
    except StudyLockedError as e:
        raise CLIError(str(e), EXIT_LOCKED) from None
    except FileNotFoundError as e:
        raise CLIError(str(e), EXIT_FILE) from None
    except StudyFileError as e:
        raise CLIError(str(e), EXIT_FILE) from None
    except OSError as e:
        raise CLIError(f"{path}: cannot open: {e}", EXIT_FILE) from None


def _loop_from_store(store: StudyStore) -> ROIAL:
    try:
        return loop_from_store(store)
    except StudyReplayError as e:
        raise CLIError(str(e), EXIT_FILE) from None


def _session(store: StudyStore) -> StudySession:
    try:
        return StudySession(store)
    except StudyReplayError as e:
        raise CLIError(str(e), EXIT_FILE) from None


def _ask(prompt: str, out: TextIO) -> str:
    out.write(prompt)
    out.flush()
    line = sys.stdin.readline()
    if line == "":
        raise _Quit
    answer = line.strip()
    if answer.lower() in _QUIT:
        raise _Quit
    return answer


def _parse_label(answer: str, names: Sequence[str]) -> int | None | str:
    """``int`` label, ``None`` for an explicit skip, or an error message (``str``)."""
    a = answer.strip()
    if a.lower() in ("skip", "none"):
        return None
    if a.isdigit():
        y = int(a)
        if 0 <= y < len(names):
            return y
        return f"{a} is not a category number (0..{len(names) - 1})."
    low = [n.lower() for n in names]
    if a.lower() in low:
        return low.index(a.lower())
    return f"{a!r} is not a category: answer a number 0..{len(names) - 1}, a category name, 'skip' or 'q'."


def _parse_preference(answer: str) -> str | None | tuple[str]:
    a = answer.strip().lower()
    if a in _BETTER:
        return "better"
    if a in _WORSE:
        return "worse"
    if a in _SKIP:
        return None
    return (f"{answer!r} is not an answer: type b (better), w (worse), n (no preference) or q.",)


# ---------------------------------------------------------------------- init
def cmd_init(args: argparse.Namespace) -> int:
    toml = Path(args.study)
    try:
        config = load_study_file(toml)
    except FileNotFoundError:
        raise CLIError(f"{toml}: no such study file.", EXIT_USAGE) from None
    except StudyConfigError as e:
        raise CLIError(str(e), EXIT_USAGE) from None
    except OSError as e:
        raise CLIError(f"{toml}: cannot read: {e}", EXIT_USAGE) from None
    db = Path(args.db) if args.db else toml.with_suffix(".db")
    try:
        store = StudyStore.create(db, config)
    except FileExistsError as e:
        raise CLIError(str(e), EXIT_FILE) from None
    except StudyFileError as e:
        raise CLIError(str(e), EXIT_FILE) from None
    except OSError as e:
        raise CLIError(f"{db}: cannot create: {e}", EXIT_FILE) from None
    store.close()
    s = config.space
    print(f"Created study {config.name!r} in {db}")
    print(f"  {s.dim} parameters ({', '.join(s.names)}), "
          f"{s.size if s.is_finite else 'continuous'} actions, {config.num_categories} categories, "
          f"{config.training_trials} training + {config.validation_trials} validation trials.")
    print(f"Start it with: roial run {db}")
    return EXIT_OK


# ---------------------------------------------------------------------- run
def cmd_run(args: argparse.Namespace) -> int:
    out = sys.stdout
    store = _open_store(args.study, writable=True)
    try:
        return _run(store, out)
    finally:
        store.close()


def _run(store: StudyStore, out: TextIO) -> int:
    config = store.config
    space = config.space
    names = config.category_names
    session = _session(store)
    loop = session.loop
    total = config.total_trials
    out.write(f"Study {config.name!r}: {store.num_trials} of {total} trials done.\n")
    out.write("Categories (label 0 is the worst):\n")
    for i, (n, d) in enumerate(config.categories):
        out.write(f"  {i} = {n}" + (f": {d}" if d else "") + "\n")
    out.write("Answer with a number or a name ('skip' to decline); q, Ctrl-C or Ctrl-D stops (resume any time).\n")
    out.flush()
    try:
        while not session.finished:
            trial = session.next_trial()  # recorded in the store before it is shown
            i = trial.trial_index
            out.write(f"\n--- Trial {i + 1} of {total} ({trial.phase}) ---\n")
            out.write(f"Try: {space.format(torch.tensor(trial.action, dtype=torch.float64))}\n")
            if trial.metadata.get("roi_fallback"):
                out.write("(note: no action was inside the region of interest; chosen among all actions)\n")
            out.flush()
            while True:
                r = _parse_label(_ask(f"Label [0-{len(names) - 1} or name]: ", out), names)
                if isinstance(r, str):
                    out.write(f"  Invalid: {r}\n")
                    continue
                label = r
                break
            preference = None
            if i > 0 and not trial.ask_preference:
                out.write("(same action as the previous trial: no preference asked)\n")
            elif trial.ask_preference:
                prev = session.previous_action
                out.write(f"Previous action: {space.format(torch.tensor(prev, dtype=torch.float64))}\n")
                while True:
                    p = _parse_preference(
                        _ask("Compared with the previous action, is this one better or worse? "
                             "[b]etter / [w]orse / [n]one: ", out)
                    )
                    if isinstance(p, tuple):
                        out.write(f"  Invalid: {p[0]}\n")
                        continue
                    preference = p
                    break
            session.answer(label, preference)  # committed before the next suggestion
            shown = "declined" if label is None else f"{label} ({names[label]})"
            out.write(f"Recorded trial {i + 1}: label {shown}, preference {preference or 'none'}.\n")
            out.flush()
    except _Quit:
        out.write(f"\nStopped with {store.num_trials} of {total} trials recorded. "
                  f"Resume with: roial run {store.path}\n")
        return EXIT_OK
    except KeyboardInterrupt:
        out.write(f"\nInterrupted with {store.num_trials} of {total} trials recorded. "
                  f"Resume with: roial run {store.path}\n")
        return EXIT_INTERRUPTED
    out.write(f"\nStudy complete: {total} trials recorded in {store.path}.\n")
    if config.validation_trials:
        out.write("Validation (rows: reported, columns: predicted):\n" + loop.validation_report().format() + "\n")
    return EXIT_OK


# ---------------------------------------------------------------------- status
def cmd_status(args: argparse.Namespace) -> int:
    store = _open_store(args.study, writable=False)
    try:
        config = store.config
        trials = store.trials()
        tr = sum(t.phase == "training" for t in trials)
        va = sum(t.phase == "validation" for t in trials)
        print(f"Study {config.name!r} ({store.path})")
        print(f"Trials: {len(trials)} of {config.total_trials} "
              f"(training {tr}/{config.training_trials}, validation {va}/{config.validation_trials})")
        space = config.space
        if trials:
            t = trials[-1]
            lab = "declined" if t.label is None else f"{t.label} ({t.label_name})"
            print(f"Last trial: #{t.index + 1} ({t.phase}, {t.timestamp}): {space.format(torch.tensor(t.action))}; "
                  f"label {lab}; preference {t.preference or 'none'}")
        else:
            print("Last trial: none yet")
        pending = store.pending_suggestion()
        if pending is not None:
            print(f"Pending suggestion for trial #{pending.trial_index + 1}: "
                  f"{space.format(torch.tensor(pending.action))}")
        loop = _loop_from_store(store)
        if space.is_finite:
            roi = loop.roi_mask()
            n = roi.numel()
            print(f"Region of interest: {int(roi.sum())} of {n} actions ({100.0 * float(roi.sum()) / n:.1f}%)")
            labels = loop.predict_labels(space.candidates())
            counts = torch.bincount(labels, minlength=config.num_categories).tolist()
            print("Predicted labels: " + ", ".join(f"{nm}: {c}" for nm, c in zip(config.category_names, counts)))
        if va:
            print("Validation (rows: reported, columns: predicted):")
            print(loop.validation_report().format())
    finally:
        store.close()
    return EXIT_OK


# ---------------------------------------------------------------------- export
def cmd_export(args: argparse.Namespace) -> int:
    if not args.csv and not args.json:
        raise CLIError("export needs --csv OUT.csv and/or --json OUT.json.", EXIT_USAGE)
    store = _open_store(args.study, writable=False)
    try:
        n = store.num_trials
        for kind, target in (("csv", args.csv), ("json", args.json)):
            if not target:
                continue
            try:
                path = getattr(store, f"export_{kind}")(target, overwrite=args.overwrite)
            except (FileExistsError, ValueError) as e:
                raise CLIError(str(e), EXIT_FILE) from None
            except OSError as e:
                raise CLIError(f"{target}: cannot write: {e}", EXIT_FILE) from None
            print(f"Wrote {n} trials to {path} ({kind.upper()})")
    finally:
        store.close()
    return EXIT_OK


# ---------------------------------------------------------------------- simulate
def _progress(i: int, n: int, start: float, err: TextIO, width: int = 30) -> None:
    done = int(width * i / n)
    elapsed = time.perf_counter() - start
    err.write(f"\r[{'#' * done}{'.' * (width - done)}] {i}/{n} trials  {elapsed:5.1f}s")
    if i == n:
        err.write("\n")
    err.flush()


def simulate(
    *,
    dim: int = 2,
    trials: int = 60,
    seed: int = 0,
    method: str = "roial",
    grid: int | None = None,
    lengthscale: float = 0.15,
    progress: TextIO | None = None,
    num_test: int = 1000,
) -> dict[str, Any]:
    """Run the loop against a simulated user on a GP-prior landscape; return a summary dict.

    The held-out label error is ``mean |y_pred - y_true|`` over ``num_test`` uniform random
    points of the space's box (true labels: the user's noiseless ones).

    The paper's simulation settings: utility lengthscale 0.15 (and the same in the model),
    5 categories with the user's thresholds at fractions of the landscape's range, user
    noise ``c_o = 0.1``, ``c_p = 0.02``; model thresholds ``cumsum([-0.5, 0.4, 0.4, 0.4])``,
    utility noise 0.01, ``lambda = -0.45``. ``grid`` values per axis default to 30 in 2-D.
    """
    if grid is None:
        grid = {1: 200, 2: 30, 3: 20}.get(dim, 8)
    space = unit_grid(dim, grid)
    landscape = GPPriorLandscape(dim, lengthscale=lengthscale, seed=seed)
    user = SimulatedUser(landscape, num_categories=5, ordinal_noise=0.1, preference_noise=0.02, seed=seed, space=space)
    loop = ROIAL(
        space,
        thresholds=DEFAULT_THRESHOLDS,
        ordinal_noise=0.1,
        preference_noise=0.02,
        lengthscales=lengthscale,
        utility_noise=0.01,
        roi_lambda=-0.45,
        seed=seed,
        method=method,
    )
    start = time.perf_counter()
    rows = []
    previous = None
    for i in range(trials):
        s = loop.suggest()
        x = s.action
        label = user.label(x)
        pref = None if previous is None else ("better" if user.prefer(x, previous) else "worse")
        loop.observe(x, ordinal=label, preference=pref)
        rows.append(
            {
                "trial": i,
                "action": x.tolist(),
                "label": label,
                "preference": pref,
                "true_label": int(user.true_label(x.unsqueeze(0))[0]),
                "acquisition_value": s.acquisition_value,
                "roi_fallback": s.roi_fallback,
            }
        )
        previous = x
        if progress is not None:
            _progress(i + 1, trials, start, progress)
    elapsed = time.perf_counter() - start
    # Held-out actions: uniform random points of the space's box (the landscape and the
    # model are defined everywhere), so the error is not limited to the grid's few actions.
    g = torch.Generator().manual_seed(10_000 + seed)
    X_test = space.unnormalize(torch.rand(num_test, dim, generator=g, dtype=torch.float64))
    err = (loop.predict_labels(X_test) - user.true_label(X_test)).abs().double().mean().item()
    visits = sum(r["true_label"] == 0 for r in rows)
    return {
        "method": method,
        "dim": dim,
        "grid": grid,
        "num_actions": space.size,
        "trials": trials,
        "seed": seed,
        "label_error": err,
        "num_test_actions": int(X_test.shape[0]),
        "visits_to_region_of_avoidance": visits,
        "true_region_of_avoidance_fraction": float(user.in_region_of_avoidance(space.candidates()).double().mean()),
        "roi_fallbacks": sum(bool(r["roi_fallback"]) for r in rows),
        "seconds": elapsed,
        "trial_log": rows,
    }


def cmd_simulate(args: argparse.Namespace) -> int:
    if args.dim < 1 or args.trials < 1:
        raise CLIError("--dim and --trials must be positive.", EXIT_USAGE)
    out_dir = Path(args.out)
    print(f"Simulating {args.trials} trials of {args.method} on a {args.dim}-D GP-prior landscape "
          f"(seed {args.seed}) ...", file=sys.stderr)
    summary = simulate(
        dim=args.dim, trials=args.trials, seed=args.seed, method=args.method, grid=args.grid,
        progress=None if args.quiet else sys.stderr,
    )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        trial_log = summary.pop("trial_log")
        with open(out_dir / "trials.csv", "w", encoding="utf-8") as fh:
            names = [f"x{k + 1}" for k in range(args.dim)]
            fh.write(",".join(["trial", *names, "label", "preference", "true_label", "acquisition_value",
                               "roi_fallback"]) + "\n")
            for r in trial_log:
                fh.write(",".join([str(r["trial"]), *(repr(v) for v in r["action"]), str(r["label"]),
                                   r["preference"] or "", str(r["true_label"]),
                                   "" if r["acquisition_value"] is None else repr(r["acquisition_value"]),
                                   str(r["roi_fallback"])]) + "\n")
        with open(out_dir / "summary.json", "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=2)
            fh.write("\n")
    except OSError as e:
        raise CLIError(f"{out_dir}: cannot write results: {e}", EXIT_FILE) from None
    print(f"Method: {summary['method']}, {summary['trials']} trials on {summary['num_actions']} actions "
          f"({summary['dim']}-D grid, {summary['grid']} per axis), seed {summary['seed']}, "
          f"{summary['seconds']:.1f} s")
    print(f"Held-out ordinal label error mean|y_pred - y_true| over {summary['num_test_actions']} "
          f"random actions: {summary['label_error']:.3f}")
    print(f"Visits to the true region of avoidance: {summary['visits_to_region_of_avoidance']} of "
          f"{summary['trials']} trials (it covers {100 * summary['true_region_of_avoidance_fraction']:.0f}% "
          "of the actions)")
    if summary["roi_fallbacks"]:
        print(f"ROI fallbacks (no candidate in the ROI): {summary['roi_fallbacks']}")
    print(f"Results: {out_dir / 'summary.json'}, {out_dir / 'trials.csv'}")
    return EXIT_OK


# ---------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="roial",
        description="ROIAL: learn a person's preference landscape from ordinal labels and pairwise preferences.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    q = sub.add_parser("init", help="create a study database from a TOML study file")
    q.add_argument("study", metavar="STUDY.toml")
    q.add_argument("--db", metavar="PATH", help="database to create (default: STUDY.db next to the TOML file)")
    q.set_defaults(func=cmd_init)

    q = sub.add_parser("run", help="run (or resume) the interactive trials of a study")
    q.add_argument("study", metavar="STUDY.db")
    q.set_defaults(func=cmd_run)

    q = sub.add_parser("status", help="show a study's progress and current model")
    q.add_argument("study", metavar="STUDY.db")
    q.set_defaults(func=cmd_status)

    q = sub.add_parser("export", help="export a study's trials as CSV and/or JSON")
    q.add_argument("study", metavar="STUDY.db")
    q.add_argument("--csv", metavar="OUT.csv")
    q.add_argument("--json", metavar="OUT.json")
    q.add_argument("--overwrite", action="store_true", help="replace existing output files")
    q.set_defaults(func=cmd_export)

    q = sub.add_parser("simulate", help="run the whole loop against a simulated user (no files needed)")
    q.add_argument("--dim", type=int, default=2)
    q.add_argument("--trials", type=int, default=60)
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--method", choices=("roial", "random"), default="roial")
    q.add_argument("--grid", type=int, default=None, help="values per axis (default: 30 in 2-D, 20 in 3-D)")
    q.add_argument("--out", metavar="DIR", default="roial-simulation", help="results folder (default: %(default)s)")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=cmd_simulate)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``roial`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # The loop's matrices are small (n x n with n the number of trials): one BLAS thread is
    # fastest; on a loaded 2-core machine more threads made the default simulation 5x slower.
    threads = os.environ.get("ROIAL_NUM_THREADS", "1")
    if not threads.strip().isdigit() or int(threads) < 1:
        print(f"roial: error: ROIAL_NUM_THREADS must be a positive integer, got {threads!r}", file=sys.stderr)
        return EXIT_USAGE
    torch.set_num_threads(int(threads))
    try:
        return int(args.func(args))
    except CLIError as e:
        print(f"roial: error: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print("\nroial: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (StudyFileError, StudyConfigError) as e:
        print(f"roial: error: {e}", file=sys.stderr)
        return EXIT_FILE
    except sqlite3.DatabaseError as e:
        study = getattr(args, "study", "")
        print(f"roial: error: {study}: the study database is damaged or unreadable ({e})", file=sys.stderr)
        return EXIT_FILE


if __name__ == "__main__":
    sys.exit(main())
