r"""The pairwise-preference likelihood."""

from __future__ import annotations

from typing import Any

import torch
from botorch.utils.safe_math import log1mexp
from gpytorch.constraints import Interval, Positive
from gpytorch.distributions import MultivariateNormal
from gpytorch.likelihoods import Likelihood
from gpytorch.priors import LogNormalPrior, Prior
from torch import Tensor
from torch.distributions import Bernoulli

from roial_torch.likelihoods._validation import NoiseMixin, as_positive_scalar, hyperparameter_value
from roial_torch.likelihoods._validation import if_learnable as _if_learnable
from roial_torch.likelihoods.links import (
    cdf_interval_derivatives,
    expected_cdf,
    log_cdf,
    Link,
    as_link,
)


class PreferenceLikelihood(NoiseMixin, Likelihood):
    r"""Pairwise preference feedback on a latent utility.

    .. math::
        P(x_w \succ x_l \mid f) = g\left(\frac{f(x_w) - f(x_l)}{c_p}\right)

    with noise :math:`c_p > 0` and link :math:`g` (logistic or standard normal CDF).
    BoTorch's ``PairwiseProbitLikelihood`` is the probit case with :math:`c_p = \sqrt{2}`.

    Args:
        noise: The preference noise :math:`c_p > 0`.
        link: ``"logit"`` (the paper's), ``"probit"``, or any
            :class:`~roial_torch.likelihoods.Link` (``link`` is then that object).
        noise_prior: Prior on ``noise``; default ``LogNormal(log c_p, 0.5)``.
        noise_constraint: Constraint on ``noise``; default ``Positive()``.

    Example:
        >>> lik = PreferenceLikelihood(noise=0.02)
        >>> lik(torch.tensor([[0.3, 0.2]])).probs  # P(first preferred to second)
    """

    def __init__(
        self,
        noise,
        *,
        link: str | Link = "logit",
        noise_prior: Prior | None = None,
        noise_constraint: Interval | None = None,
    ) -> None:
        super().__init__()
        self.link = as_link(link)
        c = as_positive_scalar(noise, "noise")
        self.register_parameter("raw_noise", torch.nn.Parameter(torch.zeros(1, dtype=c.dtype)))
        self.register_constraint("raw_noise", noise_constraint if noise_constraint is not None else Positive())
        self.noise = c
        if noise_prior is None:
            noise_prior = LogNormalPrior(c.log().reshape(1), torch.full((1,), 0.5, dtype=c.dtype))
        self.register_prior("noise_prior", noise_prior, hyperparameter_value("noise"), _if_learnable("raw_noise", "_set_noise"))


    @property
    def batch_shape(self) -> torch.Size:
        """The batch shape of ``noise`` (``batch_shape x 1``): empty, or ``K`` for a fully
        Bayesian model's members; differences are then ``... x batch_shape x m``."""
        return self.raw_noise.shape[:-1]

    def log_likelihood(self, difference: Tensor) -> Tensor:
        r""":math:`\log g(\Delta / c_p)` for utility differences :math:`\Delta = f_w - f_l`."""
        return log_cdf(difference / self.noise.to(difference), self.link)

    def derivatives(self, difference: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        r"""Closed-form log-likelihood and derivatives with respect to :math:`\Delta = f_w - f_l`.

        Logistic link, :math:`s = \sigma(\Delta/c_p)`: gradient :math:`(1-s)/c_p` (added to the
        winner, subtracted from the loser), negated Hessian :math:`s(1-s)/c_p^2` (on the
        ``[[1, -1], [-1, 1]]`` block of the pair).

        Returns:
            ``(log_prob, gradient, negated_hessian)``, each of ``difference``'s shape.
        """
        c = self.noise.to(difference)
        z = difference / c
        log_p, d, w = cdf_interval_derivatives(z, torch.full_like(z, float("-inf")), self.link)
        return log_p, -d / c, w / (c * c)

    @staticmethod
    def _difference(function_samples: Tensor, comparisons: Tensor | None) -> Tensor:
        if comparisons is None:
            if function_samples.shape[-1] != 2:
                raise ValueError(
                    "Without comparisons, function_samples must have a last dimension of size 2 "
                    f"(winner, loser); got shape {tuple(function_samples.shape)}."
                )
            return function_samples[..., 0:1] - function_samples[..., 1:2]  # ... x 1, as the noise
        comparisons = torch.as_tensor(comparisons, device=function_samples.device).long()
        return function_samples[..., comparisons[:, 0]] - function_samples[..., comparisons[:, 1]]

    def forward(
        self, function_samples: Tensor, comparisons: Tensor | None = None, *args: Any, **kwargs: Any
    ) -> Bernoulli:
        r"""Probability that each pair's first element is preferred.

        Args:
            function_samples: ``... x 2`` utilities of (first, second) when ``comparisons`` is
                ``None``; otherwise ``... x n`` utilities indexed by ``comparisons``.
            comparisons: Optional ``m x 2`` long tensor of ``[winner, loser]`` indices.

        Returns:
            A ``Bernoulli`` of batch shape ``...`` (or ``... x m``).
        """
        diff = self._difference(function_samples, comparisons)
        log_p = self.log_likelihood(diff)
        if isinstance(self.link, Link):  # log g - log(1 - g): no symmetry assumed
            logits = log_p - log1mexp(log_p)
        else:
            logits = log_p - self.log_likelihood(-diff)
        return Bernoulli(logits=logits[..., 0] if comparisons is None else logits)

    def marginal(
        self, function_dist: MultivariateNormal, comparisons: Tensor | None = None, *args: Any, **kwargs: Any
    ) -> Bernoulli:
        r"""Closed-form marginal preference probability under a Gaussian posterior.

        :math:`E[g(\Delta/c_p)]` with :math:`\Delta` Gaussian (exact for probit, probit mixture
        for logit). ``function_dist`` is over the ``2`` (or ``n``) points of ``forward``.
        """
        mean, cov = function_dist.mean, function_dist.covariance_matrix
        if comparisons is None:
            comparisons = torch.tensor([[0, 1]], device=mean.device)
            squeeze = True
        else:
            comparisons = torch.as_tensor(comparisons, device=mean.device).long()
            squeeze = False
        win, los = comparisons[:, 0], comparisons[:, 1]
        d_mean = mean[..., win] - mean[..., los]
        d_var = (cov[..., win, win] + cov[..., los, los] - 2 * cov[..., win, los]).clamp_min(0.0)
        c = self.noise.to(mean)
        p = expected_cdf(d_mean / c, d_var / (c * c), self.link)
        return Bernoulli(probs=p[..., 0] if squeeze else p)
