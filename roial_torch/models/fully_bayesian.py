r"""A fully Bayesian :class:`~roial_torch.models.OrdinalPreferenceGP`: one batched model, one member per hyperparameter sample.

BoTorch's convention (``SaasFullyBayesianSingleTaskGP`` with ``load_mcmc_samples``): ``K``
hyperparameter samples make **one** model whose modules have the batch shape ``K``, and
``posterior(X)`` is a ``GaussianMixturePosterior`` whose sample dimension sits at ``MCMC_DIM``
(``-3``): for ``X`` of shape ``batch x q x d`` the mean is ``batch x K x q x 1``. BoTorch's
acquisitions reduce over it (``average_over_ensemble_models`` for the analytic ones, the last
sample dimension of the Monte Carlo ones), so ``qUpperConfidenceBound(model, beta)`` and
``optimize_acqf_discrete`` work unchanged.

**The batch.** The likelihoods hold the members' values (``ordinal_likelihood.noise``
``K x 1``, ``thresholds`` ``K x (r - 1)``, ``preference_likelihood.noise`` ``K x 1``) and so
does the nugget (``utility_noise`` ``K x 1``); the kernel is batched (lengthscales
``K x 1 x d``) only when the samples include kernel hyperparameters. Otherwise the members
share it: ``K(X, X)`` and the cross-covariances to the candidates are computed once, and when
the nuggets agree too the members share the Cholesky factor ``L`` of the prior as well. One
Newton solve serves every member (:mod:`roial_torch.models.laplace`: per-member steps, line
searches and convergence); the Laplace state has the batch dimension.

**The mixture.** The predictive is the equal-weight mixture of the members' Laplace
predictives; what is nonlinear in it is computed from the mixture, not averaged over the
members' values:

- mean and variance (:meth:`FullyBayesianOrdinalPreferenceGP.predict`, :func:`mixture_moments`):
  the law of total variance, :math:`\bar\mu = \tfrac1K\sum_k \mu_k`,
  :math:`\bar\sigma^2 = \tfrac1K\sum_k (\sigma_k^2 + \mu_k^2) - \bar\mu^2`; with a shared
  kernel, :math:`\tfrac1K\sum_k \sigma_k^2 = k(x, x) - k_*^\top \bar M k_*` needs only the
  members' mean predictive matrix :math:`\bar M`, so the mixture's marginals cost one model's;
- label probabilities (:meth:`FullyBayesianOrdinalPreferenceGP.label_probabilities`):
  :math:`P(y \mid x, \mathcal D) = \tfrac1K \sum_k E_{f \sim N(\mu_k, \sigma_k^2)} P_k(y \mid f)`,
  each member with its own likelihood (its own ``c_o`` and thresholds), *not* the labels of the
  averaged utility.

**One pattern for the rules.** Everything that handles a model as a mixture (the region of
interest, the acquisitions, predicted labels, the simulation's metrics, the analyses) takes
it through :func:`members`: a view of any model as ``K >= 1`` equally weighted members
(``K = 1`` for an :class:`~roial_torch.models.OrdinalPreferenceGP`), with the members' tensors
first. A rule written against the view is the single model's rule for ``K = 1``.

Hyperparameter samples come from :func:`~roial_torch.mlls.hyperparameter_posterior.sample_hyperparameters`
(or any name -> ``K x size`` mapping of the positive hyperparameters) through
:func:`load_hyperparameter_samples`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from botorch.models.model import Model
from botorch.posteriors.fully_bayesian import MCMC_DIM, GaussianMixturePosterior
from gpytorch.distributions import MultivariateNormal
from gpytorch.kernels import Kernel
from linear_operator.operators import DiagLinearOperator
from torch import Tensor

from roial_torch.hyperparameters import KERNEL_HYPERPARAMETERS, POSITIVE_HYPERPARAMETERS  # noqa: F401
from roial_torch.hyperparameters import positive_parameter as positive_hyperparameter
from roial_torch.hyperparameters import set_positive_values as set_hyperparameters
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP, _Parent

__all__ = [
    "MCMC_DIM",
    "POSITIVE_HYPERPARAMETERS",
    "FullyBayesianOrdinalPreferenceGP",
    "Members",
    "load_hyperparameter_samples",
    "members",
    "mixture_moments",
    "positive_hyperparameter",
    "predictive_moments",
    "set_hyperparameters",
]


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
    :math:`\bar\sigma^2 = \tfrac1K\sum_k \sigma_k^2 + \tfrac1K\sum_k (\mu_k - \bar\mu)^2`."""
    mean = means.mean(0)
    return mean, variances.mean(0) + ((means - mean) ** 2).mean(0)


def _batch_parameters(module: torch.nn.Module, K: int) -> None:
    """Give every parameter of ``module`` (and its submodules) a leading batch dimension ``K``,
    each member starting at the current value; kernels learn their new batch shape."""
    for sub in module.modules():
        for name, p in list(sub._parameters.items()):
            if p is not None:
                batched = p.detach().unsqueeze(0).expand(K, *p.shape).clone()
                sub._parameters[name] = torch.nn.Parameter(batched, requires_grad=p.requires_grad)
        if isinstance(sub, Kernel):
            sub.batch_shape = torch.Size([K]) + sub.batch_shape


def load_hyperparameter_samples(model: OrdinalPreferenceGP, samples: Any) -> FullyBayesianOrdinalPreferenceGP:
    r"""The fully Bayesian model of ``model``'s data with one member per hyperparameter sample.

    The counterpart of BoTorch's ``load_mcmc_samples``: a copy of ``model`` (same data,
    likelihoods, kernel, priors) whose modules get the batch shape ``K``, member ``k`` with the
    ``k``-th sample's values; hyperparameters not in ``samples`` keep ``model``'s values. The
    kernel is batched only when the samples hold kernel hyperparameters (the lengthscales):
    otherwise the members share it. The members' Newton solve starts at ``model``'s MAP when
    ``model`` has solved it.

    Args:
        model: The single model.
        samples: A :class:`~roial_torch.mlls.hyperparameter_posterior.HyperparameterSamples` or a
            mapping name -> ``K x size`` tensor in the model's units.

    Returns:
        A :class:`FullyBayesianOrdinalPreferenceGP` of ``K`` members.

    Raises:
        TypeError: If ``model`` is already fully Bayesian.
        ValueError: For samples of mixed sizes or of a hyperparameter that cannot be sampled.

    Example:
        >>> samples = sample_hyperparameters(model, num_samples=8, generator=0)
        >>> fb = load_hyperparameter_samples(model, samples)
        >>> fb.posterior(X).mean.shape  # batch x 8 x q x 1
    """
    if getattr(model, "_is_fully_bayesian", False):
        raise TypeError(
            "load_hyperparameter_samples takes the single OrdinalPreferenceGP whose data and priors the samples "
            f"are of, got a {type(model).__name__} (already one member per sample)."
        )
    values = _sample_values(samples)
    for name in values:
        positive_hyperparameter(model, name)  # a clear error for a name that cannot be sampled
    K = next(iter(values.values())).shape[0]
    fb = FullyBayesianOrdinalPreferenceGP.from_model(
        model, K, batch_kernel=any(name in KERNEL_HYPERPARAMETERS for name in values)
    )
    set_hyperparameters(fb, values)
    return fb.eval()


class FullyBayesianOrdinalPreferenceGP(OrdinalPreferenceGP):
    r"""An equal-weight mixture of :class:`~roial_torch.models.OrdinalPreferenceGP`\ s on one data set, as one batched model.

    See the module docstring for the batch and the mixture's predictive. ``batch_shape`` is
    ``K`` (:attr:`num_mcmc_samples`), as for BoTorch's fully Bayesian models, and
    ``is_fully_bayesian(model)`` / ``is_ensemble(model)`` hold. Everything of the single model
    works on it: ``posterior`` (a ``GaussianMixturePosterior``), ``predict`` (the mixture's
    mean and variance), ``condition_on_feedback`` (every member warm-started from its own MAP,
    the prior factor extended), ``fantasize``, ``model.likelihood`` and
    ``LaplaceMarginalLogLikelihood(model)`` (the members' evidences, shape ``K``), pickling.

    Build it with :func:`load_hyperparameter_samples` (from a single model and samples), or,
    as BoTorch's ``SaasFullyBayesianSingleTaskGP``, from the data and ``num_samples`` (every
    member at the modules' initial values) and then :func:`set_hyperparameters`.

    Args:
        datapoints, ordinal_indices, ordinal_labels, comparisons: As for
            :class:`~roial_torch.models.OrdinalPreferenceGP`.
        num_samples: ``K``, the number of members.
        batch_kernel: Whether the kernel gets the batch shape too (members with their own
            lengthscales); ``False``: the members share it.
        **kwargs: The keyword arguments of :class:`~roial_torch.models.OrdinalPreferenceGP`.

    Raises:
        TypeError: For a list of models (build the batched model with
            :func:`load_hyperparameter_samples`).
    """

    _is_fully_bayesian = True
    _is_ensemble = True

    def __init__(
        self,
        datapoints: Tensor,
        ordinal_indices: Tensor | None = None,
        ordinal_labels: Tensor | None = None,
        comparisons: Tensor | None = None,
        *,
        num_samples: int | None = None,
        batch_kernel: bool = True,
        **kwargs: Any,
    ) -> None:
        if isinstance(datapoints, (list, tuple)) and datapoints and isinstance(datapoints[0], torch.nn.Module):
            raise TypeError(
                "FullyBayesianOrdinalPreferenceGP is one batched model (one member per hyperparameter sample), "
                "not a list of models: build it with load_hyperparameter_samples(model, samples)."
            )
        if num_samples is None:
            raise TypeError("FullyBayesianOrdinalPreferenceGP needs num_samples, the number of members K.")
        super().__init__(datapoints, ordinal_indices, ordinal_labels, comparisons, **kwargs)
        self._add_members(int(num_samples), batch_kernel)

    @classmethod
    def from_model(cls, model: OrdinalPreferenceGP, num_samples: int, *, batch_kernel: bool) -> FullyBayesianOrdinalPreferenceGP:
        """``K = num_samples`` members, each a copy of ``model``'s hyperparameters (then set them
        with :func:`set_hyperparameters`); the Newton solve starts at ``model``'s MAP if it is solved."""
        if num_samples < 1:
            raise ValueError(f"a fully Bayesian model needs at least one member, got {num_samples}.")
        fb = model._copy()
        fb.__class__ = cls  # the copy's modules and data, with this class's batch and mixture
        fb._add_members(int(num_samples), batch_kernel)
        if model._state is not None and model._key_matches():
            fb._parent = _Parent(model._state, model._state_key, model.transformed_datapoints, model.feedback)
        return fb

    def _add_members(self, K: int, batch_kernel: bool) -> None:
        if K < 1:
            raise ValueError(f"a fully Bayesian model needs at least one member, got {K}.")
        _batch_parameters(self.ordinal_likelihood, K)
        _batch_parameters(self.preference_likelihood, K)
        if batch_kernel:
            _batch_parameters(self.covar_module, K)
        raw = self.raw_utility_noise
        self.raw_utility_noise = torch.nn.Parameter(
            raw.detach().unsqueeze(0).expand(K, *raw.shape).clone(), requires_grad=raw.requires_grad
        )
        self._num_members = K
        self._state = self._state_key = self._parent = None

    @property
    def num_mcmc_samples(self) -> int:
        """``K``, the number of members (BoTorch's name)."""
        return self._num_members

    @property
    def batch_shape(self) -> torch.Size:
        return torch.Size([self._num_members])

    @property
    def shares_kernel(self) -> bool:
        """Whether the members share the kernel (the lengthscales were not sampled)."""
        return len(self.covar_module.batch_shape) == 0

    def _prior_factor(self) -> tuple[Tensor, bool]:
        """One factor for every member when they share the kernel and the nugget, else one each."""
        nugget = self.utility_noise
        if self.shares_kernel and bool((nugget == nugget[:1]).all()):
            X = self.transformed_datapoints
            K = self.covar_module(X).to_dense() + nugget[0] * torch.eye(X.shape[0], dtype=X.dtype, device=X.device)
            from roial_torch.models.laplace import prior_factor

            return prior_factor(K)
        return super()._prior_factor()

    @property
    def utility(self) -> Tensor:
        """``n``: the members' mean Laplace mode of the utility at the datapoints (each member's: ``laplace_state().f``)."""
        return self.laplace_state().f.mean(0)

    # ------------------------------------------------------------------ the mixture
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
        single = super().posterior(X, output_indices=output_indices)
        post = GaussianMixturePosterior(single.distribution)
        if posterior_transform is not None:
            return posterior_transform(post)
        return post

    def predict_members(self, X: Tensor) -> tuple[Tensor, Tensor]:
        """Each member's mean and variance at ``... x d`` inputs: two ``K x ...`` tensors."""
        flat, shape = self._flat_inputs(X)
        with torch.set_grad_enabled(torch.is_grad_enabled() and X.requires_grad):
            mean, var = self._marginals(flat)
        return mean.reshape(-1, *shape), var.reshape(-1, *shape)

    def predict(self, X: Tensor) -> tuple[Tensor, Tensor]:
        r"""The mixture's mean and variance (law of total variance) at ``... x d`` inputs, each ``...``.

        With a shared kernel the members' mean variance is :math:`k(x, x) - k_*^\top \bar M k_*`
        (one ``n x n x N`` product for all members) and the members' means one ``K x n x N``
        product: about one model's cost.
        """
        flat, shape = self._flat_inputs(X)
        with torch.set_grad_enabled(torch.is_grad_enabled() and X.requires_grad):
            if self.shares_kernel:
                state = self.laplace_state()
                Ks = self._cached_cross_covariance(flat)
                Ks = self._cross_covariance(flat) if Ks is None else Ks  # n x N
                means = self._with_prior_mean(state.alpha @ Ks, flat)  # K x N
                mean = means.mean(0)
                within = self.covar_module(flat, diag=True) - (Ks * (state.mean_M @ Ks)).sum(0)
                var = within.clamp_min(0.0) + ((means - mean) ** 2).mean(0)
            else:
                mean, var = mixture_moments(*self._marginals(flat))
        return mean.reshape(shape), var.reshape(shape)

    def _flat_inputs(self, X: Tensor) -> tuple[Tensor, torch.Size]:
        self._check_dtype(X)
        self.eval()
        Xt = self.transform_inputs(X)
        d = self.transformed_datapoints.shape[-1]
        if Xt.shape[-1] != d:
            raise ValueError(f"X must have {d} columns (the datapoints' dimension), got {Xt.shape[-1]}.")
        return Xt.reshape(-1, d), X.shape[:-1]

    def member_label_probabilities(self, X: Tensor) -> Tensor:
        r"""``K x ... x r``: each member's :math:`P_k(y \mid x, \mathcal D)` with its own likelihood."""
        means, variances = self.predict_members(X)
        shape = means.shape[1:]
        K = means.shape[0]
        dist = MultivariateNormal(means.reshape(K, -1), DiagLinearOperator(variances.reshape(K, -1)))
        probs = self.ordinal_likelihood.marginal(dist).probs  # K x N x r
        return probs.reshape(K, *shape, -1)

    def label_probabilities(self, X: Tensor) -> Tensor:
        r"""``... x r``: the mixture's :math:`P(y \mid x, \mathcal D) = \tfrac1K \sum_k P_k(y \mid x, \mathcal D)`."""
        return self.member_label_probabilities(X).mean(0)

    @property
    def thresholds(self) -> Tensor:
        """``K x (r - 1)``: each member's thresholds."""
        return self.ordinal_likelihood.thresholds.detach()

    @property
    def first_threshold(self) -> Tensor:
        r"""The members' common first threshold :math:`b_1` (0-dim): the gauge fixes it, so the
        region of interest :math:`\bar\mu + \lambda\bar\sigma > b_1` has one boundary.

        Raises:
            ValueError: if the members' first thresholds differ (a sampled ``b_1``).
        """
        return members(self).first_threshold

    def noiseless_label_probabilities(self, X: Tensor) -> Tensor:
        r"""``... x r``: the mixture's posterior of the *noiseless* label :math:`\#\{j : b_j \le f(x)\}`,
        :math:`P(y \ge j) = \tfrac1K \sum_k \Phi((\mu_k - b_{k,j}) / \sigma_k)`, each member with its
        own thresholds."""
        return members(self).noiseless_label_probabilities(X)


def _sigma(variance: Tensor) -> Tensor:
    return variance.clamp_min(0).sqrt()


@dataclass(frozen=True)
class Members:
    r"""A model seen as ``K >= 1`` equally weighted members: the one pattern for a mixture.

    For a :class:`FullyBayesianOrdinalPreferenceGP`, its ``K`` members; for any other model
    with ``predict`` and an ``ordinal_likelihood`` (an
    :class:`~roial_torch.models.OrdinalPreferenceGP`), one member (``K = 1``). Every tensor
    has the members first (``K x ...``), so a rule written once serves both: an expectation
    over the hyperparameters is a ``mean(0)``, a nonlinear function of the predictive takes the
    mixture (:func:`mixture_moments`, :meth:`label_probabilities`), and ``K = 1`` gives the
    single model's rule exactly.

    Attributes:
        model: The model.
        num: ``K``.
    """

    model: Any
    num: int

    @property
    def is_mixture(self) -> bool:
        """Whether there is more than one member (``K > 1``)."""
        return self.num > 1

    def _rows(self, value: Tensor) -> Tensor:
        return value.reshape(self.num, -1)

    @property
    def thresholds(self) -> Tensor:
        """``K x (r - 1)`` members' thresholds (detached)."""
        return self._rows(self.model.ordinal_likelihood.thresholds.detach())

    @property
    def ordinal_noise(self) -> Tensor:
        """``K`` members' :math:`c_o` (detached)."""
        return self._rows(self.model.ordinal_likelihood.noise.detach())[:, 0]

    @property
    def preference_noise(self) -> Tensor:
        """``K`` members' :math:`c_p` (detached)."""
        return self._rows(self.model.preference_likelihood.noise.detach())[:, 0]

    @property
    def ordinal_link(self) -> Any:
        return self.model.ordinal_likelihood.link

    @property
    def preference_link(self) -> Any:
        return self.model.preference_likelihood.link

    @property
    def first_threshold(self) -> Tensor:
        r"""The members' common :math:`b_1` (0-dim, differentiable): the region of interest's boundary.

        Raises:
            ValueError: if the members' first thresholds differ (a sampled ``b_1``).
        """
        b = self.model.ordinal_likelihood.thresholds
        b1 = b.reshape(self.num, -1)[:, 0]
        if self.num > 1 and not bool(torch.allclose(b1.detach(), b1[0].detach().expand_as(b1), rtol=0, atol=1e-12)):
            raise ValueError(
                f"the members' first thresholds differ ({b1.tolist()}); the region of interest needs one b_1 "
                "(the gauge fixes it: do not sample first_threshold)."
            )
        return b1[0]

    def predict(self, X: Tensor) -> tuple[Tensor, Tensor]:
        """Members' means and variances at ``... x d`` inputs: ``K x ...`` each."""
        if self.num > 1 or getattr(self.model, "_is_fully_bayesian", False):
            return self.model.predict_members(X)
        mean, var = self.model.predict(X)
        return mean.unsqueeze(0), var.unsqueeze(0)

    def predict_with_reference(self, X: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        """Members' bivariate posteriors of ``(f(x), f(x_r))``: ``K x ... x 2`` and ``K x ... x 2 x 2``."""
        mean, cov = self.model.predict_with_reference(X, reference)
        if getattr(self.model, "_is_fully_bayesian", False):
            return mean, cov
        return mean.unsqueeze(0), cov.unsqueeze(0)

    def cross_covariance(self, X: Tensor, R: Tensor) -> Tensor:
        r"""``K x N x m`` members' posterior covariances :math:`\mathrm{Cov}_k(f(x_i), f(r_j))`
        (:math:`k(X, R) - k(X, X_n) M_k k(X_n, R)`), for ``N x d`` and ``m x d`` inputs."""
        model = self.model
        Xt, Rt = model.transform_inputs(X), model.transform_inputs(R)
        M = model.laplace_state().M
        Kx, Kr = model._cross_covariance(Xt), model._cross_covariance(Rt)  # [K] x n x N, [K] x n x m
        cov = model.covar_module(Xt, Rt).to_dense() - Kx.transpose(-1, -2) @ (M @ Kr)
        return cov.reshape(self.num, *cov.shape[-2:]) if cov.dim() == 3 or self.num > 1 else cov.unsqueeze(0)

    def label_probabilities(self, X: Tensor) -> Tensor:
        r"""``K x ... x r``: each member's predictive :math:`P_k(y \mid x, \mathcal D)` with its own likelihood."""
        if getattr(self.model, "_is_fully_bayesian", False):
            return self.model.member_label_probabilities(X)
        mean, var = self.model.predict(X)
        dist = MultivariateNormal(mean, DiagLinearOperator(var.clamp_min(1e-12)))
        return self.model.ordinal_likelihood.marginal(dist).probs.unsqueeze(0)

    def noiseless_label_probabilities(self, X: Tensor) -> Tensor:
        r"""``... x r``: the mixture's posterior of the noiseless label, :math:`P(y \ge j) =
        \tfrac1K \sum_k \Phi((\mu_k - b_{k,j}) / \sigma_k)`."""
        means, variances = self.predict(X)  # K x ...
        b = self.thresholds.to(means)  # K x (r-1)
        shape = (b.shape[0],) + (1,) * (means.dim() - 1) + (b.shape[-1],)
        z = (means.unsqueeze(-1) - b.reshape(shape)) / _sigma(variances).unsqueeze(-1)
        at_least = torch.special.ndtr(z).mean(0)  # ... x (r-1): P(y >= j), j = 1..r-1
        ones = torch.ones_like(at_least[..., :1])
        upper = torch.cat([ones, at_least], -1)
        lower = torch.cat([at_least, torch.zeros_like(ones)], -1)
        return (upper - lower).clamp_min(0)

    def predict_mean(self, X: Tensor) -> Tensor:
        r"""``K x N`` members' means at ``N x d`` inputs from the Laplace states' :math:`\alpha`
        and the prior mean (``O(n N)``, no variance)."""
        model = self.model
        state = model.laplace_state()
        Xt = model.transform_inputs(X.unsqueeze(0))[0]
        Ks = model.covar_module(model.transformed_datapoints, Xt).to_dense()
        alpha = state.alpha
        if alpha.dim() == 1:
            mean = (Ks.T @ alpha).unsqueeze(0)
        else:
            mean = alpha @ Ks if Ks.dim() == 2 else (alpha.unsqueeze(-2) @ Ks).squeeze(-2)
        prior = model.prior_mean(Xt) if hasattr(model, "prior_mean") else None  # N (shared by the members)
        return mean if prior is None else mean + prior


def members(model: Any) -> Members:
    """The :class:`Members` view of ``model``: ``K`` members for a fully Bayesian model, else one."""
    K = int(model.num_mcmc_samples) if getattr(model, "_is_fully_bayesian", False) else 1
    return Members(model, K)


def predictive_moments(model: Model, X: Tensor) -> tuple[Tensor, Tensor]:
    r"""The predictive mean and variance of any BoTorch model at ``batch x q x d`` inputs
    (``batch x q`` each): of the mixture for a fully Bayesian one (BoTorch's
    ``GaussianMixturePosterior`` ``mixture_mean`` / ``mixture_variance``)."""
    posterior = model.posterior(X)
    if isinstance(posterior, GaussianMixturePosterior):
        return posterior.mixture_mean[..., 0], posterior.mixture_variance[..., 0]
    return posterior.mean[..., 0], posterior.variance[..., 0]
