r"""Priors of the model's hyperparameters that GPyTorch does not ship.

:class:`InverseSquaredHalfCauchyPrior` is the lengthscale prior of
:func:`~roial_torch.models.default_covar_module`: BoTorch's SAAS construction (a half-Cauchy on
the inverse squared lengthscale, ``botorch/models/fully_bayesian.py``) with its scale set by the
lengthscale one expects, so that the prior is centred there and still lets a parameter be
irrelevant (a lengthscale far longer than the range of the inputs).
"""

from __future__ import annotations

import math

import torch
from gpytorch.priors import Prior
from torch import Tensor
from torch.distributions import constraints

__all__ = ["InverseSquaredHalfCauchyPrior"]


class InverseSquaredHalfCauchyPrior(Prior):
    r"""A lengthscale prior: :math:`\rho = 1 / \ell^2 \sim \mathrm{HalfCauchy}(1 / \ell_0^2)`.

    As a density on the lengthscale :math:`\ell > 0` (what GPyTorch's ``register_prior`` evaluates,
    and what a MAP fit maximises with the evidence):

    .. math::
        p(\ell) = \frac{4 \ell_0^2}{\pi}\, \frac{\ell}{\ell^4 + \ell_0^4}, \qquad
        P(\ell \le x) = 1 - \frac{2}{\pi} \arctan\frac{\ell_0^2}{x^2},

    so the median is :math:`\ell_0`, the central 90% interval is :math:`[0.28\,\ell_0, 3.56\,\ell_0]`
    (wide enough for a guess half or twice the truth), and the tails are polynomial: the density
    falls as :math:`\ell^{-3}` for long lengthscales, so that a parameter may be irrelevant, and
    vanishes as :math:`\ell` at 0, so that a MAP fit cannot collapse a lengthscale to 0 (a
    half-Cauchy on :math:`\ell` itself peaks there). In log space, :math:`u = \log \ell`, where the
    hyperparameter posterior (:mod:`roial_torch.mlls.hyperparameter_posterior`) works, the density
    is :math:`\propto \mathrm{sech}(2 (u - \log \ell_0))`: symmetric about :math:`\log \ell_0` with
    exponential tails of rate 2, so a lengthscale 10 or 100 times :math:`\ell_0` costs
    :math:`\log\cosh(2 \log 10) = 3.9` or :math:`8.5` nats there, against 4.7 and 18.8 for a
    ``LogNormal(log l0, 0.75)``.

    Args:
        lengthscale: :math:`\ell_0 > 0`, the centre (any shape: ``1 x d`` for ARD lengthscales).
        validate_args: Passed to ``torch.distributions.Distribution``.
        transform: GPyTorch's optional transform of the value before ``log_prob`` (not needed here).

    Example:
        >>> prior = InverseSquaredHalfCauchyPrior(torch.full((1, 3), 0.2, dtype=torch.float64))
        >>> prior.icdf(torch.tensor(0.5, dtype=torch.float64))  # the median: 0.2 in every dimension
        >>> RBFKernel(ard_num_dims=3, lengthscale_prior=prior)
    """

    arg_constraints = {"lengthscale": constraints.positive}
    support = constraints.positive
    has_rsample = True

    def __init__(self, lengthscale: Tensor | float, validate_args: bool | None = False, transform=None) -> None:
        torch.nn.Module.__init__(self)
        lengthscale = torch.as_tensor(lengthscale)
        if not lengthscale.is_floating_point():
            lengthscale = lengthscale.to(torch.get_default_dtype())
        if not bool(torch.isfinite(lengthscale).all()) or not bool((lengthscale > 0).all()):
            raise ValueError(f"the lengthscale of an InverseSquaredHalfCauchyPrior must be positive, got {lengthscale}.")
        # Distribution.__init__ runs Module.__init__ again (the MRO), so the buffer comes after it
        torch.distributions.Distribution.__init__(self, lengthscale.shape, validate_args=validate_args)
        self.register_buffer("lengthscale", lengthscale.clone())
        self._transform = transform

    def expand(self, batch_shape) -> InverseSquaredHalfCauchyPrior:
        return InverseSquaredHalfCauchyPrior(self.lengthscale.expand(torch.Size(batch_shape)))

    @property
    def median(self) -> Tensor:
        return self.lengthscale

    def log_prob(self, value: Tensor) -> Tensor:
        r""":math:`\log p(\ell)`, computed as :math:`\log(4/\pi) - \log \ell_0 - \log(r^3 + 1/r)` with
        :math:`r = \ell / \ell_0` through ``logaddexp`` (finite for any positive ``value``)."""
        value = self._transform(value) if self._transform is not None else value
        log_r = torch.log(value) - torch.log(self.lengthscale)
        return math.log(4 / math.pi) - torch.log(self.lengthscale) - torch.logaddexp(3 * log_r, -log_r)

    def cdf(self, value: Tensor) -> Tensor:
        return 1 - (2 / math.pi) * torch.atan((self.lengthscale / value) ** 2)

    def icdf(self, value: Tensor) -> Tensor:
        r"""The quantile :math:`\ell_0 / \sqrt{\tan(\pi (1 - q) / 2)}`."""
        return self.lengthscale / torch.sqrt(torch.tan(0.5 * math.pi * (1 - value)))

    def rsample(self, sample_shape=torch.Size()) -> Tensor:
        shape = self._extended_shape(torch.Size(sample_shape))
        u = torch.rand(shape, dtype=self.lengthscale.dtype, device=self.lengthscale.device)
        return self.icdf(u)
