r"""The Laplace approximation over the datapoints: a batched-free torch Newton solver.

The likelihood touches the utility only at the ``n`` datapoints, so the whole posterior
is determined by the MAP there. With the prior covariance ``K = L L^T`` (``K`` includes
the utility-noise nugget) and whitened coordinates ``f = L v``, the negative log posterior
(up to a constant) is

.. math::
    \psi(v) = \tfrac12 v^\top v - \log p(\mathcal D \mid L v),

with gradient :math:`v - L^\top g` and Hessian :math:`H = I + L^\top W L \succeq I`, where
:math:`g = \nabla_f \log p` and :math:`W = -\nabla_f^2 \log p \succeq 0` (the built-in
likelihoods are log-concave, so the MAP is unique). Newton's method with a backtracking
(Armijo) line search converges to it in a handful of steps even when ``K`` is nearly
singular; a likelihood that is not log-concave gets damped steps and a local MAP.

What one solve costs, and how a trial's update avoids most of it:

- ``W`` has about ``n_o + m`` nonzeros (a diagonal from the labels, a 2 x 2 block per
  comparison); it is held as those numbers (:class:`Curvature`), so ``W L`` costs
  ``O(n^2)`` and :math:`H = I + L^\top (W L)` one matrix product.
- Between factorisations of ``H`` the solver takes *chord* steps with the last factor while
  they contract fast (``O(n^2)`` each; :func:`newton_solve`), and it ends with ``H``
  factorised at the MAP, which the Laplace state needs anyway.
- After new feedback, the factor of ``K`` is extended by the new rows
  (:func:`extend_cholesky`) and the Hessian at the warm start is the old factor updated by
  the new observations (:func:`bordered_metric`): both ``O(n^2)``, no ``O(n^3)`` work before
  the last factorisation.
- The predictive matrix ``M`` is built on first use (:class:`LaplaceState`), so the many
  solves of a hyperparameter fit never pay for it.

Everything here is a plain function of tensors so that the same code serves the model
(without autograd) and the evidence (with autograd, one differentiable Newton step from
the detached MAP carries the implicit derivative of the MAP).
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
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
        and :math:`W = -\nabla^2 \log p` (``n x n`` dense: a diagonal from the ordinal
        labels plus a ``[[1, -1], [-1, 1]]`` block per comparison; see
        :func:`likelihood_curvature` for the parts).
    """
    total, g, curvature = likelihood_curvature(f, data, ordinal, preference)
    return total, g, curvature.dense()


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


@dataclass(frozen=True)
class Curvature:
    r"""The negated Hessian :math:`W` of the log-likelihood, held as its per-datum parts.

    .. math::
        W = \sum_i w^o_i\, e_{j_i} e_{j_i}^\top
            + \sum_p w^p_p\, (e_{a_p} - e_{b_p})(e_{a_p} - e_{b_p})^\top

    over labels ``i`` of datapoints :math:`j_i` and comparisons ``p`` of winner :math:`a_p`
    and loser :math:`b_p`: about ``n_o + m`` numbers instead of ``n^2``. Products with ``W``
    cost ``O((n_o + m) k)`` for ``n x k`` operands instead of ``O(n^2 k)``; they are
    differentiable in the parts (the evidence uses them with autograd).

    Attributes:
        num_datapoints: ``n``.
        ordinal_indices: ``n_o`` datapoints of the labels.
        ordinal: ``n_o`` label curvatures :math:`w^o`.
        comparisons: ``m x 2`` ``[winner, loser]`` rows.
        preference: ``m`` comparison curvatures :math:`w^p`.
    """

    num_datapoints: int
    ordinal_indices: Tensor
    ordinal: Tensor
    comparisons: Tensor
    preference: Tensor

    def matmul(self, X: Tensor) -> Tensor:
        """``W @ X`` for ``X`` of shape ``n`` or ``n x k``."""
        out = torch.zeros_like(X)
        w_o, w_p = (self.ordinal, self.preference) if X.dim() == 1 else (self.ordinal[:, None], self.preference[:, None])
        if self.ordinal_indices.numel():
            out = out.index_add(0, self.ordinal_indices, w_o * X[self.ordinal_indices])
        if self.comparisons.numel():
            win, los = self.comparisons[:, 0], self.comparisons[:, 1]
            t = w_p * (X[win] - X[los])
            out = out.index_add(0, win, t).index_add(0, los, -t)
        return out

    def dense(self) -> Tensor:
        """``W`` as a dense ``n x n`` tensor."""
        like = self.ordinal.new_zeros(self.num_datapoints)
        return assemble_hessian(like, self.ordinal_indices, self.ordinal, self.comparisons, self.preference)

    def has_negative(self) -> bool:
        """Whether some per-datum curvature is negative (a likelihood that is not log-concave there)."""
        return bool((self.ordinal < 0).any() or (self.preference < 0).any())

    def damped(self) -> Curvature:
        """The same with negative per-datum curvatures set to 0 (positive semidefinite)."""
        return Curvature(
            self.num_datapoints, self.ordinal_indices, self.ordinal.clamp_min(0.0), self.comparisons,
            self.preference.clamp_min(0.0),
        )

    def tail(self, num_ordinal: int, num_comparisons: int) -> Curvature:
        """The parts of the labels after the first ``num_ordinal`` and comparisons after ``num_comparisons``."""
        return Curvature(
            self.num_datapoints, self.ordinal_indices[num_ordinal:], self.ordinal[num_ordinal:],
            self.comparisons[num_comparisons:], self.preference[num_comparisons:],
        )

    def root_columns(self, L: Tensor) -> Tensor:
        r"""``L^T R`` for the factor :math:`W = R R^\top` (``n x (n_o + m)``; parts must be >= 0)."""
        rows = [self.ordinal.sqrt()[:, None] * L[self.ordinal_indices]]
        if self.comparisons.numel():
            win, los = self.comparisons[:, 0], self.comparisons[:, 1]
            rows.append(self.preference.sqrt()[:, None] * (L[win] - L[los]))
        return torch.cat(rows).T


def likelihood_curvature(
    f: Tensor, data: Feedback, ordinal: OrdinalLikelihoodLike, preference: PreferenceLikelihoodLike
) -> tuple[Tensor, Tensor, Curvature]:
    r"""Log-likelihood, gradient and :class:`Curvature` at ``f`` (differentiable).

    As :func:`likelihood_derivatives`, with ``W`` in its per-datum parts.
    """
    d_o = w_o = d_p = w_p = f.new_zeros(0)
    total = f.new_zeros(())
    if data.ordinal_indices.numel():
        lp, d_o, w_o = ordinal_derivatives(ordinal, f[data.ordinal_indices], data.ordinal_labels)
        total = total + lp.sum()
    if data.comparisons.numel():
        c = data.comparisons
        lp, d_p, w_p = preference_derivatives(preference, f[c[:, 0]] - f[c[:, 1]])
        total = total + lp.sum()
    g = assemble_gradient(f, data.ordinal_indices, d_o, data.comparisons, d_p)
    return total, g, Curvature(f.shape[-1], data.ordinal_indices, w_o, data.comparisons, w_p)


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

    def curvature(self, w: tuple[Tensor, Tensor]) -> Curvature:
        """``W`` from its per-datum parts (a :class:`Curvature`)."""
        return Curvature(self.n, self.idx, w[0], self.comparisons, w[1])


# ---------------------------------------------------------------------------- step metrics
class _Metric:
    """A positive definite matrix ``P`` with a solver: the matrix of a Newton-type step ``-P^{-1} grad``.

    ``exact`` says that ``P`` is the Hessian at the point it was built for; ``C`` is its
    Cholesky factor when it has one (only a factor may serve the Laplace state).
    """

    exact: bool = False
    C: Tensor | None = None
    curvature: Curvature | None = None

    def solve(self, r: Tensor) -> Tensor:  # pragma: no cover - interface
        raise NotImplementedError


class _CholeskyMetric(_Metric):
    """``P = C C^T``."""

    def __init__(self, C: Tensor, exact: bool, curvature: Curvature | None) -> None:
        self.C, self.exact, self.curvature = C, exact, curvature

    def solve(self, r: Tensor) -> Tensor:
        return torch.cholesky_solve(r.unsqueeze(-1), self.C).squeeze(-1)


class _BorderedMetric(_Metric):
    r"""``P = blockdiag(C_0 C_0^T, I) + V V^T`` solved by Woodbury in ``O(n^2 k)``.

    With ``B = blockdiag(C_0 C_0^T, I)`` and ``S = I_k + V^T B^{-1} V``:
    :math:`P^{-1} r = B^{-1} r - B^{-1} V S^{-1} V^\top B^{-1} r`.
    """

    def __init__(self, C0: Tensor, V: Tensor, exact: bool) -> None:
        self.C0, self.exact = C0, exact
        self.n0 = C0.shape[-1]
        self.BV = self._solve_B(V)
        S = V.T @ self.BV
        S.diagonal().add_(1.0)
        self.S = torch.linalg.cholesky(S)

    def _solve_B(self, r: Tensor) -> Tensor:
        top = r[: self.n0]
        top = torch.cholesky_solve(top if r.dim() == 2 else top.unsqueeze(-1), self.C0)
        return torch.cat([top if r.dim() == 2 else top.squeeze(-1), r[self.n0 :]])

    def solve(self, r: Tensor) -> Tensor:
        y = self._solve_B(r)
        return y - self.BV @ torch.cholesky_solve((self.BV.T @ r).unsqueeze(-1), self.S).squeeze(-1)


def bordered_metric(C0: Tensor, num_ordinal: int, num_comparisons: int):
    r"""The exact Hessian at the warm start of a model with more data, from the old factor.

    A model with ``n_0`` datapoints solved to its MAP :math:`\hat v_0` has the Cholesky
    factor ``C_0`` of :math:`H_0 = I + L_0^\top W_0 L_0`. After new datapoints (appended:
    ``L = [[L_0, 0], [L_{10}, L_{11}]]``) and new labels and comparisons (appended to the
    feedback), start at :math:`v = (\hat v_0, 0)` (the GP conditional mean at the new
    datapoints). The old observations involve only old datapoints, whose utilities are
    unchanged, so their curvature is :math:`W_0` again and the Hessian there is

    .. math::
        H = \mathrm{blockdiag}(H_0, I) + L^\top W_{\mathrm{new}} L
          = \mathrm{blockdiag}(C_0 C_0^\top, I) + V V^\top, \qquad V = L^\top R,

    with :math:`W_{\mathrm{new}} = R R^\top` from the ``k`` new observations: a rank-``k``
    update solved in ``O(n^2 k)`` (:class:`_BorderedMetric`), no ``O(n^3)`` factorisation.
    Negative new curvatures (a likelihood that is not log-concave) are set to 0, and the
    metric is then marked inexact.

    Returns:
        A function of ``(L, curvature at the warm start)`` giving the metric, for
        :func:`newton_solve`'s ``initial_metric``.
    """

    def make(L: Tensor, curvature: Curvature) -> _Metric:
        new = curvature.tail(num_ordinal, num_comparisons)
        exact = not new.has_negative()
        V = new.damped().root_columns(L)
        return _BorderedMetric(C0, V, exact)

    return make


def _factorize(L: Tensor, curvature: Curvature) -> _CholeskyMetric:
    r"""The Cholesky factor of :math:`H = I + L^\top W L` (``W L`` from the parts in ``O(n^2)``).

    Log-concave likelihoods have :math:`W \succeq 0`, so :math:`H \succeq I`. Where a
    likelihood is not log-concave (negative curvature in a heavy tail) ``H`` may be
    indefinite away from the MAP; the step then uses ``W`` with its negative per-datum
    curvatures set to 0 (a positive definite metric, so still a descent direction for the
    line search), and the metric is marked inexact.
    """
    H = L.T @ curvature.matmul(L)
    H.diagonal().add_(1.0)
    C, info = torch.linalg.cholesky_ex(H)
    if info.item() == 0:
        return _CholeskyMetric(C, True, curvature)
    if not curvature.has_negative():
        torch.linalg.cholesky(H)  # not the curvature's sign: torch's own error, as without damping
    H = L.T @ curvature.damped().matmul(L)
    H.diagonal().add_(1.0)
    return _CholeskyMetric(torch.linalg.cholesky(H), False, None)


# ---------------------------------------------------------------------------- the solver
@dataclass
class NewtonResult:
    """Outcome of :func:`newton_solve`.

    Attributes:
        v: ``n`` whitened MAP.
        converged: Whether the step tolerance was met.
        iterations: Steps taken (Newton and chord steps, each with a line search).
        objective: :math:`\\psi(v)`.
        C: Cholesky factor of :math:`H = I + L^\\top W L` at ``v`` when the solver ended on one.
        curvature: The :class:`Curvature` at ``v`` that ``C`` factorises.
        factorizations: ``O(n^3)`` factorisations of ``H`` made.
    """

    v: Tensor
    converged: bool
    iterations: int
    objective: float
    C: Tensor | None = None
    curvature: Curvature | None = None
    factorizations: int = 0

    @property
    def W(self) -> Tensor | None:
        """Dense ``W`` at ``v`` (with ``C``), or ``None``."""
        return None if self.curvature is None else self.curvature.dense()


#: A chord step (reusing the last factorisation) is kept while each step is at most this
#: fraction of the previous one; otherwise ``H`` is factorised afresh at the current point.
CHORD_CONTRACTION = 0.25
#: Below this many datapoints a factorisation costs about what a chord step does (both are
#: dominated by per-operation overhead), so every step is a Newton step, which needs fewer.
CHORD_MIN_DATAPOINTS = 128


def newton_solve(
    L: Tensor,
    data: Feedback,
    ordinal: OrdinalLikelihoodLike,
    preference: PreferenceLikelihoodLike,
    v0: Tensor,
    *,
    tolerance: float | None = None,
    max_iterations: int = 100,
    initial_metric: Callable[[Tensor, Curvature], _Metric] | None = None,
    prior_mean: Tensor | None = None,
) -> NewtonResult:
    r"""Minimise :math:`\psi(v) = \frac12 v^\top v - \log p(\mathcal D \mid m + L v)` by Newton's method.

    Each step solves :math:`P \Delta = -(v - L^\top g)` and backtracks from the full step
    until the Armijo condition holds. ``P`` is the Hessian :math:`H = I + L^\top W L`
    (Cholesky, ``O(n^3)``) where it was last factorised: a Newton step right after a
    factorisation, a *chord* step (``O(n^2)``) after it, kept while the steps shrink by
    :data:`CHORD_CONTRACTION` or faster (near the MAP, ``W`` hardly changes). ``W L`` is
    formed from the ``~n_o + m`` per-datum curvatures (:class:`Curvature`) in ``O(n^2)``.

    Converged when the largest entry of the exact Newton step -- with ``H`` factorised at
    the current point -- is below ``tolerance`` (the step bounds the distance to the
    optimum in whitened coordinates, since :math:`H \succeq I`), or when a step below
    ``sqrt(tolerance)`` changes the objective only by rounding (the quadratic convergence of
    Newton's method puts the next step below ``tolerance``). Hence the result does not
    depend on how many chord steps were taken, and it ends with the factor of ``H`` at the
    MAP that the Laplace state needs.

    Args:
        L: ``n x n`` lower Cholesky factor of the prior covariance at the datapoints.
        data: The feedback.
        ordinal: The ordinal likelihood.
        preference: The preference likelihood.
        v0: ``n`` starting point (whitened).
        tolerance: Step tolerance; default :func:`default_tolerance` of the dtype.
        max_iterations: Factorisations of ``H`` (Newton iterations) before giving up; chord
            steps in between are limited to ``20 * max_iterations`` in all.
        initial_metric: Optional ``(L, curvature at v0) -> metric`` for the first step
            (:func:`bordered_metric`: the exact Hessian at a warm start without an
            ``O(n^3)`` factorisation).
        prior_mean: ``n`` prior mean :math:`m` of the utility at the datapoints (``None``:
            zero). The utility is :math:`f = m + L v`; ``v`` stays the whitened deviation
            from the prior mean, so the gradient, the Hessian and every warm start are
            unchanged in form.

    Returns:
        A :class:`NewtonResult`. Non-convergence is reported there *and* by a
        :class:`LaplaceConvergenceWarning`; it is never silent.
    """
    with torch.no_grad():
        return _newton_solve(L, data, ordinal, preference, v0, tolerance, max_iterations, initial_metric, prior_mean)


def _newton_solve(L, data, ordinal, preference, v0, tolerance, max_iterations, initial_metric,
                  prior_mean=None) -> NewtonResult:
    tol = default_tolerance(L.dtype) if tolerance is None else tolerance
    n = L.shape[-1]
    v = v0.clone()
    if n == 0:
        return NewtonResult(v=v, converged=True, iterations=0, objective=0.0)
    frozen = _FrozenLikelihood(data, ordinal, preference, L)
    lik = frozen if prior_mean is None else (lambda f: frozen(prior_mean + f))
    eps = torch.finfo(L.dtype).eps
    log_lik, g, w = lik(L @ v)
    psi = 0.5 * v.dot(v) - log_lik
    metric = None if initial_metric is None else initial_metric(L, frozen.curvature(w))
    fresh = metric is not None  # the metric was built at the current v
    factorizations, steps = 0, 0
    last_size = last_newton = step_size = math.inf
    # Polishing: once the objective stops changing representably (the rounding floor of
    # psi, reached while the step is still above a tight tolerance), take full steps
    # without the line search (chord steps while they contract, else Newton steps) until
    # the Newton step is below the tolerance or stops shrinking.
    polishing = False
    while True:
        grad = v - L.T @ g
        if metric is None:
            if factorizations == max_iterations:
                break
            metric, fresh = _factorize(L, frozen.curvature(w)), True
            factorizations += 1
        step = -metric.solve(grad)
        step_size = step.abs().max().item()
        newton = fresh and metric.exact and metric.C is not None
        floor = polishing and newton and step_size > 0.5 * last_newton
        if step_size <= tol or floor:
            if newton:
                return _result(v, True, steps, psi, metric, factorizations)
            if fresh and metric.C is not None:
                # damped at the optimum: the Laplace state factorises the exact H (and says if it cannot)
                return _result(v, True, steps, psi, None, factorizations)
            metric = None  # confirm with H factorised here
            continue
        if newton:
            last_newton = step_size
        if not fresh and step_size > CHORD_CONTRACTION * last_size:
            metric = None  # the chord contracts too slowly: factorise here
            continue
        if steps == 20 * max_iterations:
            break
        steps += 1
        slope = grad.dot(step).item()  # negative: the metric is positive definite
        rounding = 64 * eps * max(1.0, abs(psi.item()))
        small = step_size <= tol**0.5
        t = 1.0
        while True:
            v_new = v + t * step
            log_lik_new, g_new, w_new = lik(L @ v_new)
            psi_new = 0.5 * v_new.dot(v_new) - log_lik_new
            if torch.isfinite(psi_new) and psi_new.item() <= psi.item() + 1e-4 * t * slope:
                break
            if t == 1.0 and small and torch.isfinite(psi_new) and psi_new.item() <= psi.item() + rounding:
                polishing = True  # a small full step within rounding of psi: the floor
                break
            t *= 0.5
            if t * step_size <= eps * (1.0 + v.abs().max().item()):
                t = 0.0
                break
        if t == 0.0:  # no decrease representable along a descent direction
            if not newton:
                metric = None  # retry with a Newton step
                continue
            if step_size > tol**0.5:
                _warn(factorizations, step_size, tol)
                return _result(v, False, steps, psi, None, factorizations)
            polishing = True  # the rounding floor of psi with a small step: polish
            continue
        # A small step that changes psi only by rounding: psi can no longer tell better
        # points from worse ones, so continue by full steps.
        if (psi - psi_new).item() <= rounding and small:
            polishing = True
        v, psi, g, w = v_new, psi_new, g_new, w_new
        last_size, fresh = step_size, False
        if n < CHORD_MIN_DATAPOINTS:
            metric = None
    _warn(factorizations, step_size, tol)
    return _result(v, False, steps, psi, None, factorizations)


def _result(v, converged, iterations, psi, metric, factorizations) -> NewtonResult:
    exact = metric is not None and metric.exact and metric.C is not None
    return NewtonResult(
        v=v, converged=converged, iterations=iterations, objective=psi.item(),
        C=metric.C if exact else None, curvature=metric.curvature if exact else None,
        factorizations=factorizations,
    )


def _warn(iterations: int, step_size: float, tol: float) -> None:
    warnings.warn(
        f"Laplace MAP (Newton) did not converge after {iterations} iterations: the last "
        f"whitened step was {step_size:.3g} > tolerance {tol:.3g}. The posterior "
        "may be inaccurate; check the data and hyperparameters (e.g. extremely small noise).",
        LaplaceConvergenceWarning,
        stacklevel=4,
    )


# ---------------------------------------------------------------------------- the state
@dataclass
class LaplaceState:
    r"""Everything prediction needs, computed once per (data, hyperparameters).

    Attributes:
        L: ``n x n`` Cholesky factor of the prior covariance at the datapoints.
        v: ``n`` whitened MAP, :math:`\hat f = L v`.
        f: ``n`` MAP of the utility at the datapoints.
        C: ``n x n`` Cholesky factor of :math:`H = I + L^\top W L`.
        alpha: ``n``, :math:`K^{-1} (\hat f - m) = L^{-\top} v` (predictive mean weights; ``m``
            the prior mean, zero by default).
        result: The :class:`NewtonResult`.
        curvature: :math:`W` at the MAP in its per-datum parts (:class:`Curvature`).
        exact_prior_factor: Whether ``L`` factorises ``K`` without added jitter.

    ``W`` (dense) and ``M`` are computed on first use and kept: a hyperparameter fit
    solves the MAP many times and never predicts.
    """

    L: Tensor
    v: Tensor
    f: Tensor
    C: Tensor
    alpha: Tensor
    result: NewtonResult
    curvature: Curvature
    exact_prior_factor: bool = True

    @functools.cached_property
    def W(self) -> Tensor:
        """``n x n`` negated Hessian of the log-likelihood at the MAP (dense)."""
        return self.curvature.dense()

    @functools.cached_property
    def M(self) -> Tensor:
        r"""``n x n``, :math:`(K + W^{-1})^{-1} = W - D^\top D`, :math:`D = C^{-1} L^\top W`.

        The predictive covariance correction; no inverse of ``K`` or ``W`` is formed
        (``W`` may be singular). ``L^T W = (W L)^T`` comes from the parts in ``O(n^2)``, so
        ``M`` costs one triangular solve and one product, ``3 n^3`` flops.
        """
        with torch.no_grad():
            D = torch.linalg.solve_triangular(self.C, self.curvature.matmul(self.L).T, upper=False)
            M = self.W - D.T @ D
            return 0.5 * (M + M.T)


def cholesky(K: Tensor) -> Tensor:
    """Cholesky factor with GPyTorch's jitter retries (clear error if it still fails)."""
    return psd_safe_cholesky(K)


def prior_factor(K: Tensor) -> tuple[Tensor, bool]:
    """``(L, exact)``: the Cholesky factor of ``K``, and whether it needed no jitter (see :func:`cholesky`)."""
    L, info = torch.linalg.cholesky_ex(K)
    if info.item() == 0:
        return L, True
    return psd_safe_cholesky(K), False


def extend_cholesky(L0: Tensor, K10: Tensor, K11: Tensor) -> Tensor | None:
    r"""The Cholesky factor of ``[[K_00, K_10^T], [K_10, K_11]]`` from that of ``K_00 = L_0 L_0^T``.

    :math:`L_{10} = K_{10} L_0^{-\top}` and :math:`L_{11} = \mathrm{chol}(K_{11} - L_{10} L_{10}^\top)`:
    ``O(n^2 k)`` for ``k`` new rows. The same factor as a fresh Cholesky of the whole
    matrix (the algorithm computes the same quantities), to rounding.

    Returns:
        The ``(n + k) x (n + k)`` factor, or ``None`` when the Schur complement is not
        numerically positive definite (then factorise the whole matrix, with jitter).
    """
    n, k = L0.shape[-1], K11.shape[-1]
    L10 = torch.linalg.solve_triangular(L0, K10.T, upper=False).T
    L11, info = torch.linalg.cholesky_ex(K11 - L10 @ L10.T)
    if info.item() != 0:
        return None
    L = L0.new_zeros(n + k, n + k)
    L[:n, :n] = L0
    L[n:, :n] = L10
    L[n:, n:] = L11
    return L


def laplace_state(
    L: Tensor,
    data: Feedback,
    ordinal: OrdinalLikelihoodLike,
    preference: PreferenceLikelihoodLike,
    v0: Tensor,
    *,
    tolerance: float | None = None,
    max_iterations: int = 100,
    initial_metric: Callable[[Tensor, Curvature], _Metric] | None = None,
    exact_prior_factor: bool = True,
    prior_mean: Tensor | None = None,
) -> LaplaceState:
    """Solve for the MAP and assemble the :class:`LaplaceState` (no autograd).

    With ``prior_mean`` :math:`m` (``n``; ``None``: zero) the utility is :math:`f = m + L v`:
    the state's ``f`` is the MAP utility and ``alpha`` is :math:`K^{-1}(\hat f - m)`, the
    weights of the predictive mean's deviation from the prior mean.

    Raises:
        RuntimeError: If :math:`I + L^T W L` is not positive definite at the MAP found
            (possible only for a likelihood that is not log-concave).
    """
    with torch.no_grad():
        res = newton_solve(
            L, data, ordinal, preference, v0, tolerance=tolerance, max_iterations=max_iterations,
            initial_metric=initial_metric, prior_mean=prior_mean,
        )
        v = res.v
        f = L @ v if prior_mean is None else prior_mean + L @ v
        C, curvature = res.C, res.curvature
        if C is None:  # the solver stopped after a step: factorise at v
            frozen = _FrozenLikelihood(data, ordinal, preference, L)
            curvature = frozen.curvature(frozen(f)[2])
            metric = _factorize(L, curvature)
            if not metric.exact:
                raise RuntimeError(
                    "The Laplace approximation is undefined at the MAP found: I + L^T W L is "
                    "not positive definite there (the likelihood is not log-concave and its "
                    "curvature outweighs the prior's). Use a log-concave link or check the data."
                )
            C = metric.C
        alpha = torch.linalg.solve_triangular(L.T, v.unsqueeze(-1), upper=True).squeeze(-1)
    return LaplaceState(
        L=L, v=v, f=f, C=C, alpha=alpha, result=res, curvature=curvature, exact_prior_factor=exact_prior_factor
    )
