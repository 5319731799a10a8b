r"""A posterior over the hyperparameters of an :class:`~roial_torch.models.OrdinalPreferenceGP`.

The hyperparameters are taken in log space,
:math:`\theta = (\log c_o, \log \mathrm{gaps}, \log c_p, \log \ell_1, \dots, \log \ell_d)`
by default (:data:`DEFAULT_NAMES`), and their posterior density is

.. math::
    \log p(\theta \mid \mathcal D) = \log Z(\theta) + \sum_k \log p_k(e^{\theta_k}) + \sum_k \theta_k
    + \mathrm{const},

the exact Laplace evidence :math:`Z` (:class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood`,
with its exact gradient), the model's registered priors (``register_prior``, stated in the
model's units: on :math:`c_o`, the gaps, :math:`c_p` and the lengthscales), and the Jacobian of
:math:`e^\theta`. The first threshold :math:`b_1` and the outputscale are not sampled: scaling
the utility, both noises and every threshold together, or shifting the utility and every
threshold together, leaves the likelihood unchanged, so these two directions are fixed by a
convention (:mod:`roial_torch.mlls.fitting`'s table: ``b_1`` anchors the location, the
outputscale 1 the scale) and the sampled hyperparameters are in the model's units relative to
them. The nugget is a numerical device, not sampled either.

Three methods (:func:`sample_hyperparameters`), measured in ``benchmarks/bench_hyperposterior.py``
against a long Metropolis chain on the same density:

- ``"laplace"``: the MAP :math:`\hat\theta` (L-BFGS on the exact gradient, warm-started from the
  model's values) and the Gaussian :math:`N(\hat\theta, H^{-1})` with :math:`H` the negated
  Hessian by forward differences of the exact gradient (``D + 1`` gradients).
- ``"importance"``: draws from that Gaussian (widened by ``proposal_scale``), weighted by the
  exact density over the Gaussian's, Pareto-smoothed (PSIS, Vehtari et al. 2015-2024), then
  resampled to ``num_samples``; the effective sample size and the Pareto :math:`\hat k`
  (above 0.7: the weights are unreliable) are reported.
- ``"metropolis"``: a random-walk Metropolis chain from the MAP with the Laplace covariance
  as proposal (scaled by :math:`2.38^2 / D`), thinned to ``num_samples``: the reference.

Example:
    >>> samples = sample_hyperparameters(model, num_samples=8, generator=0)
    >>> samples.values["ordinal_noise"].shape  # 8 x 1, in the model's units
    >>> fb = load_hyperparameter_samples(model, samples)  # a FullyBayesianOrdinalPreferenceGP
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from linear_operator.utils.errors import NotPSDError
from scipy.optimize import minimize
from torch import Tensor

from roial_torch.checks import as_integer, as_number
from roial_torch.hyperparameters import (
    POSITIVE_HYPERPARAMETERS,
    SAMPLED_BY_DEFAULT,
    LogSpace,
    check_hyperparameters,
    positive_values,
    prior_entry,
)
from roial_torch.mlls.laplace_mll import LaplaceMarginalLogLikelihood
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP

__all__ = [
    "DEFAULT_NAMES",
    "HyperparameterSamples",
    "LogHyperparameterPosterior",
    "METHODS",
    "log_density_mode",
    "negated_hessian",
    "pareto_smoothed_weights",
    "sample_hyperparameters",
    "sample_model_average",
]

#: Failures of the Laplace solve at an extreme trial point: the density is taken as 0 there.
_LINEAR_ALGEBRA_ERRORS = (torch.linalg.LinAlgError, NotPSDError)
#: The hyperparameters sampled by default (the gauge fixes ``first_threshold`` and ``outputscale``):
#: :data:`~roial_torch.hyperparameters.SAMPLED_BY_DEFAULT`.
DEFAULT_NAMES: tuple[str, ...] = SAMPLED_BY_DEFAULT
#: The inference methods of :func:`sample_hyperparameters`.
METHODS: tuple[str, ...] = ("laplace", "importance", "metropolis")


@dataclass(frozen=True)
class HyperparameterSamples:
    r"""``K`` joint samples of the hyperparameters, in the model's units.

    Attributes:
        values: Name -> ``K x size`` tensor (``ordinal_noise`` ``K x 1``, ``threshold_gaps``
            ``K x (r - 2)``, ``preference_noise`` ``K x 1``, ``lengthscales`` ``K x d``).
        method: The method that drew them.
        mode: The log-space MAP :math:`\hat\theta` (``D``), the Laplace approximation's centre.
        covariance: The Laplace covariance :math:`H^{-1}` (``D x D``) in log space.
        diagnostics: Method-specific numbers: ``"ess"`` and ``"pareto_k"`` for importance
            sampling, ``"acceptance"`` for Metropolis, ``"evaluations"`` for all; and
            ``"log_marginal"``, the Laplace approximation of the log marginal likelihood of the
            data with these hyperparameters integrated out (the others at the model's values),
            :math:`\log \tilde p(\hat\theta \mid \mathcal D) + \tfrac D2 \log 2\pi + \tfrac12 \log\det H^{-1}`
            (:func:`sample_model_average` weighs models by it).
    """

    values: dict[str, Tensor]
    method: str
    mode: Tensor
    covariance: Tensor
    diagnostics: dict[str, float] = field(default_factory=dict)

    @property
    def num_samples(self) -> int:
        return next(iter(self.values.values())).shape[0]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.values)

    def sample(self, k: int) -> dict[str, Tensor]:
        """The ``k``-th sample, name -> 1-d tensor."""
        return {name: v[k] for name, v in self.values.items()}


class LogHyperparameterPosterior:
    r"""The log posterior density of log-hyperparameters, on a private copy of a model.

    Args:
        model: The model (not modified: a copy is evaluated).
        names: The hyperparameters to vary (positive ones, in log space); the others stay at
            the model's values.
    """

    def __init__(self, model: OrdinalPreferenceGP, names: Sequence[str] = DEFAULT_NAMES) -> None:
        if getattr(model, "_is_fully_bayesian", False):
            raise TypeError(
                f"the hyperparameter posterior is of a single model's hyperparameters; a {type(model).__name__} "
                "holds samples of it already. Pass the single OrdinalPreferenceGP the samples were drawn from."
            )
        names = check_hyperparameters(names)
        bad = [n for n in names if n not in POSITIVE_HYPERPARAMETERS]
        if bad:
            raise ValueError(
                f"cannot sample {bad[0]!r}: only the positive hyperparameters {list(POSITIVE_HYPERPARAMETERS)} are "
                "sampled (the first threshold and the outputscale are fixed by the gauge)."
            )
        self.model = model._copy()
        self.names = names
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.space = LogSpace.of(self.model, names)
        for p in self.space.params:
            p.requires_grad_(True)
        self.sizes = self.space.sizes
        self.mll = LaplaceMarginalLogLikelihood(self.model)
        # only the sampled hyperparameters' priors: the others are constants of the density
        self._priors = [found for found in (prior_entry(self.model, name) for name in names) if found is not None]
        self.evaluations = 0

    def _log_prior(self) -> Tensor:
        return sum(prior.log_prob(closure(module)).sum() for module, prior, closure in self._priors)

    @property
    def dim(self) -> int:
        return self.space.dim

    def current(self) -> Tensor:
        """The model's log-hyperparameters :math:`\\theta` (``D``)."""
        return self.space.current()

    def split(self, theta: Tensor) -> dict[str, Tensor]:
        """``theta`` (``... x D``) as name -> ``... x size`` values in the model's units."""
        return self.space.split(theta)

    def log_prob(self, theta: Tensor) -> float:
        """:math:`\\log p(\\theta \\mid \\mathcal D)` up to a constant (``-inf`` where the MAP solve fails).

        The value alone: the MLL's value-only evidence from the solved Laplace state
        (:meth:`~roial_torch.mlls.LaplaceMarginalLogLikelihood.log_evidence_value`).
        """
        self.space.set(theta)
        self.evaluations += 1
        try:
            with torch.no_grad():
                value = (self.mll.log_evidence_value() + self._log_prior() + theta.sum()).item()
        except _LINEAR_ALGEBRA_ERRORS:
            return -math.inf
        return value if math.isfinite(value) else -math.inf

    def log_prob_and_gradient(self, theta: Tensor) -> tuple[float, Tensor]:
        """The log density and its exact gradient in :math:`\\theta` (the MLL's differentiable
        evidence, :meth:`~roial_torch.mlls.LaplaceMarginalLogLikelihood.log_evidence`; the chain
        rule through the constraints, :meth:`~roial_torch.hyperparameters.LogSpace.gradient`)."""
        self.space.set(theta)
        self.evaluations += 1
        params = self.space.params
        for p in params:
            p.grad = None
        value = self.mll.log_evidence() + self._log_prior() + theta.sum()
        grads = torch.autograd.grad(value, params)
        return value.item(), self.space.gradient(grads) + 1.0

    def mode(self, start: Tensor | None = None, *, max_iterations: int = 200) -> Tensor:
        """The MAP :math:`\\hat\\theta` from ``start`` (default the model's values): :func:`log_density_mode`."""
        start = self.current() if start is None else start
        return log_density_mode(self.log_prob_and_gradient, start, max_iterations=max_iterations)

    def negated_hessian(self, theta: Tensor, *, step: float = 1e-3, central: bool = False) -> Tensor:
        """:math:`-\\nabla^2 \\log p` at ``theta``: :func:`negated_hessian`."""
        return negated_hessian(self.log_prob_and_gradient, theta, step=step, central=central)


def log_density_mode(value_and_gradient, start: Tensor, *, max_iterations: int = 200) -> Tensor:
    r"""The maximiser of a log density in log-hyperparameter space by L-BFGS-B (scipy) on its exact gradient.

    ``value_and_gradient(theta)`` returns ``(log density, its gradient)`` at a ``D`` tensor
    ``theta``; a linear-algebra failure there counts as a density of 0. The negated log density is
    divided by :math:`\max(1, \|
abla \log p(	heta_0)\|_\infty)` at the start (and the gradient
    tolerance with it, so the optimum is the same): L-BFGS's first step is the gradient itself,
    and unscaled it jumps by tens of units in log space (to the bounds), where every Newton solve
    of the Laplace state is long; scaled, it moves at most one unit
    (``benchmarks/bench_learning_cost.py``: a refresh 1.5x faster on a quiet machine, more under
    load, the same mode). The search stays within +-12 of the start in each coordinate: far beyond
    any prior's support, and it keeps a line search from solving the MAP at exp(+-700).

    Args:
        value_and_gradient: The log density and its gradient.
        start: ``D``: where the search starts.
        max_iterations: L-BFGS-B's iterations at most.

    Returns:
        The mode, ``D``, in ``start``'s dtype.
    """
    x0 = start.detach().cpu().numpy()
    dtype = start.dtype

    def fun(x):
        try:
            value, grad = value_and_gradient(torch.as_tensor(x, dtype=dtype))
        except _LINEAR_ALGEBRA_ERRORS:
            return math.inf, np.zeros_like(x)
        return -value, -grad.numpy()

    first = fun(x0)
    scale = max(1.0, float(np.abs(first[1]).max())) if math.isfinite(first[0]) else 1.0

    def scaled(x):
        value, grad = first if np.array_equal(x, x0) else fun(x)
        return value / scale, grad / scale

    bounds = [(float(a) - 12.0, float(a) + 12.0) for a in x0]
    result = minimize(scaled, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                      options={"maxiter": max_iterations, "gtol": 1e-6 / scale})
    return torch.as_tensor(result.x, dtype=dtype)


def negated_hessian(value_and_gradient, theta: Tensor, *, step: float = 1e-3, central: bool = False) -> Tensor:
    """:math:`-\\nabla^2 \\log p` at ``theta`` by differences of the exact gradient (symmetrised).

    Forward differences (``D + 1`` gradients, error ``O(step)``) by default, central ones
    (``2 D`` gradients, error ``O(step^2)``) with ``central=True``. With ``step`` 1e-3 in
    log space the two differ by about 1e-3 relative on the paper's 3-D benchmark, far
    below the Gaussian approximation's own error (``benchmarks/bench_hyperposterior.py``).
    """
    D = theta.numel()
    g0 = None if central else value_and_gradient(theta)[1]
    rows = []
    for i in range(D):
        e = torch.zeros_like(theta)
        e[i] = step
        _, gp = value_and_gradient(theta + e)
        if central:
            _, gm = value_and_gradient(theta - e)
            rows.append(-(gp - gm) / (2 * step))
        else:
            rows.append(-(gp - g0) / step)
    H = torch.stack(rows)
    return 0.5 * (H + H.T)


def _positive_definite_covariance(H: Tensor) -> Tensor:
    """:math:`H^{-1}` with eigenvalues of ``H`` floored at 1e-6 of the largest (a flat direction stays wide)."""
    evals, evecs = torch.linalg.eigh(H)
    evals = evals.clamp_min(max(evals.max().item(), 1.0) * 1e-6)
    return (evecs / evals) @ evecs.T


def pareto_smoothed_weights(log_weights: Tensor) -> tuple[Tensor, float, float]:
    r"""Pareto-smoothed importance weights (PSIS) and their diagnostics.

    The largest :math:`M = \min(S/5, 3\sqrt S)` raw weights are replaced by the expected order
    statistics of a generalised Pareto distribution fitted to them (the Zhang-Stephens
    estimate, as in Vehtari, Simpson, Gelman, Yao and Gabry, "Pareto smoothed importance
    sampling", JMLR 2024), truncated at the largest raw weight.

    Args:
        log_weights: ``S`` log importance weights (unnormalised).

    Returns:
        ``(weights, pareto_k, ess)``: ``S`` normalised smoothed weights, the shape estimate
        :math:`\hat k` (reliable below 0.7) and the effective sample size
        :math:`1 / \sum_s w_s^2`.
    """
    lw = log_weights - log_weights.max()
    S = lw.numel()
    M = math.ceil(min(S / 5, 3 * math.sqrt(S)))
    k_hat = float("nan")
    if M >= 5:
        order = torch.argsort(lw)
        tail_idx = order[-M:]
        cutoff = lw[order[-M - 1]]
        tail = lw[tail_idx].exp() - cutoff.exp()
        k_hat, sigma = _gpd_fit(tail)
        if math.isfinite(k_hat):
            p = (torch.arange(1, M + 1, dtype=lw.dtype) - 0.5) / M
            quantiles = cutoff.exp() + _gpd_quantile(p, k_hat, sigma)
            smoothed = torch.minimum(quantiles, torch.ones((), dtype=lw.dtype)).log()
            lw = lw.clone()
            lw[tail_idx] = smoothed
    w = (lw - torch.logsumexp(lw, 0)).exp()
    return w, k_hat, float(1.0 / (w * w).sum())


def _gpd_fit(x: Tensor) -> tuple[float, float]:
    """Zhang-Stephens (2009) estimate of a generalised Pareto's ``(k, sigma)`` from sorted exceedances, with
    the weakly informative prior of Vehtari et al. on ``k``."""
    x = torch.sort(x).values.double()
    n = x.numel()
    if not bool(x[-1] > 0):
        return float("nan"), float("nan")
    m = 30 + int(math.sqrt(n))
    prior = 3.0
    j = torch.arange(1, m + 1, dtype=torch.float64)
    quartile = x[int(n / 4 + 0.5) - 1].clamp_min(1e-300)
    theta = 1 / x[-1] + (1 - torch.sqrt(m / (j - 0.5))) / (prior * quartile)
    k = torch.log1p(-theta.unsqueeze(-1) * x).mean(-1)
    log_lik = n * (torch.log(-theta / k) - k - 1)
    weights = torch.softmax(log_lik, 0)
    theta_hat = (theta * weights).sum()
    k = torch.log1p(-theta_hat * x).mean()
    sigma = -k / theta_hat
    k = (k * n + 10 * 0.5) / (n + 10)  # the prior that shrinks k towards 0.5
    return k.item(), sigma.item()


def _gpd_quantile(p: Tensor, k: float, sigma: float) -> Tensor:
    if abs(k) < 1e-12:
        return -sigma * torch.log1p(-p)
    return sigma * torch.expm1(-k * torch.log1p(-p)) / k


def _generator(generator: int | torch.Generator | None) -> torch.Generator:
    if isinstance(generator, torch.Generator):
        return generator
    g = torch.Generator()
    g.manual_seed(0 if generator is None else int(generator))
    return g


def sample_hyperparameters(
    model: OrdinalPreferenceGP,
    num_samples: int = 8,
    *,
    method: str = "laplace",
    names: Sequence[str] = DEFAULT_NAMES,
    generator: int | torch.Generator | None = None,
    start: Tensor | None = None,
    num_proposals: int = 64,
    proposal_scale: float = 1.2,
    num_steps: int = 2000,
    warmup_steps: int = 200,
) -> HyperparameterSamples:
    r"""``num_samples`` joint samples of the hyperparameters' posterior (module docstring).

    Deterministic given ``generator`` (an int seed or a ``torch.Generator``). The model is not
    modified.

    Args:
        model: The model whose data and priors define the posterior.
        num_samples: ``K``.
        method: ``"laplace"``, ``"importance"`` or ``"metropolis"`` (:data:`METHODS`).
        names: The hyperparameters to sample (default :data:`DEFAULT_NAMES`; the others stay at
            the model's values).
        generator: Seed or generator of the draws.
        start: Log-space start of the MAP search (default: the model's values; pass the last
            refresh's ``mode`` to warm-start).
        num_proposals: Importance sampling's proposal count.
        proposal_scale: Importance sampling's proposal: the Laplace covariance times its square.
        num_steps: Metropolis steps after ``warmup_steps``, thinned to ``num_samples``.
        warmup_steps: Metropolis steps discarded.

    Returns:
        A :class:`HyperparameterSamples`.

    Raises:
        ValueError: For an unknown method, a name that cannot be sampled, or ``num_samples < 1``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}.")
    count = as_integer(num_samples)  # an int, or a NumPy or torch integer holding one
    if count is None or count < 1:
        raise ValueError(f"num_samples must be an integer >= 1, got {num_samples!r}.")
    num_samples = count
    g = _generator(generator)
    post = LogHyperparameterPosterior(model, names)
    mode = post.mode(start)
    cov = _positive_definite_covariance(post.negated_hessian(mode))
    chol = torch.linalg.cholesky(cov)
    dtype = mode.dtype
    D = mode.numel()
    diagnostics: dict[str, float] = {}
    if method == "laplace":
        z = torch.randn(num_samples, D, generator=g, dtype=torch.float64).to(dtype)
        theta = mode + z @ chol.T
    elif method == "importance":
        z = torch.randn(num_proposals, D, generator=g, dtype=torch.float64).to(dtype)
        proposals = mode + proposal_scale * z @ chol.T
        log_q = -0.5 * (z * z).sum(-1)  # up to a constant, the same for every proposal
        log_p = torch.tensor([post.log_prob(t) for t in proposals], dtype=dtype)
        w, k_hat, ess = pareto_smoothed_weights(log_p - log_q)
        diagnostics.update(pareto_k=k_hat, ess=ess)
        # systematic resampling: each proposal appears about K w_s times, deterministically given g
        u = (torch.arange(num_samples, dtype=dtype) + torch.rand((), generator=g, dtype=torch.float64).to(dtype))
        idx = torch.searchsorted(w.cumsum(0), u / num_samples).clamp_max(num_proposals - 1)
        theta = proposals[idx]
    else:
        step = chol * (2.38 / math.sqrt(D))
        current, current_lp = mode.clone(), post.log_prob(mode)
        kept, accepted = [], 0
        total = warmup_steps + num_steps
        every = max(num_steps // num_samples, 1)
        for i in range(total):
            proposal = current + step @ torch.randn(D, generator=g, dtype=torch.float64).to(dtype)
            lp = post.log_prob(proposal)
            if math.log(torch.rand((), generator=g, dtype=torch.float64).item() + 1e-300) < lp - current_lp:
                current, current_lp = proposal, lp
                accepted += i >= warmup_steps
            if i >= warmup_steps and (i - warmup_steps + 1) % every == 0 and len(kept) < num_samples:
                kept.append(current.clone())
        theta = torch.stack(kept)
        diagnostics["acceptance"] = accepted / num_steps
    diagnostics["log_marginal"] = _laplace_log_marginal(post, mode, chol)
    diagnostics["evaluations"] = post.evaluations
    return HyperparameterSamples(post.split(theta), method, mode, cov, diagnostics)


def _laplace_log_marginal(post: LogHyperparameterPosterior, mode: Tensor, chol: Tensor) -> float:
    r""":math:`\log \int p(\mathcal D \mid \theta) p(\theta) d\theta` by Laplace's method around ``mode``
    (``chol``: the Cholesky factor of the Laplace covariance)."""
    D = mode.numel()
    return post.log_prob(mode) + 0.5 * D * math.log(2 * math.pi) + torch.log(torch.diagonal(chol)).sum().item()


def sample_model_average(
    model: OrdinalPreferenceGP,
    num_samples: int = 8,
    *,
    fixed_or_learned: Sequence[str] = ("lengthscales",),
    names: Sequence[str] = DEFAULT_NAMES,
    prior_probability: float = 0.5,
    method: str = "laplace",
    generator: int | torch.Generator | None = None,
    start: Tensor | None = None,
) -> HyperparameterSamples:
    r"""Samples of a Bayesian model average: some hyperparameters either at the model's values or learned.

    Two models of the same data: :math:`M_2`, in which all of ``names`` are learned (log space,
    :math:`\theta = (\theta_r, \theta_f)`), and :math:`M_1`, in which the hyperparameters
    ``fixed_or_learned`` (:math:`\theta_f`) keep the model's values (the preset's guess) and only
    the rest :math:`\theta_r` are learned. Their posterior probabilities are

    .. math::
        P(M_1 \mid \mathcal D) = \frac{\pi Z_1}{\pi Z_1 + (1 - \pi) Z_2},

    :math:`\pi` the prior probability of the guess (``prior_probability``) and :math:`Z_m` each
    model's marginal likelihood with its learned hyperparameters integrated out, by Laplace's method
    around each model's own mode (``diagnostics["log_marginal"]`` of :func:`sample_hyperparameters`;
    the Savage-Dickey ratio of :math:`M_2`'s Gaussian at the guess would save :math:`M_1`'s search,
    but it misjudges a guess in the Gaussian's tail, where a lengthscale posterior is skewed, by
    several nats). :math:`M_1`'s search starts at :math:`M_2`'s Gaussian conditioned on the guess,
    so it takes a few steps. The ``K`` samples are :math:`\mathrm{round}(K P(M_1 \mid \mathcal D))`
    of :math:`M_1`'s posterior (their ``fixed_or_learned`` values the model's) followed by the rest
    from :math:`M_2`'s, so the equal-weight mixture of their models
    (:func:`~roial_torch.models.load_hyperparameter_samples`) is the model average to :math:`1/(2K)`
    in the weights. Where the answers agree with the guess, the Occam factor of :math:`Z_2` (a
    prior's width of lengthscales against one value) keeps it; where they do not, :math:`Z_2` wins
    by orders of magnitude (``docs/learning.md``: on the paper's 3-D benchmark a lengthscale half or
    twice the truth is replaced, the right one mostly kept).

    Args:
        model: The model whose data and priors define both posteriors (not modified).
        num_samples: ``K``.
        fixed_or_learned: The hyperparameters held at the model's values in :math:`M_1` (some of
            ``names``).
        names: The hyperparameters learned in :math:`M_2`.
        prior_probability: :math:`\pi \in (0, 1)`.
        method: :func:`sample_hyperparameters`'s method, for both models.
        generator: Seed or generator of the draws (:math:`M_2`'s first, then :math:`M_1`'s).
        start: Log-space start of :math:`M_2`'s MAP search (``D``, in the order of ``names``;
            default the model's values; :func:`sample_hyperparameters`'s ``start``).

    Returns:
        A :class:`HyperparameterSamples` of ``names``; ``mode`` and ``covariance`` are :math:`M_2`'s,
        and ``diagnostics`` holds ``"fixed_probability"`` (:math:`P(M_1 \mid \mathcal D)`),
        ``"fixed_samples"`` (how many samples are :math:`M_1`'s), ``"log_marginal_fixed"`` and
        ``"log_marginal_learned"`` (:math:`\log Z_1`, :math:`\log Z_2`).

    Raises:
        ValueError: If ``fixed_or_learned`` is empty or not a subset of ``names``, or
            ``prior_probability`` is not in (0, 1).

    Example:
        >>> samples = sample_model_average(model, 8, fixed_or_learned=["lengthscales"], generator=0)
        >>> samples.diagnostics["fixed_probability"]  # near 1: the answers agree with the preset's lengthscales
    """
    names = check_hyperparameters(names)
    fixed = check_hyperparameters(fixed_or_learned, "fixed_or_learned")
    if not fixed or not set(fixed) <= set(names):
        raise ValueError(f"fixed_or_learned must name some of {list(names)}, got {list(fixed)}.")
    pi = as_number(prior_probability)
    if pi is None or not 0 < pi < 1:
        raise ValueError(f"prior_probability must be a number in (0, 1), got {prior_probability!r}.")
    prior_probability = pi
    g = _generator(generator)
    learned = sample_hyperparameters(model, num_samples, method=method, names=names, generator=g, start=start)
    log_z2 = learned.diagnostics["log_marginal"]
    guess = {name: value.reshape(1, -1) for name, value in positive_values(model, fixed).items()}
    rest = tuple(n for n in names if n not in fixed)
    if rest:
        sizes = [learned.values[n].shape[-1] for n in names]
        slots = dict(zip(names, torch.split(torch.arange(sum(sizes)), sizes)))
        f_idx = torch.cat([slots[n] for n in names if n in fixed])
        r_idx = torch.cat([slots[n] for n in rest])
        theta_f = torch.cat([guess[n].reshape(-1) for n in names if n in fixed]).log().to(learned.mode)
        mu, cov = learned.mode, learned.covariance
        gain = torch.linalg.solve(cov[f_idx][:, f_idx], cov[f_idx][:, r_idx]).T  # Sigma_rf Sigma_ff^-1
        start = mu[r_idx] + gain @ (theta_f - mu[f_idx])  # M_2's Gaussian given the guess
        kept = sample_hyperparameters(model, num_samples, method=method, names=rest, generator=g, start=start)
        log_z1 = kept.diagnostics["log_marginal"]
        kept_values = dict(kept.values)
    else:  # nothing left to learn: M_1 is the model itself, Z_1 its evidence
        with torch.no_grad():
            log_z1 = LaplaceMarginalLogLikelihood(model._copy()).log_evidence().item()
        kept_values = {}
    for name, value in guess.items():
        kept_values[name] = value.expand(num_samples, -1).clone()
    logit = math.log(prior_probability) - math.log1p(-prior_probability) + log_z1 - log_z2
    probability = 1.0 / (1.0 + math.exp(-logit)) if logit > -700 else 0.0
    k1 = int(round(num_samples * probability))
    values = {name: torch.cat([kept_values[name][:k1], learned.values[name][k1:]]) for name in names}
    diagnostics = {**learned.diagnostics, "fixed_probability": probability, "fixed_samples": float(k1),
                   "log_marginal_fixed": log_z1, "log_marginal_learned": log_z2}
    return HyperparameterSamples(values, method, learned.mode, learned.covariance, diagnostics)
