"""The Laplace-approximation GP over a latent utility and its Newton solver."""

from roial_torch.models.laplace import LaplaceConvergenceWarning
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP, default_covar_module

__all__ = ["LaplaceConvergenceWarning", "OrdinalPreferenceGP", "default_covar_module"]
