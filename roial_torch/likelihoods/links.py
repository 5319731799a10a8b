r"""Link functions ``g`` and their log-space helpers.

A link maps a standardised utility difference ``z`` to a probability ``g(z)``. Two links
are supported, both symmetric (``g(-z) = 1 - g(z)``):

- ``"logit"``: the logistic sigmoid :math:`g(z) = 1 / (1 + e^{-z})` (the paper's choice);
- ``"probit"``: the standard normal CDF :math:`g(z) = \Phi(z)`.

Every quantity the likelihoods need is computed here in log space so that it is finite
for any finite argument (``|z|`` up to ``1e6`` and beyond):

- :func:`log_cdf`: :math:`\log g(z)`;
- :func:`log_cdf_interval`: :math:`\log(g(a) - g(c))` for ``c < a`` with either bound
  allowed to be infinite (the outer ordinal categories);
- :func:`cdf_interval_derivatives`: the first and negated second derivative of
  :math:`\log(g(a - t) - g(c - t))` with respect to ``t`` at ``t = 0``, in closed form
  for the Newton solver.

The logistic sigmoid is also available as a mixture of probits,
:math:`\sigma(z) \approx \sum_i w_i \Phi(s_i z)` (:data:`PROBIT_MIXTURE_WEIGHTS`,
:data:`PROBIT_MIXTURE_SCALES`, maximum absolute error 5e-6), which makes Gaussian
expectations of the link closed form (:func:`expected_cdf`).
"""

from __future__ import annotations


import torch
from botorch.utils.probability.utils import log_ndtr, log_phi, log_prob_normal_in, ndtr
from botorch.utils.safe_math import log1mexp
from torch import Tensor

from roial_torch.vocabulary import LINKS, check_link  # noqa: F401  (LINKS: re-exported by likelihoods)


#: Weights of the 4-component probit mixture approximating the logistic sigmoid.
PROBIT_MIXTURE_WEIGHTS = (0.05987821, 0.36983917, 0.460526, 0.10975661)
#: Scales of the 4-component probit mixture approximating the logistic sigmoid.
PROBIT_MIXTURE_SCALES = (0.32048106, 0.47352832, 0.69579707, 1.01909603)


def logsigmoid(z: Tensor) -> Tensor:
    r""":math:`\log\sigma(z) = \min(z, 0) - \log(1 + e^{-|z|})`, exact in both tails.

    (``torch.nn.functional.logsigmoid`` computes the same but is about 500x slower on
    small CPU tensors in the torch builds measured here.)
    """
    return torch.clamp_max(z, 0.0) - torch.log1p(torch.exp(-z.abs()))


#: The links' validation is the vocabulary's (one rule everywhere).
validate_link = check_link


def cdf(z: Tensor, link: str) -> Tensor:
    r"""The link :math:`g(z)`."""
    return torch.sigmoid(z) if link == "logit" else ndtr(z)


def log_cdf(z: Tensor, link: str) -> Tensor:
    r"""Log of the link, :math:`\log g(z)`, accurate in both tails."""
    return logsigmoid(z) if link == "logit" else log_ndtr(z)


def _safe(x: Tensor, keep: Tensor) -> Tensor:
    # Replace masked-out (infinite) entries by 0 so that neither the value nor the
    # gradient of the branch that is not taken can produce NaN ("double where").
    return torch.where(keep, x, torch.zeros_like(x))


def log_cdf_interval(upper: Tensor, lower: Tensor, link: str) -> Tensor:
    r"""Log-probability of an interval, :math:`\log(g(a) - g(c))` for ``c < a``.

    ``upper`` (``a``) may be ``+inf`` and ``lower`` (``c``) may be ``-inf``; the result and
    its gradient are finite wherever ``c < a`` and at least one bound is finite.

    For the logistic link the identity
    :math:`\sigma(a) - \sigma(c) = \sigma(a)\,\sigma(-c)\,(1 - e^{c - a})` gives
    :math:`\log\sigma(a) + \log\sigma(-c) + \log(1 - e^{c-a})`, with no cancellation.
    For the probit link BoTorch's ``log_prob_normal_in`` is used for two finite bounds.

    Args:
        upper: Upper bounds ``a``, any shape.
        lower: Lower bounds ``c``, broadcastable with ``upper``.
        link: ``"logit"`` or ``"probit"``.

    Returns:
        The log-probabilities, of the broadcast shape.
    """
    upper, lower = torch.broadcast_tensors(upper, lower)
    has_upper = torch.isfinite(upper)
    has_lower = torch.isfinite(lower)
    a = _safe(upper, has_upper)
    c = _safe(lower, has_lower)
    if link == "logit":
        both = has_upper & has_lower
        gap = _safe(c - a, both) - (~both).to(a.dtype)  # any negative value where unused
        return (
            torch.where(has_upper, logsigmoid(a), torch.zeros_like(a))
            + torch.where(has_lower, logsigmoid(-c), torch.zeros_like(c))
            + torch.where(both, log1mexp(gap), torch.zeros_like(gap))
        )
    # probit
    only_upper = has_upper & ~has_lower
    only_lower = has_lower & ~has_upper
    both = has_upper & has_lower
    out = torch.zeros_like(a)
    out = torch.where(only_upper, log_ndtr(a), out)
    out = torch.where(only_lower, log_ndtr(-c), out)
    if both.any():
        # log_prob_normal_in requires lower < upper everywhere; feed a dummy interval
        # where the entry is not a two-sided one.
        lo = torch.where(both, c, torch.full_like(c, -1.0))
        hi = torch.where(both, a, torch.full_like(a, 1.0))
        out = torch.where(both, log_prob_normal_in(lo, hi), out)
    return out


def cdf_interval_derivatives(
    upper: Tensor, lower: Tensor, link: str
) -> tuple[Tensor, Tensor, Tensor]:
    r"""Log-probability of an interval and its derivatives under a common shift.

    With :math:`\ell(t) = \log(g(a - t) - g(c - t))` this returns
    :math:`\ell(0)`, :math:`d = \ell'(0)` and :math:`w = -\ell''(0) \ge 0`.

    Logistic link, :math:`s_a = \sigma(a)`, :math:`s_c = \sigma(c)` (exact, no division
    by a difference of probabilities):

    .. math::
        d = s_a + s_c - 1, \qquad w = s_a (1 - s_a) + s_c (1 - s_c).

    Probit link, :math:`Z = \Phi(a) - \Phi(c)`, ratios evaluated in log space:

    .. math::
        d = \frac{\phi(c) - \phi(a)}{Z}, \qquad
        w = \frac{a\phi(a) - c\phi(c)}{Z} + d^2 ,

    which equals one minus the variance of a standard normal truncated to
    :math:`[c, a]`, hence lies in ``[0, 1]``. Far in a tail, where this difference cancels,
    an asymptotic series is used (:func:`_probit_curvature`); the result is clamped to
    ``[0, 1]`` against rounding (exact bounds, not tuning constants).

    Args:
        upper: Upper bounds ``a`` (``+inf`` allowed).
        lower: Lower bounds ``c`` (``-inf`` allowed), broadcastable with ``upper``.
        link: ``"logit"`` or ``"probit"``.

    Returns:
        ``(log_prob, d, w)``, each of the broadcast shape.
    """
    upper, lower = torch.broadcast_tensors(upper, lower)
    log_p = log_cdf_interval(upper, lower, link)
    has_upper = torch.isfinite(upper)
    has_lower = torch.isfinite(lower)
    if link == "logit":
        s_a = torch.where(has_upper, torch.sigmoid(_safe(upper, has_upper)), torch.ones_like(upper))
        s_c = torch.where(has_lower, torch.sigmoid(_safe(lower, has_lower)), torch.zeros_like(lower))
        return log_p, s_a + s_c - 1, s_a * (1 - s_a) + s_c * (1 - s_c)
    a = _safe(upper, has_upper)
    c = _safe(lower, has_lower)
    zero = torch.zeros_like(a)
    r_a = torch.where(has_upper, torch.exp(log_phi(a) - log_p), zero)  # phi(a) / Z
    r_c = torch.where(has_lower, torch.exp(log_phi(c) - log_p), zero)  # phi(c) / Z
    d = r_c - r_a
    return log_p, d, _probit_curvature(a, c, has_upper, has_lower, r_a, r_c, d)


# Beyond this distance into a tail, a r_a + d^2 cancels catastrophically (relative error
# about a^2 * eps) while the asymptotic series below is accurate to about 1e4 / a^12.
_TAIL = 40.0


def _probit_curvature(a, c, has_upper, has_lower, r_a, r_c, d) -> Tensor:
    r"""``w = 1 - Var[N(0,1) truncated to [c, a]]`` without cancellation in the tails.

    Directly, ``w = a r_a - c r_c + d^2``. When the interval lies far in one tail and the
    far bound's density is negligible, the truncated normal is the one-sided one at the
    near bound ``u`` (reflected to ``u < 0``), whose curvature is
    :math:`\lambda(u)(u + \lambda(u))` with the inverse Mills ratio :math:`\lambda`; from
    the asymptotic series :math:`\Phi(u) = \phi(u)/|u| \cdot S`,
    :math:`S = \sum_k (-1)^k (2k-1)!!\, u^{-2k}`, it equals :math:`-u^2 (S - 1) / S^2`.
    """
    w = a * r_a - c * r_c + d * d
    # Near bound u (< 0 after reflection) and the log-density ratio of far to near bound.
    upper_side = has_upper & (~has_lower | (a + c <= 0))
    u = torch.where(upper_side, a, -c)
    far = torch.where(upper_side, c, -a)
    has_far = has_upper & has_lower
    log_ratio = torch.where(has_far, log_phi(_safe(far, has_far)) - log_phi(u), torch.full_like(u, -torch.inf))
    tail = (u < -_TAIL) & (log_ratio < -50.0)
    if tail.any():
        inv = 1.0 / torch.where(tail, u, torch.full_like(u, -_TAIL)) ** 2
        s_minus_1 = torch.zeros_like(inv)
        term = torch.ones_like(inv)
        for k in range(1, 7):
            term = -term * (2 * k - 1) * inv
            s_minus_1 = s_minus_1 + term
        asym = -s_minus_1 / inv / (1 + s_minus_1) ** 2
        w = torch.where(tail, asym, w)
    return w.clamp(0.0, 1.0)


def expected_cdf(z_mean: Tensor, z_var: Tensor, link: str) -> Tensor:
    r"""Gaussian expectation of the link, :math:`E[g(Z)]` for :math:`Z \sim N(\mu, v)`.

    Probit: exactly :math:`\Phi(\mu / \sqrt{1 + v})`. Logit: through the probit mixture,
    :math:`\sum_i w_i \Phi(s_i \mu / \sqrt{1 + s_i^2 v})` (error below 5e-6).

    Args:
        z_mean: Means ``mu``, any shape.
        z_var: Variances ``v >= 0``, broadcastable with ``z_mean``.
        link: ``"logit"`` or ``"probit"``.

    Returns:
        The expectations, of the broadcast shape.
    """
    if link == "probit":
        return ndtr(z_mean / torch.sqrt(1 + z_var))
    w, s = mixture_tensors(z_mean)
    z_mean, z_var = z_mean.unsqueeze(-1), z_var.unsqueeze(-1)
    return (w * ndtr(s * z_mean / torch.sqrt(1 + s * s * z_var))).sum(-1)


def mixture_tensors(like: Tensor) -> tuple[Tensor, Tensor]:
    """The probit-mixture weights and scales as tensors with ``like``'s dtype and device."""
    kw = {"dtype": like.dtype, "device": like.device}
    return torch.tensor(PROBIT_MIXTURE_WEIGHTS, **kw), torch.tensor(PROBIT_MIXTURE_SCALES, **kw)


