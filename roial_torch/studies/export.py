r"""A study's trials as CSV or JSON, for analysis outside roial_torch.

Both formats give each trial its two numbers, named: ``index``, from 0, as the library numbers
trials (:attr:`Trial.index <roial_torch.vocabulary.Trial.index>`,
:attr:`Suggestion.trial_index <roial_torch.vocabulary.Suggestion.trial_index>`, the
``trial_index`` of ``observe`` and ``answer``), and ``trial_number``, from 1, as ``roial run``
and ``roial status`` show them to people ("Trial 3 of 40" is index 2). Each file is written
by :func:`~roial_torch.studies.files.write_atomically`: it appears complete or not at all,
and a symlink at the target is replaced, never written through.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from roial_torch.studies.config import StudyOutline
from roial_torch.studies.files import write_atomically
from roial_torch.studies.schema import SCHEMA_VERSION
from roial_torch.vocabulary import Trial

__all__ = ["CSV_LINE_END", "EXPORT_FORMAT", "csv_text", "trial_record", "write_csv", "write_json"]

#: ``format`` of a JSON export.
EXPORT_FORMAT = "roial_torch.study-export"
#: The end of every line of a CSV export (RFC 4180).
CSV_LINE_END = "\r\n"


def _column_names(outline: StudyOutline) -> list[str]:
    return [f"{n} ({u})" if u else n for n, u in zip(outline.parameter_names, outline.units)]


def trial_record(outline: StudyOutline, trial: Trial) -> dict[str, Any]:
    """One trial as the JSON export (and ``roial serve``'s ``/api/trials``) lays it out:
    ``{"index", "trial_number", "phase", "action": {name: value}, "label", "label_name",
    "preference", "timestamp", "suggestion"}``."""
    return {
        "index": trial.index,
        "trial_number": trial.index + 1,
        "phase": trial.phase,
        "action": dict(zip(outline.parameter_names, trial.action)),
        "label": trial.label,
        "label_name": trial.label_name,
        "preference": trial.preference,
        "timestamp": trial.timestamp,
        "suggestion": None if trial.suggestion is None else dict(trial.suggestion),
    }


def csv_text(outline: StudyOutline, trials: Sequence[Trial]) -> str:
    """The trials as CSV text, lines ended with CRLF (RFC 4180, Python's ``csv`` default).

    Columns: ``index, trial_number, phase, <parameter> (<units>)..., label, label_name,
    preference, timestamp, suggestion`` (``index`` from 0, ``trial_number`` from 1; suggestion
    metadata as JSON). Declined answers are empty. ``roial export --csv`` writes exactly this
    text and ``roial serve`` sends it as ``/api/export.csv``.
    """
    out = io.StringIO(newline="")
    w = csv.writer(out, lineterminator=CSV_LINE_END)
    w.writerow(["index", "trial_number", "phase", *_column_names(outline), "label", "label_name", "preference",
                "timestamp", "suggestion"])
    for t in trials:
        w.writerow(
            [t.index, t.index + 1, t.phase, *[repr(v) for v in t.action],
             "" if t.label is None else t.label, t.label_name or "", t.preference or "", t.timestamp,
             "" if t.suggestion is None else json.dumps(t.suggestion, sort_keys=True)]
        )
    return out.getvalue()


def write_csv(
    path: str | os.PathLike, outline: StudyOutline, trials: Sequence[Trial], *, overwrite: bool = False
) -> Path:
    """Write :func:`csv_text` of ``trials`` to ``path``, byte for byte (UTF-8).

    Raises:
        FileExistsError: without ``overwrite``, if a file is at ``path``.
    """
    text = csv_text(outline, trials)
    return write_atomically(path, lambda fh: fh.write(text.encode("utf-8")), overwrite=overwrite)


def write_json(
    path: str | os.PathLike, outline: StudyOutline, config: Mapping[str, Any], trials: Sequence[Trial], *,
    overwrite: bool = False,
) -> Path:
    """Write the configuration and ``trials`` as JSON.

    Layout: ``{"format", "schema_version", "config", "parameters": [{"name", "units"}],
    "categories", "trials": [{"index", "trial_number", "phase", "action": {name: value}, "label",
    "label_name", "preference", "timestamp", "suggestion"}]}``.

    Raises:
        FileExistsError: without ``overwrite``, if a file is at ``path``.
    """
    doc = {
        "format": EXPORT_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "config": dict(config),
        "parameters": [{"name": n, "units": u} for n, u in zip(outline.parameter_names, outline.units)],
        "categories": list(outline.category_names),
        "trials": [trial_record(outline, t) for t in trials],
    }

    def write(fh: IO[str]) -> None:
        json.dump(doc, fh, indent=2)
        fh.write("\n")

    return write_atomically(path, write, overwrite=overwrite, text=True)
