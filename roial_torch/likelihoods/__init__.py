"""Likelihoods for ordinal labels and pairwise preferences, with their link functions."""

from roial_torch.likelihoods.links import LINKS
from roial_torch.likelihoods.ordinal import OrdinalLikelihood
from roial_torch.likelihoods.preference import PreferenceLikelihood

__all__ = ["LINKS", "OrdinalLikelihood", "PreferenceLikelihood"]
