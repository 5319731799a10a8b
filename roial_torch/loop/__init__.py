"""The ROIAL loop: the orchestrator, its generation strategies, refit policy and validation phase."""

from roial_torch.loop.candidates import DEFAULT_MAX_CANDIDATES
from roial_torch.loop.history import FeedbackUpdate, ModelSetup, TrialHistory
from roial_torch.loop.refit import HYPERPARAMETERS, RefitPolicy
from roial_torch.loop.roial import ROIAL
from roial_torch.loop.strategy import (
    AcquisitionStep,
    GenerationContext,
    GenerationStep,
    GenerationStrategy,
    RandomStep,
    ValidationStep,
    roial_strategy,
)
from roial_torch.loop.validation import ValidationReport, predict_labels, validation_report

__all__ = [
    "DEFAULT_MAX_CANDIDATES",
    "HYPERPARAMETERS",
    "ROIAL",
    "AcquisitionStep",
    "FeedbackUpdate",
    "GenerationContext",
    "GenerationStep",
    "GenerationStrategy",
    "ModelSetup",
    "RandomStep",
    "RefitPolicy",
    "TrialHistory",
    "ValidationReport",
    "ValidationStep",
    "predict_labels",
    "roial_strategy",
    "validation_report",
]
