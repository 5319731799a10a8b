"""Likelihoods for ordinal labels and pairwise preferences, with their link functions.

Any likelihood following :mod:`roial_torch.likelihoods.protocol` can replace the built-in
ones, and any :class:`Link` the built-in links.
"""

from roial_torch.likelihoods.joint import OrdinalPreferenceLikelihood
from roial_torch.likelihoods.links import LINKS, Link
from roial_torch.likelihoods.ordinal import OrdinalLikelihood, noiseless_labels
from roial_torch.likelihoods.preference import PreferenceLikelihood
from roial_torch.likelihoods.protocol import OrdinalLikelihoodLike, PreferenceLikelihoodLike

__all__ = [
    "LINKS",
    "Link",
    "OrdinalLikelihood",
    "OrdinalLikelihoodLike",
    "OrdinalPreferenceLikelihood",
    "PreferenceLikelihood",
    "PreferenceLikelihoodLike",
    "noiseless_labels",
]
