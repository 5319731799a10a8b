r"""The ordinal likelihood: ``r`` ordered categories from ``r - 1`` thresholds."""

from __future__ import annotations

from typing import Any

import torch
from gpytorch.constraints import Interval, Positive
from gpytorch.distributions import MultivariateNormal
from gpytorch.likelihoods import Likelihood
from gpytorch.priors import LogNormalPrior, NormalPrior, Prior
from torch import Tensor
from torch.distributions import Categorical

from roial_torch.likelihoods._validation import as_increasing_vector, as_positive_scalar, check_ordinal_labels
from roial_torch.likelihoods._validation import NoiseMixin, hyperparameter_value
from roial_torch.likelihoods._validation import if_learnable as _if_learnable
from roial_torch.likelihoods.links import (
    cdf_interval_derivatives,
    expected_cdf,
    log_cdf_interval,
    Link,
    as_link,
)


def noiseless_labels(f: Tensor, thresholds: Tensor) -> Tensor:
    r"""The label of each utility without noise: :math:`y` such that :math:`b_y \le f < b_{y+1}`.

    The limit :math:`c_o \to 0` of :class:`OrdinalLikelihood` (with :math:`b_0 = -\infty`,
    :math:`b_r = +\infty`): the rule every part of the library uses to turn a utility (true,
    a posterior mean, a posterior sample) into a category. A utility exactly on a threshold
    :math:`b_j` gets label :math:`j`.

    Args:
        f: Utilities, any shape ``...``.
        thresholds: The ``r - 1`` increasing thresholds (cast to ``f``'s dtype and device).

    Returns:
        Long labels in ``0 .. r - 1``, shape ``...``.

    Example:
        >>> noiseless_labels(torch.tensor([-1.0, -0.5, 0.2, 3.0]), torch.tensor([-0.5, 0.0, 0.5]))
        tensor([0, 1, 2, 3])
    """
    b = torch.as_tensor(thresholds).detach().to(device=f.device, dtype=f.dtype)
    return torch.bucketize(f.detach().contiguous(), b.reshape(-1).contiguous(), right=True)


class OrdinalLikelihood(NoiseMixin, Likelihood):
    r"""Ordinal (graded) feedback on a latent utility.

    With thresholds :math:`-\infty = b_0 < b_1 < \dots < b_{r-1} < b_r = +\infty`, noise
    :math:`c_o > 0` and link :math:`g`, the probability of label
    :math:`y \in \{0, \dots, r-1\}` (the paper's category :math:`O_{y+1}`) is

    .. math::
        P(y \mid f) = g\left(\frac{b_{y+1} - f}{c_o}\right) - g\left(\frac{b_y - f}{c_o}\right).

    The thresholds are stored as the first threshold :math:`b_1` (``raw_first_threshold``,
    unconstrained) plus ``r - 2`` positive gaps (``raw_threshold_gaps``, softplus-constrained),
    so they stay ordered under any optimizer step. ``thresholds``, ``threshold_gaps`` and
    ``noise`` are readable and settable like GPyTorch's ``lengthscale``.

    Every hyperparameter has a prior (log-normal around the initial gaps and noise, normal
    around the initial first threshold) so BoTorch's ``fit_gpytorch_mll`` can sample
    restarts. By default the first threshold is *not* learnable
    (``raw_first_threshold.requires_grad`` is ``False``): shifting all thresholds and the
    utility together leaves the likelihood unchanged, so ``b_1`` anchors the location.
    Free it with ``likelihood.raw_first_threshold.requires_grad_(True)``.

    Args:
        thresholds: ``r - 1`` strictly increasing finite thresholds (``r >= 2``).
        noise: The ordinal noise :math:`c_o > 0`.
        link: ``"logit"`` (the paper's), ``"probit"``, or any
            :class:`~roial_torch.likelihoods.Link` (e.g. a heavy-tailed one); ``link`` is
            then that object. The built-in names take closed-form fast paths.
        noise_prior: Prior on ``noise``; default ``LogNormal(log c_o, 0.5)``.
        threshold_gaps_prior: Prior on the gaps; default ``LogNormal(log gaps, 0.5)``.
        first_threshold_prior: Prior on ``b_1``; default ``Normal(b_1, 0.5)``.
        noise_constraint: Constraint on ``noise``; default ``Positive()``.
        learn_first_threshold: Whether ``b_1`` is learnable (default ``False``).

    Example:
        >>> lik = OrdinalLikelihood(thresholds=[-0.5, 0.0, 0.5], noise=0.1)
        >>> lik(torch.tensor([0.2])).probs  # 1 x 4 category probabilities
    """

    def __init__(
        self,
        thresholds,
        noise,
        *,
        link: str | Link = "logit",
        noise_prior: Prior | None = None,
        threshold_gaps_prior: Prior | None = None,
        first_threshold_prior: Prior | None = None,
        noise_constraint: Interval | None = None,
        learn_first_threshold: bool = False,
    ) -> None:
        super().__init__()
        self.link = as_link(link)
        b = as_increasing_vector(thresholds, "thresholds")
        c = as_positive_scalar(noise, "noise", dtype=b.dtype).to(b)
        self.num_categories = b.numel() + 1
        self.register_parameter("raw_first_threshold", torch.nn.Parameter(torch.zeros(1, dtype=b.dtype)))
        self.register_parameter(
            "raw_threshold_gaps", torch.nn.Parameter(torch.zeros(b.numel() - 1, dtype=b.dtype))
        )
        self.register_parameter("raw_noise", torch.nn.Parameter(torch.zeros(1, dtype=b.dtype)))
        self.register_constraint("raw_threshold_gaps", Positive())
        self.register_constraint("raw_noise", noise_constraint if noise_constraint is not None else Positive())
        self.thresholds = b
        self.noise = c
        self.raw_first_threshold.requires_grad_(learn_first_threshold)

        gaps = b[1:] - b[:-1]
        if noise_prior is None:
            noise_prior = LogNormalPrior(c.log().reshape(1), torch.full((1,), 0.5, dtype=b.dtype))
        self.register_prior("noise_prior", noise_prior, hyperparameter_value("noise"), _if_learnable("raw_noise", "_set_noise"))
        if gaps.numel() > 0:
            if threshold_gaps_prior is None:
                threshold_gaps_prior = LogNormalPrior(gaps.log(), torch.full_like(gaps, 0.5))
            self.register_prior(
                "threshold_gaps_prior",
                threshold_gaps_prior,
                hyperparameter_value("threshold_gaps"),
                _if_learnable("raw_threshold_gaps", "_set_threshold_gaps"),
            )
        if first_threshold_prior is None:
            first_threshold_prior = NormalPrior(b[:1].clone(), torch.full((1,), 0.5, dtype=b.dtype))
        self.register_prior(
            "first_threshold_prior",
            first_threshold_prior,
            hyperparameter_value("raw_first_threshold"),
            _if_learnable("raw_first_threshold", "_set_first_threshold"),
        )

    # ------------------------------------------------------------------ hyperparameters

    def _set_first_threshold(self, value) -> None:
        raw = self.raw_first_threshold
        value = value if torch.is_tensor(value) else torch.as_tensor(value, dtype=raw.dtype)
        self.initialize(raw_first_threshold=value.to(raw).reshape(1))

    @property
    def threshold_gaps(self) -> Tensor:
        """The ``r - 2`` positive gaps :math:`b_{j+1} - b_j`."""
        return self.raw_threshold_gaps_constraint.transform(self.raw_threshold_gaps)

    @threshold_gaps.setter
    def threshold_gaps(self, value) -> None:
        self._set_threshold_gaps(value)

    def _set_threshold_gaps(self, value) -> None:
        raw = self.raw_threshold_gaps
        value = (value if torch.is_tensor(value) else torch.as_tensor(value, dtype=raw.dtype)).to(raw)
        if value.shape != self.raw_threshold_gaps.shape or not (value > 0).all() or not torch.isfinite(value).all():
            raise ValueError(
                f"threshold_gaps must be {self.raw_threshold_gaps.numel()} finite positive numbers, "
                f"got {value.tolist()}."
            )
        self.initialize(raw_threshold_gaps=self.raw_threshold_gaps_constraint.inverse_transform(value))

    @property
    def batch_shape(self) -> torch.Size:
        """The batch shape of the hyperparameters: empty, or ``K`` for a fully Bayesian model's
        members (``noise`` ``K x 1``, ``thresholds`` ``K x (r - 1)``;
        :func:`~roial_torch.models.fully_bayesian.load_hyperparameter_samples`)."""
        return self.raw_noise.shape[:-1]

    @property
    def thresholds(self) -> Tensor:
        r"""The ``r - 1`` thresholds :math:`b_1 < \dots < b_{r-1}` (``batch_shape x (r - 1)``)."""
        first = self.raw_first_threshold
        return torch.cat([first, first + self.threshold_gaps.cumsum(-1)], -1)

    @thresholds.setter
    def thresholds(self, value) -> None:
        b = as_increasing_vector(value, "thresholds", dtype=self.raw_first_threshold.dtype).to(self.raw_first_threshold)
        if b.numel() != self.num_categories - 1:
            raise ValueError(
                f"thresholds must have {self.num_categories - 1} entries for {self.num_categories} "
                f"categories, got {b.numel()}."
            )
        self.initialize(raw_first_threshold=b[:1])
        if b.numel() > 1:
            self._set_threshold_gaps(b[1:] - b[:-1])

    # ------------------------------------------------------------------ evaluation
    def _bounds(self, f: Tensor, labels: Tensor | None) -> tuple[Tensor, Tensor]:
        r"""Standardised interval ``((b_{y+1} - f)/c_o, (b_y - f)/c_o)`` with infinite outer edges.

        The outer edges are set with ``torch.where`` *after* the division so that no
        ``inf / c_o`` enters the graph (its gradient in ``c_o`` would be NaN). With a batch
        shape (:attr:`batch_shape`), ``f`` is ``... x batch_shape x n``: the member's
        thresholds and noise apply along the batch dimensions, GPyTorch's convention.
        """
        b = self.thresholds.to(f)
        c = self.noise.to(f)
        zero = b.new_zeros(*b.shape[:-1], 1)
        edges = torch.cat([zero, b, zero], -1)  # r + 1 edges, outer ones placeholders
        r = self.num_categories
        if labels is None:  # every category: ... x r
            up_idx = torch.arange(1, r + 1, device=f.device)
            f = f.unsqueeze(-1)
            edges, c = edges.unsqueeze(-2), c.unsqueeze(-1)
        else:
            up_idx = labels + 1
        lo_idx = up_idx - 1
        upper = (edges[..., up_idx] - f) / c
        lower = (edges[..., lo_idx] - f) / c
        upper = torch.where(up_idx == r, torch.full_like(upper, float("inf")), upper)
        lower = torch.where(lo_idx == 0, torch.full_like(lower, float("-inf")), lower)
        return upper, lower

    def check_labels(self, labels: Tensor) -> Tensor:
        """Return ``labels`` as a long tensor after checking they are integers in ``0..r-1``."""
        return check_ordinal_labels(labels, self.num_categories)

    def log_probs(self, f: Tensor) -> Tensor:
        r"""Log-probabilities of every category, ``... x r``, for utilities ``f`` of shape ``...``."""
        upper, lower = self._bounds(f, None)
        return log_cdf_interval(upper, lower, self.link)

    def log_likelihood(self, f: Tensor, labels: Tensor) -> Tensor:
        r""":math:`\log P(y \mid f)` elementwise for utilities and labels of one shape."""
        upper, lower = self._bounds(f, labels)
        return log_cdf_interval(upper, lower, self.link)

    def derivatives(self, f: Tensor, labels: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        r"""Closed-form :math:`\log P(y|f)`, :math:`\partial_f \log P` and :math:`-\partial_f^2 \log P`.

        Logistic link with :math:`s_a = \sigma((b_{y+1}-f)/c_o)`, :math:`s_c = \sigma((b_y-f)/c_o)`:
        gradient :math:`(s_a + s_c - 1)/c_o`, negated Hessian
        :math:`(s_a(1-s_a) + s_c(1-s_c))/c_o^2` (see :func:`~roial_torch.likelihoods.links.cdf_interval_derivatives`).

        Args:
            f: Utilities, any shape.
            labels: Long labels of the same shape.

        Returns:
            ``(log_prob, gradient, negated_hessian)``, each of ``f``'s shape.
        """
        upper, lower = self._bounds(f, labels)
        c = self.noise.to(f)
        log_p, d, w = cdf_interval_derivatives(upper, lower, self.link)
        return log_p, d / c, w / (c * c)

    def forward(self, function_samples: Tensor, *args: Any, **kwargs: Any) -> Categorical:
        """The conditional label distribution: a ``Categorical`` with batch shape of ``function_samples``."""
        return Categorical(logits=self.log_probs(function_samples))

    def marginal(self, function_dist: MultivariateNormal, *args: Any, **kwargs: Any) -> Categorical:
        r"""Closed-form marginal :math:`P(y) = E_{f \sim N(m, v)}[P(y \mid f)]`.

        Exact for the probit link; for the logistic link through the probit mixture
        (absolute error below 1e-5); for a :class:`~roial_torch.likelihoods.Link` its
        ``expected_cdf``.
        """
        m, v = function_dist.mean, function_dist.variance
        thresholds = self.thresholds.to(m)
        inf = torch.full((*thresholds.shape[:-1], 1), float("inf"), dtype=m.dtype, device=m.device)
        b = torch.cat([-inf, thresholds, inf], -1).unsqueeze(-2)  # batch_shape x 1 x (r + 1)
        c = self.noise.to(m)  # batch_shape x 1, as the mean's batch_shape x q
        z_mean = (b - m.unsqueeze(-1)) / c.unsqueeze(-1)
        cdfs = expected_cdf(z_mean, (v / (c * c)).unsqueeze(-1).expand_as(z_mean), self.link)
        probs = (cdfs[..., 1:] - cdfs[..., :-1]).clamp_min(0.0)
        return Categorical(probs=probs)

    def extra_repr(self) -> str:
        return f"num_categories={self.num_categories}, link={self.link!r}"
