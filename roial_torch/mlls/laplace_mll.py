r"""The Laplace approximation of the log evidence, differentiable in every hyperparameter."""

from __future__ import annotations

from typing import Any

import torch
from gpytorch.mlls import MarginalLogLikelihood
from torch import Tensor

from roial_torch.likelihoods.joint import OrdinalPreferenceLikelihood
from roial_torch.mlls.diagnostics import check_gauge
from roial_torch.models.laplace import cholesky, likelihood_curvature, log_likelihood, matvec, tmatvec
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP


class LaplaceMarginalLogLikelihood(MarginalLogLikelihood):
    r"""Laplace log evidence of an :class:`~roial_torch.models.OrdinalPreferenceGP`, plus log priors.

    With the MAP :math:`\hat f = m + L \hat v` (``K = L L^\top``, ``m`` the prior mean, zero
    unless the model has a ``mean_module``) and
    :math:`W = -\nabla^2_f \log p(\mathcal D \mid \hat f)`,

    .. math::
        \log Z = \log p(\mathcal D \mid \hat f) - \tfrac12 \hat v^\top \hat v
                 - \tfrac12 \log\det(I + L^\top W L),

    and the value returned is :math:`\log Z + \sum_k \log p(\theta_k)` over every registered
    hyperparameter prior: the *total* (not per-datum) log marginal posterior of the
    hyperparameters up to a constant. Dividing by the number of observations is left to
    the caller.

    Gradients are exact gradients of this Laplace evidence, including the dependence of
    :math:`\hat v` (and of ``W`` through it) on the hyperparameters: the MAP is found without
    autograd, then one Newton step is taken *with* autograd from the detached MAP,
    :math:`v_1 = \hat v - H^{-1} (\hat v - L^\top g(L \hat v))`. At the fixed point
    :math:`\partial v_1 / \partial \hat v = 0`, so :math:`v_1` equals :math:`\hat v` in value and
    carries :math:`d\hat v / d\theta = -H^{-1}\, \partial_\theta (v - L^\top g)` (the implicit
    function theorem); ``H`` itself may be detached because it multiplies a zero gradient.

    ``fit_gpytorch_mll(mll)`` works unchanged (the loss closure is
    :meth:`compute_custom_loss`), and so does a plain ``torch.optim`` loop on
    ``-mll()``. The ``function_dist`` and ``target`` arguments of ``forward`` exist for
    GPyTorch compatibility and are ignored: the data live in the model.

    **Fully Bayesian models.** For a
    :class:`~roial_torch.models.FullyBayesianOrdinalPreferenceGP` of ``K`` members the value is
    each member's evidence plus its log priors, shape ``K`` (the members' hyperparameters are
    theirs; a shared one counts in every member), from one batched computation; the loss of
    ``compute_custom_loss`` is their negated sum.

    Two call forms: ``LaplaceMarginalLogLikelihood(model)`` and GPyTorch's and BoTorch's
    ``LaplaceMarginalLogLikelihood(model.likelihood, model)`` (as
    ``PairwiseLaplaceMarginalLogLikelihood(likelihood, model)``). Either way
    ``mll.likelihood`` is the model's joint likelihood
    (:class:`~roial_torch.likelihoods.OrdinalPreferenceLikelihood`).

    Args:
        likelihood: The model's joint likelihood ``model.likelihood`` (its ordinal and
            preference likelihoods must be the model's own modules), or the model itself
            when ``model`` is omitted.
        model: The model; its likelihoods are reached as ``model.ordinal_likelihood`` and
            ``model.preference_likelihood``.

    Raises:
        TypeError: If the model is not an ``OrdinalPreferenceGP``, or ``likelihood`` is not
            the model's (e.g. another model's, or only its ordinal likelihood).

    Example:
        >>> mll = LaplaceMarginalLogLikelihood(model.likelihood, model)  # or (model)
        >>> fit_gpytorch_mll(mll)  # learns c_o, the threshold gaps, c_p and lengthscales
    """

    def __init__(
        self, likelihood: OrdinalPreferenceLikelihood | OrdinalPreferenceGP, model: OrdinalPreferenceGP | None = None
    ) -> None:
        if model is None:
            likelihood, model = None, likelihood
        if not isinstance(model, OrdinalPreferenceGP):
            raise TypeError(f"model must be an OrdinalPreferenceGP, got {type(model).__name__}.")
        if likelihood is not None and not (
            isinstance(likelihood, OrdinalPreferenceLikelihood)
            and likelihood.ordinal is model.ordinal_likelihood
            and likelihood.preference is model.preference_likelihood
        ):
            raise TypeError(
                "likelihood must be the model's joint likelihood (model.likelihood, an OrdinalPreferenceLikelihood "
                f"over model.ordinal_likelihood and model.preference_likelihood); got {type(likelihood).__name__} "
                "that is not the model's. Pass LaplaceMarginalLogLikelihood(model.likelihood, model) or "
                "LaplaceMarginalLogLikelihood(model)."
            )
        super().__init__(model.likelihood, model)

    def train(self, mode: bool = True) -> LaplaceMarginalLogLikelihood:
        """Training mode, as every fit starts (BoTorch's ``fit_gpytorch_mll`` calls it first).

        Entering it warns with a :class:`~roial_torch.mlls.HyperparameterWarning` when the
        model learns both the outputscale and ``b_1``, the two directions of the scale gauge
        (:func:`~roial_torch.mlls.diagnostics.check_gauge`): the same check, in the same place,
        for :func:`~roial_torch.mlls.fit_hyperparameters` and for ``fit_gpytorch_mll(mll)``.
        """
        if mode:
            check_gauge(self.model, stacklevel=3)
        return super().train(mode)

    def log_evidence(self) -> Tensor:
        r"""The Laplace log evidence :math:`\log Z` alone (no priors), differentiable (``K`` for members)."""
        model = self.model
        state = model.laplace_state()
        data = model.feedback
        ordinal, preference = model.ordinal_likelihood, model.preference_likelihood
        K = model.prior_covariance()
        L = cholesky(K)
        n = L.shape[-1]
        if n == 0:
            return K.new_zeros(model.batch_shape)
        v0 = state.v.detach()
        # f = m + L v with the prior mean m (differentiable in its hyperparameters; zero without one;
        # the members share it)
        m = model.prior_mean()
        m = L.new_zeros(n) if m is None else m
        _, g, _ = likelihood_curvature(m + matvec(L, v0), data, ordinal, preference)
        # The state's factor of H at v0 (the same K, factorised without autograd); H may be
        # detached because it multiplies a zero gradient.
        C0 = state.C
        grad = v0 - tmatvec(L, g)
        v1 = v0 - torch.cholesky_solve(grad.unsqueeze(-1), C0).squeeze(-1)
        f1 = m + matvec(L, v1)
        _, _, curvature = likelihood_curvature(f1, data, ordinal, preference)
        H = L.transpose(-1, -2) @ curvature.matmul(L)  # W L from the per-datum parts, O(n^2)
        C = torch.linalg.cholesky(H + torch.eye(n, dtype=L.dtype, device=L.device))
        log_det = 2 * torch.log(torch.diagonal(C, dim1=-2, dim2=-1)).sum(-1)
        quad = v1.dot(v1) if v1.dim() == 1 else (v1 * v1).sum(-1)
        return log_likelihood(f1, data, ordinal, preference) - 0.5 * quad - 0.5 * log_det

    def log_evidence_value(self) -> Tensor:
        r"""The Laplace log evidence :math:`\log Z` as a value only: no autograd graph (``K`` for members).

        From the solved Laplace state alone, without :meth:`log_evidence`'s differentiable
        Newton step: :math:`\log p(\mathcal D \mid \hat f) - \tfrac12 \hat v^\top \hat v -
        \sum_i \log C_{ii}`, ``C`` the state's Cholesky factor of :math:`H = I + L^\top W L` at
        the MAP (so :math:`\sum_i \log C_{ii} = \tfrac12 \log\det H`). It equals
        :meth:`log_evidence` at the MAP to the Newton tolerance, for a fraction of its cost (no
        second factorisation): what a sampler's density needs at each point.

        Returns:
            A detached scalar tensor; of a fully Bayesian model, the ``K`` members' values.
        """
        model = self.model
        with torch.no_grad():
            state = model.laplace_state()
            if state.v.shape[-1] == 0:
                return state.v.new_zeros(model.batch_shape)
            v = state.v
            quad = v.dot(v) if v.dim() == 1 else (v * v).sum(-1)
            half_log_det = torch.log(torch.diagonal(state.C, dim1=-2, dim2=-1)).sum(-1)
            fit = log_likelihood(state.f, model.feedback, model.ordinal_likelihood, model.preference_likelihood)
            return fit - 0.5 * quad - half_log_det

    def log_prior(self) -> Tensor:
        r""":math:`\sum_k \log p(\theta_k)` over the model's registered priors (per member for a
        fully Bayesian model: a prior of a batched module sums over each member's values)."""
        batch = self.model.batch_shape
        total = self.model.datapoints.new_zeros(batch)  # not prior_covariance(): an O(n^2) kernel for a zero
        for _, module, prior, closure, _ in self.model.named_priors():
            lp = prior.log_prob(closure(module))
            if batch and _module_batch_shape(module) == batch:
                total = total + lp.reshape(*batch, -1).sum(-1)
            else:
                total = total + lp.sum()
        return total

    def forward(self, function_dist: Any = None, target: Any = None, *args: Any, **kwargs: Any) -> Tensor:
        """Laplace log evidence plus the log priors (a scalar tensor; ``K`` for members)."""
        return self.log_evidence() + self.log_prior()

    def __call__(self, *args: Any, **kwargs: Any) -> Tensor:
        return self.forward(*args, **kwargs)

    def compute_custom_loss(self, **kwargs: Any) -> Tensor:
        """BoTorch's loss-closure hook: ``-forward()`` (summed over members)."""
        return -self.forward().sum()


def _module_batch_shape(module: torch.nn.Module) -> torch.Size:
    """The batch shape of the module holding a prior: a kernel's, a likelihood's or the model's."""
    shape = getattr(module, "batch_shape", None)
    return torch.Size(shape) if shape is not None else torch.Size()
