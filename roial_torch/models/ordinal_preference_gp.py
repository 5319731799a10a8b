r"""A GP on a latent utility learned from ordinal labels and pairwise preferences."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from botorch.models.model import Model
from botorch.models.transforms.input import InputTransform
from botorch.posteriors.fully_bayesian import GaussianMixturePosterior
from botorch.posteriors.gpytorch import GPyTorchPosterior
from botorch.sampling.base import MCSampler
from botorch.acquisition.objective import PosteriorTransform
from gpytorch.constraints import Interval, Positive
from gpytorch.distributions import MultivariateNormal
from gpytorch.kernels import Kernel, RBFKernel, ScaleKernel
from gpytorch.means import Mean
from gpytorch.models import GP
from gpytorch.priors import LogNormalPrior, Prior
from linear_operator import to_linear_operator
from torch import Tensor

# where each hyperparameter lives: the one table (re-exported here, the model's own names)
from roial_torch.hyperparameters import HyperparameterSite, hyperparameter_sites  # noqa: F401
from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.likelihoods._validation import hyperparameter_value, if_learnable
from roial_torch.likelihoods.joint import OrdinalPreferenceLikelihood
from roial_torch.likelihoods.protocol import (
    OrdinalLikelihoodLike,
    PreferenceLikelihoodLike,
    check_ordinal_likelihood,
    check_preference_likelihood,
    ordinal_labels,
)
from roial_torch.models.priors import InverseSquaredHalfCauchyPrior
from roial_torch.models.laplace import (
    Feedback,
    LaplaceState,
    bordered_metric,
    extend_cholesky,
    laplace_state,
    matvec,
    prior_factor,
)

#: The model's defaults, written out as BoTorch writes its own: the paper's 3-D simulation
#: likelihood, 5 categories, b = cumsum([-0.5, 0.4, 0.4, 0.4]). They equal the library's
#: (:data:`roial_torch.presets.DEFAULT`; a test checks it).
DEFAULT_THRESHOLDS = (-0.5, -0.1, 0.3, 0.7)
DEFAULT_ORDINAL_NOISE = 0.1
DEFAULT_PREFERENCE_NOISE = 0.02
DEFAULT_LENGTHSCALE = 0.2
DEFAULT_OUTPUTSCALE = 1.0
DEFAULT_UTILITY_NOISE = 1e-4
#: The most cross-covariance entries (kernel members x datapoints x inputs) that
#: :meth:`OrdinalPreferenceGP.predict` and the members' predictions compute at once; larger
#: input sets go in blocks (the same numbers: a block's intermediates stay in cache).
MARGINALS_BLOCK_ELEMENTS = 2**19
#: The smallest input set whose cross-covariance to the datapoints is cached between predictions
#: (the candidates a study predicts after every answer; an acquisition's batches are smaller).
CROSS_CACHE_MIN_INPUTS = 1024
#: The most bytes one cached cross-covariance may take (beyond it, none is kept).
CROSS_CACHE_BYTES = 128 * 2**20
#: Input sets whose cross-covariances a model keeps.
CROSS_CACHE_ENTRIES = 2


def default_covar_module(
    dim: int, *, lengthscale: float | Tensor = DEFAULT_LENGTHSCALE, dtype: torch.dtype = torch.float64
) -> ScaleKernel:
    r"""Squared-exponential kernel with ARD lengthscales, outputscale fixed at 1.

    The lengthscales (inputs are expected in the unit cube) start at ``lengthscale`` (one number
    for every parameter, or ``dim`` numbers) and their prior is centred there: an
    :class:`~roial_torch.models.priors.InverseSquaredHalfCauchyPrior` (:math:`1/\ell^2 \sim
    \mathrm{HalfCauchy}(1/\ell_0^2)`, BoTorch's SAAS construction: median :math:`\ell_0`, 90% in
    :math:`[0.28, 3.56]\,\ell_0`, polynomial tails under which a parameter may be irrelevant).
    The outputscale has a ``LogNormal(0, 0.5)`` prior but is not learnable by default
    (``raw_outputscale.requires_grad`` is ``False``): together with learnable noises and
    thresholds the scale of the utility is not identifiable.

    Args:
        dim: ``d``, the number of inputs.
        lengthscale: The starting lengthscale(s) and the prior's centre, in the unit cube.
        dtype: The kernel's dtype.

    Raises:
        ValueError: If ``lengthscale`` is not one or ``dim`` positive finite numbers.
    """
    ls = torch.as_tensor(lengthscale, dtype=dtype).reshape(-1)
    if ls.numel() == 1:
        ls = ls.expand(dim)
    if ls.numel() != dim or not bool(torch.isfinite(ls).all()) or not bool((ls > 0).all()):
        raise ValueError(f"lengthscale must be one or {dim} positive finite numbers, got {ls.tolist()}.")
    ls = ls.reshape(1, dim).clone()
    base = RBFKernel(
        ard_num_dims=dim,
        lengthscale_prior=InverseSquaredHalfCauchyPrior(ls),
        lengthscale_constraint=Positive(),
    )
    kernel = ScaleKernel(base).to(dtype)
    kernel.register_prior(
        "outputscale_prior",
        LogNormalPrior(0.0, 0.5),
        hyperparameter_value("outputscale"),
        if_learnable("raw_outputscale", "_set_outputscale"),
    )
    base.lengthscale = ls
    kernel.outputscale = torch.tensor(DEFAULT_OUTPUTSCALE, dtype=dtype)
    kernel.raw_outputscale.requires_grad_(False)
    return kernel


@dataclass(frozen=True)
class _Parent:
    """What a model made by ``condition_on_feedback`` keeps of its parent until it solves."""

    state: LaplaceState
    key: tuple[Tensor, ...]
    transformed: Tensor
    feedback: Feedback


@dataclass(frozen=True)
class _CrossCovariance:
    """A cached cross-covariance ``value`` (``[K] x m x N``) between ``datapoints`` (``m x d``) and
    ``inputs`` (``N x d``, transformed) under a kernel whose state was ``kernel``."""

    inputs: Tensor
    kernel: tuple[Tensor, ...]
    datapoints: Tensor
    value: Tensor

    def matches(self, inputs: Tensor, kernel: tuple[Tensor, ...], datapoints: Tensor) -> bool:
        """Whether it serves these inputs, kernel state and datapoints (its own the first of them)."""
        m = self.datapoints.shape[-2]
        return (
            self.inputs.shape == inputs.shape and m <= datapoints.shape[-2]
            and len(self.kernel) == len(kernel)
            and all(a.shape == b.shape and torch.equal(a, b) for a, b in zip(self.kernel, kernel))
            and torch.equal(self.datapoints, datapoints[:m]) and torch.equal(self.inputs, inputs)
        )


class OrdinalPreferenceGP(Model, GP):
    r"""Laplace-approximation GP over a latent utility from ordinal and preference feedback.

    Prior :math:`f \sim GP(m, k)` with :math:`m = 0` unless a ``mean_module`` is given; at the
    ``n`` datapoints the prior covariance is :math:`K = k(X, X) + \sigma_u^2 I`
    (``utility_noise``, the paper's ``GP_noise_var``).
    Ordinal labels follow :class:`~roial_torch.likelihoods.OrdinalLikelihood`, preferences
    :class:`~roial_torch.likelihoods.PreferenceLikelihood`. The posterior over ``f`` at the
    datapoints is approximated by :math:`N(\hat f, (K^{-1} + W)^{-1})` around the MAP
    :math:`\hat f` (found by a whitened Newton solver, :mod:`roial_torch.models.laplace`),
    and at any other inputs by the GP conditional

    .. math::
        \mu(X_*) = m(X_*) + k_*^\top K^{-1} (\hat f - m(X)), \qquad
        \Sigma(X_*) = k(X_*, X_*) - k_*^\top (K + W^{-1})^{-1} k_* ,

    computed over the datapoints only (never over a whole action space). The MAP is
    cached and recomputed (warm-started) when the data or any hyperparameter changes.

    Args:
        datapoints: ``n x d`` actions that received feedback (or will). The model computes
            in their dtype: a floating tensor or array keeps its dtype, anything else
            (Python lists, integer tensors) becomes float64, the recommended dtype (float32
            works, with the looser Newton tolerance below). Inputs ``X`` of ``posterior``,
            ``predict`` and ``predict_with_reference`` must have the model's dtype.
        ordinal_indices: ``n_o`` indices into ``datapoints`` of labelled actions (an action
            may be labelled several times).
        ordinal_labels: ``n_o`` integer labels in ``0..r-1``.
        comparisons: ``m x 2`` integer ``[winner, loser]`` rows indexing ``datapoints``
            (BoTorch's ``PairwiseGP`` convention).
        ordinal_likelihood: An :class:`~roial_torch.likelihoods.OrdinalLikelihood` (with any
            link, built-in or a :class:`~roial_torch.likelihoods.Link`) or any module that
            follows :class:`~roial_torch.likelihoods.OrdinalLikelihoodLike` (see
            :mod:`roial_torch.likelihoods.protocol`). Default: the paper's 3-D simulation
            values, 5 categories, thresholds ``(-0.5, -0.1, 0.3, 0.7)``, ``c_o = 0.1``,
            logistic link.
        preference_likelihood: A :class:`~roial_torch.likelihoods.PreferenceLikelihood` or
            any :class:`~roial_torch.likelihoods.PreferenceLikelihoodLike`. Default:
            ``c_p = 0.02``, logistic link.
        covar_module: Any GPyTorch kernel; default :func:`default_covar_module`.
        mean_module: A GPyTorch ``Mean`` of the prior (on the transformed inputs), e.g. a
            population's shared landscape (:mod:`roial_torch.population`); ``None`` (the
            default): the zero mean, with no extra computation.
        utility_noise: The nugget :math:`\sigma_u^2 > 0` on the prior at the datapoints.
        utility_noise_prior: Prior on the nugget; default ``LogNormal(log sigma_u^2, 1)``.
        utility_noise_constraint: Constraint on the nugget; default ``Positive()``.
        learn_utility_noise: Whether the nugget is learnable (default ``False``).
        input_transform: Optional BoTorch input transform, applied to ``datapoints`` at
            construction (learning its bounds there) and to every ``X`` of ``posterior``.
        outcome_transform: Must be ``None``: the labels and preferences are not outcomes a
            BoTorch ``OutcomeTransform`` could standardize (the ordinal likelihood fixes the
            utility's scale); any other value raises a ``TypeError`` saying so.
        newton_tolerance: Newton step tolerance (default 1e-9 in float64, 1e-3 in float32).
        max_newton_iterations: Newton iterations (factorisations of the Hessian; the cheap
            chord steps between them are not counted) before a ``LaplaceConvergenceWarning``;
            default :func:`~roial_torch.models.laplace.default_max_iterations` of the feedback,
            ``max(100, 2 (n_o + m))``.

    Example:
        >>> X = torch.rand(6, 2, dtype=torch.float64)
        >>> model = OrdinalPreferenceGP(
        ...     X, ordinal_indices=[0, 1, 2], ordinal_labels=[0, 3, 4],
        ...     comparisons=[[1, 0], [3, 4]],
        ... )
        >>> post = model.posterior(torch.rand(10, 1, 2, dtype=torch.float64))
        >>> post.mean.shape, post.variance.shape  # 10 x 1 x 1 each
    """

    def __init__(
        self,
        datapoints: Tensor,
        ordinal_indices: Tensor | None = None,
        ordinal_labels: Tensor | None = None,
        comparisons: Tensor | None = None,
        *,
        ordinal_likelihood: OrdinalLikelihoodLike | None = None,
        preference_likelihood: PreferenceLikelihoodLike | None = None,
        covar_module: Kernel | None = None,
        mean_module: Mean | None = None,
        utility_noise: float = DEFAULT_UTILITY_NOISE,
        utility_noise_prior: Prior | None = None,
        utility_noise_constraint: Interval | None = None,
        learn_utility_noise: bool = False,
        input_transform: InputTransform | None = None,
        newton_tolerance: float | None = None,
        max_newton_iterations: int | None = None,
        outcome_transform: None = None,
    ) -> None:
        if outcome_transform is not None:
            raise TypeError(
                "OrdinalPreferenceGP takes no outcome_transform: its observations are ordinal labels and pairwise "
                "preferences, not real-valued outcomes, and the ordinal likelihood's thresholds and noise c_o fix the "
                "utility's location and scale, so there is nothing to standardize. Set them through "
                "ordinal_likelihood= (inputs are rescaled by input_transform=)."
            )
        super().__init__()
        datapoints = _check_datapoints(datapoints)
        dtype, device = datapoints.dtype, datapoints.device
        n, d = datapoints.shape
        if ordinal_likelihood is None:
            ordinal_likelihood = OrdinalLikelihood(
                torch.tensor(DEFAULT_THRESHOLDS, dtype=dtype), torch.tensor(DEFAULT_ORDINAL_NOISE, dtype=dtype)
            )
        if preference_likelihood is None:
            preference_likelihood = PreferenceLikelihood(torch.tensor(DEFAULT_PREFERENCE_NOISE, dtype=dtype))
        check_ordinal_likelihood(ordinal_likelihood)
        check_preference_likelihood(preference_likelihood)
        self.ordinal_likelihood = ordinal_likelihood.to(dtype=dtype, device=device)
        self.preference_likelihood = preference_likelihood.to(dtype=dtype, device=device)
        self.covar_module = (covar_module if covar_module is not None else default_covar_module(d, dtype=dtype)).to(
            dtype=dtype, device=device
        )
        self.mean_module = None if mean_module is None else mean_module.to(dtype=dtype, device=device)
        nugget = torch.as_tensor(utility_noise, dtype=dtype)
        if nugget.numel() != 1 or not torch.isfinite(nugget) or nugget <= 0:
            raise ValueError(f"utility_noise must be a finite positive number, got {utility_noise}.")
        self.register_parameter("raw_utility_noise", torch.nn.Parameter(torch.zeros(1, dtype=dtype, device=device)))
        self.register_constraint(
            "raw_utility_noise", utility_noise_constraint if utility_noise_constraint is not None else Positive()
        )
        self.utility_noise = nugget
        if utility_noise_prior is None:
            utility_noise_prior = LogNormalPrior(nugget.log().item(), 1.0)
        self.register_prior(
            "utility_noise_prior",
            utility_noise_prior,
            hyperparameter_value("utility_noise"),
            if_learnable("raw_utility_noise", "_set_utility_noise"),
        )
        self.raw_utility_noise.requires_grad_(learn_utility_noise)
        if input_transform is not None:
            self.input_transform = input_transform.to(datapoints)
        self.newton_tolerance = newton_tolerance
        self.max_newton_iterations = None if max_newton_iterations is None else int(max_newton_iterations)
        self._set_data(datapoints, ordinal_indices, ordinal_labels, comparisons)
        self._state: LaplaceState | None = None
        self._state_key: tuple[Tensor, ...] | None = None
        self._parent: _Parent | None = None
        self._cross_cache: tuple[_CrossCovariance, ...] = ()

    def __getstate__(self) -> dict[str, Any]:
        # the cached cross-covariances are a recomputable speed-up: not pickled, not deep-copied
        state = self.__dict__.copy()
        state["_cross_cache"] = ()
        return state

    # ------------------------------------------------------------------ data
    def _set_data(self, datapoints, ordinal_indices, ordinal_labels, comparisons) -> None:
        n = datapoints.shape[0]
        device = datapoints.device
        idx, labels = _check_ordinal(ordinal_indices, ordinal_labels, n, self.ordinal_likelihood, device)
        comps = _check_comparisons(comparisons, n, device)
        self.register_buffer("datapoints", datapoints, persistent=False)
        with torch.no_grad():
            if hasattr(self, "input_transform"):
                self.input_transform.train()
                transformed = self.input_transform(datapoints)
                self.input_transform.eval()
            else:
                transformed = datapoints
        self.register_buffer("transformed_datapoints", transformed, persistent=False)
        self.register_buffer("ordinal_indices", idx, persistent=False)
        self.register_buffer("ordinal_labels", labels, persistent=False)
        self.register_buffer("comparisons", comps, persistent=False)

    @property
    def feedback(self) -> Feedback:
        """The feedback as index tensors (a :class:`~roial_torch.models.laplace.Feedback`)."""
        return Feedback(self.datapoints.shape[0], self.ordinal_indices, self.ordinal_labels, self.comparisons)

    @property
    def num_datapoints(self) -> int:
        return self.datapoints.shape[0]

    @property
    def train_inputs(self) -> tuple[Tensor]:
        """``(datapoints,)``, as GPyTorch models expose their training inputs."""
        return (self.datapoints,)

    @property
    def train_targets(self) -> Tensor:
        """The ordinal labels (preferences are in ``comparisons``)."""
        return self.ordinal_labels

    @property
    def batch_shape(self) -> torch.Size:
        return torch.Size()

    @property
    def num_outputs(self) -> int:
        return 1

    # ------------------------------------------------------------------ hyperparameters
    @property
    def likelihood(self) -> OrdinalPreferenceLikelihood:
        """The joint likelihood of both kinds of feedback (an
        :class:`~roial_torch.likelihoods.OrdinalPreferenceLikelihood` over
        :attr:`ordinal_likelihood` and :attr:`preference_likelihood`).

        A view made on each access, not a submodule: the hyperparameters keep their names
        (``ordinal_likelihood.raw_noise``, ...) in ``state_dict`` and ``named_parameters``.
        """
        return OrdinalPreferenceLikelihood(self.ordinal_likelihood, self.preference_likelihood)

    @property
    def utility_noise(self) -> Tensor:
        r"""The nugget :math:`\sigma_u^2` on the prior at the datapoints (shape ``batch_shape x 1``)."""
        return self.raw_utility_noise_constraint.transform(self.raw_utility_noise)

    @utility_noise.setter
    def utility_noise(self, value) -> None:
        self._set_utility_noise(value)

    def _set_utility_noise(self, value) -> None:
        value = torch.as_tensor(value).to(self.raw_utility_noise)
        value = value.reshape(self.raw_utility_noise.shape) if value.numel() > 1 else value.reshape(1)
        self.initialize(raw_utility_noise=self.raw_utility_noise_constraint.inverse_transform(value))

    def prior_covariance(self) -> Tensor:
        r"""``batch_shape x n x n`` prior covariance at the datapoints, :math:`k(X, X) + \sigma_u^2 I`
        (differentiable)."""
        X = self.transformed_datapoints
        K = self.covar_module(X).to_dense()
        return K + self.utility_noise.unsqueeze(-1) * torch.eye(X.shape[0], dtype=X.dtype, device=X.device)

    def _prior_factor(self) -> tuple[Tensor, bool]:
        """``(L, exact)`` of the prior covariance (:func:`~roial_torch.models.laplace.prior_factor`), no autograd."""
        return prior_factor(self.prior_covariance())

    def prior_mean(self, X: Tensor | None = None) -> Tensor | None:
        r"""The prior mean :math:`m` at ``... x d`` transformed inputs (default: the datapoints),
        differentiable; ``None`` for the zero mean (no ``mean_module``)."""
        if self.mean_module is None:
            return None
        return self.mean_module(self.transformed_datapoints if X is None else X)

    def _with_prior_mean(self, mean: Tensor, X: Tensor) -> Tensor:
        """``mean`` plus the prior mean at ``X`` (``mean`` itself for the zero mean)."""
        m = self.prior_mean(X)  # X's batch shape (the members share the prior mean: it broadcasts)
        return mean if m is None else mean + m

    # ------------------------------------------------------------------ the Laplace state
    def _key(self) -> tuple[Tensor, ...]:
        return tuple(p.detach().clone() for p in self.parameters())

    def _key_matches(self) -> bool:
        if self._state_key is None:
            return False
        params = list(self.parameters())
        return len(params) == len(self._state_key) and all(
            torch.equal(p.detach(), k) for p, k in zip(params, self._state_key)
        )

    def laplace_state(self) -> LaplaceState:
        """The converged Laplace state for the current data and hyperparameters (cached).

        A model made by :meth:`condition_on_feedback` reuses its parent's solved state when
        the hyperparameters are unchanged: the Cholesky factor of ``K`` is extended by the
        new rows (:func:`~roial_torch.models.laplace.extend_cholesky`, ``O(n^2)``), the
        Newton solver starts at the parent's MAP with the exact Hessian there from the
        parent's factor updated by the new observations
        (:func:`~roial_torch.models.laplace.bordered_metric`, ``O(n^2)``), and only the
        factorisation at the new MAP costs ``O(n^3)``. The result is the state a fresh solve
        gives, to the Newton tolerance.
        """
        if self._state is not None and self._key_matches():
            return self._state
        with torch.no_grad():
            parent, self._parent = self._parent, None
            L = metric = v0 = None
            exact_factor = True
            m = self.prior_mean()
            if parent is not None and self._extends(parent):
                L = self._extended_prior_factor(parent)
            batch = self.batch_shape
            if L is not None:
                k = self.num_datapoints - parent.state.v.shape[-1]
                v = parent.state.v
                v0 = torch.cat([v, v.new_zeros(*v.shape[:-1], k)], -1)  # the GP conditional mean
                metric = bordered_metric(parent.state.C, parent.feedback.ordinal_indices.numel(),
                                         parent.feedback.comparisons.shape[0])
            else:
                L, exact_factor = self._prior_factor()
                # Warm start from the last MAP unless that solve failed (e.g. at an extreme
                # trial point of a hyperparameter optimizer); then start afresh.
                previous = self._state if self._state is not None and self._state.result.all_converged else None
                f0 = previous.f if previous is not None else self._warm_start(parent)
                if f0 is None:
                    v0 = torch.zeros(*batch, self.num_datapoints, dtype=L.dtype, device=L.device)
                else:
                    f0 = (f0.to(L) if m is None else f0.to(L) - m).expand(*batch, self.num_datapoints)
                    if L.dim() == 2 and f0.dim() == 2:  # a shared factor, members' starts
                        v0 = torch.linalg.solve_triangular(L, f0.T, upper=False).T
                    else:
                        v0 = torch.linalg.solve_triangular(L, f0.unsqueeze(-1), upper=False).squeeze(-1)
            v0 = v0.expand(*batch, self.num_datapoints)
        self._state = laplace_state(
            L,
            self.feedback,
            self.ordinal_likelihood,
            self.preference_likelihood,
            v0,
            tolerance=self.newton_tolerance,
            max_iterations=self.max_newton_iterations,
            initial_metric=metric,
            exact_prior_factor=exact_factor,
            prior_mean=m,
        )
        self._state_key = self._key()
        return self._state

    def _extends(self, parent: _Parent) -> bool:
        """Whether this model is ``parent``'s with datapoints and feedback appended, same hyperparameters."""
        state, old = parent.state, parent.feedback
        if not (state.result.all_converged and state.exact_prior_factor and parent.transformed.shape[0] > 0):
            return False
        if state.v.shape[:-1] != self.batch_shape:  # another model's state (a single model's for members)
            return False
        params = list(self.parameters())
        if len(params) != len(parent.key) or not all(torch.equal(p.detach(), k) for p, k in zip(params, parent.key)):
            return False
        n0, n_o, m = parent.transformed.shape[0], old.ordinal_indices.numel(), old.comparisons.shape[0]
        X, new = self.transformed_datapoints, self.feedback
        return (
            X.shape[0] >= n0
            and torch.equal(X[:n0], parent.transformed)
            and torch.equal(new.ordinal_indices[:n_o], old.ordinal_indices)
            and torch.equal(new.ordinal_labels[:n_o], old.ordinal_labels)
            and torch.equal(new.comparisons[:m], old.comparisons)
        )

    def _extended_prior_factor(self, parent: _Parent) -> Tensor | None:
        """The parent's factor of ``K`` extended by the new datapoints' rows (``None``: factorise afresh)."""
        n0 = parent.transformed.shape[0]
        if self.num_datapoints == n0:
            return parent.state.L
        X1 = self.transformed_datapoints[n0:]
        K1 = self.covar_module(X1, self.transformed_datapoints).to_dense()  # the new rows of K, one kernel call
        eye = torch.eye(X1.shape[0], dtype=K1.dtype, device=K1.device)
        K11 = K1[..., n0:] + self.utility_noise.unsqueeze(-1) * eye
        if parent.state.L.dim() == 2 and K11.dim() == 3 and bool((K11 == K11[:1]).all()):
            K11 = K11[0]  # members that share their prior keep one factor
        return extend_cholesky(parent.state.L, K1[..., :n0], K11)

    def _warm_start(self, parent: _Parent | None) -> Tensor | None:
        """The parent's MAP and its conditional mean at the new datapoints (``None``: no parent, a cold start)."""
        if parent is None:
            return None
        n0 = parent.transformed.shape[0]
        X1 = self.transformed_datapoints[n0:]
        K10 = self.covar_module(X1, parent.transformed).to_dense()
        f_new = matvec(K10, parent.state.alpha) if K10.dim() == 3 or parent.state.alpha.dim() == 1 else \
            parent.state.alpha @ K10.T
        f_new = self._with_prior_mean(f_new, X1)
        f_old = parent.state.f
        batch = f_new.shape[:-1] if f_new.dim() > f_old.dim() else f_old.shape[:-1]
        return torch.cat([f_old.expand(*batch, -1), f_new.expand(*batch, -1)], -1)

    @property
    def utility(self) -> Tensor:
        """``batch_shape x n`` MAP utilities at the datapoints, in the order given."""
        return self.laplace_state().f

    # ------------------------------------------------------------------ prediction
    @property
    def dtype(self) -> torch.dtype:
        """The dtype the model computes in (that of its datapoints)."""
        return self.datapoints.dtype

    def _check_dtype(self, X: Tensor, name: str = "X") -> None:
        # A clear error rather than a silent cast: casting float64 inputs to a float32 model
        # would lose precision unnoticed, and casting the other way would return a dtype the
        # caller did not ask for. (Without this check torch fails deep inside a matmul.)
        if not torch.is_tensor(X):
            raise TypeError(f"{name} must be a tensor, got {type(X).__name__}.")
        if X.dtype != self.dtype:
            raise ValueError(
                f"{name} has dtype {X.dtype} but the model computes in {self.dtype}; pass "
                f"{name}.to({self.dtype}) or build the model from {X.dtype} datapoints."
            )

    def forward(self, x: Tensor) -> MultivariateNormal:
        r"""The latent utility at ``x``: the Laplace posterior in eval mode, the prior in train mode.

        ``model(x)`` follows GPyTorch's ``ExactGP`` and BoTorch's ``PairwiseGP``:

        - **eval mode** (``model.eval()``; ``posterior`` and ``predict`` switch to it): the
          joint Laplace *posterior* of :math:`f(x)`, mean :math:`k_*^\top K^{-1} \hat f` and
          covariance :math:`k(x, x) - k_*^\top (K + W^{-1})^{-1} k_*` (the distribution
          ``posterior(x)`` wraps). So the GPyTorch idiom ``likelihood(model(x))`` gives
          posterior predictive probabilities: ``model.ordinal_likelihood(model(x)).probs``
          is the ``q x r`` matrix of :math:`P(y \mid \mathcal D)` (each point's marginal)
          and ``model.preference_likelihood(model(x_pair))`` the probability that the first
          of two actions is preferred.
        - **train mode** (a new model's mode, and ``fit_hyperparameters``'s while it runs):
          the GP *prior* :math:`N(0, k(x, x))`, as ``ExactGP`` returns in training. Nothing is
          solved as a side effect; the evidence (:class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood`)
          does not call ``forward``.

        Args:
            x: ``batch_shape x q x d`` (or ``q x d``) inputs in the units of ``datapoints``
                (the input transform, if any, is applied here, as in ``PairwiseGP``), of the
                model's dtype.

        Returns:
            A ``MultivariateNormal`` with mean ``batch_shape x q`` and ``q x q`` covariance.

        Example:
            >>> model.eval()
            >>> model.ordinal_likelihood(model(X)).probs  # q x r posterior predictive
        """
        self._check_dtype(x, "x")
        x = self._transform_fixed(x)
        if self.training:
            mean = self._with_prior_mean(torch.zeros(x.shape[:-1], dtype=x.dtype, device=x.device), x)
            return MultivariateNormal(mean, self.covar_module(x))
        return self._posterior_mvn(x)

    def _transform_fixed(self, X: Tensor) -> Tensor:
        """``X`` through the input transform in eval mode (never learning from ``X``)."""
        if not hasattr(self, "input_transform"):
            return X
        was_training = self.input_transform.training
        self.input_transform.eval()
        try:
            return self.input_transform(X)
        finally:
            self.input_transform.train(was_training)

    def _posterior_mvn(self, X: Tensor) -> MultivariateNormal:
        """Joint posterior at transformed ``batch x q x d`` inputs."""
        mean, cov = self._predict(X, full_cov=True)
        # A lazy covariance: torch's MultivariateNormal would factorise a dense one at once
        # and fail on legal singular cases (a candidate equal to another point of X).
        return MultivariateNormal(mean, to_linear_operator(cov))

    def _predict(self, X: Tensor, full_cov: bool) -> tuple[Tensor, Tensor]:
        """Mean and variance (or covariance) at transformed ``batch x q x d`` inputs: ``batch x q``
        (``batch x q x q``); with members, ``batch x K x q`` (``batch x K x q x q``), the sample
        dimension at BoTorch's ``MCMC_DIM`` of the posterior."""
        if X.dim() < 2:
            raise ValueError(f"X must be at least 2-d (batch x q x d), got shape {tuple(X.shape)}.")
        d = self.transformed_datapoints.shape[-1]
        if X.shape[-1] != d:
            raise ValueError(f"X must have {d} columns (the datapoints' dimension), got {X.shape[-1]}.")
        batch, q = X.shape[:-2], X.shape[-2]
        members = self.batch_shape
        flat = X.reshape(-1, d)
        if not full_cov:
            mean, var = self._marginals(flat)
            if not members:
                return mean.reshape(*batch, q), var.reshape(*batch, q)
            K = members[0]
            return mean.reshape(K, *batch, q).movedim(0, -2), var.reshape(K, *batch, q).movedim(0, -2)
        state = self.laplace_state()
        Xtr = self.transformed_datapoints
        Ks = self._cross_covariance(flat)  # [K] x n x (B q)
        mean = self._with_prior_mean(_weights_times(Ks, state.alpha), flat)
        MK = state.M @ Ks
        B, n = math.prod(batch), Xtr.shape[0]
        if not members:
            Kss = self.covar_module(X).to_dense()  # batch x q x q
            Kb = Ks.reshape(-1, B, q).permute(1, 0, 2)
            MKb = MK.reshape(-1, B, q).permute(1, 0, 2)
            cov = Kss - (Kb.transpose(-1, -2) @ MKb).reshape(*batch, q, q)
            return mean.reshape(*batch, q), 0.5 * (cov + cov.transpose(-1, -2))
        K = members[0]
        Kss = self.covar_module(X.unsqueeze(-3)).to_dense()  # batch x [K or 1] x q x q
        if Ks.dim() == 2:  # the members share the kernel
            Kb = Ks.reshape(n, B, q).permute(1, 0, 2).unsqueeze(1)  # B x 1 x n x q
        else:
            Kb = Ks.reshape(K, n, B, q).permute(2, 0, 1, 3)  # B x K x n x q
        MKb = MK.reshape(K, n, B, q).permute(2, 0, 1, 3)
        cov = Kss - (Kb.transpose(-1, -2) @ MKb).reshape(*batch, K, q, q)
        mean = mean.reshape(K, B, q).permute(1, 0, 2).reshape(*batch, K, q)
        return mean, 0.5 * (cov + cov.transpose(-1, -2))

    def _cross_covariance(self, flat: Tensor) -> Tensor:
        """:math:`k(X_{data}, x)` at ``N x d`` transformed inputs: ``[K] x n x N``.

        Without datapoints, an empty tensor outside the inputs' graph: GPyTorch's squared distance
        centres both sets on the first one's mean, which is NaN for no points, and its gradient
        would reach the inputs as ``0 * NaN`` (the prior of a population-informed participant is
        optimised over before any answer).
        """
        Xtr = self.transformed_datapoints
        if Xtr.shape[-2] == 0:
            return flat.new_zeros(*self.covar_module.batch_shape, 0, flat.shape[-2]).detach()
        return self.covar_module(Xtr, flat).to_dense()

    def _cached_cross_covariance(self, flat: Tensor) -> Tensor | None:
        r""":math:`k(X_{data}, x)` (``[K] x n x N``) from the cache of the last input sets, or ``None``
        where none applies (gradients asked for, fewer than :data:`CROSS_CACHE_MIN_INPUTS` inputs,
        no datapoints, or over :data:`CROSS_CACHE_BYTES`).

        An entry is kept per input set (the :data:`CROSS_CACHE_ENTRIES` most recent: the candidates
        predicted after every answer, and those of the suggestions) and is valid while the kernel's
        state is unchanged and its datapoints are the first of the model's; a model made by
        :meth:`condition_on_feedback` inherits its parent's entries, so the prediction of every
        action after an answer computes the kernel at the new datapoints only (``O(K N)`` kernel
        entries instead of ``O(K n N)``). Entries are never pickled or copied.
        """
        Xtr = self.transformed_datapoints
        n, N = Xtr.shape[-2], flat.shape[-2]
        if torch.is_grad_enabled() or n == 0 or N < CROSS_CACHE_MIN_INPUTS:
            return None
        members = max(self.covar_module.batch_shape.numel(), 1)
        if members * n * N * flat.element_size() > CROSS_CACHE_BYTES:
            return None
        kernel = tuple(self.covar_module.state_dict().values())  # views: compared now, cloned when kept
        entries = getattr(self, "_cross_cache", ())
        for i, entry in enumerate(entries):
            if entry.matches(flat, kernel, Xtr):
                m = entry.datapoints.shape[-2]
                if m < n:
                    new = self._cross_covariance_rows(Xtr[m:], flat)
                    entry = _CrossCovariance(entry.inputs, entry.kernel, Xtr.clone(), torch.cat([entry.value, new], -2))
                self._cross_cache = (entry,) + entries[:i] + entries[i + 1:]
                return entry.value
        value = self._cross_covariance(flat)
        entry = _CrossCovariance(flat.detach().clone(), tuple(t.detach().clone() for t in kernel), Xtr.clone(), value)
        self._cross_cache = ((entry,) + tuple(entries))[:CROSS_CACHE_ENTRIES]
        return value

    def _cross_covariance_rows(self, rows: Tensor, flat: Tensor) -> Tensor:
        """:math:`k(r, x)` for some datapoints ``rows`` (``m x d``) and inputs ``flat``: ``[K] x m x N``."""
        return self.covar_module(rows, flat).to_dense()

    def _marginals(self, flat: Tensor) -> tuple[Tensor, Tensor]:
        r"""Mean and variance at ``N x d`` transformed inputs: ``[K] x N`` each (members first).

        ``O(n^2 N)`` per member: :math:`\mu = m(x) + k_*^\top \alpha`, :math:`\sigma^2 = k(x, x) - k_*^\top M k_*`.
        The inputs go through in blocks of at most :data:`MARGINALS_BLOCK_ELEMENTS` cross-covariance
        entries (members times datapoints times inputs): the same numbers, but a block's
        intermediates stay in the processor's caches (``benchmarks/bench_mixture.py``: K = 8
        members with their own lengthscales over 8,000 actions, 2-3x faster than one block).
        """
        state = self.laplace_state()
        kernel_members = max(self.covar_module.batch_shape.numel(), 1)
        n = self.transformed_datapoints.shape[-2]
        N = flat.shape[-2]
        cached = self._cached_cross_covariance(flat)
        block = max(MARGINALS_BLOCK_ELEMENTS // max(kernel_members * n, 1), 1)
        if N <= block:
            return self._marginals_block(state, flat, cached)
        parts = [
            self._marginals_block(state, flat[i:i + block], None if cached is None else cached[..., i:i + block])
            for i in range(0, N, block)
        ]
        return torch.cat([p[0] for p in parts], -1), torch.cat([p[1] for p in parts], -1)

    def _marginals_block(self, state: LaplaceState, flat: Tensor, Ks: Tensor | None = None) -> tuple[Tensor, Tensor]:
        if Ks is None:
            Ks = self._cross_covariance(flat)  # [K] x n x N
        mean = self._with_prior_mean(_weights_times(Ks, state.alpha), flat)
        MK = state.M @ Ks
        kss = self.covar_module(flat, diag=True)
        var = (kss - (Ks * MK).sum(-2)).clamp_min(0.0)
        return mean, var

    def posterior(
        self,
        X: Tensor,
        output_indices: list[int] | None = None,
        observation_noise: bool | Tensor = False,
        posterior_transform: PosteriorTransform | None = None,
        **kwargs: Any,
    ) -> GPyTorchPosterior:
        r"""Joint Laplace posterior of the utility at ``X``.

        Args:
            X: ``batch_shape x q x d`` (or ``q x d``) inputs, any actions (not only datapoints).
            output_indices: Must be ``None`` or ``[0]`` (single output).
            observation_noise: Ignored: the feedback noise lives in the likelihoods, and the
                utility itself is noise-free (as in BoTorch's ``PairwiseGP``).
            posterior_transform: Optional BoTorch posterior transform.

        Returns:
            A ``GPyTorchPosterior`` over a ``MultivariateNormal`` with mean
            ``batch_shape x q`` and full ``q x q`` covariance.

        Raises:
            ValueError: If ``X`` does not have the model's dtype or dimension.
        """
        if output_indices is not None and list(output_indices) != [0]:
            raise ValueError(
                f"{type(self).__name__} has a single output, the latent utility (output 0); got "
                f"output_indices={output_indices}. Pass output_indices=None or [0]."
            )
        self._check_dtype(X)
        self.eval()
        X = self.transform_inputs(X)
        post = GPyTorchPosterior(self._posterior_mvn(X))
        if posterior_transform is not None:
            return posterior_transform(post, X=X) if _accepts_X(posterior_transform) else posterior_transform(post)
        return post

    def predict(self, X: Tensor) -> tuple[Tensor, Tensor]:
        r"""Posterior mean and variance (no covariance) at ``n x d`` (or ``batch x q x d``) inputs.

        The fast path for scoring or plotting a large set of actions: cost
        ``O(n^2 N)`` for ``N`` inputs and ``n`` datapoints. Differentiable in ``X`` when
        ``X.requires_grad``; otherwise computed without autograd.

        Returns:
            ``(mean, variance)``, each of shape ``X.shape[:-1]``.

        Raises:
            ValueError: If ``X`` does not have the model's dtype or dimension.
        """
        self._check_dtype(X)
        self.eval()
        # Gradients flow to X when X asks for them; otherwise the outputs are plain
        # tensors (no graph through the hyperparameters, .numpy() works).
        with torch.set_grad_enabled(torch.is_grad_enabled() and X.requires_grad):
            X = self.transform_inputs(X)
            if X.dim() == 2:
                mean, var = self._predict(X.unsqueeze(0), full_cov=False)
                return mean[0], var[0]
            return self._predict(X, full_cov=False)

    def fantasize(
        self,
        X: Tensor,
        sampler: MCSampler,
        observation_noise: Tensor | float | None = None,
        **kwargs: Any,
    ) -> "GaussianFantasyModel":
        r"""A fantasy model that has seen Gaussian pseudo-observations of ``f`` at ``X``.

        Ordinal and preference answers are not Gaussian, so this is the Gaussian stand-in
        that BoTorch's variance-reduction acquisitions (``qNegIntegratedPosteriorVariance``)
        need: fantasies ``y ~ N(f(X), sigma^2)`` drawn with ``sampler`` from the posterior,
        and the Laplace posterior conditioned on them. The posterior *variance* of the
        fantasy model does not depend on the drawn ``y``.

        Args:
            X: ``batch_shape x q x d`` fantasy inputs.
            sampler: A BoTorch sampler for the fantasy observations.
            observation_noise: The pseudo-observation variance :math:`\sigma^2`. Default
                :math:`(2 c_o)^2` for the logistic link (the inverse of the peak curvature
                :math:`1 / (4 c_o^2)` of a one-sided ordinal category) and :math:`c_o^2`
                for the probit link and any other: roughly what one ordinal label is worth.
                Required for an ordinal likelihood without a ``noise``.

        Returns:
            A :class:`GaussianFantasyModel` with batch shape ``sample_shape x batch_shape``.
        """
        if observation_noise is None or observation_noise is True:
            if not hasattr(self.ordinal_likelihood, "noise"):
                raise ValueError(
                    f"fantasize needs observation_noise: the default is derived from the ordinal noise c_o, "
                    f"which {type(self.ordinal_likelihood).__name__} does not have."
                )
            c = self.ordinal_likelihood.noise.detach()
            observation_noise = (2 * c) ** 2 if getattr(self.ordinal_likelihood, "link", None) == "logit" else c**2
        noise = torch.as_tensor(observation_noise, dtype=X.dtype, device=X.device)
        # one variance, or one per member (a fully Bayesian model's members' c_o)
        noise = noise.reshape(()) if noise.numel() == 1 else noise.reshape(self.batch_shape)
        if not bool((torch.isfinite(noise) & (noise > 0)).all()):
            raise ValueError(f"observation_noise must be a finite positive variance, got {noise.tolist()}.")
        with torch.no_grad():
            f_post = self.posterior(X).distribution
            q = X.shape[-2]
            eye = torch.eye(q, dtype=X.dtype, device=X.device)
            noisy = f_post.covariance_matrix + noise[..., None, None] * eye
            y_post = GPyTorchPosterior(MultivariateNormal(f_post.mean, to_linear_operator(noisy)))
            y = sampler(y_post).squeeze(-1)  # sample_shape x batch x [K] x q draws of f(X) + noise
        return GaussianFantasyModel(self, X, y, noise)

    def predict_with_reference(self, X: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        r"""Bivariate posterior of :math:`(f(x), f(x_r))` for every row ``x`` of ``X``.

        The same as ``posterior(torch.cat([x, x_r]))`` for each ``x`` (a ``q = 2`` joint), but
        in one pass over the candidates: with cross-covariances :math:`k_x` to the datapoints,
        :math:`M = (K + W^{-1})^{-1}` and :math:`\alpha = K^{-1}\hat f`,
        :math:`\mathrm{cov}(f(x), f(x_r)) = k(x, x_r) - k_x^\top M k_r`. Cost ``O(n^2 N)``.
        This is what the information gain needs for ``N`` candidates against the previous
        action.

        Args:
            X: ``... x d`` candidates (differentiable).
            reference: ``d`` or ``1 x d`` reference action (e.g. the previous trial's).

        Returns:
            ``(mean, covariance)`` of shapes ``... x 2`` and ``... x 2 x 2``, the first
            coordinate for ``x`` and the second for the reference (with members, a leading
            ``K``: ``K x ... x 2`` and ``K x ... x 2 x 2``).

        Raises:
            ValueError: If ``X`` does not have the model's dtype or dimension (``reference``
                is converted to ``X``'s dtype).
        """
        self._check_dtype(X)
        self.eval()
        reference = torch.as_tensor(reference).to(X).reshape(1, -1)
        batch = X.shape[:-1]
        flat = self.transform_inputs(X.reshape(1, -1, X.shape[-1]))[0]
        ref = self.transform_inputs(reference.unsqueeze(0))[0]
        d = self.transformed_datapoints.shape[-1]
        if flat.shape[-1] != d or ref.shape[-1] != d:
            raise ValueError(f"X and reference must have {d} columns, got {X.shape[-1]} and {reference.shape[-1]}.")
        state = self.laplace_state()
        Xtr = self.transformed_datapoints
        kern = self.covar_module
        Ks = kern(Xtr, flat).to_dense()  # [K] x n x N
        kr = kern(Xtr, ref).to_dense()  # [K] x n x 1
        MKs = state.M @ Ks
        Mkr = state.M @ kr
        mean_x = self._with_prior_mean(_weights_times(Ks, state.alpha), flat)  # [K] x N
        mean_r = self._with_prior_mean(_weights_times(kr, state.alpha), ref)  # [K] x 1
        var_x = (kern(flat, diag=True) - (Ks * MKs).sum(-2)).clamp_min(0.0)
        var_r = (kern(ref, diag=True) - (kr * Mkr).sum(-2)).clamp_min(0.0)  # [K] x 1
        cross = kern(flat, ref).to_dense()[..., 0] - (Ks * Mkr).sum(-2)
        mean_x, var_x, cross = (t.expand(*self.batch_shape, t.shape[-1]) for t in (mean_x, var_x, cross))
        mean = torch.stack([mean_x, mean_r.expand_as(mean_x)], dim=-1)
        row0 = torch.stack([var_x, cross], dim=-1)
        row1 = torch.stack([cross, var_r.expand_as(var_x)], dim=-1)
        cov = torch.stack([row0, row1], dim=-2)
        return mean.reshape(*self.batch_shape, *batch, 2), cov.reshape(*self.batch_shape, *batch, 2, 2)

    # BoTorch's eval()/train() hooks swap ``train_inputs`` for transformed ones; this model
    # keeps ``transformed_datapoints`` separately, so the hooks have nothing to do.
    def _set_transformed_inputs(self) -> None:
        pass

    def _revert_to_original_inputs(self) -> None:
        pass

    # ------------------------------------------------------------------ new feedback
    def condition_on_feedback(
        self,
        datapoints: Tensor | None = None,
        ordinal_indices: Tensor | None = None,
        ordinal_labels: Tensor | None = None,
        comparisons: Tensor | None = None,
    ) -> "OrdinalPreferenceGP":
        r"""A new model with more feedback, warm-started from this model's MAP.

        Args:
            datapoints: ``k x d`` new actions appended after the existing ``n`` ones (may be
                ``None`` when the feedback concerns existing datapoints).
            ordinal_indices: Indices into the combined ``n + k`` datapoints.
            ordinal_labels: Their labels.
            comparisons: ``m' x 2`` ``[winner, loser]`` rows into the combined datapoints.

        Returns:
            A new :class:`OrdinalPreferenceGP` with copies of this model's likelihoods and
            kernel (hyperparameters carried over; the priors and constraints, which fitting
            never changes, are shared) and all old plus new feedback. This model's MAP is
            solved first (if it was not), and the new model's Laplace state is built from it
            in ``O(n^2)`` plus one ``O(n^3)`` factorisation (see :meth:`laplace_state`).
        """
        old_X = self.datapoints
        if datapoints is not None:
            new_X = _check_datapoints(datapoints, dtype=old_X.dtype, device=old_X.device)
            if new_X.shape[-1] != old_X.shape[-1]:
                raise ValueError(
                    f"new datapoints must have {old_X.shape[-1]} columns, got {new_X.shape[-1]}."
                )
            X = torch.cat([old_X, new_X])
        else:
            X = old_X
        n = X.shape[0]
        idx, labels = _check_ordinal(ordinal_indices, ordinal_labels, n, self.ordinal_likelihood, X.device)
        comps = _check_comparisons(comparisons, n, X.device)
        state = self.laplace_state()  # the new model starts from it
        new = self._copy()
        new._set_data(
            X,
            torch.cat([self.ordinal_indices, idx]),
            torch.cat([self.ordinal_labels, labels]),
            torch.cat([self.comparisons, comps]),
        )
        new._parent = _Parent(state, self._state_key, self.transformed_datapoints, self.feedback)
        new._cross_cache = getattr(self, "_cross_cache", ())  # entries check their kernel and datapoints
        return new

    def condition_on_observations(self, X: Tensor, Y: Tensor, **kwargs: Any) -> Model:
        """Not supported: use :meth:`condition_on_feedback`.

        BoTorch's ``condition_on_observations`` adds real-valued observations ``Y`` of the
        outputs; this model's observations are ordinal labels and ``[winner, loser]``
        preferences of one latent utility, which a ``Y`` tensor cannot hold.

        Raises:
            NotImplementedError: always, naming :meth:`condition_on_feedback` (and
                :meth:`fantasize` for Gaussian pseudo-observations).
        """
        raise NotImplementedError(
            f"{type(self).__name__} cannot condition on real-valued observations Y: its feedback is ordinal labels and "
            "pairwise preferences of one latent utility. Use model.condition_on_feedback(datapoints, "
            "ordinal_indices=..., ordinal_labels=..., comparisons=[[winner, loser], ...]) to add feedback, or "
            "model.fantasize(X, sampler) for Gaussian pseudo-observations of the utility."
        )

    def subset_output(self, idcs: list[int]) -> Model:
        """Not supported: the model has one output, the latent utility.

        Raises:
            NotImplementedError: always; the model itself is its only output (``num_outputs``
                is 1), and feedback is added with :meth:`condition_on_feedback`.
        """
        raise NotImplementedError(
            f"{type(self).__name__} has one output, the latent utility (num_outputs = 1), so there is no output to "
            f"subset (asked for {list(idcs)!r}): use the model itself. Its feedback is ordinal labels and "
            "preferences, added with model.condition_on_feedback(...)."
        )

    def _copy(self) -> OrdinalPreferenceGP:
        """A deep copy without the cached Laplace state, sharing priors and constraints.

        Priors and constraints are configuration, never changed by fitting; sharing them
        instead of copying them cuts the copy's cost about fourfold (most of the module
        tree are priors and constraints). Parameters, buffers, kernel, likelihoods and the
        input transform are copied.
        """
        saved = self._state, self._state_key, self._parent
        self._state = self._state_key = self._parent = None
        try:
            memo = {id(m): m for m in self.modules() if isinstance(m, (Prior, Interval))}
            return copy.deepcopy(self, memo)
        finally:
            self._state, self._state_key, self._parent = saved


class GaussianFantasyModel(Model):
    r"""The Laplace posterior of a model conditioned on Gaussian pseudo-observations.

    With the joint Laplace posterior of ``(f(X_o), f(X_*))`` (mean ``m``, covariance ``S``)
    and observations :math:`y = f(X_o) + \varepsilon`, :math:`\varepsilon \sim N(0, \sigma^2 I)`:

    .. math::
        \mu_* = m_* + S_{*o} (S_{oo} + \sigma^2 I)^{-1} (y - m_o), \qquad
        \Sigma_* = S_{**} - S_{*o} (S_{oo} + \sigma^2 I)^{-1} S_{o*}.

    Made by :meth:`OrdinalPreferenceGP.fantasize`; its batch shape is that of ``y`` without
    the last (``q``) dimension. The fantasy model of a fully Bayesian model is one too: each
    member conditioned on its own draws, and ``posterior`` a ``GaussianMixturePosterior`` with
    the members at ``MCMC_DIM``.
    """

    def __init__(self, model: OrdinalPreferenceGP, X: Tensor, y: Tensor, noise: Tensor) -> None:
        super().__init__()
        self._model = model
        self._X = X
        self._y = y
        self._noise = noise
        self._is_fully_bayesian = self._is_ensemble = bool(getattr(model, "_is_fully_bayesian", False))

    @property
    def num_outputs(self) -> int:
        return 1

    @property
    def batch_shape(self) -> torch.Size:
        return self._y.shape[:-1]

    def posterior(self, X: Tensor, output_indices=None, observation_noise=False, posterior_transform=None, **kwargs):
        q = self._X.shape[-2]
        batch = torch.broadcast_shapes(self._X.shape[:-2], X.shape[:-2])
        Z = torch.cat([self._X.expand(*batch, *self._X.shape[-2:]), X.expand(*batch, *X.shape[-2:])], dim=-2)
        joint = self._model.posterior(Z).distribution
        m, S = joint.mean, joint.covariance_matrix
        S_oo = S[..., :q, :q] + self._noise[..., None, None] * torch.eye(q, dtype=S.dtype, device=S.device)
        S_so = S[..., q:, :q]
        chol = torch.linalg.cholesky(S_oo)
        A = torch.cholesky_solve(S_so.transpose(-1, -2), chol)  # S_oo^-1 S_os
        cov = S[..., q:, q:] - S_so @ A
        resid = self._y - m[..., :q]  # sample x batch x q
        mean = m[..., q:] + (A.transpose(-1, -2) @ resid.unsqueeze(-1)).squeeze(-1)
        cov = 0.5 * (cov + cov.transpose(-1, -2))
        mvn = MultivariateNormal(mean, to_linear_operator(cov.expand(*mean.shape, mean.shape[-1])))
        post = GaussianMixturePosterior(mvn) if self._is_fully_bayesian else GPyTorchPosterior(mvn)
        if posterior_transform is not None:
            return posterior_transform(post)
        return post


def _weights_times(Ks: Tensor, alpha: Tensor) -> Tensor:
    r""":math:`k_*^\top \alpha` for cross-covariances ``[K] x n x N`` and weights ``[K] x n``: ``[K] x N``."""
    if alpha.dim() == 1:
        return Ks.transpose(-1, -2) @ alpha
    if Ks.dim() == 2:
        return alpha @ Ks  # shared kernel: one product for every member
    return (alpha.unsqueeze(-2) @ Ks).squeeze(-2)


def _accepts_X(transform) -> bool:
    import inspect

    return "X" in inspect.signature(transform.forward).parameters


def _check_datapoints(datapoints, *, dtype=None, device=None) -> Tensor:
    """``datapoints`` as an ``n x d`` floating tensor.

    ``dtype`` given: that dtype. Otherwise a floating tensor or array keeps its dtype and
    anything else (Python lists, integer tensors) becomes float64, not torch's default
    float32: float64 is the recommended dtype, and a list must not lose digits on the way.
    """
    if dtype is None and not (torch.is_tensor(datapoints) or isinstance(datapoints, np.ndarray)):
        dtype = torch.float64
    X = torch.as_tensor(datapoints, dtype=dtype, device=device)
    if not X.is_floating_point():
        X = X.to(torch.float64)
    if X.dim() != 2:
        raise ValueError(f"datapoints must be an n x d tensor, got shape {tuple(X.shape)}.")
    if X.shape[-1] < 1:
        raise ValueError("datapoints must have at least one column.")
    if not torch.isfinite(X).all():
        rows = (~torch.isfinite(X)).any(-1).nonzero().flatten().tolist()
        raise ValueError(f"datapoints contain NaN or inf (rows {rows}).")
    return X


def _as_long(value, name: str, device) -> Tensor:
    t = torch.as_tensor(value, device=device)
    if t.is_floating_point():
        if not torch.isfinite(t).all():
            raise ValueError(f"{name} contain NaN or inf.")
        if not (t == t.round()).all():
            raise ValueError(f"{name} must be integers, got non-integer values.")
    elif t.dtype == torch.bool or t.is_complex():
        raise ValueError(f"{name} must be integers, got dtype {t.dtype}.")
    return t.long()


def _check_ordinal(indices, labels, n: int, likelihood: OrdinalLikelihoodLike, device) -> tuple[Tensor, Tensor]:
    if indices is None and labels is None:
        empty = torch.zeros(0, dtype=torch.long, device=device)
        return empty, empty.clone()
    if indices is None or labels is None:
        raise ValueError("ordinal_indices and ordinal_labels must be given together.")
    idx = _as_long(indices, "ordinal_indices", device).reshape(-1) if torch.as_tensor(indices).dim() <= 1 else None
    if idx is None:
        raise ValueError(f"ordinal_indices must be 1-d, got shape {tuple(torch.as_tensor(indices).shape)}.")
    lab_t = torch.as_tensor(labels, device=device)
    if lab_t.dim() > 1:
        raise ValueError(f"ordinal_labels must be 1-d, got shape {tuple(lab_t.shape)}.")
    lab = ordinal_labels(likelihood, lab_t.reshape(-1))
    if idx.numel() != lab.numel():
        raise ValueError(
            f"ordinal_indices and ordinal_labels must have the same length, got {idx.numel()} and {lab.numel()}."
        )
    bad = (idx < 0) | (idx >= n)
    if bad.any():
        raise ValueError(f"ordinal_indices out of range 0..{n - 1}: {idx[bad].tolist()}.")
    return idx, lab.to(device)


def _check_comparisons(comparisons, n: int, device) -> Tensor:
    if comparisons is None:
        return torch.zeros(0, 2, dtype=torch.long, device=device)
    c = _as_long(comparisons, "comparisons", device)
    if c.numel() == 0:
        return c.reshape(0, 2)
    if c.dim() != 2 or c.shape[-1] != 2:
        raise ValueError(f"comparisons must be an m x 2 tensor of [winner, loser] rows, got shape {tuple(c.shape)}.")
    bad = ((c < 0) | (c >= n)).any(-1)
    if bad.any():
        raise ValueError(f"comparisons index datapoints out of range 0..{n - 1} in rows {bad.nonzero().flatten().tolist()}.")
    same = c[:, 0] == c[:, 1]
    if same.any():
        raise ValueError(f"comparisons compare a datapoint with itself in rows {same.nonzero().flatten().tolist()}.")
    return c
