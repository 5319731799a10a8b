r"""Mutual information between the latent utility and ordinal / preference feedback.

Pure tensor functions, independent of any model: they take the Gaussian posterior of the
latent utility at a candidate ``x`` (and at the previous action ``x_p``) and return the
expected information gain, in nats, of the feedback the user would give there.

Notation: ``f ~ N(m, v)`` the utility of ``x``; ordinal label ``y in {0..r-1}`` with

.. math::
    P(y \mid f) = g\big((b_{y+1} - f)/c_o\big) - g\big((b_y - f)/c_o\big),
    \qquad b_0 = -\infty,\ b_r = +\infty,

and preference ``s`` between ``x`` and ``x_p`` with
:math:`P(x \succ x_p \mid f) = g(\Delta / c_p)`, :math:`\Delta = f(x) - f(x_p)`;
``y`` and ``s`` are conditionally independent given ``f``. ``g`` is the logistic sigmoid
(``"logit"``) or the standard normal CDF (``"probit"``).

Numerics (see ``docs/benchmark-information.md`` for the measured error and speed):

- Outcome marginals :math:`P(y)`, :math:`P(s)` are closed form: exact for the probit link,
  through the 4-component probit mixture of the logistic (error below 5e-6) otherwise.
- Conditional entropies :math:`E[H(y \mid f)]`, :math:`E[H(s \mid \Delta)]` are 1-D Gaussian
  expectations of functions that vanish farther than ~15 ``c_o`` from every threshold
  (resp. ~25 ``c_p`` from 0); they are integrated by Gauss-Legendre on those windows
  intersected with +-8 posterior standard deviations, in standardised coordinates (so a
  posterior standard deviation of 1e-150 is as safe as one of 3).
- The joint information uses :math:`I(f; s, y) = I(f; y) + I(f; s) - I(s; y)` (valid since
  ``s`` and ``y`` are conditionally independent given ``f``). Only the interaction
  :math:`I(s; y)` needs the bivariate posterior; it is computed exactly (probit) or under a
  2-component probit mixture of the logistic (max error 5e-4), consistently for all its
  marginals, from bivariate normal orthant probabilities.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import torch
from botorch.utils.probability.bvn import _bvnu_polar, _bvnu_taylor
from botorch.utils.probability.utils import log_ndtr, ndtr
from torch import Tensor
from torch.nn.functional import softplus

from roial_torch.vocabulary import check_feedback
from roial_torch.likelihoods.links import (
    PROBIT_MIXTURE_SCALES,
    PROBIT_MIXTURE_WEIGHTS,
    validate_link,
)

#: 2-component probit mixture of the logistic, ``sigmoid(z) ~ sum_i w_i Phi(s_i z)``
#: (fitted here; maximum absolute error 5.2e-4), used for the interaction term only.
_INTERACTION_WEIGHTS = (0.43544116, 0.56455884)
_INTERACTION_SCALES = (0.43526575, 0.76848086)

_ORDINAL_NODES = 40  # Gauss-Legendre nodes for E[H(y | f)]
_PREFERENCE_NODES = 6  # Gauss-Legendre nodes per panel for E[H(s | Delta)]
#: Panel breakpoints for E[H(s | Delta)] in units of c_p (logistic tails decay like
#: |z| e^{-|z|}, normal ones like e^{-z^2/2}).
_PREFERENCE_BREAKS = {
    "logit": (-25.0, -10.0, -4.0, 0.0, 4.0, 10.0, 25.0),
    "probit": (-9.0, -3.0, 0.0, 3.0, 9.0),
}
_CHUNK = 2048  # candidates per block in argmax_ordinal_preference_information
_ARGMAX_FIRST = 64  # candidates evaluated in full first by argmax_ordinal_preference_information
_ORDINAL_WINDOW = 15.0  # half-width around the outer thresholds, in units of c_o
_SD_WINDOW = 8.0  # posterior standard deviations kept
_SQRT_2PI = math.sqrt(2 * math.pi)


@lru_cache(maxsize=None)
def _leggauss_np(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.polynomial.legendre.leggauss(n)


def _leggauss(n: int, like: Tensor) -> tuple[Tensor, Tensor]:
    x, w = _leggauss_np(n)
    kw = {"dtype": like.dtype, "device": like.device}
    return torch.as_tensor(x, **kw), torch.as_tensor(w, **kw)


def _as(values: Sequence[float], like: Tensor) -> Tensor:
    return torch.tensor(values, dtype=like.dtype, device=like.device)


def _mixture(link: str, like: Tensor, *, interaction: bool = False) -> tuple[Tensor, Tensor]:
    """Weights and scales ``(w, s)`` with ``g(z) ~ sum_i w_i Phi(s_i z)`` (exact for probit)."""
    if link == "probit":
        return _as((1.0,), like), _as((1.0,), like)
    if interaction:
        return _as(_INTERACTION_WEIGHTS, like), _as(_INTERACTION_SCALES, like)
    return _as(PROBIT_MIXTURE_WEIGHTS, like), _as(PROBIT_MIXTURE_SCALES, like)


def _entropy(p: Tensor) -> Tensor:
    r"""Entropy :math:`-\sum p \log p` over the last dimension.

    Probabilities computed as differences may be ``-1e-17`` or exactly 0; they are clamped
    to ``[0, ...]`` (rounding) and ``log`` is taken of ``max(p, tiny)``, which keeps both
    the value and the gradient finite at ``p = 0`` (where ``p log p`` is continuous).
    """
    p = p.clamp_min(0)
    return -(p * torch.log(p.clamp_min(torch.finfo(p.dtype).tiny))).sum(-1)


def _tail_to_probs(tail: Tensor, total: Tensor | None = None) -> Tensor:
    """Category probabilities from ``P(y >= k)``, ``k = 1..r-1`` (last dim), ``P(y >= 0) = total``."""
    first = torch.ones_like(tail[..., :1]) if total is None else total.unsqueeze(-1)
    full = torch.cat([first, tail, torch.zeros_like(tail[..., :1])], dim=-1)
    return full[..., :-1] - full[..., 1:]


def _cdf(z: Tensor, link: str) -> Tensor:
    return torch.sigmoid(z) if link == "logit" else ndtr(z)


def _binary_entropy(z: Tensor, link: str) -> Tensor:
    r"""Entropy of a Bernoulli with success probability ``g(z)``, in log space."""
    if link == "logit":
        # H = log(1 + e^{-|z|}) + |z| sigmoid(-|z|)
        a = z.abs()
        return softplus(-a) + a * torch.sigmoid(-a)
    lp, lq = log_ndtr(z), log_ndtr(-z)
    return -(lp.exp() * lp + lq.exp() * lq)


def _sd(variance: Tensor) -> Tensor:
    # tiny floor: the gradient of sqrt stays finite at a zero variance; the expectations
    # below are even in the standard deviation, so their derivative vanishes there anyway.
    return torch.sqrt(variance.clamp_min(torch.finfo(variance.dtype).tiny))


def _window_nodes(mean: Tensor, sd: Tensor, breaks: Tensor, n: int, extra: Tensor | None = None):
    r"""Composite Gauss-Legendre nodes for :math:`E[h(F)]`, :math:`F \sim N(m, s^2)`.

    The panels ``[breaks[j], breaks[j+1]]`` (``breaks`` increasing, shape ``P+1``) are
    intersected with ``[m - 8 s, m + 8 s]`` in standardised coordinates
    ``t = (F - m)/s``, so that no ``1/s`` factor appears; each panel gets ``n`` nodes and
    empty panels get zero weights. ``extra`` breakpoints (standardised, within +-8) are
    merged in, so that a posterior much narrower than a panel is still resolved.

    Returns:
        Nodes ``F`` and weights including the normal density, both ``... x (P n)``.
    """
    x, w = _leggauss(n, mean)
    t = ((breaks - mean.unsqueeze(-1)) / sd.unsqueeze(-1)).clamp(-_SD_WINDOW, _SD_WINDOW)
    if extra is not None:  # breakpoints in standardised units, merged with ``breaks``
        t = torch.cat([t, extra.expand(*t.shape[:-1], -1)], -1).sort(-1).values
    t_lo, t_hi = t[..., :-1], t[..., 1:]  # ... x P, ordered since breaks are
    half = (0.5 * (t_hi - t_lo)).unsqueeze(-1)
    nodes = ((0.5 * (t_hi + t_lo)).unsqueeze(-1) + half * x).flatten(-2)
    weights = (half * w).flatten(-2) * torch.exp(-0.5 * nodes * nodes) / _SQRT_2PI
    return mean.unsqueeze(-1) + sd.unsqueeze(-1) * nodes, weights


def _ordinal_entropies(
    mean: Tensor, variance: Tensor, thresholds: Tensor, noise: Tensor, link: str
) -> tuple[Tensor, Tensor]:
    r"""``(H[P(y)], E[H(y | f)])`` for :math:`f \sim N(m, v)`, each of shape ``...``."""
    w, s = _mixture(link, mean)
    # P(y >= k) = E[g((f - b_k)/c)] = sum_i w_i Phi(s_i (m - b_k) / sqrt(c^2 + s_i^2 v))
    z = (mean.unsqueeze(-1) - thresholds).unsqueeze(-1) * s
    z = z / torch.sqrt(noise * noise + s * s * variance.unsqueeze(-1).unsqueeze(-1))
    marginal = _tail_to_probs((w * ndtr(z)).sum(-1))
    breaks = torch.stack([thresholds[0] - _ORDINAL_WINDOW * noise, thresholds[-1] + _ORDINAL_WINDOW * noise])
    f, weights = _window_nodes(mean, _sd(variance), breaks, _ORDINAL_NODES)
    conditional = _entropy(_tail_to_probs(_cdf((f.unsqueeze(-1) - thresholds) / noise, link)))
    return _entropy(marginal), (weights * conditional).sum(-1)


def _preference_entropies(
    mean: Tensor, variance: Tensor, noise: Tensor, link: str
) -> tuple[Tensor, Tensor]:
    r"""``(H[P(s)], E[H(s | Delta)])`` for :math:`\Delta \sim N(m, v)`, each of shape ``...``."""
    w, s = _mixture(link, mean)
    p = (w * ndtr(mean.unsqueeze(-1) * s / torch.sqrt(noise * noise + s * s * variance.unsqueeze(-1)))).sum(-1)
    breaks = _as(_PREFERENCE_BREAKS[link], mean) * noise
    extra = _as((-3.0, 0.0, 3.0), mean)
    d, weights = _window_nodes(mean, _sd(variance), breaks, _PREFERENCE_NODES, extra)
    marginal = _entropy(torch.stack([p, 1 - p], dim=-1))
    return marginal, (weights * _binary_entropy(d / noise, link)).sum(-1)


def _bvn_upper(r: Tensor, h: Tensor, k: Tensor) -> Tensor:
    r"""Orthant probability :math:`P(X > h, Y > k)` of a standard bivariate normal.

    Genz's (2004) schemes as in BoTorch's ``bvnu``, with node counts chosen per entry for
    an absolute error below ~1e-7 instead of 5e-16 (8-node polar rule for
    ``|r| < 0.925``, 6-node Taylor rule above); entries with ``h`` or ``k`` beyond +-8.5
    (probability mass below 1e-17) are closed form.
    """
    out = torch.zeros_like(r)
    big = 8.5
    zero = (h > big) | (k > big)
    h_free = (h < -big) & ~zero
    k_free = (k < -big) & ~zero & ~h_free
    both_free = h_free & (k < -big)
    h_only = h_free & ~both_free
    rest = ~(zero | h_free | k_free)
    high = rest & (r.abs() >= 0.925)
    low = rest & ~high
    if both_free.any():
        out = out.masked_fill(both_free, 1.0)
    if h_only.any():
        out = out.index_put((h_only,), ndtr(-k[h_only]))
    if k_free.any():
        out = out.index_put((k_free,), ndtr(-h[k_free]))
    if low.any():
        out = out.index_put((low,), _bvnu_polar(r[low], h[low], k[low], num_points=8))
    if high.any():
        out = out.index_put((high,), _bvnu_taylor(r[high], h[high], k[high], num_points=6))
    return out


def _interaction_information(
    m1: Tensor,
    v1: Tensor,
    md: Tensor,
    vd: Tensor,
    cov: Tensor,
    thresholds: Tensor,
    ordinal_noise: Tensor,
    preference_noise: Tensor,
    ordinal_link: str,
    preference_link: str,
) -> Tensor:
    r"""Mutual information :math:`I(s; y)` of the two outcomes (shape ``...``).

    With the mixtures :math:`g_o \approx \sum_i w_i \Phi(s_i\,\cdot)`,
    :math:`g_p \approx \sum_j u_j \Phi(t_j\,\cdot)` (exact for probit),

    .. math::
        P(s = 1, y \ge k) = \sum_{ij} w_i u_j\, P(U_i > 0, V_j > 0),\quad
        U_i = f(x) - b_k + \tfrac{c_o}{s_i}\epsilon_1,\ V_j = \Delta + \tfrac{c_p}{t_j}\epsilon_2,

    a bivariate normal orthant probability with correlation
    :math:`\mathrm{Cov}(f(x), \Delta) / (\sigma_{U_i}\sigma_{V_j})`. ``P(y)`` and ``P(s)``
    are taken from the same mixtures so that the result is the exact mutual information of
    a (slightly perturbed) valid model, hence non-negative.
    """
    wo, so = _mixture(ordinal_link, m1, interaction=True)
    wp, sp = _mixture(preference_link, m1, interaction=True)
    su = torch.sqrt(v1.unsqueeze(-1) + (ordinal_noise / so) ** 2)  # ... x Ko
    sv = torch.sqrt(vd.unsqueeze(-1) + (preference_noise / sp) ** 2)  # ... x Kp
    h = (thresholds - m1.unsqueeze(-1)).unsqueeze(-1) / su.unsqueeze(-2)  # ... x (r-1) x Ko
    k = -md.unsqueeze(-1) / sv  # ... x Kp
    rho = cov.unsqueeze(-1).unsqueeze(-1) / (su.unsqueeze(-1) * sv.unsqueeze(-2))  # ... x Ko x Kp
    shape = (*h.shape, sp.shape[0])  # ... x (r-1) x Ko x Kp
    hh = h.unsqueeze(-1).expand(shape)
    kk = k.unsqueeze(-2).unsqueeze(-2).expand(shape)
    rr = rho.unsqueeze(-3).expand(shape)
    orthant = _bvn_upper(rr.reshape(-1), hh.reshape(-1), kk.reshape(-1)).reshape(shape)
    joint_tail = (orthant * wo.unsqueeze(-1) * wp).sum((-1, -2))  # P(s=1, y >= k)
    p_s = (wp * ndtr(-k)).sum(-1)
    p_y = _tail_to_probs((wo * ndtr(-h)).sum(-1))
    p_s1y = _tail_to_probs(joint_tail, total=p_s)
    h_sy = _entropy(torch.cat([p_s1y, p_y - p_s1y], dim=-1))
    return _entropy(torch.stack([p_s, 1 - p_s], dim=-1)) + _entropy(p_y) - h_sy


def _check_feedback(feedback: Sequence[str]) -> tuple[bool, bool]:
    kinds = check_feedback(feedback)
    return "ordinal" in kinds, "preference" in kinds


def _check_inputs(thresholds: Tensor, *noises: Tensor) -> None:
    if thresholds.dim() != 1 or thresholds.numel() < 1:
        raise ValueError("thresholds must be a non-empty 1-d tensor b_1 < ... < b_{r-1}.")
    for noise in noises:
        if noise.numel() != 1:
            raise ValueError("noises must be scalar tensors (or tensors with one element).")


def ordinal_information(
    mean: Tensor,
    variance: Tensor,
    thresholds: Tensor,
    noise: Tensor,
    *,
    link: str = "logit",
) -> Tensor:
    r"""Mutual information between a Gaussian latent value and its ordinal label.

    .. math::
        I(f; y) = H\big[E_f P(y \mid f)\big] - E_f\big[H[P(y \mid f)]\big], \qquad
        f \sim N(m, v),

    with :math:`P(y \mid f) = g((b_{y+1} - f)/c_o) - g((b_y - f)/c_o)`. The first term is
    closed form (probit exact, logit through the 4-component probit mixture); the second is
    a Gauss-Legendre integral on ``[b_1 - 15 c_o, b_{r-1} + 15 c_o] ∩ [m - 8 sqrt(v),
    m + 8 sqrt(v)]``. Deterministic and differentiable in ``mean`` and ``variance``.
    Measured against Monte Carlo: within 5e-5 nats in float64 (see the module docstring).

    Args:
        mean: Posterior means ``m``, shape ``...``.
        variance: Posterior variances ``v >= 0``, shape ``...`` (broadcastable).
        thresholds: Increasing finite thresholds ``b_1 .. b_{r-1}``, shape ``r-1``.
        noise: Ordinal noise ``c_o > 0``, a scalar or one-element tensor.
        link: ``"logit"`` (default) or ``"probit"``.

    Returns:
        The information gain in nats, shape ``...``, finite and ``>= 0`` (negative
        rounding residue, below 1e-12, is clamped to 0).

    Example:
        >>> b = torch.tensor([-0.5, 0.0, 0.5], dtype=torch.float64)
        >>> info = ordinal_information(
        ...     torch.zeros(3, dtype=torch.float64),
        ...     torch.tensor([1e-6, 0.1, 1.0], dtype=torch.float64),
        ...     b, torch.tensor(0.1, dtype=torch.float64),
        ... )
    """
    validate_link(link)
    noise = torch.as_tensor(noise, dtype=mean.dtype, device=mean.device).reshape(())
    thresholds = thresholds.to(mean)
    _check_inputs(thresholds, noise)
    mean, variance = torch.broadcast_tensors(mean, variance)
    marginal, conditional = _ordinal_entropies(mean, variance, thresholds, noise, link)
    return (marginal - conditional).clamp_min(0)


def ordinal_preference_information(
    mean: Tensor,
    covariance: Tensor,
    thresholds: Tensor,
    ordinal_noise: Tensor,
    preference_noise: Tensor,
    *,
    ordinal_link: str = "logit",
    preference_link: str = "logit",
    feedback: Sequence[str] = ("ordinal", "preference"),
) -> Tensor:
    r"""Information gain of an ordinal label of ``x`` and a preference between ``x`` and ``x_p``.

    For the bivariate posterior :math:`(f(x), f(x_p)) \sim N(\mu, \Sigma)`, the ordinal label
    ``y`` of ``x`` and the preference ``s`` (:math:`P(s = 1 \mid f) = g(\Delta / c_p)`,
    :math:`\Delta = f(x) - f(x_p)`), conditionally independent given ``f``:

    .. math::
        I(f; s, y) = H\big[E_f P(s, y \mid f)\big] - E\big[H(y \mid f(x))\big]
                     - E\big[H(s \mid \Delta)\big]
                   = I(f; y) + I(f; s) - I(s; y).

    ``I(f; y)`` and ``I(f; s)`` are 1-D quantities (closed-form marginals, Gauss-Legendre
    conditional entropies); the interaction ``I(s; y)`` uses bivariate normal orthant
    probabilities (see :func:`_interaction_information`). It is clamped to
    ``[0, min(I(f; y), I(f; s))]``, which are exact bounds it can only miss by its own
    approximation error, so that always
    ``max(I(f;y), I(f;s)) <= I(f; s, y) <= I(f;y) + I(f;s)``.
    Measured against Monte Carlo (float64): within 6e-4 nats for logit links (the
    interaction's 2-component mixture dominates), 2e-4 for probit links.

    Args:
        mean: ``... x 2`` means of ``(f(x), f(x_p))``.
        covariance: ``... x 2 x 2`` covariances.
        thresholds: Increasing finite thresholds ``b_1 .. b_{r-1}``, shape ``r-1``.
        ordinal_noise: ``c_o > 0``, scalar or one-element tensor.
        preference_noise: ``c_p > 0``, scalar or one-element tensor.
        ordinal_link: ``"logit"`` (default) or ``"probit"``.
        preference_link: ``"logit"`` (default) or ``"probit"``.
        feedback: The outcomes observed: ``("ordinal",)``, ``("preference",)`` or both.

    Returns:
        The information gain in nats, shape ``...``, finite and ``>= 0``.

    Example:
        >>> b = torch.cumsum(torch.tensor([-0.5, 0.4, 0.4, 0.4], dtype=torch.float64), 0)
        >>> mean = torch.tensor([[0.1, 0.0]], dtype=torch.float64)
        >>> cov = torch.tensor([[[0.3, 0.1], [0.1, 0.2]]], dtype=torch.float64)
        >>> info = ordinal_preference_information(
        ...     mean, cov, b, torch.tensor(0.1), torch.tensor(0.02)
        ... )  # shape 1
    """
    use_ordinal, use_preference = _check_feedback(feedback)
    batch = torch.broadcast_shapes(mean.shape[:-1], covariance.shape[:-2]) if mean.dim() and covariance.dim() > 1 else None
    if batch is not None and math.prod(batch) > _CHUNK:
        # large batches in blocks whose quadrature arrays stay in cache
        flat_m = mean.expand(*batch, mean.shape[-1]).reshape(-1, mean.shape[-1])
        flat_c = covariance.expand(*batch, *covariance.shape[-2:]).reshape(-1, *covariance.shape[-2:])
        parts = [
            ordinal_preference_information(
                m, c, thresholds, ordinal_noise, preference_noise,
                ordinal_link=ordinal_link, preference_link=preference_link, feedback=feedback,
            )
            for m, c in zip(flat_m.split(_CHUNK), flat_c.split(_CHUNK))
        ]
        return torch.cat(parts).reshape(batch)
    terms = _Terms(mean, covariance, thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link)
    info_y = terms.ordinal() if use_ordinal else None
    info_s = terms.preference() if use_preference else None
    if info_s is None:
        return info_y
    if info_y is None:
        return info_s
    return terms.joint(info_y, info_s)


class _Terms:
    """Shared preprocessing of the bivariate posterior and the three information terms."""

    def __init__(self, mean, covariance, thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link):
        validate_link(ordinal_link)
        validate_link(preference_link)
        if mean.shape[-1:] != (2,) or covariance.shape[-2:] != (2, 2):
            raise ValueError("mean must be `... x 2` and covariance `... x 2 x 2`.")
        kw = {"dtype": mean.dtype, "device": mean.device}
        self.ordinal_noise = torch.as_tensor(ordinal_noise, **kw).reshape(())
        self.preference_noise = torch.as_tensor(preference_noise, **kw).reshape(())
        self.thresholds = thresholds.to(mean)
        _check_inputs(self.thresholds, self.ordinal_noise, self.preference_noise)
        self.links = (ordinal_link, preference_link)
        batch = torch.broadcast_shapes(mean.shape[:-1], covariance.shape[:-2])
        mean = mean.expand(*batch, 2)
        covariance = covariance.expand(*batch, 2, 2)
        self.m1, m2 = mean[..., 0], mean[..., 1]
        self.v1, v2 = covariance[..., 0, 0], covariance[..., 1, 1]
        self.c12 = 0.5 * (covariance[..., 0, 1] + covariance[..., 1, 0])
        self.md = self.m1 - m2
        self.vd = (self.v1 + v2 - 2 * self.c12).clamp_min(0)  # rounding can make it -1e-17

    def ordinal(self, idx=Ellipsis) -> Tensor:
        marginal, conditional = _ordinal_entropies(
            self.m1[idx], self.v1[idx], self.thresholds, self.ordinal_noise, self.links[0]
        )
        return (marginal - conditional).clamp_min(0)

    def preference(self, idx=Ellipsis) -> Tensor:
        marginal, conditional = _preference_entropies(self.md[idx], self.vd[idx], self.preference_noise, self.links[1])
        return (marginal - conditional).clamp_min(0)

    def joint(self, info_y: Tensor, info_s: Tensor, idx=Ellipsis) -> Tensor:
        info_sy = _interaction_information(
            self.m1[idx], self.v1[idx], self.md[idx], self.vd[idx], (self.v1 - self.c12)[idx],
            self.thresholds, self.ordinal_noise, self.preference_noise, *self.links,
        )
        info_sy = torch.minimum(info_sy.clamp_min(0), torch.minimum(info_y, info_s))
        return info_y + info_s - info_sy


def argmax_ordinal_preference_information(
    mean: Tensor,
    covariance: Tensor,
    thresholds: Tensor,
    ordinal_noise: Tensor,
    preference_noise: Tensor,
    *,
    ordinal_link: str = "logit",
    preference_link: str = "logit",
) -> tuple[int, Tensor]:
    r"""The maximiser of :func:`ordinal_preference_information` over ``N`` candidates, exactly.

    The joint value lies in ``[max(I(f;y), I(f;s)), I(f;y) + I(f;s)]`` (the interaction is
    clamped to ``[0, min(I(f;y), I(f;s))]``), so a candidate whose upper bound is below the
    best lower bound cannot be the maximiser: the costly interaction term (bivariate orthant
    probabilities) is computed only for the others. The returned index and value are those
    of ``ordinal_preference_information(...).argmax()`` (ties aside), typically at a fraction
    of the cost when many candidates carry little information.

    Args:
        mean: ``N x 2`` means of ``(f(x), f(x_p))``.
        covariance: ``N x 2 x 2`` covariances.
        thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link: As for
            :func:`ordinal_preference_information`.

    Returns:
        ``(index, value)``: the maximiser's index and its information gain (nats).
    """
    if mean.dim() != 2 or mean.shape[0] < 1:
        raise ValueError(f"mean must be N x 2 with N >= 1, got shape {tuple(mean.shape)}.")
    terms = _Terms(mean, covariance, thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link)
    # in chunks: the quadrature arrays of a chunk stay in cache (measured ~1.4x faster)
    blocks = torch.arange(mean.shape[0], device=mean.device).split(_CHUNK)
    info_y = torch.cat([terms.ordinal(b) for b in blocks])
    info_s = torch.cat([terms.preference(b) for b in blocks])
    upper = info_y + info_s
    # the exact value of the most promising few gives a much better lower bound than
    # max(I(f;y), I(f;s)); then only candidates whose upper bound reaches it are evaluated
    first = upper.topk(min(_ARGMAX_FIRST, upper.numel())).indices
    joint_first = terms.joint(info_y[first], info_s[first], first)
    lower = torch.maximum(joint_first.max(), torch.maximum(info_y, info_s).max())
    rest = upper >= lower
    rest[first] = False
    others = rest.nonzero().flatten()
    candidates = torch.cat([first, others])
    joint = torch.cat([joint_first, *(terms.joint(info_y[b], info_s[b], b) for b in others.split(_CHUNK))])
    best = int(joint.argmax())
    return int(candidates[best]), joint[best]
