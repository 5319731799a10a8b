"""The Newton solver converges where the posterior is log-concave: a grid of extreme hyperparameters
against an objective written here, independently of the solver's closed forms.

``psi(v) = v^T v / 2 - log p(D | L v)`` is 1-strongly convex in the whitened ``v`` (its Hessian is
``I + L^T W L >= I``); the Newton step of the independent objective at the solver's answer (its
gradient and Hessian by autograd) measures the distance to the MAP. The objective is torch autograd of the interval probabilities written from the links' definitions
(``log(g(a) - g(c))`` in log space), not the library's derivatives; scipy's L-BFGS-B on the same
objective is the independent optimiser for a subset.
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.models import LaplaceConvergenceWarning
from roial_torch.models import laplace as lp
from roial_torch.models.ordinal_preference_gp import default_covar_module

D = torch.float64
THRESHOLDS = torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D)


def _log_g(x, link):
    return torch.nn.functional.logsigmoid(x) if link == "logit" else torch.special.log_ndtr(x)


def _log1mexp(x):
    """log(1 - e^x) for x < 0, accurate on both sides of -log 2 (Maechler)."""
    return torch.where(x > -math.log(2), torch.log(-torch.expm1(x)), torch.log1p(-torch.exp(x)))


def _log_interval(a, c, link):
    """log(g(a) - g(c)) for a > c (a = +inf or c = -inf at the outer categories), from the
    definition: above both edges through the mirror image g(-c) - g(-a) of a symmetric link, so that
    nothing cancels. Infinite edges get finite stand-ins in the branches not taken (no NaN gradients)."""
    top, bottom = torch.isinf(a), torch.isinf(c)  # no upper edge / no lower edge
    one = torch.ones_like(a)
    a_ = torch.where(top, c + 1, a)
    c_ = torch.where(bottom, a_ - 1, c)
    above = c_ > 0
    hi, lo = torch.where(above, -c_, a_), torch.where(above, -a_, c_)
    log_hi, log_lo = _log_g(hi, link), _log_g(lo, link)
    both = log_hi + _log1mexp(log_lo - log_hi)
    only_a = _log_g(torch.where(bottom, a, one), link)  # the lowest category: g(a)
    only_c = _log_g(torch.where(top, -c, one), link)  # the highest: 1 - g(c) = g(-c)
    return torch.where(top, only_c, torch.where(bottom, only_a, both))


def _objective(L, data, thresholds, c_o, c_p, link):
    """psi(v), written from the definitions (autograd gives its gradient)."""
    inf = torch.tensor([math.inf], dtype=D)
    edges = torch.cat([-inf, thresholds, inf])
    up, lo = edges[data.ordinal_labels + 1], edges[data.ordinal_labels]

    def psi(v):
        f = L @ v
        fi = f[data.ordinal_indices]
        ll = _log_interval((up - fi) / c_o, (lo - fi) / c_o, link).sum()
        z = (f[data.comparisons[:, 0]] - f[data.comparisons[:, 1]]) / c_p
        ll = ll + (torch.nn.functional.logsigmoid(z) if link == "logit" else torch.special.log_ndtr(z)).sum()
        return 0.5 * v.dot(v) - ll

    return psi


def _problem(n, seed, lengthscale, nugget, consistent):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 3, generator=g, dtype=D)
    if consistent:  # labels of a function: few conflicts
        labels = torch.bucketize(torch.sin(6 * X[:, 0]) + X[:, 1] - X[:, 2], THRESHOLDS)
    else:  # random labels and preferences: conflicts everywhere
        labels = torch.randint(0, 5, (n,), generator=g)
    comps = torch.stack([torch.arange(1, n), torch.arange(n - 1)], -1)
    comps = torch.where((torch.rand(n - 1, generator=g) < 0.5)[:, None], comps.flip(-1), comps)
    kernel = default_covar_module(3)
    kernel.base_kernel.lengthscale = torch.full((1, 3), lengthscale, dtype=D)
    with torch.no_grad():
        K = kernel(X).to_dense() + nugget * torch.eye(n, dtype=D)
    L, _ = lp.prior_factor(K)
    return L, lp.Feedback(n, torch.arange(n), labels, comps)


def _distance_bound(psi, v):
    """The Newton step of the independent objective at ``v`` (its gradient and Hessian by autograd):
    for this strongly convex objective, at the solver's tolerance, about the distance to the MAP."""
    v = v.detach().clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(psi(v), v)
    H = torch.autograd.functional.hessian(psi, v.detach())
    return float(torch.linalg.solve(H, grad).abs().max())


def _solve(L, data, c_o, c_p, link):
    # float64 tensors: a Python float noise would be stored through float32 (as_positive_scalar)
    o = OrdinalLikelihood(THRESHOLDS, torch.tensor(c_o, dtype=D), link=link)
    p = PreferenceLikelihood(torch.tensor(c_p, dtype=D), link=link)
    with warnings.catch_warnings():
        warnings.simplefilter("error", LaplaceConvergenceWarning)  # a warning fails the test
        return lp.newton_solve(L, data, o, p, torch.zeros(L.shape[-1], dtype=D))


GRID = list(itertools.product(
    ("logit", "probit"), (1e-3, 0.1, 10.0), (0.01, 0.3, 10.0), (1e-8, 1e-4, 1.0), (False, True),
))


@pytest.mark.parametrize("link, c_o, lengthscale, nugget, consistent", GRID)
def test_the_solver_reaches_the_map_over_a_grid_of_extreme_hyperparameters(link, c_o, lengthscale, nugget, consistent):
    L, data = _problem(20, 0, lengthscale, nugget, consistent)
    c_p = 0.2 * c_o  # sharper preferences than labels: the hardest case for the line search
    res = _solve(L, data, c_o, c_p, link)
    assert res.converged
    psi = _objective(L, data, THRESHOLDS, torch.tensor(c_o, dtype=D), torch.tensor(c_p, dtype=D), link)
    assert psi(res.v).item() == pytest.approx(res.objective, rel=1e-10, abs=1e-8)
    assert _distance_bound(psi, res.v) < 1e-7


@pytest.mark.parametrize("link, c_o, nugget", [("logit", 1e-3, 1.0), ("probit", 1e-3, 1e-8), ("logit", 10.0, 1e-4)])
def test_scipy_finds_no_lower_objective(link, c_o, nugget):
    L, data = _problem(12, 1, 0.3, nugget, False)
    c_p = 0.2 * c_o
    res = _solve(L, data, c_o, c_p, link)
    psi = _objective(L, data, THRESHOLDS, torch.tensor(c_o, dtype=D), torch.tensor(c_p, dtype=D), link)

    def fun(x):
        v = torch.as_tensor(x).requires_grad_(True)
        value = psi(v)
        (g,) = torch.autograd.grad(value, v)
        return value.item(), g.numpy()

    out = minimize(fun, res.v.numpy() + 0.1, jac=True, method="L-BFGS-B",
                   options={"maxiter": 20000, "maxfun": 40000, "ftol": 1e-15, "gtol": 1e-12})
    # L-BFGS-B stops short of the MAP on these sharp problems (its answer is up to 1e-3 away); it
    # never finds a lower objective than the solver's
    assert res.objective <= out.fun + 1e-9 * abs(out.fun)
    assert np.abs(out.x - res.v.numpy()).max() < 1e-2 * max(1.0, np.abs(out.x).max())


def test_the_tails_where_backtracking_stalled():
    """The failures seen under sampled hyperparameters (docs/hyperparameter-posterior.md): c_o far
    below the distance to the thresholds, so that the logistic curvature underflows on the wrong
    side of a threshold. Halving from the full Newton step needed more than 100 iterations here."""
    L, data = _problem(40, 0, 0.1, 1.0, False)
    for c_o, gaps in ((1e-3, 0.4), (2e-3, 18.0)):
        b = torch.cat([THRESHOLDS[:1], THRESHOLDS[:1] + torch.full((3,), gaps, dtype=D).cumsum(0)])
        o = OrdinalLikelihood(b, torch.tensor(c_o, dtype=D))
        p = PreferenceLikelihood(torch.tensor(0.2 * c_o, dtype=D))
        with warnings.catch_warnings():
            warnings.simplefilter("error", LaplaceConvergenceWarning)
            res = lp.newton_solve(L, data, o, p, torch.zeros(40, dtype=D))
        assert res.converged and res.factorizations < 100
        psi = _objective(L, data, b, torch.tensor(c_o, dtype=D), torch.tensor(0.2 * c_o, dtype=D), "logit")
        assert _distance_bound(psi, res.v) < 1e-7


def test_the_full_step_is_taken_on_ordinary_problems():
    """Near the MAP the line search accepts t = 1 at once: one evaluation per Newton step."""
    L, data = _problem(30, 2, 0.2, 1e-4, True)
    o, p = OrdinalLikelihood(THRESHOLDS, 0.1), PreferenceLikelihood(0.02)
    lp._DEBUG = []
    try:
        res = lp.newton_solve(L, data, o, p, torch.zeros(30, dtype=D))
        searches = lp._DEBUG
    finally:
        lp._DEBUG = None
    assert res.converged and res.factorizations <= 20
    assert all(evaluations == 1 and brackets[0][2] == 1.0 for evaluations, brackets in searches[-2:])
    assert all(evaluations <= 8 for evaluations, _ in searches)  # the damped steps: a few O(n) trials each
