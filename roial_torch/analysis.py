r"""Reading a learned landscape: which parameters matter, with posterior uncertainty.

The paper explains each participant's preferences through permutation feature importances
of a nearest-neighbour surrogate fitted to the predicted labels. Here both importances are
computed on the posterior itself, for any loop or model and any finite or box space:

- :func:`permutation_importance`: the mean absolute change of the predicted label when one
  parameter's column of the actions is permuted,
  :math:`I_j = \frac1N \sum_i |\hat y(x_i^{(j)}) - \hat y(x_i)|`, where :math:`x_i^{(j)}` takes
  its :math:`j`-th coordinate from a random other action (so the joint distribution of the
  others is kept and parameter :math:`j` is made independent of them). A parameter the
  landscape does not depend on gets 0.
- :func:`sobol_indices`: variance-based (Sobol) indices of the utility,
  :math:`S_j = \mathrm{Var}(E[u \mid x_j]) / \mathrm{Var}(u)` (first order) and
  :math:`T_j = E[\mathrm{Var}(u \mid x_{-j})] / \mathrm{Var}(u)` (total), with the parameters
  independent and uniform over the space's values: exactly on a grid (averages along its
  axes), by the Saltelli/Jansen Monte Carlo estimators on a box or a non-product finite space
  (whose parameters are then treated as independent uniforms over its bounding box).

**Uncertainty.** With ``num_samples > 0`` each importance is also computed for functions
drawn from the posterior (:func:`posterior_samples`: the Laplace posterior at the datapoints,
then the GP conditional, exactly by Matheron's rule), so that the spread of the importances
says how sure the data make them. The labels of a sampled function are its categories under
the model's thresholds.

**Hyperparameter uncertainty.** A :class:`~roial_torch.models.FullyBayesianOrdinalPreferenceGP`
(or a loop whose model is one) is analysed as the mixture it is: the ``S`` function samples are
split evenly over its ``K`` members (each member's exact Matheron sample), and each sampled
function's labels use *its* member's thresholds. With ``hyperparameters="posterior"`` (or an
integer ``K``) the importance functions build that mixture themselves from a plain model or
loop: ``K`` (default 8) Laplace samples of
:func:`~roial_torch.mlls.hyperparameter_posterior.sample_hyperparameters` (c_o, the gaps, c_p
and the ARD lengthscales; b_1 and the outputscale stay fixed by the gauge), so that a parameter
the data show to be irrelevant gets a long lengthscale in the samples instead of the prior's
roughness. This is the default: measured on simulated participants
(docs/hyperparameter-posterior.md), it lifts the coverage of the 90% intervals from 0.22 to
0.68, at about ten times the cost (about 12 s instead of 1.3 s a call on a 12^3 grid after 40
trials). Each :class:`Importance` records whether it integrated the hyperparameter posterior
and over how many hyperparameter samples (``hyperparameter_samples``).

**The value and its interval.** With samples (``num_samples > 0``) the value
(``Importance.value``, and ``total`` for Sobol) is the *posterior median* of the samples'
importances, the summary of the quantity whose interval :meth:`Importance.interval` gives: a
median lies inside every equal-tailed interval of the same samples. (The mean of the samples
could sit outside a skewed interval.) The importance of the posterior *mean function* is a
different quantity: a mean function is smoother than the functions the posterior draws, so its
importances are often lower than any sample's. It is kept as ``Importance.of_posterior_mean``
(``total_of_posterior_mean``); for labels, the mixture's mean function under the members' mean
thresholds (the members share the gauge, b_1 and the outputscale, so their thresholds are in
one unit; with ``K = 1`` this is exactly the single model's rule). Without samples the value is
the importance of the posterior mean, the only one computed.

**Many participants.** :func:`pooled_sobol_indices` and :func:`pooled_permutation_importance`
analyse a :class:`~roial_torch.population.Population`: the landscape everyone shares
(:math:`g`) and each participant's own deviation (:math:`h_p`), each a Gaussian posterior
(:meth:`Population.shared_landscape <roial_torch.population.Population.shared_landscape>`,
:meth:`~roial_torch.population.Population.personal_deviation`, with ``full_covariance=True``)
sampled jointly over the analysis actions, so that one sees what matters to everyone and what
matters to whom (:class:`PooledImportance`). The permutation importance of a component is the
mean absolute change of its *value* (``on="utility"``: a shared landscape has no labels), in
the units of its unit prior variance. The hyperparameters are the population's fit (a MAP).

Example:
    >>> imp = permutation_importance(loop, num_samples=64)
    >>> dict(zip(imp.names, imp.value.tolist())), imp.interval(0.9)  # posterior median, 90% interval
    >>> sobol = sobol_indices(loop, num_samples=64)
    >>> sobol.value, sobol.total
    >>> pooled = pooled_sobol_indices(population, num_samples=128)  # shared and personal, with intervals
    >>> print(pooled)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor

from roial_torch.checks import is_integer
from roial_torch.likelihoods.ordinal import noiseless_labels
from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters
from roial_torch.models.fully_bayesian import load_hyperparameter_samples, members
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP
from roial_torch.spaces import ActionSpace, BoxSpace, GridSpace, Parameter

__all__ = [
    "GaussianComponent",
    "Importance",
    "PooledImportance",
    "permutation_importance",
    "pooled_permutation_importance",
    "pooled_sobol_indices",
    "posterior_samples",
    "sobol_indices",
    "with_hyperparameters",
]

#: Largest joint set sampled by a dense Cholesky factorisation in :func:`posterior_samples`.
MAX_DENSE_SAMPLES = 4096

#: Hyperparameter samples drawn by ``hyperparameters="posterior"``.
DEFAULT_HYPERPARAMETER_SAMPLES = 8


@dataclass(frozen=True)
class Importance:
    """Importances of the ``d`` parameters.

    Attributes:
        names: Parameter names.
        value: ``d`` importances (first-order Sobol indices for :func:`sobol_indices`): the
            posterior median of ``samples`` when there are samples, else the importances of
            the posterior mean (module docstring, "The value and its interval").
        samples: ``S x d`` importances of ``S`` posterior function samples (``0 x d`` without).
        total: ``d`` total Sobol indices, summarised as ``value`` is (``None`` for permutation).
        total_samples: ``S x d`` total indices of the samples (``None`` for permutation).
        of_posterior_mean: ``d`` importances of the posterior mean function (equal to
            ``value`` without samples).
        total_of_posterior_mean: ``d`` total indices of the posterior mean function (``None``
            for permutation).
        hyperparameter_samples: How many hyperparameter samples the analysis integrated over
            (the members of the fully Bayesian model it analysed); ``0``: it used one fixed set
            of hyperparameters (or a truth, which has none).
    """

    names: tuple[str, ...]
    value: Tensor
    samples: Tensor
    total: Tensor | None = None
    total_samples: Tensor | None = None
    of_posterior_mean: Tensor | None = None
    total_of_posterior_mean: Tensor | None = None
    hyperparameter_samples: int = 0

    @property
    def integrates_hyperparameters(self) -> bool:
        """Whether the analysis integrated the hyperparameter posterior (``hyperparameter_samples > 0``)."""
        return self.hyperparameter_samples > 0

    @property
    def summary(self) -> str:
        """What ``value`` is: ``"posterior median"`` (with samples) or ``"posterior mean function"``."""
        return "posterior median" if self.samples.shape[0] > 0 else "posterior mean function"

    def ranking(self) -> list[str]:
        """Parameter names from the most to the least important (by ``value``)."""
        return [self.names[i] for i in torch.argsort(self.value, descending=True).tolist()]

    def interval(self, level: float = 0.9) -> tuple[Tensor, Tensor]:
        """Equal-tailed ``level`` interval of the sampled importances (each ``d``)."""
        if self.samples.shape[0] == 0:
            raise ValueError("no posterior samples: call with num_samples > 0.")
        q = torch.tensor([(1 - level) / 2, (1 + level) / 2], dtype=self.samples.dtype)
        lo, hi = torch.quantile(self.samples, q, dim=0)
        return lo, hi


class _Truth:
    """A known utility of user-unit actions (a simulated user's), as a model without uncertainty."""

    def __init__(self, f) -> None:
        self.f = f

    def predict(self, X: Tensor) -> tuple[Tensor, Tensor]:
        u = torch.as_tensor(self.f(X), dtype=torch.float64).reshape(X.shape[:-1])
        return u, torch.zeros_like(u)


class GaussianComponent:
    r"""A Gaussian process posterior known through its mean and covariance at any actions: a
    population's shared landscape or one participant's deviation, as the analyses sample it.

    Args:
        posterior: ``(U, full_covariance) -> (mean, variance or covariance)`` at ``N x d``
            unit-cube actions (``N`` and ``N`` or ``N x N``), e.g. ``population.model.shared_posterior``.
        name: What it is (``"shared"`` or a participant's name).

    Its joint samples (:func:`posterior_samples`) are ``mean + L z`` with ``L`` the Cholesky
    factor of the covariance (a relative jitter of ``1e-10``, raised tenfold until it factors),
    exact in distribution.

    Example:
        >>> g = GaussianComponent(population.model.shared_posterior, "shared")
        >>> sobol_indices(g, population.space, num_samples=64)
    """

    def __init__(self, posterior: Callable[..., tuple[Tensor, Tensor]], name: str = "component") -> None:
        self.posterior_of, self.name = posterior, name

    def predict(self, U: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance at ``N x d`` unit-cube actions."""
        return self.posterior_of(U, full_covariance=False)

    def sample(self, U: Tensor, num_samples: int, generator: torch.Generator | None = None) -> Tensor:
        """``S x N`` joint samples at ``N x d`` unit-cube actions."""
        mean, cov = self.posterior_of(U, full_covariance=True)
        N = mean.shape[0]
        eye = torch.eye(N, dtype=cov.dtype, device=cov.device)
        scale = float(cov.diagonal().abs().mean().clamp_min(1e-300))
        for jitter in (1e-10, 1e-9, 1e-8, 1e-7, 1e-6):
            L, info = torch.linalg.cholesky_ex(cov + jitter * scale * eye)
            if int(info) == 0:
                break
        else:
            raise ValueError(f"the covariance of {self.name!r} at {N} actions is not positive definite, even with a "
                             "jitter of 1e-6 of its diagonal.")
        z = torch.randn(int(num_samples), N, generator=generator, dtype=cov.dtype, device=cov.device)
        return mean.unsqueeze(0) + z @ L.T


def _setup(source, space: ActionSpace | None):
    """``(model, space, to_model, thresholds)`` of a loop (user units), a model (+ space), a
    :class:`GaussianComponent` (+ space), or a simulated user's truth (+ space)."""
    if isinstance(source, GaussianComponent):
        if space is None:
            raise ValueError("a GaussianComponent needs the space whose actions to analyse (space=...).")
        return source, space, lambda X: space.normalize(X).to(torch.float64), None
    if hasattr(source, "f") and hasattr(source, "true_label") and hasattr(source, "thresholds"):
        space = getattr(source, "space", None) if space is None else space
        if space is None:
            space = _unit_cube(source)
        return _Truth(source.f), space, lambda X: X.to(torch.float64), source.thresholds
    if hasattr(source, "model") and hasattr(source, "space"):  # a ROIAL loop
        model, space = source.model, source.space if space is None else space
        if model is None:
            raise ValueError("the loop has no data yet: nothing to analyse.")
        return model, space, lambda X: space.normalize(X).to(model.datapoints), _thresholds(model)
    if hasattr(source, "posterior"):
        if space is None:
            raise ValueError("a model needs the space whose actions to analyse (space=...).")
        data = getattr(source, "datapoints", None)
        ref = data if data is not None else torch.zeros(1, dtype=torch.float64)
        return source, space, lambda X: space.normalize(X).to(ref), _thresholds(source)
    raise TypeError(
        f"cannot analyse a {type(source).__name__}: give a ROIAL loop, a model with posterior, or a simulated user."
    )


def _unit_cube(user) -> BoxSpace:
    """The space a simulated user without one is queried in: ``[0, 1]^d`` of its utility's ``dim``
    (parameters ``x1..xd``)."""
    dim = getattr(getattr(user, "utility", None), "dim", None)
    if not is_integer(dim) or dim < 1:
        raise ValueError(
            "a simulated user without a space, whose utility has no dim, needs the space whose actions to "
            "analyse (space=...)."
        )
    return BoxSpace([Parameter(f"x{k + 1}", 0.0, 1.0) for k in range(dim)])


def _thresholds(model) -> Tensor | None:
    """The model's ``r - 1`` thresholds, ``K x (r - 1)`` for a mixture of ``K > 1`` members (one
    row per member), or ``None`` without an ordinal likelihood."""
    if getattr(model, "ordinal_likelihood", None) is None:
        return None
    view = members(model)
    return view.thresholds if view.is_mixture else view.thresholds[0]


def _member_counts(num_members: int, num_samples: int) -> list[int]:
    """``num_samples`` split evenly over ``num_members`` (the first ones take the remainder)."""
    return [num_samples // num_members + (k < num_samples % num_members) for k in range(num_members)]


def _sample_thresholds(thresholds: Tensor | None, num_samples: int) -> Tensor | None:
    """Each sample's thresholds: ``S x (r - 1)`` rows of its member's (a fully Bayesian model's
    ``K x (r - 1)``, in :func:`posterior_samples`' order), or the one ``r - 1`` row unchanged."""
    if thresholds is None or thresholds.dim() == 1:
        return thresholds
    counts = torch.tensor(_member_counts(thresholds.shape[0], num_samples), device=thresholds.device)
    return thresholds.repeat_interleave(counts, dim=0)


def _point_thresholds(thresholds: Tensor | None) -> Tensor | None:
    """The thresholds of the point value: the members' mean for a fully Bayesian model."""
    if thresholds is None or thresholds.dim() == 1:
        return thresholds
    return thresholds.mean(0)


def _hyperparameter_samples(model) -> int:
    """How many hyperparameter samples an analysed model integrates (0: one fixed set)."""
    return int(getattr(model, "num_mcmc_samples", 0))


def _median(samples: Tensor) -> Tensor:
    """The posterior median of ``S x d`` sampled importances (``torch.quantile``'s, as the interval's)."""
    return torch.quantile(samples, 0.5, dim=0)


def _default_hyperparameters(hyperparameters: str | int | None, num_samples: int) -> str | int:
    """``hyperparameters``, or for ``None`` the default: the posterior when samples are drawn."""
    if hyperparameters is not None:
        return hyperparameters
    return "posterior" if num_samples > 0 else "fixed"


def with_hyperparameters(model, hyperparameters: str | int = "posterior", *, seed: int = 0):
    """The model whose posterior the analyses integrate (see the module docstring).

    Args:
        model: A model. Only an :class:`~roial_torch.models.OrdinalPreferenceGP` has a
            hyperparameter posterior here; any other (a fully Bayesian model, a simulated
            user's truth, another BoTorch model) is returned as it is.
        hyperparameters: ``"posterior"`` (a
            :class:`~roial_torch.models.FullyBayesianOrdinalPreferenceGP` of
            :data:`DEFAULT_HYPERPARAMETER_SAMPLES` Laplace samples of the hyperparameter
            posterior), an integer ``K >= 1`` (that many samples) or ``"fixed"`` (the model as it is).
        seed: Seed of the hyperparameter samples.

    Raises:
        ValueError: For another value of ``hyperparameters``.
    """
    if not (is_integer(hyperparameters) and hyperparameters >= 1) and hyperparameters not in ("fixed", "posterior"):
        raise ValueError(
            f"hyperparameters must be 'fixed', 'posterior' or an integer K >= 1, got {hyperparameters!r}."
        )
    if hyperparameters == "fixed" or not isinstance(model, OrdinalPreferenceGP) or model.batch_shape:
        return model  # (a batch shape: the members of a fully Bayesian model, integrated already)
    K = DEFAULT_HYPERPARAMETER_SAMPLES if hyperparameters == "posterior" else int(hyperparameters)
    return load_hyperparameter_samples(model, sample_hyperparameters(model, K, generator=int(seed)))


def _mean(model, U: Tensor) -> Tensor:
    with torch.no_grad():
        if hasattr(model, "predict"):
            return model.predict(U)[0]
        return torch.cat([model.posterior(c.unsqueeze(-2)).mean.reshape(-1) for c in U.split(4096)])


def posterior_samples(
    model, X: Tensor, num_samples: int, *, generator: torch.Generator | None = None
) -> Tensor:
    r"""``S x N`` joint samples of the latent utility at ``N x d`` inputs (model input space).

    For an :class:`~roial_torch.models.OrdinalPreferenceGP` by Matheron's rule: draw
    :math:`f_n \sim N(\hat f, (K^{-1} + W)^{-1})` at the datapoints (the Laplace posterior,
    through the cached factors :math:`K = L L^\top`, :math:`H = I + L^\top W L`), a prior
    draw :math:`(f_0(X), f_0(X_n) + \varepsilon)` jointly with the nugget
    :math:`\varepsilon \sim N(0, \sigma_u^2 I)`, and return
    :math:`f_0(X) + k(X, X_n) K^{-1} (f_n - f_0(X_n) - \varepsilon)`, whose mean and covariance
    are exactly the Laplace posterior's. The prior draw is a dense joint sample
    (``N + n <=`` :data:`MAX_DENSE_SAMPLES`). For a
    :class:`~roial_torch.models.FullyBayesianOrdinalPreferenceGP` of ``K`` members, the samples
    of the mixture: member ``k``'s exact samples, ``S // K`` each (the first ``S mod K``
    members one more), in the members' order. For a :class:`GaussianComponent`, dense joint
    samples of its mean and covariance. Other BoTorch models:
    ``model.posterior(X).rsample`` (seeded from ``generator``).
    """
    X = torch.as_tensor(X)
    S = int(num_samples)
    if isinstance(model, _Truth):  # no uncertainty: every sample is the truth
        return model.predict(X)[0].expand(S, -1).clone()
    if isinstance(model, GaussianComponent):
        with torch.no_grad():
            return model.sample(X, S, generator)
    if not hasattr(model, "laplace_state"):
        seed = int(torch.randint(0, 2**62, (1,), generator=generator)) if generator is not None else None
        with torch.no_grad(), torch.random.fork_rng():
            if seed is not None:
                torch.manual_seed(seed)
            draws = model.posterior(X.unsqueeze(0)).rsample(torch.Size([S]))
        return draws.reshape(S, X.shape[0])
    state = model.laplace_state()
    Xn = model.transformed_datapoints
    Xt = model.transform_inputs(X)
    n, N = Xn.shape[0], Xt.shape[0]
    if N + n > MAX_DENSE_SAMPLES:
        raise ValueError(
            f"posterior_samples draws the prior jointly at {N + n} points; at most {MAX_DENSE_SAMPLES} "
            "(subsample the actions)."
        )
    kw = dict(dtype=Xt.dtype, device=Xt.device)
    view = members(model)
    out = []
    with torch.no_grad():
        Z = torch.cat([Xt, Xn])
        Kzz_all = model.covar_module(Z).to_dense()  # [K] x (N + n) x (N + n)
        Kxn_all = model.covar_module(Xt, Xn).to_dense()
        nuggets = model.utility_noise.reshape(view.num).to(**kw)
        f_all = state.f.reshape(view.num, n)
        # a prior mean m (a participant informed by a population): the prior draw is m + f_0
        m = model.prior_mean(Z) if hasattr(model, "prior_mean") else None
        # member k's exact samples, S // K each (the first S mod K members one more), in order
        for k, count in enumerate(_member_counts(view.num, S)):
            if count == 0:
                continue
            Kzz = (Kzz_all[k] if Kzz_all.dim() == 3 else Kzz_all).clone()
            Kzz[N:, N:] += nuggets[k] * torch.eye(n, **kw)
            Lz = torch.linalg.cholesky(Kzz + 1e-10 * Kzz.diagonal().mean() * torch.eye(N + n, **kw))
            prior = torch.randn(count, N + n, generator=generator, **kw) @ Lz.T  # (f_0(X), f_0(X_n) + eps)
            if m is not None:
                prior = prior + m.to(**kw)
            # f_n = f_hat + L C^-T z has covariance L H^-1 L^T = (K^-1 + W)^-1.
            zn = torch.randn(count, n, generator=generator, **kw)
            C = state.C[k] if state.C.dim() == 3 else state.C
            L = state.L[k] if state.L.dim() == 3 else state.L
            u = torch.linalg.solve_triangular(C.T, zn.T, upper=True)  # C^-T z
            f_n = f_all[k].unsqueeze(0) + (L @ u).T
            resid = (f_n - prior[:, N:]).T  # n x S
            alpha = torch.cholesky_solve(resid, L)  # K^-1 resid
            Kxn = Kxn_all[k] if Kxn_all.dim() == 3 else Kxn_all
            out.append(prior[:, :N] + (Kxn @ alpha).T)
    return torch.cat(out)


def _labels(f: Tensor, thresholds: Tensor | None) -> Tensor:
    """Noiseless labels of ``... x N`` utilities under ``r - 1`` thresholds, or of ``S x N``
    sampled utilities under each sample's own ``S x (r - 1)`` thresholds."""
    if thresholds is None:
        raise ValueError("permutation importance needs the model's ordinal thresholds (an ordinal_likelihood).")
    if thresholds.dim() == 1:
        return noiseless_labels(f, thresholds)
    b = thresholds.to(f).unsqueeze(-2)  # S x 1 x (r - 1)
    return (f.detach().unsqueeze(-1) >= b).sum(-1)  # the number of b_j <= f, as noiseless_labels


def _actions(space: ActionSpace, max_actions: int, generator: torch.Generator) -> Tensor:
    if space.is_finite:
        X = space.candidates()
        if X.shape[0] > max_actions:
            X = X[torch.randperm(X.shape[0], generator=generator)[:max_actions]]
        return X.to(torch.float64)
    return space.sample(max_actions, generator=generator).to(torch.float64)


def permutation_importance(
    source,
    space: ActionSpace | None = None,
    *,
    num_permutations: int = 4,
    num_samples: int = 0,
    max_actions: int | None = None,
    thresholds: Tensor | None = None,
    hyperparameters: str | int | None = None,
    on: Literal["labels", "utility"] | None = None,
    seed: int = 0,
) -> Importance:
    r"""Permutation importance of each parameter for the predicted labels (module docstring).

    Args:
        source: A :class:`~roial_torch.loop.ROIAL` loop, a model (with ``space``; the model
            takes the space's unit-cube coordinates, as ROIAL's does), or a
            :class:`~roial_torch.simulation.SimulatedUser` (its true utility and thresholds: the
            importance to compare with).
        space: The action space (default: the loop's, or the user's: its ``space``, or for a
            user without one the unit cube ``[0, 1]^d`` of its utility, as a box).
        num_permutations: Random permutations averaged per parameter.
        num_samples: Posterior function samples for the uncertainty (0: none).
        max_actions: Actions used (a seeded subset of a larger finite space; random points of a box).
            Default 1,024, or with ``num_samples`` the most that one joint posterior sample over
            the actions and their permutations allows (:data:`MAX_DENSE_SAMPLES` points in all).
        thresholds: The label boundaries, the same for every sample (default: the model's
            ordinal thresholds; each member's own for a fully Bayesian model).
        hyperparameters: ``"posterior"``, an integer ``K`` or ``"fixed"``: whether the value
            and the samples integrate the hyperparameter posterior
            (:func:`with_hyperparameters`; a fully Bayesian model always does). Default
            (``None``): ``"posterior"`` when ``num_samples > 0``, whose 90% intervals contain
            the truth about three times as often as ``"fixed"``'s at about ten times the cost
            (docs/hyperparameter-posterior.md, "Calibration of the importance intervals");
            ``"fixed"`` without samples, so that a point value draws no hyperparameter samples.
        on: ``"labels"`` (the predicted labels: the default, except for a
            :class:`GaussianComponent`) or ``"utility"`` (the mean absolute change of the
            utility itself, in its units; a :class:`GaussianComponent`'s default, which has no
            labels).
        seed: Seed of the subset, the permutations and the samples (and of the hyperparameter samples).

    Returns:
        An :class:`Importance` (the mean absolute label change, in categories, or the utility's
        change): with samples its ``value`` is their posterior median, and
        ``of_posterior_mean`` the posterior mean's.
    """
    if on is None:
        on = "utility" if isinstance(source, GaussianComponent) else "labels"
    if on not in ("labels", "utility"):
        raise ValueError(f"on must be 'labels' or 'utility', got {on!r}.")
    model, space, to_model, model_thresholds = _setup(source, space)
    mixture = with_hyperparameters(model, _default_hyperparameters(hyperparameters, num_samples), seed=seed)
    if mixture is not model:
        model, model_thresholds = mixture, _thresholds(mixture)
    thresholds = model_thresholds if thresholds is None else torch.as_tensor(thresholds, dtype=torch.float64)
    g = torch.Generator().manual_seed(int(seed))
    if max_actions is None:
        max_actions = 1024
        if num_samples > 0:
            n = getattr(model, "num_datapoints", 0)
            max_actions = min(max_actions, (MAX_DENSE_SAMPLES - n) // (1 + space.dim * num_permutations))
    X = _actions(space, max_actions, g)
    N, d = X.shape
    perms = [[torch.randperm(N, generator=g) for _ in range(num_permutations)] for _ in range(d)]
    Xp = []
    for j in range(d):
        for p in perms[j]:
            Y = X.clone()
            Y[:, j] = X[p, j]
            Xp.append(Y)
    allX = torch.cat([X, *Xp])  # N (1 + d P)
    U = to_model(allX)

    def importance(f: Tensor, b: Tensor | None) -> Tensor:  # f: ... x N(1 + dP) -> ... x d
        y = _labels(f, b) if on == "labels" else f.detach()
        base = y[..., :N]
        rest = y[..., N:].reshape(*y.shape[:-1], d, num_permutations, N)
        return (rest - base.unsqueeze(-2).unsqueeze(-2)).abs().double().mean((-1, -2))

    of_mean = importance(_mean(model, U), _point_thresholds(thresholds))
    value, samples = of_mean, torch.zeros(0, d, dtype=torch.float64)
    if num_samples > 0:
        # one joint sample over the actions and all their permutations (posterior_samples
        # refuses sets beyond MAX_DENSE_SAMPLES: lower max_actions or num_permutations)
        f = posterior_samples(model, U, num_samples, generator=g)
        samples = importance(f, _sample_thresholds(thresholds, num_samples))
        value = _median(samples)
    return Importance(
        tuple(space.names), value, samples, of_posterior_mean=of_mean,
        hyperparameter_samples=_hyperparameter_samples(model),
    )


def _grid_sobol(values: Tensor, shape: tuple[int, ...]) -> tuple[Tensor, Tensor]:
    """First-order and total indices of ``... x N`` values on a product grid of ``shape``."""
    V = values.reshape(*values.shape[:-1], *shape)
    axes = tuple(range(values.dim() - 1, V.dim()))
    var = V.var(dim=axes, unbiased=False)
    first, total = [], []
    for ax in axes:
        others = tuple(a for a in axes if a != ax)
        first.append(V.mean(dim=others).var(dim=-1, unbiased=False) / var)
        within = V.var(dim=ax, unbiased=False)  # the other grid axes remain, last
        total.append(within.mean(dim=tuple(range(-(len(axes) - 1), 0))) / var if len(axes) > 1 else within / var)
    return torch.stack(first, -1), torch.stack(total, -1)


def _design(space: ActionSpace, num_points: int, generator: torch.Generator) -> Tensor:
    """``num_points`` independent uniform draws of every parameter: over a grid's axis values,
    or over the bounding box of another space."""
    if isinstance(space, GridSpace):
        cols = []
        for j in range(space.dim):
            v = space.values(j).to(torch.float64)
            cols.append(v[torch.randint(v.numel(), (num_points,), generator=generator)])
        return torch.stack(cols, -1)
    lo, hi = space.bounds.to(torch.float64)
    return lo + (hi - lo) * torch.rand(num_points, space.dim, generator=generator, dtype=torch.float64)


def sobol_indices(
    source,
    space: ActionSpace | None = None,
    *,
    num_samples: int = 0,
    num_points: int | None = None,
    hyperparameters: str | int | None = None,
    seed: int = 0,
) -> Importance:
    r"""First-order and total Sobol indices of the posterior utility (module docstring).

    Args:
        source: A :class:`~roial_torch.loop.ROIAL` loop, a model (with ``space``), or a
            :class:`~roial_torch.simulation.SimulatedUser` (its true utility).
        space: The action space (default: the loop's, or the user's: its ``space``, or for a
            user without one the unit cube ``[0, 1]^d`` of its utility, as a box).
        num_samples: Posterior function samples for the uncertainty (0: none).
        num_points: Monte Carlo base points (``A`` and ``B`` of the Saltelli design) off a grid,
            or on a grid whose joint sample would exceed :data:`MAX_DENSE_SAMPLES` points.
            Default 4,096, or with ``num_samples`` the most that one joint posterior sample
            over the ``(2 + d)`` design sets allows (:data:`MAX_DENSE_SAMPLES` points in all).
        hyperparameters: ``"posterior"``, an integer ``K`` or ``"fixed"``: whether the value
            and the samples integrate the hyperparameter posterior
            (:func:`with_hyperparameters`; a fully Bayesian model always does). Default
            (``None``): ``"posterior"`` when ``num_samples > 0``, whose 90% intervals contain
            the truth about three times as often as ``"fixed"``'s at about ten times the cost
            (docs/hyperparameter-posterior.md, "Calibration of the importance intervals");
            ``"fixed"`` without samples, so that a point value draws no hyperparameter samples.
        seed: Seed of the Monte Carlo design and the samples (and of the hyperparameter samples).

    Returns:
        An :class:`Importance` with ``value`` the first-order and ``total`` the total indices
        (with samples their posterior medians; ``of_posterior_mean`` and
        ``total_of_posterior_mean`` those of the posterior mean).
    """
    model, space, to_model, _ = _setup(source, space)
    model = with_hyperparameters(model, _default_hyperparameters(hyperparameters, num_samples), seed=seed)
    g = torch.Generator().manual_seed(int(seed))
    n = getattr(model, "num_datapoints", 0)
    d = space.dim
    joint_limit = MAX_DENSE_SAMPLES - n
    if num_points is None:
        num_points = 4096 if num_samples == 0 else max(1, joint_limit // (2 + d))
    if isinstance(space, GridSpace) and (num_samples == 0 or space.candidates().shape[0] <= joint_limit):
        X = space.candidates().to(torch.float64)
        shape = tuple(space.values(j).numel() for j in range(space.dim))
        U = to_model(X)
        first, total = _grid_sobol(_mean(model, U), shape)
        fs = ts = torch.zeros(0, space.dim, dtype=torch.float64)
        if num_samples > 0:
            fs, ts = _grid_sobol(posterior_samples(model, U, num_samples, generator=g), shape)
        return _sobol_importance(space, model, first, total, fs, ts)
    # Saltelli design: A, B and A with column j from B; independent uniforms over a grid's
    # axis values, or over the bounding box of another space.
    A, B = _design(space, num_points, g), _design(space, num_points, g)
    ABs = []
    for j in range(d):
        C = A.clone()
        C[:, j] = B[:, j]
        ABs.append(C)
    U = to_model(torch.cat([A, B, *ABs]))

    def indices(f: Tensor) -> tuple[Tensor, Tensor]:
        fa, fb = f[..., :num_points], f[..., num_points : 2 * num_points]
        fab = f[..., 2 * num_points :].reshape(*f.shape[:-1], d, num_points)
        var = torch.cat([fa, fb], -1).var(-1, unbiased=False).unsqueeze(-1)
        first = (fb.unsqueeze(-2) * (fab - fa.unsqueeze(-2))).mean(-1) / var  # Saltelli (2010)
        total = 0.5 * ((fa.unsqueeze(-2) - fab) ** 2).mean(-1) / var  # Jansen (1999)
        return first, total

    first, total = indices(_mean(model, U))
    fs = ts = torch.zeros(0, d, dtype=torch.float64)
    if num_samples > 0:
        fs, ts = indices(posterior_samples(model, U, num_samples, generator=g))
    return _sobol_importance(space, model, first, total, fs, ts)


def _sobol_importance(space: ActionSpace, model, first: Tensor, total: Tensor, fs: Tensor, ts: Tensor) -> Importance:
    """The :class:`Importance` of Sobol indices: the samples' medians as the values when there are samples."""
    sampled = fs.shape[0] > 0
    return Importance(
        tuple(space.names), _median(fs) if sampled else first, fs, _median(ts) if sampled else total, ts,
        of_posterior_mean=first, total_of_posterior_mean=total, hyperparameter_samples=_hyperparameter_samples(model),
    )


# ---------------------------------------------------------------------- many participants
@dataclass(frozen=True)
class PooledImportance:
    r"""Importances of a population's shared landscape and of each participant's deviation.

    Attributes:
        shared: The :class:`Importance` of the shared landscape :math:`g`: what matters to everyone.
        personal: Participant name -> the :class:`Importance` of their deviation :math:`h_p`:
            what matters to whom, in the population's order.
        method: ``"sobol"`` or ``"permutation"``.
        shares: Participant name -> their share :math:`s_p` (the shared fraction of their prior
            variance: how much the shared landscape weighs in their utility).

    Each :class:`Importance` has its value (the posterior median of its samples) and its
    interval from the same samples (:meth:`Importance.interval`); for Sobol indices ``value`` is
    the first-order index and ``total`` the total one.

    Example:
        >>> pooled = pooled_sobol_indices(population, num_samples=128)
        >>> pooled.shared.interval(0.9)            # 90% intervals of the shared landscape's indices
        >>> pooled.personal["p01.roial"].ranking()
        >>> print(pooled)                          # one table: components x parameters
    """

    shared: Importance
    personal: Mapping[str, Importance]
    method: str
    shares: Mapping[str, float]

    @property
    def names(self) -> tuple[str, ...]:
        """The parameter names."""
        return self.shared.names

    def components(self) -> dict[str, Importance]:
        """``{"shared": ..., name: ...}``: the shared landscape, then each deviation."""
        return {"shared": self.shared, **self.personal}

    def rows(self, level: float = 0.9, *, total: bool | None = None) -> list[dict[str, Any]]:
        """One dict per component and parameter: ``component``, ``parameter``, ``value``,
        ``lower`` and ``upper`` (the ``level`` interval of the same samples).

        Args:
            level: The interval's probability.
            total: For Sobol indices, the total indices (default) or the first-order ones.
        """
        use_total = (self.method == "sobol") if total is None else bool(total)
        out = []
        for component, imp in self.components().items():
            samples = imp.total_samples if use_total else imp.samples
            value = imp.total if use_total else imp.value
            if samples is None or value is None:
                raise ValueError("total indices exist for Sobol indices only.")
            if samples.shape[0]:
                q = torch.tensor([(1 - level) / 2, (1 + level) / 2], dtype=samples.dtype)
                lo, hi = torch.quantile(samples, q, dim=0)
            else:
                lo = hi = torch.full_like(value, float("nan"))
            for j, name in enumerate(imp.names):
                out.append({"component": component, "parameter": name, "value": float(value[j]),
                            "lower": float(lo[j]), "upper": float(hi[j])})
        return out

    def table(self, level: float = 0.9, *, total: bool | None = None) -> str:
        """The rows as text: one line per component, ``value [lower, upper]`` per parameter."""
        rows = self.rows(level, total=total)
        kind = ("total Sobol index" if (self.method == "sobol" and total is not False) else
                "first-order Sobol index" if self.method == "sobol" else "permutation importance (utility change)")
        head = f"{kind}, posterior median [{100 * level:.0f}% interval]"
        labels = {c: c if c == "shared" else f"{c} (share {self.shares[c]:.2f})" for c in self.components()}
        width = max(len(v) for v in labels.values()) + 2
        lines = [head, " " * width + "".join(f"{n[:24]:>26}" for n in self.names)]
        for component, label in labels.items():
            cells = [r for r in rows if r["component"] == component]
            lines.append(f"{label:<{width}}" + "".join(
                f"{r['value']:.3f} [{r['lower']:.3f}, {r['upper']:.3f}]".rjust(26) for r in cells))
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.table()


def _components(population: Any, participants: Any) -> tuple[GaussianComponent, dict[str, GaussianComponent]]:
    model = population.model
    names = list(population.names)
    chosen = names if participants is None else [names[i] if is_integer(i) else i for i in participants]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise ValueError(f"no participant named {unknown[0]!r}; the population has {names}.")
    shared = GaussianComponent(model.shared_posterior, "shared")
    personal = {n: GaussianComponent(_Deviation(model, names.index(n)), n) for n in chosen}
    return shared, personal


class _Deviation:
    """``(U, full_covariance) -> posterior`` of participant ``q``'s deviation (a picklable partial)."""

    def __init__(self, model: Any, q: int) -> None:
        self.model, self.q = model, q

    def __call__(self, U: Tensor, full_covariance: bool = False) -> tuple[Tensor, Tensor]:
        return self.model.personal_posterior(U, self.q, full_covariance=full_covariance)


def _check_population(population: Any) -> None:
    if not all(hasattr(population, a) for a in ("model", "space", "names", "shares")):
        raise TypeError(f"a pooled analysis takes a roial_torch.population.Population, got {type(population).__name__}.")


def pooled_sobol_indices(
    population: Any,
    *,
    participants: Any = None,
    num_samples: int = 256,
    num_points: int | None = None,
    seed: int = 0,
) -> PooledImportance:
    r"""Sobol indices of a population's shared landscape and of each participant's deviation.

    Each component (:math:`g`, then each :math:`h_p`) is analysed as :func:`sobol_indices`
    analyses a model: exactly on a grid whose joint sample fits (:data:`MAX_DENSE_SAMPLES`
    actions), by the Saltelli/Jansen estimators otherwise, for its posterior mean and for
    ``num_samples`` joint samples of its Gaussian posterior (``full_covariance=True``), whose
    median and equal-tailed intervals are the values and intervals. A parameter that only the
    shared landscape depends on has a high total index in ``shared`` and a low one in every
    deviation, and the other way round (the acceptance of ``docs/population.md``).

    Args:
        population: A fitted :class:`~roial_torch.population.Population`.
        participants: Which deviations (names or indices; default every participant's).
        num_samples: Joint posterior samples of each component (at least 2 for intervals).
        num_points: Saltelli base points off a small grid (default: as many as one joint sample
            of ``(2 + d)`` sets allows).
        seed: Seed of the design and the samples (the same for every component).

    Returns:
        A :class:`PooledImportance` (``method="sobol"``).

    Raises:
        TypeError: For anything but a population.
        ValueError: For an unknown participant.

    Example:
        >>> pooled = pooled_sobol_indices(population, num_samples=128)
        >>> pooled.rows()[0]       # {'component': 'shared', 'parameter': ..., 'value': ..., 'lower': ..., 'upper': ...}
    """
    _check_population(population)
    shared, personal = _components(population, participants)
    space = population.space
    run = lambda c: sobol_indices(c, space, num_samples=num_samples, num_points=num_points,  # noqa: E731
                                  hyperparameters="fixed", seed=seed)
    shares = dict(zip(population.names, population.shares.tolist()))
    return PooledImportance(run(shared), {n: run(c) for n, c in personal.items()}, "sobol",
                            {n: shares[n] for n in personal})


def pooled_permutation_importance(
    population: Any,
    *,
    participants: Any = None,
    num_samples: int = 256,
    num_permutations: int = 4,
    max_actions: int | None = None,
    seed: int = 0,
) -> PooledImportance:
    r"""Permutation importances of a population's shared landscape and of each participant's deviation.

    As :func:`permutation_importance` with ``on="utility"``: the mean absolute change of the
    component's value when one parameter's column of the actions is permuted, for its posterior
    mean and ``num_samples`` joint samples of its Gaussian posterior (the value: their median;
    the interval: theirs). Each component has unit prior variance, so the importances compare
    across components.

    Args:
        population: A fitted :class:`~roial_torch.population.Population`.
        participants: Which deviations (names or indices; default every participant's).
        num_samples: Joint posterior samples of each component.
        num_permutations: Random permutations averaged per parameter.
        max_actions: Actions used (default: as many as one joint sample allows).
        seed: Seed of the subset, the permutations and the samples.

    Returns:
        A :class:`PooledImportance` (``method="permutation"``).

    Example:
        >>> pooled = pooled_permutation_importance(population, num_samples=128)
        >>> pooled.shared.value, pooled.shared.interval(0.9)
    """
    _check_population(population)
    shared, personal = _components(population, participants)
    space = population.space
    run = lambda c: permutation_importance(  # noqa: E731
        c, space, num_permutations=num_permutations, num_samples=num_samples, max_actions=max_actions,
        hyperparameters="fixed", on="utility", seed=seed)
    shares = dict(zip(population.names, population.shares.tolist()))
    return PooledImportance(run(shared), {n: run(c) for n, c in personal.items()}, "permutation",
                            {n: shares[n] for n in personal})
