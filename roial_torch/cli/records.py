r"""``roial status`` and ``roial export``: read a study's records without loading torch.

Both open the study read-only, through its stored configuration
(:class:`~roial_torch.studies.StudyOutline`), so they answer in a fraction of a second. The
model part of ``status`` (region of interest, predicted labels, validation table) is the
summary that ``roial run`` records after each answer; only when it is missing or older than
the last trial (trials recorded from Python, a run killed right after an answer), with
``--model``, or with ``--noise``, is the model rebuilt from the trials, which imports torch.
``--noise`` adds the participant's noise as the model uses it (:func:`~roial_torch.mlls.noise_report`
of the loop: the values in force, from the hyperparameter policy's last refresh, with 90%
posterior intervals of ``c_o``, ``c_p``, the gaps and the ratios ``gap/c_o``, ``c_p/c_o``);
``--noise --refit`` a fresh posterior of every answer instead (``noise_report(loop,
refit=True)``). The summary line of the hyperparameters in force (the policy, the values, the
trial they were fitted at) is the one ``roial run`` records, read without torch.
"""

from __future__ import annotations

import argparse
import warnings
from collections.abc import Sequence
from typing import Any

from roial_torch.cli.common import EXIT_FILE, EXIT_OK, EXIT_USAGE, CLIError, configure_torch, open_store
from roial_torch.presets import describe_values_in_force
from roial_torch.studies import MAX_ACTIONS, StudyOutline, StudyStore

__all__ = ["cmd_export", "cmd_status", "format_action"]


def format_action(outline: StudyOutline, action: Sequence[float]) -> str:
    """``"step length = 0.12 m, step duration = 1 s"``: each value as stored (12 significant digits)."""
    return ", ".join(
        f"{n} = {v:.12g}" + (f" {u}" if u else "") for n, u, v in zip(outline.parameter_names, outline.units, action)
    )


def _first_line(text: str, width: int = 160) -> str:
    line = text.strip().splitlines()[0] if text.strip() else ""
    return line if len(line) <= width else line[: width - 3] + "..."


def _rebuilt_summary(store: StudyStore) -> tuple[Any, dict[str, Any], list[warnings.WarningMessage]]:
    """The loop rebuilt from the trials, its model summary and the warnings raised meanwhile."""
    configure_torch()
    from roial_torch.studies.session import loop_from_store, model_summary

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loop = loop_from_store(store)
        summary = model_summary(loop, max_actions=MAX_ACTIONS)
    return loop, summary, list(caught)


def _print_noise(loop: Any, *, refit: bool) -> None:
    from roial_torch.mlls.noise import noise_report

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            report = noise_report(loop, refit=refit)
        except ValueError as err:
            print(f"Noise: cannot be estimated: {err}")
            return
    for line in report.lines():
        print(line)
    if caught:
        print(f"  {len(caught)} warning(s) while estimating it; first: "
              f"{caught[0].category.__name__}: {_first_line(str(caught[0].message))}")


def _print_model(outline: StudyOutline, summary: dict[str, Any]) -> None:
    if summary.get("hyperparameters"):
        print(f"Hyperparameters in force: {describe_values_in_force(summary['hyperparameters'])}")
    if "roi" in summary:
        roi, n = summary["roi"], summary["num_actions"]
        print(f"Region of interest: {roi} of {n} actions ({100.0 * roi / n:.1f}%)")
        counts = summary["predicted_labels"]
        print("Predicted labels: " + ", ".join(f"{nm}: {c}" for nm, c in zip(outline.category_names, counts)))
    elif outline.num_actions is not None:
        print("Region of interest: not recorded for a space this large (roial status --model computes it)")
    if "validation" in summary:
        print("Validation (rows: reported, columns: predicted):")
        print(summary["validation"])


def cmd_status(args: argparse.Namespace) -> int:
    if args.refit and not args.noise:
        raise CLIError("--refit goes with --noise: roial status STUDY.db --noise --refit (a fresh posterior of every "
                       "answer instead of the values in force).", EXIT_USAGE)
    store = open_store(args.study, writable=False)
    try:
        o = store.outline
        trials = store.trials()
        tr = sum(t.phase == "training" for t in trials)
        va = len(trials) - tr
        print(f"Study {o.name!r} ({store.path})")
        print(f"Trials: {len(trials)} of {o.total_trials} "
              f"(training {tr}/{o.training_trials}, validation {va}/{o.validation_trials})")
        if trials:
            t = trials[-1]
            lab = "declined" if t.label is None else f"{t.label} ({t.label_name})"
            print(f"Last trial: #{t.index + 1} ({t.phase}, {t.timestamp}): {format_action(o, t.action)}; "
                  f"label {lab}; preference {t.preference or 'none'}")
        else:
            print("Last trial: none yet")
        pending = store.pending_suggestion()
        if pending is not None:
            print(f"Pending suggestion for trial #{pending.trial_index + 1}: {format_action(o, pending.action)}")
        if trials:
            recorded = store.events("model")
            summary = (recorded[-1]["data"] or {}) if recorded else {}
            loop = None
            if args.model or args.noise or summary.get("num_trials") != len(trials):
                loop, summary, caught = _rebuilt_summary(store)
                print(f"Model after trial #{len(trials)} (rebuilt from the trials):")
                if caught:
                    print(f"  {len(caught)} warning(s) while rebuilding it; first: "
                          f"{caught[0].category.__name__}: {_first_line(str(caught[0].message))}")
            else:
                print(f"Model after trial #{len(trials)} (as recorded by roial run):")
            _print_model(o, summary)
            if args.noise:
                _print_noise(loop, refit=args.refit)
        elif args.noise:
            print("Noise: cannot be estimated: no trials yet")
        logged = store.events("warning")
        if logged:
            w = logged[-1]["data"] or {}
            print(f"Warnings logged: {len(logged)}; latest (after trial #{w.get('num_trials', '?')}): "
                  f"{w.get('category', 'Warning')}: {_first_line(str(w.get('message', '')))}")
    finally:
        store.close()
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    if not args.csv and not args.json:
        raise CLIError("export needs --csv OUT.csv and/or --json OUT.json.", EXIT_USAGE)
    store = open_store(args.study, writable=False)
    try:
        n = store.num_trials
        for kind, target in (("csv", args.csv), ("json", args.json)):
            if not target:
                continue
            try:
                path = getattr(store, f"export_{kind}")(target, overwrite=args.overwrite)
            except FileExistsError:
                raise CLIError(f"{target}: a file already exists there; add --overwrite to replace it.",
                               EXIT_FILE) from None
            except ValueError as e:
                raise CLIError(str(e), EXIT_FILE) from None
            except OSError as e:
                raise CLIError(f"{target}: cannot write: {e.strerror or e}", EXIT_FILE) from None
            print(f"Wrote {n} trials to {path} ({kind.upper()})")
    finally:
        store.close()
    return EXIT_OK
