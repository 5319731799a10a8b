r"""Population priors: the distribution of a per-participant hyperparameter, learned with it.

A population of ``P`` participants has one value of each hyperparameter per participant
(their ordinal noise, threshold gaps, preference noise, first threshold, share). A
:class:`PopulationPrior` is their common prior with learnable parameters, a normal
distribution on a transformed scale,

.. math::
    t(\theta_p) \sim N(\mu, \tau^2) \quad (p = 1, \dots, P), \qquad
    \mu \sim N(\mu_0, \sigma_0^2), \qquad \log\tau \sim N(\log\tau_0, s_\tau^2),

with :math:`t = \log` for a positive hyperparameter (a log-normal density on
:math:`\theta_p`), :math:`t = \mathrm{logit}` for a share in ``(0, 1)`` (a logit-normal
density) and the identity for a threshold. Registered on the module that holds the
participants' values (``register_prior``, as any GPyTorch prior), its log density enters the
evidence objective of :class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood` (which sums
every registered prior), and since :math:`\mu` and :math:`\tau` are parameters of the model,
maximising that objective learns the population distribution with the participants' values
(empirical Bayes for the utility, MAP for the hyperparameters and their population).

Why hyperpriors: with a handful of participants the joint MAP of :math:`\tau` is pulled toward
0 (every :math:`\theta_p` at :math:`\mu` makes :math:`N(\theta_p; \mu, \tau)` grow without
bound as :math:`\tau \to 0`); the log-normal hyperprior on :math:`\tau` keeps the mode finite,
and the normal hyperprior on :math:`\mu` is the single model's own prior (a population of one
is a single participant with today's prior).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from gpytorch.constraints import Positive
from gpytorch.module import Module
from gpytorch.priors import LogNormalPrior, NormalPrior
from torch import Tensor

from roial_torch.likelihoods._validation import hyperparameter_value

__all__ = ["PopulationPrior", "Transform"]

Transform = Literal["log", "logit", "identity"]
_TRANSFORMS = ("log", "logit", "identity")


class PopulationPrior(Module):
    r"""The learnable population distribution of one per-participant hyperparameter.

    ``log_prob(theta)`` is the density of each participant's value ``theta_p`` (the
    transform's Jacobian included, so that it is a density on the hyperparameter itself,
    like GPyTorch's ``LogNormalPrior``).

    Args:
        loc: :math:`\mu`, of the value's event shape (``()`` for a noise, ``r - 2`` for the
            gaps), on the transformed scale.
        scale: :math:`\tau > 0`, broadcastable with ``loc``.
        transform: ``"log"``, ``"logit"`` or ``"identity"`` (module docstring).
        loc_scale: :math:`\sigma_0`, the sd of the hyperprior on :math:`\mu` (centred on
            ``loc``).
        scale_spread: :math:`s_\tau`, the sd of the hyperprior on :math:`\log\tau` (centred on
            ``log scale``).
        learn_loc: Whether :math:`\mu` is learned (``False`` holds it, e.g. the first
            threshold's population mean, which fixes the location gauge).
        learn_scale: Whether :math:`\tau` is learned. Hyperpriors are registered on what is
            learned only: with neither learned this is a fixed prior (a new participant's,
            from a fitted population).

    Example:
        >>> prior = PopulationPrior(torch.tensor(math.log(0.1)), torch.tensor(0.5))
        >>> prior.log_prob(torch.tensor([0.08, 0.12, 0.2]))  # three participants' c_o
    """

    def __init__(
        self,
        loc: Tensor,
        scale: Tensor,
        *,
        transform: Transform = "log",
        loc_scale: float = 0.5,
        scale_spread: float = 0.5,
        learn_loc: bool = True,
        learn_scale: bool = True,
    ) -> None:
        super().__init__()
        if transform not in _TRANSFORMS:
            raise ValueError(f"transform must be one of {list(_TRANSFORMS)}, got {transform!r}.")
        loc = torch.as_tensor(loc)
        loc = loc if loc.is_floating_point() else loc.double()
        scale = torch.as_tensor(scale, dtype=loc.dtype).expand_as(loc).clone()
        if not bool(torch.isfinite(loc).all()):
            raise ValueError(f"loc must be finite, got {loc.tolist()}.")
        if not bool((scale > 0).all()) or not bool(torch.isfinite(scale).all()):
            raise ValueError(f"scale must be finite and positive, got {scale.tolist()}.")
        for name, value in (("loc_scale", loc_scale), ("scale_spread", scale_spread)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}.")
        self.transform = transform
        self.register_parameter("loc", torch.nn.Parameter(loc.clone(), requires_grad=learn_loc))
        self.register_parameter("raw_scale", torch.nn.Parameter(torch.zeros_like(scale), requires_grad=learn_scale))
        self.register_constraint("raw_scale", Positive())
        self.scale = scale
        # hyperpriors on what is learned only: a fixed prior (a new participant's) has none
        if learn_loc:
            self.register_prior("loc_prior", NormalPrior(loc.clone(), torch.full_like(loc, loc_scale)),
                                hyperparameter_value("loc"))
        if learn_scale:
            self.register_prior("scale_prior", LogNormalPrior(scale.log(), torch.full_like(scale, scale_spread)),
                                hyperparameter_value("scale"))

    @property
    def scale(self) -> Tensor:
        r""":math:`\tau`, the population's spread on the transformed scale."""
        return self.raw_scale_constraint.transform(self.raw_scale)

    @scale.setter
    def scale(self, value) -> None:
        value = torch.as_tensor(value, dtype=self.raw_scale.dtype).to(self.raw_scale)
        self.initialize(raw_scale=self.raw_scale_constraint.inverse_transform(value.expand_as(self.raw_scale)))

    def forward_transform(self, theta: Tensor) -> tuple[Tensor, Tensor]:
        r"""``(t(theta), log |dt/dtheta|)`` elementwise."""
        if self.transform == "log":
            t = theta.log()
            return t, -t
        if self.transform == "logit":
            t = torch.log(theta) - torch.log1p(-theta)
            return t, -(torch.log(theta) + torch.log1p(-theta))
        return theta, torch.zeros_like(theta)

    def inverse_transform(self, t: Tensor) -> Tensor:
        """The hyperparameter from its transformed value."""
        if self.transform == "log":
            return t.exp()
        if self.transform == "logit":
            return torch.sigmoid(t)
        return t

    def log_prob(self, theta: Tensor) -> Tensor:
        r""":math:`\log N(t(\theta_p); \mu, \tau^2) + \log|t'(\theta_p)|` for each element of
        ``theta`` (``P x event_shape``), differentiable in ``theta``, :math:`\mu` and :math:`\tau`."""
        t, log_jacobian = self.forward_transform(theta)
        scale = self.scale.to(t)
        z = (t - self.loc.to(t)) / scale
        return -0.5 * z * z - torch.log(scale) - 0.5 * math.log(2 * math.pi) + log_jacobian

    def median(self) -> Tensor:
        """The population median of the hyperparameter (:math:`t^{-1}(\\mu)`)."""
        return self.inverse_transform(self.loc.detach())

    def icdf(self, q: Tensor | float) -> Tensor:
        """The quantile ``q`` of the hyperparameter (``event_shape``), as torch distributions name it."""
        return self.quantiles(q)[0]

    def quantiles(self, q: Tensor | float) -> Tensor:
        """Population quantiles of the hyperparameter, ``q`` stacked first (``len(q) x event``)."""
        q = torch.as_tensor(q, dtype=self.loc.dtype).reshape(-1, *([1] * self.loc.dim()))
        z = torch.special.ndtri(q)
        return self.inverse_transform(self.loc.detach() + z * self.scale.detach())

    def sample(self, sample_shape: torch.Size = torch.Size(), generator: torch.Generator | None = None) -> Tensor:
        """Draws of a new participant's hyperparameter, ``sample_shape x event_shape``."""
        shape = torch.Size(sample_shape) + self.loc.shape
        eps = torch.randn(shape, dtype=self.loc.dtype, generator=generator)
        return self.inverse_transform(self.loc.detach() + eps * self.scale.detach())

    def extra_repr(self) -> str:
        return f"transform={self.transform!r}"
