r"""The Laplace approximation over the datapoints: a batched torch Newton solver.

The likelihood touches the utility only at the ``n`` datapoints, so the whole posterior
is determined by the MAP there. With the prior covariance ``K = L L^T`` (``K`` includes
the utility-noise nugget) and whitened coordinates ``f = L v``, the negative log posterior
(up to a constant) is

.. math::
    \psi(v) = \tfrac12 v^\top v - \log p(\mathcal D \mid L v),

with gradient :math:`v - L^\top g` and Hessian :math:`H = I + L^\top W L \succeq I`, where
:math:`g = \nabla_f \log p` and :math:`W = -\nabla_f^2 \log p \succeq 0` (the built-in
likelihoods are log-concave, so the MAP is unique). A likelihood that is not log-concave
gets damped steps and a local MAP.

**Members.** Every function here takes an optional leading batch dimension ``K``: ``K``
problems on the same feedback with their own hyperparameters (a fully Bayesian model's
members, :mod:`roial_torch.models.fully_bayesian`), solved by one vectorised Newton
iteration in which each member has its own step, line search and convergence test. The
prior factor ``L`` may be shared (``n x n``, when the kernel and the nugget are the same for
every member) or per member (``K x n x n``); the likelihoods' hyperparameters have the batch
shape ``K`` or none (shared). Without a batch dimension everything is as for one model.

**The line search** (:func:`_line_search`) minimises :math:`\phi(t) = \psi(v + t\Delta)` along
the Newton direction :math:`\Delta` to a strong-Wolfe tolerance from its derivatives
(:math:`\phi'(t) = (v + t\Delta)^\top\Delta - g^\top L\Delta`, :math:`\phi''(t) = \Delta^\top
\Delta + (L\Delta)^\top W (L\Delta)`, ``O(n_o + m)`` each once :math:`L\Delta` is known): it
takes the full step whenever that is nearly optimal along :math:`\Delta` (every step of the
quadratic phase), and otherwise brackets the minimiser (expanding beyond ``t = 1`` when the
step is too short, contracting geometrically when it overshoots) and refines it by
safeguarded Newton steps in ``t``. A backtracking (Armijo) search, which only ever shortens
the step by halves, fails where the logistic link is far in its tails: with a small
:math:`c_o` against the distance to the thresholds (sampled hyperparameters far in the
posterior's tails, :math:`|b - f| / c_o \gtrsim 40`), the log-likelihood is linear to
rounding on the wrong side of a threshold (its curvature underflows to 0), ``H`` is the
prior's alone, and the Newton step overshoots every threshold it should stop at by orders of
magnitude; halving from the full step then moves each iteration only to the first threshold
crossed, and 100 iterations were not enough (``docs/hyperparameter-posterior.md``, "The
Laplace solve in the tails"). Minimising along the direction instead crosses every
threshold the minimiser lies beyond and stops at the one it lies on.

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


# ---------------------------------------------------------------------------- batched algebra
def matvec(A: Tensor, x: Tensor) -> Tensor:
    """``A x`` for ``[K] x n x n`` (or a shared ``n x n``) ``A`` and ``[K] x n`` (or ``n``) ``x``."""
    if A.dim() == 2:
        return A @ x if x.dim() == 1 else x @ A.T
    return (A @ x.unsqueeze(-1)).squeeze(-1)


def tmatvec(A: Tensor, x: Tensor) -> Tensor:
    """``A^T x``, shapes as :func:`matvec`."""
    if A.dim() == 2:
        return A.T @ x if x.dim() == 1 else x @ A
    return (A.transpose(-1, -2) @ x.unsqueeze(-1)).squeeze(-1)


def _dot(x: Tensor, y: Tensor) -> Tensor:
    """Inner products over the last dimension (``[K]``)."""
    return x.dot(y) if x.dim() == 1 and y.dim() == 1 else (x * y).sum(-1)


def log_likelihood(
    f: Tensor, data: Feedback, ordinal: OrdinalLikelihoodLike, preference: PreferenceLikelihoodLike
) -> Tensor:
    r"""Total :math:`\log p(\mathcal D \mid f)` (differentiable in ``f`` and the likelihoods).

    ``f`` is ``[K] x n``; the result is ``[K]`` (members' totals, broadcast with the
    likelihoods' batch shape).
    """
    total = f.new_zeros(f.shape[:-1])
    if data.ordinal_indices.numel():
        total = total + ordinal.log_likelihood(f[..., data.ordinal_indices], data.ordinal_labels).sum(-1)
    if data.comparisons.numel():
        diff = f[..., data.comparisons[:, 0]] - f[..., data.comparisons[:, 1]]
        total = total + preference.log_likelihood(diff).sum(-1)
    return total


def likelihood_derivatives(
    f: Tensor, data: Feedback, ordinal: OrdinalLikelihoodLike, preference: PreferenceLikelihoodLike
) -> tuple[Tensor, Tensor, Tensor]:
    r"""Log-likelihood, gradient and negated Hessian at ``f`` (differentiable).

    Each likelihood's ``derivatives`` where it has them, else automatic differentiation
    (:mod:`roial_torch.likelihoods.protocol`).

    Args:
        f: ``[K] x n`` utilities at the datapoints.

    Returns:
        ``(log_lik, g, W)``: the total log-likelihood (``[K]``), its gradient ``g``
        (``[K] x n``) and :math:`W = -\nabla^2 \log p` (``[K] x n x n`` dense: a diagonal from
        the ordinal labels plus a ``[[1, -1], [-1, 1]]`` block per comparison; see
        :func:`likelihood_curvature` for the parts).
    """
    total, g, curvature = likelihood_curvature(f, data, ordinal, preference)
    return total, g, curvature.dense()


def _broadcast(*shapes: torch.Size) -> torch.Size:
    """The broadcast of batch shapes (``torch.broadcast_shapes`` without its slow first import)."""
    first = shapes[0]
    if all(shape == first for shape in shapes):
        return torch.Size(first)
    out: list[int] = []
    for shape in shapes:
        for i, size in enumerate(reversed(shape)):
            if i == len(out):
                out.append(size)
            elif out[i] == 1:
                out[i] = size
            elif size not in (1, out[i]):
                raise RuntimeError(f"shapes {[tuple(s) for s in shapes]} do not broadcast.")
    return torch.Size(reversed(out))


def _batch(*parts: Tensor) -> torch.Size:
    return _broadcast(*(p.shape[:-1] for p in parts))


def _expand(x: Tensor, *shape: int) -> Tensor:
    """``x.expand(*shape)``, or ``x`` itself when it has that shape already (the common case)."""
    return x if x.shape == shape else x.expand(*shape)


def assemble_gradient(f: Tensor, idx: Tensor, d_o: Tensor, comparisons: Tensor, d_p: Tensor) -> Tensor:
    """``[K] x n`` gradient from per-label parts ``d_o`` and per-comparison parts ``d_p`` (winner +, loser -)."""
    batch = _batch(f, d_o, d_p)
    g = f.new_zeros(*batch, f.shape[-1])
    if idx.numel():
        g = g.index_add(-1, idx, _expand(d_o, *batch, d_o.shape[-1]))
    if comparisons.numel():
        d_p = _expand(d_p, *batch, d_p.shape[-1])
        g = g.index_add(-1, comparisons[:, 0], d_p).index_add(-1, comparisons[:, 1], -d_p)
    return g


def assemble_hessian(f: Tensor, idx: Tensor, w_o: Tensor, comparisons: Tensor, w_p: Tensor) -> Tensor:
    """Dense ``[K] x n x n`` ``W``: ``w_o`` on the labelled diagonal, ``w_p [[1, -1], [-1, 1]]`` per comparison."""
    n = f.shape[-1]
    batch = _batch(f, w_o, w_p)
    W = f.new_zeros(*batch, n * n)  # row-major: entry (i, j) at i * n + j
    if idx.numel():
        W = W.index_add(-1, idx * (n + 1), w_o.expand(*batch, -1))
    if comparisons.numel():
        win, los = comparisons[:, 0], comparisons[:, 1]
        at = torch.cat([win * (n + 1), los * (n + 1), win * n + los, los * n + win])
        w_p = w_p.expand(*batch, -1)
        W = W.index_add(-1, at, torch.cat([w_p, w_p, -w_p, -w_p], -1))
    return W.reshape(*batch, n, n)


@dataclass(frozen=True)
class Curvature:
    r"""The negated Hessian :math:`W` of the log-likelihood, held as its per-datum parts.

    .. math::
        W = \sum_i w^o_i\, e_{j_i} e_{j_i}^\top
            + \sum_p w^p_p\, (e_{a_p} - e_{b_p})(e_{a_p} - e_{b_p})^\top

    over labels ``i`` of datapoints :math:`j_i` and comparisons ``p`` of winner :math:`a_p`
    and loser :math:`b_p`: about ``n_o + m`` numbers instead of ``n^2``. Products with ``W``
    cost ``O((n_o + m) k)`` for ``n x k`` operands instead of ``O(n^2 k)``; they are
    differentiable in the parts (the evidence uses them with autograd). The parts may have a
    leading batch dimension ``K`` (one ``W`` per member).

    Attributes:
        num_datapoints: ``n``.
        ordinal_indices: ``n_o`` datapoints of the labels.
        ordinal: ``[K] x n_o`` label curvatures :math:`w^o`.
        comparisons: ``m x 2`` ``[winner, loser]`` rows.
        preference: ``[K] x m`` comparison curvatures :math:`w^p`.
    """

    num_datapoints: int
    ordinal_indices: Tensor
    ordinal: Tensor
    comparisons: Tensor
    preference: Tensor

    @property
    def batch_shape(self) -> torch.Size:
        """The members' batch shape (empty for one ``W``)."""
        return _batch(self.ordinal, self.preference)

    def matmul(self, X: Tensor) -> Tensor:
        """``W @ X`` for ``X`` of shape ``[K] x n x k`` (or an ``n`` vector of an unbatched ``W``)."""
        if X.dim() == 1:
            return self.mv(X)
        batch = _broadcast(self.batch_shape, X.shape[:-2])
        out = X.new_zeros(*batch, *X.shape[-2:])
        if self.ordinal_indices.numel():
            part = self.ordinal.unsqueeze(-1) * X[..., self.ordinal_indices, :]
            out = out.index_add(-2, self.ordinal_indices, _expand(part, *batch, *part.shape[-2:]))
        if self.comparisons.numel():
            win, los = self.comparisons[:, 0], self.comparisons[:, 1]
            t = self.preference.unsqueeze(-1) * (X[..., win, :] - X[..., los, :])
            t = _expand(t, *batch, *t.shape[-2:])
            out = out.index_add(-2, win, t).index_add(-2, los, -t)
        return out

    def mv(self, x: Tensor) -> Tensor:
        """``W x`` for ``[K] x n`` vectors ``x``."""
        batch = _broadcast(self.batch_shape, x.shape[:-1])
        out = x.new_zeros(*batch, x.shape[-1])
        if self.ordinal_indices.numel():
            part = self.ordinal * x[..., self.ordinal_indices]
            out = out.index_add(-1, self.ordinal_indices, part.expand(*batch, -1))
        if self.comparisons.numel():
            win, los = self.comparisons[:, 0], self.comparisons[:, 1]
            t = (self.preference * (x[..., win] - x[..., los])).expand(*batch, -1)
            out = out.index_add(-1, win, t).index_add(-1, los, -t)
        return out

    def quad(self, x: Tensor) -> Tensor:
        r""":math:`x^\top W x` for ``[K] x n`` vectors (``[K]``), in ``O(n_o + m)``."""
        total = (self.ordinal * x[..., self.ordinal_indices] ** 2).sum(-1)
        if self.comparisons.numel():
            diff = x[..., self.comparisons[:, 0]] - x[..., self.comparisons[:, 1]]
            total = total + (self.preference * diff * diff).sum(-1)
        return total

    def dense(self) -> Tensor:
        """``W`` as a dense ``[K] x n x n`` tensor."""
        like = self.ordinal.new_zeros(self.num_datapoints)
        return assemble_hessian(like, self.ordinal_indices, self.ordinal, self.comparisons, self.preference)

    def has_negative(self) -> bool:
        """Whether some per-datum curvature is negative (a likelihood that is not log-concave there)."""
        return bool((self.ordinal < 0).any() or (self.preference < 0).any())

    def negative(self) -> Tensor:
        """Per member (``batch_shape``): whether some per-datum curvature is negative."""
        neg = (self.ordinal < 0).any(-1) if self.ordinal.shape[-1] else self.ordinal.new_zeros(self.ordinal.shape[:-1], dtype=torch.bool)
        if self.preference.shape[-1]:
            neg = neg | (self.preference < 0).any(-1)
        return neg.expand(self.batch_shape)

    def damped(self) -> Curvature:
        """The same with negative per-datum curvatures set to 0 (positive semidefinite)."""
        return Curvature(
            self.num_datapoints, self.ordinal_indices, self.ordinal.clamp_min(0.0), self.comparisons,
            self.preference.clamp_min(0.0),
        )

    def select(self, index: Tensor) -> Curvature:
        """The members ``index`` (along the batch dimension)."""
        batch = self.batch_shape
        return Curvature(
            self.num_datapoints, self.ordinal_indices, self.ordinal.expand(*batch, -1)[index], self.comparisons,
            self.preference.expand(*batch, -1)[index],
        )

    def tail(self, num_ordinal: int, num_comparisons: int) -> Curvature:
        """The parts of the labels after the first ``num_ordinal`` and comparisons after ``num_comparisons``."""
        return Curvature(
            self.num_datapoints, self.ordinal_indices[num_ordinal:], self.ordinal[..., num_ordinal:],
            self.comparisons[num_comparisons:], self.preference[..., num_comparisons:],
        )

    def root_columns(self, L: Tensor) -> Tensor:
        r"""``L^T R`` for the factor :math:`W = R R^\top` (``[K] x n x (n_o + m)``; parts must be >= 0)."""
        batch = _broadcast(self.batch_shape, L.shape[:-2])
        rows = [self.ordinal.sqrt().unsqueeze(-1) * L[..., self.ordinal_indices, :]]
        if self.comparisons.numel():
            win, los = self.comparisons[:, 0], self.comparisons[:, 1]
            rows.append(self.preference.sqrt().unsqueeze(-1) * (L[..., win, :] - L[..., los, :]))
        return torch.cat([r.expand(*batch, -1, -1) for r in rows], -2).transpose(-1, -2)


def likelihood_curvature(
    f: Tensor, data: Feedback, ordinal: OrdinalLikelihoodLike, preference: PreferenceLikelihoodLike
) -> tuple[Tensor, Tensor, Curvature]:
    r"""Log-likelihood, gradient and :class:`Curvature` at ``[K] x n`` utilities ``f`` (differentiable).

    As :func:`likelihood_derivatives`, with ``W`` in its per-datum parts.
    """
    d_o = w_o = d_p = w_p = f.new_zeros(*f.shape[:-1], 0)
    total = f.new_zeros(f.shape[:-1])
    if data.ordinal_indices.numel():
        lp, d_o, w_o = ordinal_derivatives(ordinal, f[..., data.ordinal_indices], data.ordinal_labels)
        total = total + lp.sum(-1)
    if data.comparisons.numel():
        c = data.comparisons
        lp, d_p, w_p = preference_derivatives(preference, f[..., c[:, 0]] - f[..., c[:, 1]])
        total = total + lp.sum(-1)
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
    protocol (:mod:`roial_torch.likelihoods.protocol`) at every call. Utilities are
    ``[K] x n``; the likelihoods' hyperparameters have the batch shape ``K`` or none.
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
            b = ordinal.thresholds.detach().to(**kw)
            inf = torch.full((*b.shape[:-1], 1), float("inf"), **kw)
            edges = torch.cat([-inf, b, inf], -1)
            self.upper = edges[..., data.ordinal_labels + 1]
            self.lower = edges[..., data.ordinal_labels]
            self.c_o = ordinal.noise.detach().to(**kw)  # [K] x 1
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
                self.log_width = torch.where(self.both, log1mexp(gap), torch.zeros_like(gap)).sum(-1)
        if self.has_preference:
            self.win, self.los = data.comparisons[:, 0], data.comparisons[:, 1]
        if self.has_preference and self.fast_p:
            self.c_p = preference.noise.detach().to(**kw)  # [K] x 1
            self.link_p = preference.link
        self.comparisons = data.comparisons

    def __call__(self, f: Tensor) -> tuple[Tensor, Tensor, tuple[Tensor, Tensor]]:
        """``(log_lik, g, (w_ordinal, w_preference))`` at ``[K] x n`` utilities ``f``."""
        total = f.new_zeros(f.shape[:-1])
        d_o = w_o = d_p = w_p = f.new_zeros(*f.shape[:-1], 0)
        if self.has_ordinal and not self.fast_o:
            lp, d_o, w_o = ordinal_derivatives(self.ordinal, f[..., self.idx], self.labels)
            total = total + lp.sum(-1)
        elif self.has_ordinal:
            fi = f[..., self.idx]
            if self.link_o == "logit":
                # log P = log s(a) + log s(-c) + log(1 - e^{c-a}); the last term is constant
                a = (self.upper_f - fi) / self.c_o
                c = (self.lower_f - fi) / self.c_o
                s_a = torch.where(self.has_upper, torch.sigmoid(a), torch.ones_like(a))
                s_c = torch.where(self.has_lower, torch.sigmoid(c), torch.zeros_like(c))
                lp = (logsigmoid(a) * self.has_upper).sum(-1) + (logsigmoid(-c) * self.has_lower).sum(-1)
                d, w = s_a + s_c - 1, s_a * (1 - s_a) + s_c * (1 - s_c)
                total = total + lp + self.log_width
            else:
                lp, d, w = cdf_interval_derivatives((self.upper - fi) / self.c_o, (self.lower - fi) / self.c_o, self.link_o)
                total = total + lp.sum(-1)
            d_o, w_o = d / self.c_o, w / (self.c_o * self.c_o)
        if self.has_preference and not self.fast_p:
            lp, d_p, w_p = preference_derivatives(self.preference, f[..., self.win] - f[..., self.los])
            total = total + lp.sum(-1)
        elif self.has_preference:
            z = (f[..., self.win] - f[..., self.los]) / self.c_p
            if self.link_p == "logit":
                s = torch.sigmoid(z)
                lp, d, w = logsigmoid(z), s - 1, s * (1 - s)
            else:
                lp, d, w = cdf_interval_derivatives(z, torch.full_like(z, float("-inf")), self.link_p)
            total = total + lp.sum(-1)
            d_p, w_p = -d / self.c_p, w / (self.c_p * self.c_p)
        g = assemble_gradient(f, self.idx, d_o, self.comparisons, d_p)
        return total, g, (w_o, w_p)

    def curvature(self, w: tuple[Tensor, Tensor]) -> Curvature:
        """``W`` from its per-datum parts (a :class:`Curvature`)."""
        return Curvature(self.n, self.idx, w[0], self.comparisons, w[1])


# ---------------------------------------------------------------------------- step metrics
def _hessian(L: Tensor, curvature: Curvature) -> Tensor:
    r""":math:`H = I + L^\top W L` (``[K] x n x n``; ``W L`` from the parts in ``O(n^2)``)."""
    WL = curvature.matmul(L)
    H = (L.T @ WL) if L.dim() == 2 else L.transpose(-1, -2) @ WL
    H.diagonal(dim1=-2, dim2=-1).add_(1.0)
    return H


def _factorize_batch(L: Tensor, curvature: Curvature) -> tuple[Tensor, Tensor]:
    r"""Cholesky factors of :math:`H = I + L^\top W L` per member, and which are exact.

    Log-concave likelihoods have :math:`W \succeq 0`, so :math:`H \succeq I`. Where a
    likelihood is not log-concave (negative curvature in a heavy tail) ``H`` may be
    indefinite away from the MAP; the step then uses ``W`` with its negative per-datum
    curvatures set to 0 (a positive definite metric, so still a descent direction for the
    line search), and the factor is marked inexact.

    Args:
        L: ``[K] x n x n`` (or shared ``n x n``) prior factor.
        curvature: ``W`` with the batch shape ``K`` (or none).

    Returns:
        ``(C, exact)``: ``[K] x n x n`` factors and a ``[K]`` boolean tensor.

    Raises:
        torch.linalg.LinAlgError: where ``H`` is not positive definite although ``W`` has no
            negative part (torch's own error, as without damping).
    """
    H = _hessian(L, curvature)
    C, info = torch.linalg.cholesky_ex(H)
    bad = info != 0
    if not bool(bad.any()):
        return C, torch.ones(info.shape, dtype=torch.bool, device=info.device)
    negative = curvature.negative().expand(bad.shape) if bad.dim() else curvature.negative()
    if bool((bad & ~negative).any()):
        torch.linalg.cholesky(H[bad & ~negative] if bad.dim() else H)  # torch's own error
    Hd = _hessian(L, curvature.damped())
    if bad.dim():
        C = torch.where(bad[:, None, None], torch.linalg.cholesky(torch.where(bad[:, None, None], Hd, H)), C)
    else:
        C = torch.linalg.cholesky(Hd)
    return C, ~bad


class _Metric:
    """A positive definite matrix ``P`` with a solver: the matrix of a Newton-type step ``-P^{-1} grad``.

    ``exact`` says that ``P`` is the Hessian at the point it was built for; ``C`` is its
    Cholesky factor when it has one (only a factor may serve the Laplace state).
    """

    exact: bool | Tensor = False
    C: Tensor | None = None
    curvature: Curvature | None = None

    def solve(self, r: Tensor) -> Tensor:  # pragma: no cover - interface
        raise NotImplementedError


class _CholeskyMetric(_Metric):
    """``P = C C^T`` (``C`` ``[K] x n x n``)."""

    def __init__(self, C: Tensor, exact: bool | Tensor, curvature: Curvature | None) -> None:
        self.C, self.exact, self.curvature = C, exact, curvature

    def solve(self, r: Tensor) -> Tensor:
        return torch.cholesky_solve(r.unsqueeze(-1), self.C).squeeze(-1)


class _BorderedMetric(_Metric):
    r"""``P = blockdiag(C_0 C_0^T, I) + V V^T`` solved by Woodbury in ``O(n^2 k)`` (per member).

    With ``B = blockdiag(C_0 C_0^T, I)`` and ``S = I_k + V^T B^{-1} V``:
    :math:`P^{-1} r = B^{-1} r - B^{-1} V S^{-1} V^\top B^{-1} r`.
    """

    def __init__(self, C0: Tensor, V: Tensor, exact: bool | Tensor) -> None:
        self.C0, self.exact = C0, exact
        self.n0 = C0.shape[-1]
        self.BV = self._solve_B(V)
        S = V.transpose(-1, -2) @ self.BV
        S.diagonal(dim1=-2, dim2=-1).add_(1.0)
        self.S = torch.linalg.cholesky(S)

    def _solve_B(self, R: Tensor) -> Tensor:
        top = torch.cholesky_solve(R[..., : self.n0, :], self.C0)
        rest = R[..., self.n0 :, :]
        return torch.cat([top, rest.expand(*top.shape[:-2], *rest.shape[-2:])], -2)

    def solve(self, r: Tensor) -> Tensor:
        y = self._solve_B(r.unsqueeze(-1))
        z = torch.cholesky_solve(self.BV.transpose(-1, -2) @ r.unsqueeze(-1), self.S)
        return (y - self.BV @ z).squeeze(-1)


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
    metric is then marked inexact (per member, for ``[K] x n0 x n0`` factors).

    Returns:
        A function of ``(L, curvature at the warm start)`` giving the metric, for
        :func:`newton_solve`'s ``initial_metric``.
    """

    def make(L: Tensor, curvature: Curvature) -> _Metric:
        new = curvature.tail(num_ordinal, num_comparisons)
        exact = ~new.negative()
        V = new.damped().root_columns(L)
        return _BorderedMetric(C0, V, exact)

    return make


def _factorize(L: Tensor, curvature: Curvature) -> _CholeskyMetric:
    r"""The factor of :math:`H = I + L^\top W L` at one point (:func:`_factorize_batch`), as a metric.

    ``exact`` is a ``bool`` for an unbatched ``W`` and a ``[K]`` tensor otherwise; a damped
    (inexact) metric keeps no curvature.
    """
    C, exact = _factorize_batch(L, curvature)
    if exact.dim() == 0:
        exact = bool(exact)
        return _CholeskyMetric(C, exact, curvature if exact else None)
    return _CholeskyMetric(C, exact, curvature)


# ---------------------------------------------------------------------------- the solver
@dataclass
class NewtonResult:
    """Outcome of :func:`newton_solve`.

    Without a batch dimension the fields are plain numbers; with one (``K`` members) they are
    ``K`` tensors, and ``factored`` says which members' ``C`` is the exact Hessian's factor.

    Attributes:
        v: ``[K] x n`` whitened MAP.
        converged: Whether the step tolerance was met (per member).
        iterations: Steps taken (Newton and chord steps, each with a line search).
        objective: :math:`\\psi(v)`.
        C: Cholesky factor of :math:`H = I + L^\\top W L` at ``v`` when the solver ended on one.
        curvature: The :class:`Curvature` at ``v`` that ``C`` factorises.
        factorizations: ``O(n^3)`` factorisations of ``H`` made.
        factored: ``K`` booleans (batched only): members whose ``C`` factorises ``H`` at ``v``.
    """

    v: Tensor
    converged: bool | Tensor
    iterations: int | Tensor
    objective: float | Tensor
    C: Tensor | None = None
    curvature: Curvature | None = None
    factorizations: int | Tensor = 0
    factored: Tensor | None = None

    @property
    def W(self) -> Tensor | None:
        """Dense ``W`` at ``v`` (with ``C``), or ``None``."""
        return None if self.curvature is None else self.curvature.dense()

    @property
    def all_converged(self) -> bool:
        """Whether every member converged."""
        return bool(torch.as_tensor(self.converged).all())


#: A chord step (reusing the last factorisation) is kept while each step is at most this
#: fraction of the previous one; otherwise ``H`` is factorised afresh at the current point.
CHORD_CONTRACTION = 0.25
#: Below this many datapoints a factorisation costs about what a chord step does (both are
#: dominated by per-operation overhead), so every step is a Newton step, which needs fewer.
CHORD_MIN_DATAPOINTS = 128
#: The line search's curvature condition once it searches: a step length ``t`` is taken when
#: :math:`|\phi'(t)| \le` this times :math:`|\phi'(0)|` (the strong Wolfe condition), so
#: a step that had to be searched for ends near the minimiser along its direction (where the
#: full step overshoots, the minimiser is where an observation reaches its threshold, and an
#: approximate one leaves the next Newton step to correct it: measured 40 against 300-900
#: iterations at 0.1 on the hard problems of tests/models/test_laplace.py).
LINE_SEARCH_CURVATURE = 0.01
#: The curvature condition of the full step, tried first: the usual Wolfe constant of Newton's
#: method, so that a full step with sufficient decrease is taken at once (one evaluation).
FULL_STEP_CURVATURE = 0.9
#: The Armijo constant of the sufficient decrease required where :math:`\phi'(t) > 0`.
LINE_SEARCH_DECREASE = 1e-4
#: Evaluations of :math:`\phi` and its derivatives per line search, once a decrease is found,
#: before it settles for the best point found (each costs ``O(n_o + m)``, not a factorisation).
LINE_SEARCH_EVALUATIONS = 60


def newton_solve(
    L: Tensor,
    data: Feedback,
    ordinal: OrdinalLikelihoodLike,
    preference: PreferenceLikelihoodLike,
    v0: Tensor,
    *,
    tolerance: float | None = None,
    max_iterations: int | None = None,
    initial_metric: Callable[[Tensor, Curvature], _Metric] | None = None,
    prior_mean: Tensor | None = None,
) -> NewtonResult:
    r"""Minimise :math:`\psi(v) = \frac12 v^\top v - \log p(\mathcal D \mid m + L v)` by Newton's method.

    Each step solves :math:`P \Delta = -(v - L^\top g)` and searches along :math:`\Delta` for
    a near-minimiser (:func:`_line_search`; the full step when it is one). ``P`` is the
    Hessian :math:`H = I + L^\top W L` (Cholesky, ``O(n^3)``) where it was last factorised: a
    Newton step right after a factorisation, a *chord* step (``O(n^2)``) after it, kept while
    the steps shrink by :data:`CHORD_CONTRACTION` or faster (near the MAP, ``W`` hardly
    changes). ``W L`` is formed from the ``~n_o + m`` per-datum curvatures
    (:class:`Curvature`) in ``O(n^2)``.

    Converged when the largest entry of the exact Newton step -- with ``H`` factorised at
    the current point -- is below ``tolerance`` (the step bounds the distance to the
    optimum in whitened coordinates, since :math:`H \succeq I`), or when a step below
    ``sqrt(tolerance)`` changes the objective only by rounding and the next Newton step does
    not shrink (the rounding floor of the gradient: the quadratic convergence of Newton's
    method would have put it below ``tolerance``). Hence the result does not depend on how
    many chord steps were taken, and it ends with the factor of ``H`` at the MAP that the
    Laplace state needs.

    **Members.** ``v0`` of shape ``K x n`` solves ``K`` problems at once (the module
    docstring): ``L`` is ``K x n x n`` or shared (``n x n``), the likelihoods' hyperparameters
    have the batch shape ``K`` (or none), and each member steps, searches and stops on its
    own; finished members are carried along unchanged.

    Args:
        L: ``[K] x n x n`` lower Cholesky factor of the prior covariance at the datapoints.
        data: The feedback.
        ordinal: The ordinal likelihood.
        preference: The preference likelihood.
        v0: ``[K] x n`` starting point (whitened).
        tolerance: Step tolerance; default :func:`default_tolerance` of the dtype.
        max_iterations: Factorisations of ``H`` (Newton iterations) per member before giving
            up; chord steps in between are limited to ``20 * max_iterations`` in all. Default
            :func:`default_max_iterations` of the feedback.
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
        if v0.dim() == 1:  # one problem: the same iteration on unbatched tensors (one member)
            res = _newton_solve(L, data, ordinal, preference, v0, tolerance, max_iterations, initial_metric,
                                batched=False, prior_mean=prior_mean)
            factored = bool(res.factored[0])
            return NewtonResult(
                v=res.v, converged=bool(res.converged[0]), iterations=int(res.iterations[0]),
                objective=float(res.objective), C=res.C if factored else None,
                curvature=res.curvature if factored else None, factorizations=int(res.factorizations[0]),
            )
        return _newton_solve(L, data, ordinal, preference, v0, tolerance, max_iterations, initial_metric,
                             batched=True, prior_mean=prior_mean)


def _rows(t: Tensor, batched: bool) -> list:
    """The members' values of ``t`` as a Python list (one entry without members)."""
    return t.tolist() if batched else [t.item()]


class _Shifted:
    """A frozen likelihood of the deviation ``L v`` from a prior mean ``m``: its value,
    gradient and curvature at ``m + L v`` (the derivatives in ``f`` and in ``L v`` agree)."""

    def __init__(self, frozen: "_FrozenLikelihood", prior_mean: Tensor) -> None:
        self.frozen, self.prior_mean = frozen, prior_mean

    def __call__(self, f: Tensor):
        return self.frozen(self.prior_mean + f)

    def curvature(self, w):
        return self.frozen.curvature(w)


class _Members:
    """The solver's per-member step metrics: a Cholesky factor, the warm start's bordered
    metric, or none (``kind`` 1, 2, 0), whether it is exact, and the curvature it factorises.

    The numbers are batched tensors; the control flow (which member needs what) is plain
    Python, so that one member costs what an unbatched solve did.
    """

    def __init__(self, num: int, n: int, like: Tensor, batched: bool = True) -> None:
        self.num, self.batched = num, batched
        self.kind = [0] * num
        self.exact = [False] * num
        eye = torch.eye(n, dtype=like.dtype, device=like.device)
        self.C = eye.expand(num, n, n).clone() if batched else eye
        self.curvature: Curvature | None = None
        self.bordered: _BorderedMetric | None = None

    def factorize(self, members: list[int], L: Tensor, curvature: Curvature) -> None:
        if len(members) == self.num:
            C, exact = _factorize_batch(L, curvature)
            self.C, self.curvature = C, curvature
        else:
            idx = torch.tensor(members, device=self.C.device)
            C, exact = _factorize_batch(L if L.dim() == 2 else L[idx], curvature.select(idx))
            self.C[idx] = C
            keep = torch.zeros(self.num, dtype=torch.bool, device=self.C.device)
            keep[idx] = True
            self.curvature = curvature if self.curvature is None else _where_members(keep, curvature, self.curvature)
        for k, e in zip(members, _rows(exact, self.batched)):
            self.kind[k], self.exact[k] = 1, e

    def solve(self, r: Tensor) -> Tensor:
        kinds = set(self.kind)
        cholesky = torch.cholesky_solve(r.unsqueeze(-1), self.C).squeeze(-1) if 1 in kinds else None
        bordered = self.bordered.solve(r) if 2 in kinds else None
        if kinds <= {1}:
            return cholesky
        if kinds == {2}:
            return bordered
        out = torch.zeros_like(r)
        for which, value in ((1, cholesky), (2, bordered)):
            if value is not None:
                mask = torch.tensor([kd == which for kd in self.kind], device=r.device)
                out = torch.where(mask[:, None], value, out)
        return out


def _where_members(mask: Tensor, a: Curvature, b: Curvature) -> Curvature:
    """Per member: ``a``'s parts where ``mask``, else ``b``'s."""
    K = mask.shape[0]
    return Curvature(
        a.num_datapoints, a.ordinal_indices,
        torch.where(mask[:, None], a.ordinal.expand(K, -1), b.ordinal.expand(K, -1)), a.comparisons,
        torch.where(mask[:, None], a.preference.expand(K, -1), b.preference.expand(K, -1)),
    )


def default_max_iterations(data: Feedback) -> int:
    """The default limit of Newton iterations: ``max(100, 2 (n_o + m))`` for ``n_o`` labels and ``m`` comparisons.

    Ordinary problems take 5-20 iterations. Where the noises are tiny against the distances to
    the thresholds (sampled hyperparameters far in their posterior's tails), the log-likelihood is
    piecewise linear to rounding, and Newton's method finds the observations that end on a
    threshold (the active set of the limiting quadratic programme) about one per iteration: up to
    about one iteration per observation, measured at 40-170 iterations for 80 labels and 79
    comparisons (docs/hyperparameter-posterior.md, "The Laplace solve in the tails"). The limit
    is a safeguard against what does not converge at all, not a budget a solvable problem meets.
    """
    return max(100, 2 * (int(data.ordinal_indices.numel()) + int(data.comparisons.shape[0])))


def _newton_solve(L, data, ordinal, preference, v0, tolerance, max_iterations, initial_metric, *, batched,
                  prior_mean=None) -> NewtonResult:
    tol = default_tolerance(L.dtype) if tolerance is None else tolerance
    max_iterations = default_max_iterations(data) if max_iterations is None else int(max_iterations)
    K, n = (v0.shape[0], v0.shape[-1]) if batched else (1, v0.shape[-1])
    device = v0.device
    v = v0.clone()
    if n == 0:
        batch = (K,) if batched else ()
        return NewtonResult(
            v=v, converged=torch.ones(K, dtype=torch.bool, device=device),
            iterations=torch.zeros(K, dtype=torch.long, device=device), objective=v.new_zeros(batch),
            C=v.new_zeros(*batch, 0, 0),
            curvature=Curvature(0, data.ordinal_indices, v.new_zeros(*batch, 0), data.comparisons, v.new_zeros(*batch, 0)),
            factorizations=torch.zeros(K, dtype=torch.long, device=device),
            factored=torch.ones(K, dtype=torch.bool, device=device),
        )
    lik = _FrozenLikelihood(data, ordinal, preference, L)
    if prior_mean is not None:  # f = m + L v: the likelihood of the deviation L v
        lik = _Shifted(lik, prior_mean)
    eps = torch.finfo(L.dtype).eps
    f = matvec(L, v)
    log_lik, g, w = lik(f)
    metric = _Members(K, n, v, batched)
    fresh = [False] * K  # the metric was built at the current v
    if initial_metric is not None:
        metric.bordered = initial_metric(L, lik.curvature(w))
        metric.kind = [2] * K
        metric.exact = _rows(torch.as_tensor(metric.bordered.exact).reshape(-1).expand(K), True)
        fresh = [True] * K
    factorizations, steps = [0] * K, [0] * K
    last_size, last_newton, step_size = [math.inf] * K, [math.inf] * K, [math.inf] * K
    # Polishing: once the objective stops changing representably (the rounding floor of
    # psi, reached while the step is still above a tight tolerance), a Newton step that
    # stops shrinking means the gradient itself is at its rounding floor: converged.
    polishing = [False] * K
    active = [True] * K
    converged, factored = [False] * K, [False] * K
    small_step = tol**0.5
    while any(active):
        grad = v - tmatvec(L, g)
        need = []
        for k in range(K):
            if active[k] and metric.kind[k] == 0:
                if factorizations[k] == max_iterations:
                    active[k] = False  # out of iterations: not converged
                else:
                    need.append(k)
        if need:
            metric.factorize(need, L, lik.curvature(w))
            for k in need:
                fresh[k] = True
                factorizations[k] += 1
        if not any(active):
            break
        step = -metric.solve(grad)
        sizes = _rows(step.abs().amax(-1), batched)
        go = []
        for k in range(K):
            if not active[k]:
                continue
            size = step_size[k] = sizes[k]
            newton = fresh[k] and metric.exact[k] and metric.kind[k] == 1
            floor = polishing[k] and newton and size > 0.5 * last_newton[k]
            if size <= tol or floor:
                if newton:
                    converged[k] = factored[k] = True
                    active[k] = False
                elif fresh[k] and metric.kind[k] == 1:
                    # damped at the optimum: the Laplace state factorises the exact H (and says if it cannot)
                    converged[k] = True
                    active[k] = False
                else:
                    metric.kind[k] = 0  # confirm with H factorised here
                continue
            if newton:
                last_newton[k] = size
            if not fresh[k] and size > CHORD_CONTRACTION * last_size[k]:
                metric.kind[k] = 0  # the chord contracts too slowly: factorise here
                continue
            if steps[k] == 20 * max_iterations:
                active[k] = False
                continue
            steps[k] += 1
            go.append(k)
        if not go:
            continue
        search = _line_search(lik, L, v, f, g, w, log_lik, step, grad, go, eps, sizes, batched)
        for k in go:
            newton = fresh[k] and metric.exact[k] and metric.kind[k] == 1
            if search.t[k] == 0.0:  # no decrease representable along a descent direction
                if not newton:
                    metric.kind[k] = 0  # retry with a Newton step
                elif step_size[k] > small_step:
                    active[k] = False
                else:
                    polishing[k] = True  # the rounding floor of psi with a small step: polish
                continue
            if step_size[k] <= small_step and search.rounding[k]:
                polishing[k] = True  # a small step that changes psi only by rounding: the floor
            last_size[k], fresh[k] = step_size[k], False
            if n < CHORD_MIN_DATAPOINTS:
                metric.kind[k] = 0
        v = v + (search.t[0] if K == 1 else torch.tensor(search.t, dtype=v.dtype, device=device)[:, None]) * step
        f, g, w, log_lik = search.f, search.g, search.w, search.log_lik
    dev = dict(device=device)
    failed = [not c for c in converged]
    if any(failed):
        _warn(factorizations, step_size, tol, failed, batched)
    curvature = metric.curvature if metric.curvature is not None else lik.curvature(w)
    psi = 0.5 * (v * v).sum(-1) - log_lik
    return NewtonResult(
        v=v, converged=torch.tensor(converged, **dev), iterations=torch.tensor(steps, **dev), objective=psi,
        C=metric.C, curvature=curvature, factorizations=torch.tensor(factorizations, **dev),
        factored=torch.tensor(factored, **dev),
    )


@dataclass
class _Search:
    """A line search's outcome: per member the step length (0: none found), whether it was
    taken because the objective could not tell it from the start, and the point reached."""

    t: list[float]
    rounding: list[bool]
    f: Tensor
    g: Tensor
    w: tuple[Tensor, Tensor]
    log_lik: Tensor


_DEBUG = None  # a list collects (evaluations, unfinished, brackets) per line search (tests of the solver)


def _line_search(lik, L, v, f, g, w, log_lik, step, grad, members, eps, sizes, batched=True) -> _Search:
    r"""Per member, a step length ``t`` along ``step`` near the minimiser of :math:`\phi(t) = \psi(v + t\Delta)`.

    Accepted: :math:`|\phi'(t)| \le \eta |\phi'(0)|` (:data:`FULL_STEP_CURVATURE` for the full
    step, tried first; :data:`LINE_SEARCH_CURVATURE` for the trials after it) with
    :math:`\phi'(t) \le 0` (so :math:`\phi` decreased all the way, by convexity), or with the
    Armijo decrease (:data:`LINE_SEARCH_DECREASE`), or with :math:`\phi(t)` within rounding of
    :math:`\phi(0)` (the objective cannot tell; the caller then polishes). The search keeps a
    bracket ``[lo, hi]`` with :math:`\phi'(lo) < 0 \le \phi'(hi)` (:func:`_next_trial`). Each
    trial costs ``O(n_o + m)``: :math:`L\Delta` is formed once, and
    :math:`\phi(t) = \tfrac12 (v^\top v + 2t\, v^\top\Delta + t^2 \Delta^\top\Delta) - \log p(f + tL\Delta)`,
    :math:`\phi'(t) = v^\top\Delta + t\,\Delta^\top\Delta - g^\top L\Delta` (and
    :math:`\phi''(t)`, only when the search goes on); it is made for every member at once (a
    member not searching stays at ``t = 0``). When the bracket closes to rounding, or after
    :data:`LINE_SEARCH_EVALUATIONS` trials with a decrease found, the search settles for ``lo``;
    without one it contracts (at least eightfold a trial) down to the shortest step that changes
    ``v`` representably, and then reports ``t = 0`` (no decrease representable).
    """
    K = v.shape[0] if batched else 1
    df = matvec(L, step)
    stats = torch.stack([
        (v * v).sum(-1), (v * step).sum(-1), (step * step).sum(-1), (grad * step).sum(-1), log_lik,
    ]).tolist()
    vv, vd, dd, slopes, ll0 = stats if batched else ([x] for x in stats)
    psi0 = [0.5 * a - b for a, b in zip(vv, ll0)]
    shortest = None  # the shortest step that changes v representably, per member (when needed)
    t = [0.0] * K
    pending = []
    for k in members:
        if slopes[k] < 0:  # phi'(0) < 0: the metric is positive definite (else no descent is representable)
            t[k] = 1.0
            pending.append(k)
    lo, hi = [0.0] * K, [math.inf] * K
    d_lo, d_hi = list(slopes), [math.inf] * K
    at_lo = [-1] * K  # the evaluation at lo (-1: the start)
    widths = [[math.inf, math.inf] for _ in range(K)]  # the bracket's widths one and two trials ago
    chosen = [-1] * K  # the evaluation taken (-1: the start, t = 0)
    taken_t, rounding = [0.0] * K, [False] * K
    evaluations = []
    trials = 0
    while pending:
        trials += 1
        if K == 1:
            ft = f + t[0] * df
        else:
            ft = f + torch.tensor(t, dtype=v.dtype, device=v.device)[:, None] * df
        ll, gt, wt = lik(ft)
        LL, GD = torch.stack([ll, (gt * df).sum(-1)]).tolist()
        if not batched:
            LL, GD = [LL], [GD]
        evaluations.append((ft, ll, gt, wt))
        here = len(evaluations) - 1
        eta = FULL_STEP_CURVATURE if trials == 1 else LINE_SEARCH_CURVATURE
        still = []
        for k in pending:
            tk, s0 = t[k], slopes[k]
            p = 0.5 * (vv[k] + 2 * tk * vd[k] + tk * tk * dd[k]) - LL[k]
            d = vd[k] + tk * dd[k] - GD[k]
            scale = 64 * eps * max(1.0, abs(psi0[k]))
            finite = math.isfinite(p) and math.isfinite(d)
            armijo = p <= psi0[k] + LINE_SEARCH_DECREASE * tk * s0
            unclear = abs(p - psi0[k]) <= scale
            if finite and abs(d) <= -eta * s0 and (d <= 0 or armijo or unclear):
                chosen[k], taken_t[k], rounding[k] = here, tk, unclear
                continue
            if finite and d < 0 and p <= psi0[k] + scale:
                lo[k], d_lo[k], at_lo[k] = tk, d, here
            else:
                hi[k], d_hi[k] = tk, d if finite else math.inf
            if hi[k] - lo[k] <= 4 * eps * hi[k] < math.inf:  # closed to rounding: settle for lo
                chosen[k], taken_t[k] = at_lo[k], lo[k]
                continue
            still.append((k, d if finite else math.nan))
        pending = []
        if still:
            quad = lik.curvature(wt).quad(df)  # phi''(t) = dd + (L Delta)^T W (L Delta)
            quad = _rows(quad.expand(K) if batched else quad, batched)
            D2 = [a + b for a, b in zip(dd, quad)]
            for k, d in still:
                # the bracket must halve at least every second trial, else the next trial is its middle
                bisect = hi[k] - lo[k] > 0.5 * widths[k][1]
                widths[k] = [hi[k] - lo[k], widths[k][0]]
                t[k] = _next_trial(t[k], d, D2[k], lo[k], hi[k], d_lo[k], d_hi[k], bisect)
                # without a decrease yet, search down to the shortest representable step; with one,
                # at most LINE_SEARCH_EVALUATIONS trials before settling for it
                if lo[k] == 0 and shortest is None:
                    vmax = _rows(v.abs().amax(-1), batched)
                    shortest = [eps * (1.0 + a) / max(b, torch.finfo(v.dtype).tiny) for a, b in zip(vmax, sizes)]
                if (lo[k] > 0 and trials >= LINE_SEARCH_EVALUATIONS) or (lo[k] == 0 and t[k] < shortest[k]):
                    chosen[k], taken_t[k] = at_lo[k], lo[k]
                    continue
                pending.append(k)
    if _DEBUG is not None:
        _DEBUG.append((len(evaluations), [(lo[k], hi[k], taken_t[k]) for k in members]))
    start = (f, log_lik, g, w)
    picks = {chosen[k] for k in members}
    if len(picks) == 1 and (picks != {-1} or len(members) == K):
        # every searching member took the same trial; the others were at t = 0 in all of them
        ft, ll, gt, wt = evaluations[picks.pop()] if picks != {-1} else start
    else:
        rows = [chosen[k] if k in members else -1 for k in range(K)]
        source = [evaluations[i] if i >= 0 else start for i in rows]
        ft = torch.stack([s[0][k] for k, s in enumerate(source)])
        ll = torch.stack([s[1][k] for k, s in enumerate(source)])
        gt = torch.stack([s[2][k] for k, s in enumerate(source)])
        wt = tuple(torch.stack([s[3][j][k] for k, s in enumerate(source)]) if w[j].numel() else w[j] for j in range(2))
    out_t = [taken_t[k] if k in members else 0.0 for k in range(K)]
    return _Search(out_t, rounding, ft, gt, wt, ll)


def _next_trial(
    t: float, d1: float, d2: float, lo: float, hi: float, d_lo: float, d_hi: float, bisect: bool = False
) -> float:
    r"""The next trial step length of :func:`_line_search`.

    Beyond the bracket (``hi`` unknown) the trial grows by the Newton extrapolation of
    :math:`\phi'`, at least doubling and at most sixteenfold; inside it, the Newton step in
    ``t`` when it falls in the bracket, else the secant of :math:`\phi'` over the bracket, else
    its middle, which is also taken when ``bisect`` (the last trial did not halve the bracket:
    Newton and secant steps can creep along one end of a kink). The middle is geometric while
    ``lo`` is 0 (``hi / 8``) or far below ``hi``, so that an overshoot by orders of magnitude is
    found in a few trials; while ``lo`` is 0 a trial is at most ``hi / 2``.
    """
    newton = t - d1 / d2 if math.isfinite(d1) and d2 > 0 else math.nan
    if math.isinf(hi):
        return min(max(newton if math.isfinite(newton) else 0.0, 2 * t), 16 * t)
    # the middle: geometric while lo is 0 or far below hi (an overshoot by orders of magnitude)
    middle = hi / 8 if lo == 0 else math.sqrt(lo * hi) if hi > 8 * lo else 0.5 * (lo + hi)
    if bisect:
        return middle
    if lo < newton < hi:
        trial = newton
    else:
        secant = lo - d_lo * (hi - lo) / (d_hi - d_lo) if math.isfinite(d_hi) and d_hi > d_lo else math.nan
        trial = secant if lo < secant < hi else middle
    return trial if lo > 0 else min(trial, hi / 2)


def _warn(iterations: list[int], step_size: list[float], tol: float, failed: list[bool], batched: bool) -> None:
    which = [k for k, bad in enumerate(failed) if bad]
    if batched:
        detail = (
            f"for member(s) {which} of {len(failed)} after at most {max(iterations[k] for k in which)} iterations: "
            f"the largest last whitened step was {max(step_size[k] for k in which):.3g}"
        )
    else:
        detail = f"after {iterations[0]} iterations: the last whitened step was {step_size[0]:.3g}"
    warnings.warn(
        f"Laplace MAP (Newton) did not converge {detail} > tolerance {tol:.3g}. The posterior "
        "may be inaccurate; check the data and hyperparameters (e.g. extremely small noise).",
        LaplaceConvergenceWarning,
        stacklevel=4,
    )


# ---------------------------------------------------------------------------- the state
@dataclass
class LaplaceState:
    r"""Everything prediction needs, computed once per (data, hyperparameters).

    With members (a leading batch dimension ``K``) every field but ``L`` has it; ``L`` is
    ``K x n x n`` or, when the members share their prior, ``n x n``.

    Attributes:
        L: ``[K] x n x n`` Cholesky factor of the prior covariance at the datapoints.
        v: ``[K] x n`` whitened MAP.
        f: ``[K] x n`` MAP of the utility at the datapoints, :math:`\hat f = m + L v`.
        C: ``[K] x n x n`` Cholesky factor of :math:`H = I + L^\top W L`.
        alpha: ``[K] x n``, :math:`K^{-1} (\hat f - m) = L^{-\top} v` (predictive mean weights;
            ``m`` the prior mean, zero by default).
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

    @property
    def batch_shape(self) -> torch.Size:
        """``K`` for members, else empty."""
        return self.v.shape[:-1]

    @functools.cached_property
    def W(self) -> Tensor:
        """``[K] x n x n`` negated Hessian of the log-likelihood at the MAP (dense)."""
        return self.curvature.dense()

    @functools.cached_property
    def M(self) -> Tensor:
        r"""``[K] x n x n``, :math:`(K + W^{-1})^{-1} = W - D^\top D`, :math:`D = C^{-1} L^\top W`.

        The predictive covariance correction; no inverse of ``K`` or ``W`` is formed
        (``W`` may be singular). ``L^T W = (W L)^T`` comes from the parts in ``O(n^2)``, so
        ``M`` costs one triangular solve and one product, ``3 n^3`` flops (per member).
        """
        with torch.no_grad():
            WL = self.curvature.matmul(self.L)
            D = torch.linalg.solve_triangular(self.C, WL.transpose(-1, -2), upper=False)
            M = self.W - D.transpose(-1, -2) @ D
            return 0.5 * (M + M.transpose(-1, -2))

    @functools.cached_property
    def mean_M(self) -> Tensor:
        r"""``n x n``, the members' mean :math:`\bar M = \tfrac1K \sum_k M_k` (``M`` itself without
        members): with a shared kernel the mixture's mean variance is :math:`k(x, x) - k_*^\top \bar M k_*`."""
        return self.M.mean(0) if self.v.dim() > 1 else self.M


def cholesky(K: Tensor) -> Tensor:
    """Cholesky factor with GPyTorch's jitter retries (clear error if it still fails)."""
    return psd_safe_cholesky(K)


def prior_factor(K: Tensor) -> tuple[Tensor, bool]:
    """``(L, exact)``: the Cholesky factor of ``[K] x n x n`` ``K``, and whether it needed no jitter
    (see :func:`cholesky`)."""
    L, info = torch.linalg.cholesky_ex(K)
    if bool((info == 0).all()):
        return L, True
    return psd_safe_cholesky(K), False


def extend_cholesky(L0: Tensor, K10: Tensor, K11: Tensor) -> Tensor | None:
    r"""The Cholesky factor of ``[[K_00, K_10^T], [K_10, K_11]]`` from that of ``K_00 = L_0 L_0^T``.

    :math:`L_{10} = K_{10} L_0^{-\top}` and :math:`L_{11} = \mathrm{chol}(K_{11} - L_{10} L_{10}^\top)`:
    ``O(n^2 k)`` for ``k`` new rows. The same factor as a fresh Cholesky of the whole
    matrix (the algorithm computes the same quantities), to rounding. Batched (leading
    dimensions broadcast: a shared ``L_0`` with members' ``K_{11}`` gives members' factors).

    Returns:
        The ``[K] x (n + k) x (n + k)`` factor, or ``None`` when the Schur complement is not
        numerically positive definite (then factorise the whole matrix, with jitter).
    """
    n, k = L0.shape[-1], K11.shape[-1]
    L10 = torch.linalg.solve_triangular(L0, K10.transpose(-1, -2), upper=False).transpose(-1, -2)
    L11, info = torch.linalg.cholesky_ex(K11 - L10 @ L10.transpose(-1, -2))
    if bool((info != 0).any()):
        return None
    batch = _broadcast(L0.shape[:-2], L10.shape[:-2], L11.shape[:-2])
    L = L0.new_zeros(*batch, n + k, n + k)
    L[..., :n, :n] = L0
    L[..., n:, :n] = L10
    L[..., n:, n:] = L11
    return L


def laplace_state(
    L: Tensor,
    data: Feedback,
    ordinal: OrdinalLikelihoodLike,
    preference: PreferenceLikelihoodLike,
    v0: Tensor,
    *,
    tolerance: float | None = None,
    max_iterations: int | None = None,
    initial_metric: Callable[[Tensor, Curvature], _Metric] | None = None,
    exact_prior_factor: bool = True,
    prior_mean: Tensor | None = None,
) -> LaplaceState:
    r"""Solve for the MAP and assemble the :class:`LaplaceState` (no autograd; ``v0`` ``[K] x n``).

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
        f = matvec(L, v) if prior_mean is None else prior_mean + matvec(L, v)
        C, curvature = res.C, res.curvature
        batched = v.dim() > 1
        missing = ~res.factored if batched else torch.tensor(C is None)
        if bool(missing.any()):  # the solver stopped after a step: factorise at v
            frozen = _FrozenLikelihood(data, ordinal, preference, L)
            at_v = frozen.curvature(frozen(f)[2])
            metric = _factorize(L, at_v)
            exact = torch.as_tensor(metric.exact)
            if not bool((exact[missing] if batched else exact).all()):
                raise RuntimeError(
                    "The Laplace approximation is undefined at the MAP found: I + L^T W L is "
                    "not positive definite there (the likelihood is not log-concave and its "
                    "curvature outweighs the prior's). Use a log-concave link or check the data."
                )
            if batched:
                C = torch.where(missing[:, None, None], metric.C, C)
                curvature = _where_members(missing, at_v, curvature)
            else:
                C, curvature = metric.C, at_v
        if L.dim() == 2 and v.dim() == 2:
            alpha = torch.linalg.solve_triangular(L.T, v.T, upper=True).T
        else:
            alpha = torch.linalg.solve_triangular(L.transpose(-1, -2), v.unsqueeze(-1), upper=True).squeeze(-1)
    return LaplaceState(
        L=L, v=v, f=f, C=C, alpha=alpha, result=res, curvature=curvature, exact_prior_factor=exact_prior_factor
    )
