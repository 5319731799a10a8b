"""Durable studies: the TOML study file and the SQLite trial store."""

from roial_torch.studies.config import (
    EXAMPLE_STUDY_TOML,
    StudyConfig,
    StudyConfigError,
    load_study_file,
    parse_study_toml,
)
from roial_torch.studies.store import (
    StudyFileError,
    StudyLockedError,
    StudyStore,
    Suggestion,
    Trial,
)

__all__ = [
    "EXAMPLE_STUDY_TOML",
    "StudyConfig",
    "StudyConfigError",
    "StudyFileError",
    "StudyLockedError",
    "StudyStore",
    "Suggestion",
    "Trial",
    "load_study_file",
    "parse_study_toml",
]
