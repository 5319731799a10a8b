r"""``roial init``, ``run``, ``status`` and ``export``: the study commands (parsing and printing only)."""

from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path
from typing import TextIO

import torch

from roial_torch.cli.common import (
    EXIT_FILE,
    EXIT_INTERRUPTED,
    EXIT_LOCKED,
    EXIT_OK,
    EXIT_USAGE,
    CLIError,
    configure_torch,
)
from roial_torch.loop import ROIAL
from roial_torch.studies import (
    StudyConfigError,
    StudyFileError,
    StudyLockedError,
    StudyStore,
    load_study_file,
)
from roial_torch.studies.session import StudyReplayError, StudySession, loop_from_store
from roial_torch.vocabulary import DECLINE_WORDS, QUIT_WORDS, parse_label, parse_preference

__all__ = ["cmd_export", "cmd_init", "cmd_run", "cmd_status", "describe_library_error"]


class _Quit(Exception):
    """The user asked to stop (q or EOF)."""


def describe_library_error(err: BaseException, study: str) -> str | None:
    """The one-line message of a library error the command line expects, else ``None``."""
    if isinstance(err, (StudyFileError, StudyConfigError)):
        return str(err)
    if isinstance(err, sqlite3.DatabaseError):
        return f"{study}: the study database is damaged or unreadable ({err})"
    return None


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
    if answer.casefold() in QUIT_WORDS:
        raise _Quit
    return answer


def _parse_label(answer: str, names) -> int | None | str:
    """``int`` label, ``None`` for a declining word, or an error message (``str``)."""
    if answer.casefold() in DECLINE_WORDS:
        return None
    try:
        return parse_label(answer, num_categories=len(names), category_names=names)
    except ValueError:
        return f"{answer!r} is not a category: answer a number 0..{len(names) - 1}, a category name, 'skip' or 'q'."


def _parse_preference(answer: str) -> str | None | tuple[str]:
    if answer.casefold() in DECLINE_WORDS:
        return None
    try:
        return parse_preference(answer)
    except ValueError:
        return (f"{answer!r} is not an answer: type b (better), w (worse), n (no preference) or q.",)


# ---------------------------------------------------------------------- init
def cmd_init(args: argparse.Namespace) -> int:
    configure_torch()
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
    configure_torch()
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
            out.write(f"Try: {space.format(trial.as_tensor())}\n")
            if trial.roi_fallback:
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
    configure_torch()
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
    configure_torch()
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
