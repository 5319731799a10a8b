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

Example:
    >>> imp = permutation_importance(loop, num_samples=64)
    >>> dict(zip(imp.names, imp.value.tolist())), imp.samples.std(0)
    >>> sobol = sobol_indices(loop, num_samples=64)
    >>> sobol.value, sobol.total
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from roial_torch.likelihoods.ordinal import noiseless_labels
from roial_torch.spaces import ActionSpace, GridSpace

__all__ = ["Importance", "permutation_importance", "posterior_samples", "sobol_indices"]

#: Largest joint set sampled by a dense Cholesky factorisation in :func:`posterior_samples`.
MAX_DENSE_SAMPLES = 4096


@dataclass(frozen=True)
class Importance:
    """Importances of the ``d`` parameters.

    Attributes:
        names: Parameter names.
        value: ``d`` importances of the posterior mean (first-order Sobol indices for
            :func:`sobol_indices`).
        samples: ``S x d`` importances of ``S`` posterior function samples (``0 x d`` without).
        total: ``d`` total Sobol indices of the posterior mean (``None`` for permutation).
        total_samples: ``S x d`` total indices of the samples (``None`` for permutation).
    """

    names: tuple[str, ...]
    value: Tensor
    samples: Tensor
    total: Tensor | None = None
    total_samples: Tensor | None = None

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


def _setup(source, space: ActionSpace | None):
    """``(model, space, to_model, thresholds)`` of a loop (user units), a model (+ space), or a
    simulated user's truth (+ space)."""
    if hasattr(source, "f") and hasattr(source, "true_label") and hasattr(source, "thresholds"):
        space = getattr(source, "space", None) if space is None else space
        if space is None:
            raise ValueError("a simulated user needs the space whose actions to analyse (space=...).")
        return _Truth(source.f), space, lambda X: X.to(torch.float64), source.thresholds
    if hasattr(source, "model") and hasattr(source, "space"):  # a ROIAL loop
        model, space = source.model, source.space if space is None else space
        if model is None:
            raise ValueError("the loop has no data yet: nothing to analyse.")
        return model, space, lambda X: space.normalize(X).to(model.datapoints), model.ordinal_likelihood.thresholds
    if hasattr(source, "posterior"):
        if space is None:
            raise ValueError("a model needs the space whose actions to analyse (space=...).")
        lik = getattr(source, "ordinal_likelihood", None)
        thresholds = None if lik is None else lik.thresholds
        data = getattr(source, "datapoints", None)
        ref = data if data is not None else torch.zeros(1, dtype=torch.float64)
        return source, space, lambda X: space.normalize(X).to(ref), thresholds
    raise TypeError(
        f"cannot analyse a {type(source).__name__}: give a ROIAL loop, a model with posterior, or a simulated user."
    )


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
    (``N + n <=`` :data:`MAX_DENSE_SAMPLES`). Other BoTorch models: ``model.posterior(X).rsample``
    (seeded from ``generator``).
    """
    X = torch.as_tensor(X)
    S = int(num_samples)
    if isinstance(model, _Truth):  # no uncertainty: every sample is the truth
        return model.predict(X)[0].expand(S, -1).clone()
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
    with torch.no_grad():
        Z = torch.cat([Xt, Xn])
        Kzz = model.covar_module(Z).to_dense()
        nugget = model.utility_noise.reshape(()).to(**kw)
        Kzz[N:, N:] += nugget * torch.eye(n, **kw)
        Lz = torch.linalg.cholesky(Kzz + 1e-10 * Kzz.diagonal().mean() * torch.eye(N + n, **kw))
        prior = torch.randn(S, N + n, generator=generator, **kw) @ Lz.T  # (f_0(X), f_0(X_n) + eps)
        # f_n = f_hat + L C^-T z has covariance L H^-1 L^T = (K^-1 + W)^-1.
        zn = torch.randn(S, n, generator=generator, **kw)
        u = torch.linalg.solve_triangular(state.C.T, zn.T, upper=True)  # C^-T z
        f_n = state.f.unsqueeze(0) + (state.L @ u).T
        resid = (f_n - prior[:, N:]).T  # n x S
        alpha = torch.cholesky_solve(resid, state.L)  # K^-1 resid
        return prior[:, :N] + (model.covar_module(Xt, Xn).to_dense() @ alpha).T


def _labels(f: Tensor, thresholds: Tensor | None) -> Tensor:
    if thresholds is None:
        raise ValueError("permutation importance needs the model's ordinal thresholds (an ordinal_likelihood).")
    return noiseless_labels(f, thresholds)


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
    seed: int = 0,
) -> Importance:
    r"""Permutation importance of each parameter for the predicted labels (module docstring).

    Args:
        source: A :class:`~roial_torch.loop.ROIAL` loop, a model (with ``space``; the model
            takes the space's unit-cube coordinates, as ROIAL's does), or a
            :class:`~roial_torch.simulation.SimulatedUser` (its true utility and thresholds: the
            importance to compare with).
        space: The action space (default: the loop's or the user's).
        num_permutations: Random permutations averaged per parameter.
        num_samples: Posterior function samples for the uncertainty (0: none).
        max_actions: Actions used (a seeded subset of a larger finite space; random points of a box).
            Default 1,024, or with ``num_samples`` the most that one joint posterior sample over
            the actions and their permutations allows (:data:`MAX_DENSE_SAMPLES` points in all).
        thresholds: The label boundaries (default: the model's ordinal thresholds).
        seed: Seed of the subset, the permutations and the samples.

    Returns:
        An :class:`Importance` (the mean absolute label change, in categories).
    """
    model, space, to_model, model_thresholds = _setup(source, space)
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

    def importance(f: Tensor) -> Tensor:  # f: ... x N(1 + dP) -> ... x d
        y = _labels(f, thresholds)
        base = y[..., :N]
        rest = y[..., N:].reshape(*y.shape[:-1], d, num_permutations, N)
        return (rest - base.unsqueeze(-2).unsqueeze(-2)).abs().double().mean((-1, -2))

    value = importance(_mean(model, U))
    samples = torch.zeros(0, d, dtype=torch.float64)
    if num_samples > 0:
        # one joint sample over the actions and all their permutations (posterior_samples
        # refuses sets beyond MAX_DENSE_SAMPLES: lower max_actions or num_permutations)
        samples = importance(posterior_samples(model, U, num_samples, generator=g))
    return Importance(tuple(space.names), value, samples)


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


def sobol_indices(
    source,
    space: ActionSpace | None = None,
    *,
    num_samples: int = 0,
    num_points: int = 4096,
    seed: int = 0,
) -> Importance:
    r"""First-order and total Sobol indices of the posterior utility (module docstring).

    Args:
        source: A :class:`~roial_torch.loop.ROIAL` loop, a model (with ``space``), or a
            :class:`~roial_torch.simulation.SimulatedUser` (its true utility).
        space: The action space (default: the loop's or the user's).
        num_samples: Posterior function samples for the uncertainty (0: none).
        num_points: Monte Carlo base points (``A`` and ``B`` of the Saltelli design) off a grid.
        seed: Seed of the Monte Carlo design and the samples.

    Returns:
        An :class:`Importance` with ``value`` the first-order and ``total`` the total indices.
    """
    model, space, to_model, _ = _setup(source, space)
    g = torch.Generator().manual_seed(int(seed))
    if isinstance(space, GridSpace):
        X = space.candidates().to(torch.float64)
        shape = tuple(space.values(j).numel() for j in range(space.dim))
        U = to_model(X)
        first, total = _grid_sobol(_mean(model, U), shape)
        fs = ts = torch.zeros(0, space.dim, dtype=torch.float64)
        if num_samples > 0:
            fs, ts = _grid_sobol(posterior_samples(model, U, num_samples, generator=g), shape)
        return Importance(tuple(space.names), first, fs, total, ts)
    # Saltelli design on the bounding box: A, B and A with column j from B.
    lo, hi = space.bounds.to(torch.float64)
    d = space.dim
    A = lo + (hi - lo) * torch.rand(num_points, d, generator=g, dtype=torch.float64)
    B = lo + (hi - lo) * torch.rand(num_points, d, generator=g, dtype=torch.float64)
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
    return Importance(tuple(space.names), first, fs, total, ts)
