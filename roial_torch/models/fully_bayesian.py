r"""A fully Bayesian :class:`~roial_torch.models.OrdinalPreferenceGP`: one member per hyperparameter sample.

BoTorch's convention (``SaasFullyBayesianSingleTaskGP`` with ``load_mcmc_samples``): ``K``
hyperparameter samples make ``K`` models on the same data, and ``posterior(X)`` is a
``GaussianMixturePosterior`` whose sample dimension sits at ``MCMC_DIM`` (``-3``): for ``X`` of
shape ``batch x q x d`` the mean is ``batch x K x q x 1``. BoTorch's acquisitions reduce over it
(``average_over_ensemble_models`` for the analytic ones, the last sample dimension of the
Monte Carlo ones), so ``qUpperConfidenceBound(model, beta)`` and ``optimize_acqf_discrete`` work
unchanged.

The predictive of the mixture is the equal-weight mixture of the members' Laplace
predictives; what is nonlinear in it must be computed from the mixture, not averaged over the
members' values:

- mean and variance (:meth:`FullyBayesianOrdinalPreferenceGP.predict`): the law of total
  variance, :math:`\bar\mu = \tfrac1K\sum_k \mu_k`,
  :math:`\bar\sigma^2 = \tfrac1K\sum_k (\sigma_k^2 + \mu_k^2) - \bar\mu^2`;
- label probabilities (:meth:`FullyBayesianOrdinalPreferenceGP.label_probabilities`):
  :math:`P(y \mid x, \mathcal D) = \tfrac1K \sum_k E_{f \sim N(\mu_k, \sigma_k^2)} P_k(y \mid f)`,
  each member with its own likelihood (its own ``c_o`` and thresholds), *not* the labels of the
  averaged utility.

Hyperparameter samples come from :func:`~roial_torch.mlls.hyperparameter_posterior.sample_hyperparameters`
(or any name -> ``K x size`` mapping of the positive hyperparameters).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from botorch.models.model import Model
from botorch.posteriors.fully_bayesian import MCMC_DIM, GaussianMixturePosterior
from gpytorch.distributions import MultivariateNormal
from linear_operator import to_linear_operator
from linear_operator.operators import DiagLinearOperator
from torch import Tensor

from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP, hyperparameter_sites

__all__ = [
    "POSITIVE_HYPERPARAMETERS",
    "FullyBayesianOrdinalPreferenceGP",
    "load_hyperparameter_samples",
    "mixture_moments",
    "positive_hyperparameter",
    "set_hyperparameters",
]


#: The positive hyperparameters (sampled in log space; the others are fixed by the gauge).
POSITIVE_HYPERPARAMETERS: tuple[str, ...] = (
    "ordinal_noise", "threshold_gaps", "preference_noise", "lengthscales", "utility_noise",
)


def positive_hyperparameter(model: OrdinalPreferenceGP, name: str) -> tuple[torch.nn.Parameter, Any]:
    """``(raw parameter, constraint)`` of a positive hyperparameter by its
    :data:`~roial_torch.vocabulary.HYPERPARAMETERS` name (``ordinal_noise``, ``threshold_gaps``,
    ``preference_noise``, ``lengthscales``, ``utility_noise``).

    Raises:
        ValueError: For another name, or a model whose module lacks that hyperparameter.
    """
    if name not in POSITIVE_HYPERPARAMETERS:
        raise ValueError(
            f"{name!r} is not a positive hyperparameter of the model; choose from {list(POSITIVE_HYPERPARAMETERS)} "
            "(the first threshold and the outputscale are fixed by the gauge)."
        )
    site = hyperparameter_sites(model)[name]
    module, raw = site.module, site.raw
    param = getattr(module, raw, None)
    constraint = getattr(module, f"{raw}_constraint", None)
    if not isinstance(param, torch.nn.Parameter) or constraint is None:
        raise ValueError(f"the model has no {name!r} hyperparameter ({type(module).__name__} lacks {raw}).")
    return param, constraint


def set_hyperparameters(model: OrdinalPreferenceGP, values: Mapping[str, Tensor]) -> None:
    """Set positive hyperparameters (name -> value in the model's units, any shape with the right size)."""
    with torch.no_grad():
        for name, value in values.items():
            param, constraint = positive_hyperparameter(model, name)
            value = torch.as_tensor(value).to(param)
            if value.numel() != param.numel() or not bool((value > 0).all()):
                raise ValueError(f"{name} needs {param.numel()} positive value(s), got {value.tolist()}.")
            param.copy_(constraint.inverse_transform(value).reshape(param.shape))


def _sample_values(samples: Any) -> dict[str, Tensor]:
    values = samples if isinstance(samples, Mapping) else samples.values  # a HyperparameterSamples
    values = {name: torch.as_tensor(v) for name, v in values.items()}
    sizes = {v.shape[0] for v in values.values()}
    if not values or len(sizes) != 1 or any(v.dim() != 2 for v in values.values()):
        raise ValueError(
            "hyperparameter samples must map names to K x size tensors with one K, got shapes "
            f"{ {n: tuple(v.shape) for n, v in values.items()} }."
        )
    return values


def mixture_moments(means: Tensor, variances: Tensor) -> tuple[Tensor, Tensor]:
    r"""Mean and variance of an equal-weight mixture from its members' (``K x ...`` each): the
    law of total variance, :math:`\bar\mu = \tfrac1K\sum_k \mu_k`,
    :math:`\bar\sigma^2 = \tfrac1K\sum_k (\sigma_k^2 + \mu_k^2) - \bar\mu^2`."""
    mean = means.mean(0)
    return mean, (variances + means * means).mean(0) - mean * mean


def load_hyperparameter_samples(model: OrdinalPreferenceGP, samples: Any) -> FullyBayesianOrdinalPreferenceGP:
    r"""The fully Bayesian model of ``model``'s data with one member per hyperparameter sample.

    The counterpart of BoTorch's ``load_mcmc_samples``: member ``k`` is a copy of ``model``
    (same data, likelihoods, kernel, priors) with the ``k``-th sample's values; hyperparameters
    not in ``samples`` keep ``model``'s values.

    Args:
        model: The single model.
        samples: A :class:`~roial_torch.mlls.hyperparameter_posterior.HyperparameterSamples` or a
            mapping name -> ``K x size`` tensor in the model's units.

    Returns:
        A :class:`FullyBayesianOrdinalPreferenceGP` of ``K`` members.

    Example:
        >>> samples = sample_hyperparameters(model, num_samples=8, generator=0)
        >>> fb = load_hyperparameter_samples(model, samples)
        >>> fb.posterior(X).mean.shape  # batch x 8 x q x 1
    """
    values = _sample_values(samples)
    K = next(iter(values.values())).shape[0]
    members = []
    for k in range(K):
        member = model._copy()
        set_hyperparameters(member, {name: v[k] for name, v in values.items()})
        members.append(member.eval())
    return FullyBayesianOrdinalPreferenceGP(members)


class FullyBayesianOrdinalPreferenceGP(Model):
    r"""An equal-weight mixture of :class:`~roial_torch.models.OrdinalPreferenceGP`\ s on one data set.

    See the module docstring for the mixture's predictive. ``batch_shape`` is ``K``, as for
    BoTorch's fully Bayesian models, and ``is_fully_bayesian(model)`` / ``is_ensemble(model)``
    hold.

    Args:
        members: ``K >= 1`` models with the same datapoints and feedback (typically from
            :func:`load_hyperparameter_samples`).

    Raises:
        ValueError: If there is no member or the members' data differ.
    """

    _is_fully_bayesian = True
    _is_ensemble = True

    def __init__(self, members: Sequence[OrdinalPreferenceGP]) -> None:
        super().__init__()
        members = list(members)
        if not members:
            raise ValueError("a fully Bayesian model needs at least one member.")
        first = members[0]
        for k, m in enumerate(members):
            if not isinstance(m, OrdinalPreferenceGP):
                raise ValueError(f"member {k} is a {type(m).__name__}, not an OrdinalPreferenceGP.")
            same = (
                m.datapoints.shape == first.datapoints.shape
                and torch.equal(m.datapoints, first.datapoints)
                and torch.equal(m.ordinal_indices, first.ordinal_indices)
                and torch.equal(m.ordinal_labels, first.ordinal_labels)
                and torch.equal(m.comparisons, first.comparisons)
            )
            if not same:
                raise ValueError(f"member {k} has other data than member 0; every member must share the data.")
        self.models = torch.nn.ModuleList(members)

    @property
    def num_mcmc_samples(self) -> int:
        """``K``, the number of members (BoTorch's name)."""
        return len(self.models)

    @property
    def batch_shape(self) -> torch.Size:
        return torch.Size([self.num_mcmc_samples])

    @property
    def num_outputs(self) -> int:
        return 1

    @property
    def dtype(self) -> torch.dtype:
        return self.models[0].dtype

    @property
    def datapoints(self) -> Tensor:
        return self.models[0].datapoints

    @property
    def num_datapoints(self) -> int:
        return self.models[0].num_datapoints

    @property
    def utility(self) -> Tensor:
        """``n``: the members' mean Laplace mode of the utility at the datapoints."""
        return torch.stack([m.utility.detach() for m in self.models]).mean(0)

    def posterior(
        self,
        X: Tensor,
        output_indices: list[int] | None = None,
        observation_noise: bool | Tensor = False,
        posterior_transform: Any = None,
        **kwargs: Any,
    ) -> GaussianMixturePosterior:
        r"""The members' joint Laplace posteriors at ``X``, stacked at ``MCMC_DIM``.

        Args:
            X: ``batch_shape x q x d`` (or ``q x d``) inputs of the model's dtype.
            output_indices: ``None`` or ``[0]`` (one output).
            observation_noise: Ignored, as in :meth:`OrdinalPreferenceGP.posterior`.
            posterior_transform: Optional BoTorch posterior transform, applied to the mixture.

        Returns:
            A ``GaussianMixturePosterior``: mean ``batch_shape x K x q x 1``, ``mixture_mean``
            ``batch_shape x q x 1``.
        """
        posts = [m.posterior(X, output_indices=output_indices).distribution for m in self.models]
        mean = torch.stack([p.mean for p in posts], dim=-2)  # batch x K x q
        cov = torch.stack([p.covariance_matrix for p in posts], dim=MCMC_DIM)  # batch x K x q x q
        post = GaussianMixturePosterior(MultivariateNormal(mean, to_linear_operator(cov)))
        if posterior_transform is not None:
            return posterior_transform(post)
        return post

    def predict_members(self, X: Tensor) -> tuple[Tensor, Tensor]:
        """Each member's mean and variance at ``... x d`` inputs: two ``K x ...`` tensors."""
        means, variances = zip(*(m.predict(X) for m in self.models))
        return torch.stack(means), torch.stack(variances)

    def predict(self, X: Tensor) -> tuple[Tensor, Tensor]:
        r"""The mixture's mean and variance (law of total variance) at ``... x d`` inputs, each ``...``."""
        return mixture_moments(*self.predict_members(X))

    def member_label_probabilities(self, X: Tensor) -> Tensor:
        r"""``K x ... x r``: each member's :math:`P_k(y \mid x, \mathcal D)` with its own likelihood."""
        out = []
        for m in self.models:
            mean, var = m.predict(X)
            dist = MultivariateNormal(mean, DiagLinearOperator(var))
            out.append(m.ordinal_likelihood.marginal(dist).probs)
        return torch.stack(out)

    def label_probabilities(self, X: Tensor) -> Tensor:
        r"""``... x r``: the mixture's :math:`P(y \mid x, \mathcal D) = \tfrac1K \sum_k P_k(y \mid x, \mathcal D)`."""
        return self.member_label_probabilities(X).mean(0)

    @property
    def thresholds(self) -> Tensor:
        """``K x (r - 1)``: each member's thresholds."""
        return torch.stack([m.ordinal_likelihood.thresholds.detach() for m in self.models])

    @property
    def first_threshold(self) -> Tensor:
        r"""The members' common first threshold :math:`b_1` (0-dim): the gauge fixes it, so the
        region of interest :math:`\bar\mu + \lambda\bar\sigma > b_1` has one boundary.

        Raises:
            ValueError: if the members' first thresholds differ (a sampled ``b_1``).
        """
        b1 = self.thresholds[:, 0]
        if not bool(torch.allclose(b1, b1[0].expand_as(b1), rtol=0, atol=1e-12)):
            raise ValueError(
                f"the members' first thresholds differ ({b1.tolist()}); the region of interest needs one b_1 "
                "(the gauge fixes it: do not sample first_threshold)."
            )
        return self.models[0].ordinal_likelihood.thresholds[0]

    def noiseless_label_probabilities(self, X: Tensor) -> Tensor:
        r"""``... x r``: the mixture's posterior of the *noiseless* label :math:`\#\{j : b_j \le f(x)\}`,
        :math:`P(y \ge j) = \tfrac1K \sum_k \Phi((\mu_k - b_{k,j}) / \sigma_k)`, each member with its
        own thresholds."""
        means, variances = self.predict_members(X)  # K x ...
        b = self.thresholds.to(means)  # K x (r-1)
        shape = (b.shape[0],) + (1,) * (means.dim() - 1) + (b.shape[-1],)
        z = (means.unsqueeze(-1) - b.reshape(shape)) / variances.clamp_min(0).sqrt().unsqueeze(-1)
        at_least = torch.special.ndtr(z).mean(0)  # ... x (r-1): P(y >= j), j = 1..r-1
        ones = torch.ones_like(at_least[..., :1])
        upper = torch.cat([ones, at_least], -1)
        lower = torch.cat([at_least, torch.zeros_like(ones)], -1)
        return (upper - lower).clamp_min(0)

    def condition_on_feedback(
        self,
        datapoints: Tensor | None = None,
        ordinal_indices: Tensor | None = None,
        ordinal_labels: Tensor | None = None,
        comparisons: Tensor | None = None,
    ) -> FullyBayesianOrdinalPreferenceGP:
        """A new fully Bayesian model with more feedback: each member's
        :meth:`OrdinalPreferenceGP.condition_on_feedback` (hyperparameters kept)."""
        return FullyBayesianOrdinalPreferenceGP(
            [m.condition_on_feedback(datapoints, ordinal_indices, ordinal_labels, comparisons) for m in self.models]
        )
