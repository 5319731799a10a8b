r"""The joint likelihood of both kinds of feedback, as one GPyTorch ``Likelihood``."""

from __future__ import annotations

from typing import Any

from gpytorch.distributions import MultivariateNormal
from gpytorch.likelihoods import Likelihood
from torch import Tensor
from torch.distributions import Distribution

from roial_torch.likelihoods.protocol import OrdinalLikelihoodLike, PreferenceLikelihoodLike

__all__ = ["OrdinalPreferenceLikelihood"]


class OrdinalPreferenceLikelihood(Likelihood):
    r"""Ordinal labels and pairwise preferences on one latent utility, conditionally independent.

    .. math::
        p(\mathcal D \mid f) = \prod_i P(y_i \mid f(x_i)) \prod_j P(x_{w_j} \succ x_{l_j} \mid f)

    A thin holder of the two likelihoods (submodules ``ordinal`` and ``preference``), so that
    GPyTorch and BoTorch habits find one ``likelihood`` on the model
    (:attr:`~roial_torch.models.OrdinalPreferenceGP.likelihood`) and in the marginal log
    likelihood (``LaplaceMarginalLogLikelihood(model.likelihood, model)``, the form of
    BoTorch's ``PairwiseLaplaceMarginalLogLikelihood``). It owns no parameter of its own: the
    hyperparameters stay those of the two likelihoods, under their names in the model's
    ``state_dict``.

    Called on utilities (or, through ``marginal``, on a Gaussian posterior) it gives the
    ordinal labels' distribution, and with ``comparisons`` the preferences' (the
    preference likelihood's convention).

    Args:
        ordinal: The ordinal likelihood.
        preference: The preference likelihood.

    Example:
        >>> lik = model.likelihood
        >>> lik(model(X)).probs  # q x r label probabilities (eval mode)
        >>> lik(model(X), comparisons=torch.tensor([[0, 1]])).probs  # P(X[0] preferred to X[1])
    """

    def __init__(self, ordinal: OrdinalLikelihoodLike, preference: PreferenceLikelihoodLike) -> None:
        super().__init__()
        self.ordinal = ordinal
        self.preference = preference

    def forward(
        self, function_samples: Tensor, *args: Any, comparisons: Tensor | None = None, **kwargs: Any
    ) -> Distribution:
        """The labels' ``Categorical`` at ``function_samples``; with ``comparisons``, the preferences' ``Bernoulli``."""
        if comparisons is None:
            return self.ordinal(function_samples, *args, **kwargs)
        return self.preference(function_samples, comparisons, *args, **kwargs)

    def marginal(
        self, function_dist: MultivariateNormal, *args: Any, comparisons: Tensor | None = None, **kwargs: Any
    ) -> Distribution:
        """Closed-form marginals of the ordinal (or, with ``comparisons``, the preference) likelihood."""
        if comparisons is None:
            return self.ordinal.marginal(function_dist, *args, **kwargs)
        return self.preference.marginal(function_dist, comparisons, *args, **kwargs)
