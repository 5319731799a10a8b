r"""``roial init`` and ``roial run``: create a study and run its trials (parsing and printing only).

``run`` checks everything it can before a participant is asked: the study opens writable
(not read-only, not locked, undamaged), a first write succeeds (so a full disk or a
read-only folder stops it here), and a pending suggestion is an action of the space. If the
answer still cannot be written, the message names the cause, repeats the answer that was not
recorded, and offers to try again once the cause is fixed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TextIO

from roial_torch.cli.common import (
    EXIT_CANNOT_WRITE,
    EXIT_FILE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    CLIError,
    configure_torch,
    describe_library_error,
    open_store,
)
from roial_torch.population.studies import prepare_study_config
from roial_torch.studies import StudyConfigError, StudyFileError, StudyStore, StudyWriteError, load_study_file
from roial_torch.studies.session import StudyReplayError, StudySession, check_loop_settings
from roial_torch.vocabulary import DECLINE_WORDS, QUIT_WORDS, Answer, parse_label, parse_preference

__all__ = ["cmd_init", "cmd_run"]


class _Quit(Exception):
    """The user asked to stop (q or EOF)."""


def _ask(prompt: str, out: TextIO) -> str:
    out.write(prompt)
    out.flush()
    stdin = sys.stdin
    raw = stdin.buffer.readline() if hasattr(stdin, "buffer") else stdin.readline()
    if not raw:
        raise _Quit
    # bytes that are not UTF-8 become U+FFFD and then an invalid answer, never an exception
    answer = (raw.decode("utf-8", errors="replace") if isinstance(raw, bytes) else raw).strip()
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
        # a population named by the study file is fitted here, once, and stored with the study
        config = prepare_study_config(load_study_file(toml), path=toml, progress=True)
        check_loop_settings(config, str(toml))  # everything the loop would refuse at the first trial
    except FileNotFoundError:
        raise CLIError(f"{toml}: no such study file.", EXIT_USAGE) from None
    except (StudyConfigError, StudyReplayError) as e:
        raise CLIError(str(e), EXIT_USAGE) from None
    except OSError as e:
        raise CLIError(f"{toml}: cannot read: {e.strerror or e}", EXIT_USAGE) from None
    db = Path(args.db) if args.db else toml.with_suffix(".db")
    try:
        store = StudyStore.create(db, config)
    except FileExistsError as e:
        raise CLIError(str(e), EXIT_FILE) from None
    except StudyFileError as e:
        raise CLIError(*describe_library_error(e, str(db))) from None
    except OSError as e:
        raise CLIError(f"{db}: cannot create: {e.strerror or e}", EXIT_FILE) from None
    store.close()
    s = config.space
    print(f"Created study {config.name!r} in {db}")
    print(f"  {s.dim} parameters ({', '.join(s.names)}), "
          f"{s.size if s.is_finite else 'continuous'} actions, {config.num_categories} categories, "
          f"{config.training_trials} training + {config.validation_trials} validation trials.")
    if config.population is not None:
        fitted = config.population.fitted
        fit = fitted["fit"]
        print(f"  Informed by a population of {len(fitted['participants'])} earlier studies "
              f"({', '.join(config.population.studies)}), fitted in {fit['seconds']:.1f} s and stored in {db}.")
    print(f"Start it with: roial run {db}")
    return EXIT_OK


# ---------------------------------------------------------------------- run
def cmd_run(args: argparse.Namespace) -> int:
    configure_torch()
    store = open_store(args.study, writable=True)
    try:
        try:
            session = StudySession(store)  # replays the trials and proves the study can be written
        except (StudyReplayError, StudyFileError) as e:
            raise CLIError(*describe_library_error(e, args.study)) from None
        return _run(session, sys.stdout)
    finally:
        store.close()


def _describe(label: int | None, preference: str | None, names) -> str:
    shown = "declined" if label is None else f"{label} ({names[label]})"
    return f"label {shown}, preference {preference or 'none'}"


def _record(session: StudySession, trial_number: int, label, preference, out: TextIO) -> None:
    """Commit the answer; on a write failure say why and what was not recorded, and offer a retry."""
    names = session.config.category_names
    while True:
        try:
            answer = Answer(label, preference, len(names))  # parsed at the prompts
            session.answer(answer, trial_index=trial_number - 1)  # committed before the next suggestion
            return
        except StudyWriteError as e:
            out.write(f"  NOT RECORDED: {e}.\n  The answer to trial {trial_number} "
                      f"({_describe(label, preference, names)}) is not in the study. "
                      f"{e.remedy[0].upper()}{e.remedy[1:]}, then press Enter to try again, or type q to stop.\n")
            out.flush()
            try:
                _ask("Retry [Enter] or q: ", out)
            except _Quit:
                raise CLIError(f"{e}; the answer to trial {trial_number} ({_describe(label, preference, names)}) "
                               f"was not recorded: {e.remedy}, then resume with roial run {session.store.path}",
                               EXIT_CANNOT_WRITE) from None


def _flush(session: StudySession, out: TextIO) -> None:
    try:
        session.flush()
    except StudyWriteError as e:  # every answer is recorded; only the log entry is missing
        out.write(f"(note: the model summary was not logged: {e}; roial status rebuilds it)\n")


def _run(session: StudySession, out: TextIO) -> int:
    store, config = session.store, session.config
    space = config.space
    names = config.category_names
    total = config.total_trials
    out.write(f"Study {config.name!r}: {store.num_trials} of {total} trials done.\n")
    out.write("Categories (label 0 is the worst):\n")
    for i, (n, d) in enumerate(config.categories):
        out.write(f"  {i} = {n}" + (f": {d}" if d else "") + "\n")
    out.write("Answer with a number or a name ('skip' to decline); q, Ctrl-C or Ctrl-D stops (resume any time).\n")
    out.flush()
    try:
        while not session.finished:
            try:
                trial = session.next_trial()  # recorded (and checked) before it is shown
            except StudyFileError as e:
                message, code = describe_library_error(e, str(store.path))
                raise CLIError(f"{message}; nothing was asked", code) from None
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
                out.write(f"Previous action: {space.format(prev)}\n")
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
            _record(session, i + 1, label, preference, out)
            out.write(f"Recorded trial {i + 1}: {_describe(label, preference, names)}.\n")
            out.flush()
        _flush(session, out)
    except _Quit:
        _flush(session, out)
        out.write(f"\nStopped with {store.num_trials} of {total} trials recorded. "
                  f"Resume with: roial run {store.path}\n")
        return EXIT_OK
    except KeyboardInterrupt:
        out.write(f"\nInterrupted with {store.num_trials} of {total} trials recorded. "
                  f"Resume with: roial run {store.path}\n")
        return EXIT_INTERRUPTED
    out.write(f"\nStudy complete: {total} trials recorded in {store.path}.\n")
    if config.validation_trials:
        out.write("Validation (rows: reported, columns: predicted):\n"
                  + session.loop.validation_report().format() + "\n")
    return EXIT_OK
