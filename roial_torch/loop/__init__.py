"""The ROIAL loop: the orchestrator, its generation strategies, hyperparameter and refit policies, validation."""

from roial_torch.loop.candidates import DEFAULT_MAX_CANDIDATES
from roial_torch.loop.history import FeedbackUpdate, ModelSetup, TrialHistory
from roial_torch.loop.learning import HyperparameterLearner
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
from roial_torch.presets import HYPERPARAMETER_POLICIES, HyperparameterPolicy  # what ROIAL(hyperparameters=) takes

__all__ = [
    "DEFAULT_MAX_CANDIDATES",
    "HYPERPARAMETERS",
    "HYPERPARAMETER_POLICIES",
    "ROIAL",
    "AcquisitionStep",
    "FeedbackUpdate",
    "GenerationContext",
    "GenerationStep",
    "GenerationStrategy",
    "HyperparameterLearner",
    "HyperparameterPolicy",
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
