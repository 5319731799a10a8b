"""The Laplace-approximation GP over a latent utility, its Newton solver, and the modules it is built from."""

from roial_torch.models.fully_bayesian import FullyBayesianOrdinalPreferenceGP, load_hyperparameter_samples
from roial_torch.models.laplace import LaplaceConvergenceWarning
from roial_torch.models.ordinal_preference_gp import (
    GaussianFantasyModel,
    HyperparameterSite,
    OrdinalPreferenceGP,
    default_covar_module,
    hyperparameter_sites,
)
from roial_torch.models.setup import FeedbackUpdate, ModelSetup

__all__ = [
    "FeedbackUpdate", "FullyBayesianOrdinalPreferenceGP", "GaussianFantasyModel", "HyperparameterSite",
    "LaplaceConvergenceWarning",
    "ModelSetup", "OrdinalPreferenceGP", "default_covar_module", "hyperparameter_sites", "load_hyperparameter_samples",
]
