"""Durable studies: the TOML study file, the SQLite trial store and the session driving them.

:class:`~roial_torch.studies.session.StudySession` (in :mod:`roial_torch.studies.session`,
imported from there: it depends on the loop, which the file and the store do not) drives a
stored study with the durability order of ``roial run``. Importing this package does not
import torch: the store reads a study through its stored configuration
(:class:`StudyOutline`) and builds the :class:`StudyConfig` only when it is needed.
"""

from roial_torch.studies.config import StudyConfig
from roial_torch.studies.errors import StudyCompleteError, StudyReplayError
from roial_torch.studies.outline import MAX_ACTIONS, StudyConfigError, StudyOutline
from roial_torch.studies.study_file import EXAMPLE_STUDY_TOML, load_study_file, parse_study_toml
from roial_torch.studies.store import StudyFileError, StudyLockedError, StudyStore, StudyWriteError
from roial_torch.vocabulary import Answer, Suggestion, Trial, TrialConflictError, parse_answer

__all__ = [
    "EXAMPLE_STUDY_TOML",
    "Answer",
    "MAX_ACTIONS",
    "StudyCompleteError",
    "StudyConfig",
    "StudyConfigError",
    "StudyFileError",
    "StudyLockedError",
    "StudyOutline",
    "StudyReplayError",
    "StudyStore",
    "StudyWriteError",
    "Suggestion",
    "Trial",
    "TrialConflictError",
    "load_study_file",
    "parse_answer",
    "parse_study_toml",
]
