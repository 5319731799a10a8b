r"""The Laplace approximation over the datapoints: a batched-free torch Newton solver.

The likelihood touches the utility only at the ``n`` datapoints, so the whole posterior
is determined by the MAP there. With the prior covariance ``K = L L^T`` (``K`` includes
the utility-noise nugget) and whitened coordinates ``f = L v``, the negative log posterior
(up to a constant) is

.. math::
    \psi(v) = \tfrac12 v^\top v - \log p(\mathcal D \mid L v),

with gradient :math:`v - L^\top g` and Hessian :math:`H = I + L^\top W L \succeq I`, where
:math:`g = \nabla_f \log p` and :math:`W = -\nabla_f^2 \log p \succeq 0` (both likelihoods
are log-concave, so the MAP is unique). Newton's method with a backtracking (Armijo) line
search converges to it in a handful of steps even when ``K`` is nearly singular.

Everything here is a plain function of tensors so that the same code serves the model
(without autograd) and the evidence (with autograd, one differentiable Newton step from
the detached MAP carries the implicit derivative of the MAP).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from botorch.utils.safe_math import log1mexp
from linear_operator.utils.cholesky import psd_safe_cholesky
from torch import Tensor

from roial_torch.likelihoods import (
    OrdinalLikelihood,
    OrdinalLikelihoodLike,
    PreferenceLikelihood,
    PreferenceLikelihoodLike,
)
from roial_torch.likelihoods.links import cdf_interval_derivatives, logsigmoid
from roial_torch.likelihoods.protocol import ordinal_derivatives, preference_derivatives


class LaplaceConvergenceWarning(RuntimeWarning):
    """The Newton solver for the Laplace MAP stopped before converging."""


@dataclass(frozen=True)
class Feedback:
    """Feedback data as index tensors into the ``n`` datapoints.

    Attributes:
        num_datapoints: ``n``.
        ordinal_indices: ``n_o`` long indices of the labelled datapoints.
        ordinal_labels: ``n_o`` long labels in ``0..r-1``.
        comparisons: ``m x 2`` long ``[winner, loser]`` indices.
    """

    num_datapoints: int
    ordinal_indices: Tensor
    ordinal_labels: Tensor
    comparisons: Tensor


def log_likelihood(
    f: Tensor, data: Feedback, ordinal: OrdinalLikelihoodLike, preference: PreferenceLikelihoodLike
) -> Tensor:
    r"""Total :math:`\log p(\mathcal D \mid f)` (differentiable in ``f`` and the likelihoods)."""
    total = f.new_zeros(())
    if data.ordinal_indices.numel():
        total = total + ordinal.log_likelihood(f[data.ordinal_indices], data.ordinal_labels).sum()
    if data.comparisons.numel():
        diff = f[data.comparisons[:, 0]] - f[data.comparisons[:, 1]]
        total = total + preference.log_likelihood(diff).sum()
    return total


def likelihood_derivatives(
    f: Tensor, data: Feedback, ordinal: OrdinalLikelihoodLike, preference: PreferenceLikelihoodLike
) -> tuple[Tensor, Tensor, Tensor]:
    r"""Log-likelihood, gradient and negated Hessian at ``f`` (differentiable).

    Each likelihood's ``derivatives`` where it has them, else automatic differentiation
    (:mod:`roial_torch.likelihoods.protocol`).

    Args:
        f: ``n`` utilities at the datapoints.

    Returns:
        ``(log_lik, g, W)``: the total log-likelihood (scalar), its gradient ``g`` (``n``)
        and :math:`W = -\nabla^2 \log p` (``n x n``, PSD: a diagonal from the ordinal
        labels plus a ``[[1, -1], [-1, 1]]`` block per comparison).
    """
    total = f.new_zeros(())
    d_o = w_o = d_p = w_p = f.new_zeros(0)
    if data.ordinal_indices.numel():
        lp, d_o, w_o = ordinal_derivatives(ordinal, f[data.ordinal_indices], data.ordinal_labels)
        total = total + lp.sum()
    if data.comparisons.numel():
        c = data.comparisons
        lp, d_p, w_p = preference_derivatives(preference, f[c[:, 0]] - f[c[:, 1]])
        total = total + lp.sum()
    g = assemble_gradient(f, data.ordinal_indices, d_o, data.comparisons, d_p)
    W = assemble_hessian(f, data.ordinal_indices, w_o, data.comparisons, w_p)
    return total, g, W


def assemble_gradient(f: Tensor, idx: Tensor, d_o: Tensor, comparisons: Tensor, d_p: Tensor) -> Tensor:
    """``n`` gradient from per-label parts ``d_o`` and per-comparison parts ``d_p`` (winner +, loser -)."""
    g = torch.zeros_like(f)
    if idx.numel():
        g = g.index_add(0, idx, d_o)
    if comparisons.numel():
        g = g.index_add(0, comparisons[:, 0], d_p).index_add(0, comparisons[:, 1], -d_p)
    return g


def assemble_hessian(f: Tensor, idx: Tensor, w_o: Tensor, comparisons: Tensor, w_p: Tensor) -> Tensor:
    """Dense ``n x n`` ``W``: ``w_o`` on the labelled diagonal, ``w_p [[1, -1], [-1, 1]]`` per comparison."""
    n = f.shape[-1]
    W = f.new_zeros(n, n)
    if idx.numel():
        W = W.index_put((idx, idx), w_o, accumulate=True)
    if comparisons.numel():
        win, los = comparisons[:, 0], comparisons[:, 1]
        rows = torch.cat([win, los, win, los])
        cols = torch.cat([win, los, los, win])
        W = W.index_put((rows, cols), torch.cat([w_p, w_p, -w_p, -w_p]), accumulate=True)
    return W


def default_tolerance(dtype: torch.dtype) -> float:
    """Default Newton tolerance on the whitened step (``1e-9`` in float64, ``1e-3`` in float32)."""
    return 1e-9 if dtype == torch.float64 else 1e-3


class _FrozenLikelihood:
    """The log-likelihood and its derivatives with hyperparameters frozen.

    The Newton solver runs without autograd. For the built-in likelihoods with a built-in
    link, looking the thresholds, noises and per-datum interval edges up once per solve
    (instead of through the modules at every evaluation) keeps each iteration to a few
    vectorised tensor operations; any other likelihood (or link) is evaluated through the
    protocol (:mod:`roial_torch.likelihoods.protocol`) at every call.
    """

    def __init__(self, data: Feedback, ordinal, preference, like: Tensor):
        kw = {"dtype": like.dtype, "device": like.device}
        self.n = data.num_datapoints
        self.idx = data.ordinal_indices
        self.has_ordinal = self.idx.numel() > 0
        self.has_preference = data.comparisons.numel() > 0
        # exact types: a subclass may override log_likelihood, which the fast path would skip
        self.fast_o = type(ordinal) is OrdinalLikelihood and isinstance(ordinal.link, str)
        self.fast_p = type(preference) is PreferenceLikelihood and isinstance(preference.link, str)
        self.ordinal, self.preference, self.labels = ordinal, preference, data.ordinal_labels
        if self.has_ordinal and self.fast_o:
            inf = torch.full((1,), float("inf"), **kw)
            edges = torch.cat([-inf, ordinal.thresholds.detach().to(**kw), inf])
            self.upper = edges[data.ordinal_labels + 1]
            self.lower = edges[data.ordinal_labels]
            self.c_o = ordinal.noise.detach().to(**kw)
            self.link_o = ordinal.link
            if self.link_o == "logit":  # masks and finite edges for the fast logistic path
                r = ordinal.num_categories
                self.has_upper = data.ordinal_labels < r - 1
                self.has_lower = data.ordinal_labels > 0
                self.both = self.has_upper & self.has_lower
                self.upper_f = torch.where(self.has_upper, self.upper, torch.zeros_like(self.upper))
                self.lower_f = torch.where(self.has_lower, self.lower, torch.zeros_like(self.lower))
                # log(1 - exp((b_y - b_{y+1}) / c_o)) does not depend on f: once per solve
                gap = torch.where(self.both, (self.lower_f - self.upper_f) / self.c_o, -torch.ones_like(self.upper))
                self.log_width = torch.where(self.both, log1mexp(gap), torch.zeros_like(gap)).sum()
        if self.has_preference:
            self.win, self.los = data.comparisons[:, 0], data.comparisons[:, 1]
        if self.has_preference and self.fast_p:
            self.c_p = preference.noise.detach().to(**kw)
            self.link_p = preference.link
            self.neg_inf = torch.full((data.comparisons.shape[0],), float("-inf"), **kw)
        self.comparisons = data.comparisons

    def __call__(self, f: Tensor) -> tuple[Tensor, Tensor, tuple[Tensor, Tensor]]:
        """``(log_lik, g, (w_ordinal, w_preference))`` at ``f``."""
        total = f.new_zeros(())
        d_o = w_o = d_p = w_p = f.new_zeros(0)
        if self.has_ordinal and not self.fast_o:
            lp, d_o, w_o = ordinal_derivatives(self.ordinal, f[self.idx], self.labels)
            total = total + lp.sum()
        elif self.has_ordinal:
            fi = f[self.idx]
            if self.link_o == "logit":
                # log P = log s(a) + log s(-c) + log(1 - e^{c-a}); the last term is constant
                a = (self.upper_f - fi) / self.c_o
                c = (self.lower_f - fi) / self.c_o
                s_a = torch.where(self.has_upper, torch.sigmoid(a), torch.ones_like(a))
                s_c = torch.where(self.has_lower, torch.sigmoid(c), torch.zeros_like(c))
                lp = (logsigmoid(a) * self.has_upper).sum() + (logsigmoid(-c) * self.has_lower).sum() + self.log_width
                d, w = s_a + s_c - 1, s_a * (1 - s_a) + s_c * (1 - s_c)
                total = total + lp
            else:
                lp, d, w = cdf_interval_derivatives((self.upper - fi) / self.c_o, (self.lower - fi) / self.c_o, self.link_o)
                total = total + lp.sum()
            d_o, w_o = d / self.c_o, w / (self.c_o * self.c_o)
        if self.has_preference and not self.fast_p:
            lp, d_p, w_p = preference_derivatives(self.preference, f[self.win] - f[self.los])
            total = total + lp.sum()
        elif self.has_preference:
            z = (f[self.win] - f[self.los]) / self.c_p
            if self.link_p == "logit":
                s = torch.sigmoid(z)
                lp, d, w = logsigmoid(z), s - 1, s * (1 - s)
            else:
                lp, d, w = cdf_interval_derivatives(z, self.neg_inf, self.link_p)
            total = total + lp.sum()
            d_p, w_p = -d / self.c_p, w / (self.c_p * self.c_p)
        g = assemble_gradient(f, self.idx, d_o, self.comparisons, d_p)
        return total, g, (w_o, w_p)

    def hessian(self, w: tuple[Tensor, Tensor], like: Tensor) -> Tensor:
        """Assemble the dense ``n x n`` negated Hessian ``W`` from its per-datum parts."""
        return assemble_hessian(like.new_zeros(self.n), self.idx, w[0], self.comparisons, w[1])


@dataclass
class NewtonResult:
    """Outcome of :func:`newton_solve`."""

    v: Tensor
    converged: bool
    iterations: int
    objective: float
    #: ``W`` and the Cholesky factor of ``H`` at ``v``, when the last iteration computed them.
    W: Tensor | None = None
    C: Tensor | None = None


def newton_solve(
    L: Tensor,
    data: Feedback,
    ordinal: OrdinalLikelihoodLike,
    preference: PreferenceLikelihoodLike,
    v0: Tensor,
    *,
    tolerance: float | None = None,
    max_iterations: int = 100,
) -> NewtonResult:
    r"""Minimise :math:`\psi(v) = \frac12 v^\top v - \log p(\mathcal D \mid L v)` by Newton's method.

    Each iteration solves :math:`H \Delta = -(v - L^\top g)` with :math:`H = I + L^\top W L`
    (Cholesky), then backtracks from the full step until the Armijo condition holds.
    Converged when the largest entry of the Newton step is below ``tolerance`` (the step
    bounds the distance to the optimum in whitened coordinates, since :math:`H \succeq I`),
    or when a step below ``sqrt(tolerance)`` changes the objective only by rounding (the
    quadratic convergence of Newton's method puts the next step below ``tolerance``).

    Args:
        L: ``n x n`` lower Cholesky factor of the prior covariance at the datapoints.
        data: The feedback.
        ordinal: The ordinal likelihood.
        preference: The preference likelihood.
        v0: ``n`` starting point (whitened).
        tolerance: Step tolerance; default :func:`default_tolerance` of the dtype.
        max_iterations: Newton iterations before giving up.

    Returns:
        A :class:`NewtonResult`. Non-convergence is reported there *and* by a
        :class:`LaplaceConvergenceWarning`; it is never silent.
    """
    with torch.no_grad():
        return _newton_solve(L, data, ordinal, preference, v0, tolerance, max_iterations)


def _newton_solve(L, data, ordinal, preference, v0, tolerance, max_iterations) -> NewtonResult:
    tol = default_tolerance(L.dtype) if tolerance is None else tolerance
    n = L.shape[-1]
    v = v0.clone()
    if n == 0:
        return NewtonResult(v=v, converged=True, iterations=0, objective=0.0)
    lik = _FrozenLikelihood(data, ordinal, preference, L)
    eye = torch.eye(n, dtype=L.dtype, device=L.device)
    floor_eps = 64 * torch.finfo(L.dtype).eps
    log_lik, g, w = lik(L @ v)
    psi = 0.5 * v.dot(v) - log_lik
    for it in range(1, max_iterations + 1):
        grad = v - L.T @ g
        W, C, exact = _factor(lik, w, L, eye)
        step = -torch.cholesky_solve(grad.unsqueeze(-1), C).squeeze(-1)
        step_size = step.abs().max().item()
        if not exact:  # a damped step: the exact factorisation at the MAP is laplace_state's
            W = C = None
        if step_size <= tol:
            return NewtonResult(v=v, converged=True, iterations=it, objective=psi.item(), W=W, C=C)
        slope = grad.dot(step).item()  # negative: H is positive definite
        t = 1.0
        while True:
            v_new = v + t * step
            log_lik_new, g_new, w_new = lik(L @ v_new)
            psi_new = 0.5 * v_new.dot(v_new) - log_lik_new
            if torch.isfinite(psi_new) and psi_new.item() <= psi.item() + 1e-4 * t * slope:
                break
            t *= 0.5
            if t * step_size <= torch.finfo(L.dtype).eps * (1.0 + v.abs().max().item()):
                # No decrease representable along a descent direction: the optimum to
                # working precision unless the step is still large.
                converged = step_size <= tol**0.5
                if not converged:
                    _warn(it, step_size, tol)
                return NewtonResult(v=v, converged=converged, iterations=it, objective=psi.item(), W=W, C=C)
        # At the rounding floor the computed step stays just above a tight tolerance while
        # the objective no longer changes: accept once the step is small and the decrease
        # is within rounding of psi.
        stalled = (psi - psi_new).item() <= floor_eps * max(1.0, abs(psi.item())) and step_size <= tol**0.5
        v, psi, g, w = v_new, psi_new, g_new, w_new
        if stalled:
            return NewtonResult(v=v, converged=True, iterations=it, objective=psi.item())
    _warn(max_iterations, step_size, tol)
    return NewtonResult(v=v, converged=False, iterations=max_iterations, objective=psi.item())


def _factor(lik: _FrozenLikelihood, w: tuple[Tensor, Tensor], L: Tensor, eye: Tensor) -> tuple[Tensor, Tensor, bool]:
    r"""``(W, chol(H), exact)`` for the Newton step, :math:`H = I + L^\top W L`.

    Log-concave likelihoods have :math:`W \succeq 0`, so :math:`H \succeq I`. Where a
    likelihood is not log-concave (negative curvature in a heavy tail) ``H`` may be
    indefinite away from the MAP; the step then uses ``W`` with its negative per-datum
    curvatures set to 0 (a positive definite metric, so still a descent direction for the
    line search), and ``exact`` is ``False``.
    """
    W = lik.hessian(w, L)
    H = eye + L.T @ W @ L
    C, info = torch.linalg.cholesky_ex(H)
    if info.item() == 0:
        return W, C, True
    if not any((part < 0).any() for part in w):
        torch.linalg.cholesky(H)  # not the curvature's sign: torch's own error, as without this check
    damped = tuple(part.clamp_min(0.0) for part in w)
    C = torch.linalg.cholesky(eye + L.T @ lik.hessian(damped, L) @ L)
    return W, C, False


def _warn(iterations: int, step_size: float, tol: float) -> None:
    warnings.warn(
        f"Laplace MAP (Newton) did not converge after {iterations} iterations: the last "
        f"whitened step was {step_size:.3g} > tolerance {tol:.3g}. The posterior "
        "may be inaccurate; check the data and hyperparameters (e.g. extremely small noise).",
        LaplaceConvergenceWarning,
        stacklevel=4,
    )


@dataclass
class LaplaceState:
    r"""Everything prediction needs, computed once per (data, hyperparameters).

    Attributes:
        L: ``n x n`` Cholesky factor of the prior covariance at the datapoints.
        v: ``n`` whitened MAP, :math:`\hat f = L v`.
        f: ``n`` MAP of the utility at the datapoints.
        W: ``n x n`` negated Hessian of the log-likelihood at the MAP.
        C: ``n x n`` Cholesky factor of :math:`H = I + L^\top W L`.
        alpha: ``n``, :math:`K^{-1} \hat f = L^{-\top} v` (predictive mean weights).
        M: ``n x n``, :math:`(K + W^{-1})^{-1} = W - W L H^{-1} L^\top W` (predictive
            covariance correction; no inverse of ``K`` or ``W`` is formed).
        result: The :class:`NewtonResult`.
    """

    L: Tensor
    v: Tensor
    f: Tensor
    W: Tensor
    C: Tensor
    alpha: Tensor
    M: Tensor
    result: NewtonResult


def cholesky(K: Tensor) -> Tensor:
    """Cholesky factor with GPyTorch's jitter retries (clear error if it still fails)."""
    return psd_safe_cholesky(K)


def laplace_state(
    L: Tensor,
    data: Feedback,
    ordinal: OrdinalLikelihoodLike,
    preference: PreferenceLikelihoodLike,
    v0: Tensor,
    *,
    tolerance: float | None = None,
    max_iterations: int = 100,
) -> LaplaceState:
    """Solve for the MAP and assemble the :class:`LaplaceState` (no autograd)."""
    with torch.no_grad():
        res = newton_solve(
            L, data, ordinal, preference, v0, tolerance=tolerance, max_iterations=max_iterations
        )
        v = res.v
        f = L @ v
        W, C = res.W, res.C
        if W is None or C is None:  # the solver stopped after a step: factorise at v
            frozen = _FrozenLikelihood(data, ordinal, preference, L)
            W = frozen.hessian(frozen(f)[2], L)
            n = L.shape[-1]
            C, info = torch.linalg.cholesky_ex(torch.eye(n, dtype=L.dtype, device=L.device) + L.T @ W @ L)
            if info.item() != 0:
                raise RuntimeError(
                    "The Laplace approximation is undefined at the MAP found: I + L^T W L is "
                    "not positive definite there (the likelihood is not log-concave and its "
                    "curvature outweighs the prior's). Use a log-concave link or check the data."
                )
        alpha = torch.linalg.solve_triangular(L.T, v.unsqueeze(-1), upper=True).squeeze(-1)
        D = torch.linalg.solve_triangular(C, L.T @ W, upper=False)
        M = W - D.T @ D
        M = 0.5 * (M + M.T)
    return LaplaceState(L=L, v=v, f=f, W=W, C=C, alpha=alpha, M=M, result=res)
