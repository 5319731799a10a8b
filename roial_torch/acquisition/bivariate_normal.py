r"""Bivariate normal orthant probabilities, vectorised, to about 1e-7.

:math:`L(h, k; \rho) = P(X > h, Y > k)` for a standard bivariate normal with correlation
:math:`\rho`, by Genz's (2004) two schemes (the ones of BoTorch's ``bvnu``), with node
counts chosen per correlation band for an absolute error below ``1e-7`` instead of
``5e-16`` (the information gain needs about ``1e-6``; see
``tests/acquisition/test_bivariate_normal.py``, which checks against SciPy's
``multivariate_normal.cdf`` and BoTorch's full-precision ``bvnu``):

==================  ==========================================  =========  ==============
:math:`|\rho|`       scheme                                      nodes      measured error
==================  ==========================================  =========  ==============
``< 0.6``            polar (Drezner-Wesolowsky)                  4          2e-8
``[0.6, 0.925)``     polar                                       8          4e-8
``>= 0.925``         Taylor expansion about :math:`|\rho| = 1`    3          7e-8
==================  ==========================================  =========  ==============

Polar: :math:`L = \Phi(-h)\Phi(-k) + \frac{1}{2\pi}\int_0^{\arcsin\rho}
\exp\big(-\frac{h^2 + k^2 - 2hk\sin\theta}{2\cos^2\theta}\big)\, d\theta`.
Taylor (``s = sign(rho)``, :math:`a = \sqrt{1 - \rho^2}`): :math:`L(h, k; \rho) =
L(h, k; s) - \frac{s}{2\pi}\int_0^a \frac{1}{\sqrt{1 - x^2}}
e^{-\frac{(h - sk)^2}{2x^2} - \frac{shk}{1 + \sqrt{1 - x^2}}}\, dx`, the exponential
singularity integrated analytically and the rest by Gauss-Legendre (Genz, section 2.3).

``h`` and ``k`` are clamped to ``[-9, 9]`` first: that changes ``L`` by at most
:math:`2\Phi(-9) < 2.3\cdot 10^{-19}` and keeps every exponential finite, so that the result
is finite for any finite input, ``|rho| = 1`` included.

Several orthants sharing ``k`` and ``rho`` (the thresholds of one ordinal label against one
preference) are computed in one pass: ``h`` may carry one more trailing dimension than ``k``
and ``rho`` (:func:`bivariate_normal_orthants`), and the trigonometric part of the polar
rule is shared. Gradients are analytic (:class:`_Orthant`):
:math:`\partial L/\partial h = -\varphi(h)\Phi\big((\rho h - k)/a\big)`, symmetrically in
``k``, and :math:`\partial L/\partial\rho = \varphi_2(h, k; \rho)`.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import torch
from botorch.utils.probability.utils import ndtr
from torch import Tensor

_BOUND = 9.0  # |h|, |k| beyond: the orthant changes by less than Phi(-9) = 1.1e-19
_BANDS = ((0.6, "polar", 4), (0.925, "polar", 8), (math.inf, "taylor", 3))
_INV_2PI = 1.0 / (2 * math.pi)
_SQRT_2PI = math.sqrt(2 * math.pi)


def _exp(x: Tensor) -> Tensor:
    r"""``exp(x)`` with ``x`` floored at ``0.8 log(tiny)`` (-567 in float64, -70 in float32).

    The result changes by less than ``exp(0.8 log(tiny))`` (1e-246, resp. 5e-31), far below
    the 1e-7 error of the rules. The reason is speed: underflowing arguments and subnormal
    results take scalar paths in the CPU kernels, measured 5-40x slower than the vectorised
    ones, and the margin keeps products of these values with the rules' other factors
    normal too.
    """
    return torch.exp(x.clamp_min(0.8 * math.log(torch.finfo(x.dtype).tiny)))


def _ndtr(x: Tensor) -> Tensor:
    r""":math:`\Phi(x)` with ``x`` floored where :math:`\Phi` is about ``exp(0.8 log(tiny))``
    (-33.7 in float64): the same reason and bound as :func:`_exp`."""
    return ndtr(x.clamp_min(-math.sqrt(-1.6 * math.log(torch.finfo(x.dtype).tiny))))


@cache
def _nodes_np(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    return x + 1.0, w  # nodes on [0, 2]


def _nodes(n: int, like: Tensor) -> tuple[Tensor, Tensor]:
    x, w = _nodes_np(n)
    kw = {"dtype": like.dtype, "device": like.device}
    return torch.as_tensor(x, **kw), torch.as_tensor(w, **kw)


def _polar(h: Tensor, k: Tensor, r: Tensor, n: int) -> Tensor:
    """``K x P`` orthants, ``h: K x P``, ``k, r: P``, by the ``n``-node polar rule.

    Pairs are the last (contiguous) dimension and the nodes a Python loop: elementwise
    kernels over long rows, no small trailing dimensions (measured 5x faster).
    """
    x, w = _nodes_np(n)
    half_asin = 0.5 * torch.asin(r)
    hk = h * k
    sq = -0.5 * (h * h + k * k)
    integral = torch.zeros_like(h)
    for xi, wi in zip(x.tolist(), w.tolist()):
        sin_t = torch.sin(half_asin * xi)
        inv_cos2 = 1.0 / (1.0 - sin_t * sin_t)
        integral.add_(_exp(torch.addcmul(sq, hk, sin_t) * inv_cos2), alpha=wi)
    return torch.addcmul(ndtr(-h) * ndtr(-k), integral, _INV_2PI * half_asin).clamp(0, 1)


def _taylor(h: Tensor, k: Tensor, r: Tensor, n: int) -> Tensor:
    """``K x P`` orthants by Genz's Taylor expansion about ``|rho| = 1`` (``n`` nodes)."""
    x, w = _nodes_np(n)
    positive = r >= 0
    s = torch.where(positive, torch.ones_like(r), -torch.ones_like(r))
    a2 = (1 - r) * (1 + r)
    exact = a2 <= 0
    a2 = torch.where(exact, torch.ones_like(a2), a2)  # the correction is multiplied by 0 there
    a = a2.sqrt()
    sk = s * k
    skh = sk * h
    b = h - sk
    b2 = b * b
    c = (4 - skh) / 8
    cd = c * (12 - skh) / 80
    # L(h, k; s): P(X > max(h, k)) for s = 1, P(h < X < -k) for s = -1
    if bool(positive.all()):
        at_one = ndtr(-torch.maximum(h, k))
    else:
        at_one = torch.where(positive, ndtr(-torch.maximum(h, k)), (ndtr(sk) - ndtr(h)).clamp_min(0))
    a1 = (c - cd * b2) / 3
    a2b = 1 - b2 * a1
    abs_b = b.abs()
    neg_half_b2 = -0.5 * b2
    half_skh = -0.5 * skh
    analytic = (a * (a2b + a2 * a1 + cd * a2 * a2)) * _exp(torch.addcmul(half_skh, neg_half_b2, 1 / a2)) - (
        _SQRT_2PI * _ndtr(-abs_b / a) * abs_b * a2b * _exp(half_skh)
    )
    quadrature = torch.zeros_like(h)
    cd5 = 5 * cd
    for xi, wi in zip(x.tolist(), w.tolist()):
        q0 = (0.25 * xi * xi) * a2  # P
        q1 = torch.sqrt(1 - q0)
        t1 = torch.addcmul(torch.addcmul(c * q0, cd5, q0 * q0), q0.new_ones(()), q0.new_ones(()))  # 1 + c q0 + 5 c d q0^2
        lead = neg_half_b2 * (1 / q0)
        # exp(q2) t2 = exp(-b^2 / (2 q0) - shk / (1 + q1)) / q1, since q0 + q1^2 = 1
        quadrature.addcmul_(_exp(lead + half_skh), t1, value=wi)
        quadrature.addcmul_(_exp(torch.addcmul(lead, skh, -1 / (1 + q1))), wi / q1, value=-1)
    correction = (_INV_2PI * s) * (analytic - 0.5 * a * quadrature)
    return (at_one - torch.where(exact, torch.zeros_like(correction), correction)).clamp(0, 1)


def _orthants_forward(h: Tensor, k: Tensor, r: Tensor) -> Tensor:
    """``K x P`` orthants for flat ``h: K x P``, ``k, r: P`` (clamped), banded by ``|rho|``."""
    out = torch.empty_like(h)
    r_abs = r.abs()
    lower = 0.0
    for upper, scheme, n in _BANDS:
        band = (r_abs >= lower) & (r_abs < upper)
        lower = upper
        fn = _polar if scheme == "polar" else _taylor
        count = int(band.sum())
        if count == 0:
            continue
        if count == r.numel():
            return fn(h, k, r, n)
        idx = band.nonzero().squeeze(-1)
        out.index_copy_(1, idx, fn(h.index_select(1, idx), k.index_select(0, idx), r.index_select(0, idx), n))
    return out


class _Orthant(torch.autograd.Function):
    """Orthants with the analytic gradient (no graph through the quadrature)."""

    @staticmethod
    def forward(ctx, h: Tensor, k: Tensor, r: Tensor) -> Tensor:
        out = _orthants_forward(h, k, r)
        ctx.save_for_backward(h, k, r)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        h, k, r = ctx.saved_tensors
        kk, rr = k, r
        a2 = ((1 - rr) * (1 + rr)).clamp_min(0)
        degenerate = a2 == 0
        a = torch.where(degenerate, torch.ones_like(a2), a2).sqrt()
        phi_h = _exp(-0.5 * h * h) / _SQRT_2PI
        phi_k = _exp(-0.5 * kk * kk) / _SQRT_2PI
        # conditional tails; at |rho| = 1 the limits are step functions
        cond_h = torch.where(degenerate, ((rr * h - kk) > 0).to(h), _ndtr((rr * h - kk) / a))
        cond_k = torch.where(degenerate, ((rr * kk - h) > 0).to(h), _ndtr((rr * kk - h) / a))
        quad = (h * h - 2 * rr * h * kk + kk * kk) / (2 * a * a)
        density = torch.where(degenerate, torch.zeros_like(h), _exp(-quad) * _INV_2PI / a)
        grad_h = -grad * phi_h * cond_h
        grad_k = -(grad * phi_k * cond_k).sum(0)
        grad_r = (grad * density).sum(0)
        return grad_h, grad_k, grad_r


def bivariate_normal_orthants(h: Tensor, k: Tensor, rho: Tensor) -> Tensor:
    r"""Orthant probabilities :math:`P(X > h_j, Y > k)`, ``K`` of them sharing ``k`` and ``rho``.

    The shared dimension comes first: the kernels then run over the long trailing
    dimensions (the layout the information gain uses, candidates last).

    Args:
        h: ``K x ...`` lower bounds for ``X`` (any finite values).
        k: ``...`` lower bounds for ``Y`` (broadcastable with ``h[0]``).
        rho: ``...`` correlations in ``[-1, 1]`` (broadcastable likewise).

    Returns:
        ``K x ...`` probabilities, absolute error below ``1e-7`` in float64 (see the module
        docstring), differentiable in all three arguments.
    """
    batch = torch.broadcast_shapes(h.shape[1:], k.shape, rho.shape)
    K = h.shape[0]
    h = h.expand(K, *batch).clamp(-_BOUND, _BOUND).reshape(K, -1)
    k = k.expand(batch).clamp(-_BOUND, _BOUND).reshape(-1)
    rho = rho.expand(batch).reshape(-1)
    return _Orthant.apply(h, k, rho).reshape(K, *batch)


def bivariate_normal_orthant(h: Tensor, k: Tensor, rho: Tensor) -> Tensor:
    r"""Orthant probability :math:`P(X > h, Y > k)` of a standard bivariate normal.

    Args:
        h, k: Lower bounds (any finite values; broadcastable).
        rho: Correlations in ``[-1, 1]`` (broadcastable).

    Returns:
        Probabilities of the broadcast shape, absolute error below ``1e-7`` in float64
        (see the module docstring), differentiable.

    Example:
        >>> h = torch.tensor([0.0, 1.0], dtype=torch.float64)
        >>> bivariate_normal_orthant(h, torch.zeros(2, dtype=torch.float64), torch.tensor(0.5))
        tensor([0.3333, 0.1274], dtype=torch.float64)
    """
    h, k, rho = torch.broadcast_tensors(h, torch.as_tensor(k).to(h), torch.as_tensor(rho).to(h))
    return bivariate_normal_orthants(h.unsqueeze(0), k, rho)[0]
