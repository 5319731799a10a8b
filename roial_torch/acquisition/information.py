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
- Conditional entropies :math:`E[H(y \mid f)]`, :math:`E[H(s \mid \Delta)]` are Gaussian
  expectations of fixed functions of the standardised latent value, tabulated once per
  setting as bicubic splines (:mod:`~roial_torch.acquisition.expected_entropy`, interpolation
  error below 1e-6 nats for every mean and every standard deviation from 0 to infinity):
  a lookup of 16 coefficients per candidate instead of a quadrature.
- The joint information uses :math:`I(f; s, y) = I(f; y) + I(f; s) - I(s; y)` (valid since
  ``s`` and ``y`` are conditionally independent given ``f``). Only the interaction
  :math:`I(s; y)` needs the bivariate posterior; it is computed exactly (probit) or under a
  2-component probit mixture of the logistic (max error 5e-4), consistently for all its
  marginals, from bivariate normal orthant probabilities
  (:mod:`~roial_torch.acquisition.bivariate_normal`, error below 1e-7, all thresholds of a
  candidate in one pass).

Measured against scrambled-Sobol Monte Carlo (2^20 samples, ``tests/acquisition``): within
6e-4 nats (logit links; the interaction's 2-component mixture dominates), 2e-4 (probit).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from botorch.utils.probability.utils import ndtr
from torch import Tensor

from roial_torch.acquisition.bivariate_normal import bivariate_normal_orthants
from roial_torch.acquisition.expected_entropy import (
    ordinal_entropy_table,
    preference_entropy_table,
)
from roial_torch.likelihoods.links import (
    PROBIT_MIXTURE_SCALES,
    PROBIT_MIXTURE_WEIGHTS,
    validate_link,
)
from roial_torch.vocabulary import check_feedback

#: 2-component probit mixture of the logistic, ``sigmoid(z) ~ sum_i w_i Phi(s_i z)``
#: (fitted here; maximum absolute error 5.2e-4), used for the interaction term only.
_INTERACTION_WEIGHTS = (0.43544116, 0.56455884)
_INTERACTION_SCALES = (0.43526575, 0.76848086)

_CHUNK = 2048  # candidates per block (the arrays of a block stay in cache)
_ARGMAX_FIRST = 64  # candidates evaluated in full first by argmax_ordinal_preference_information
#: Slack (nats) of the pruning bounds of argmax_ordinal_preference_information against the
#: rounding and rule errors of the values they bound (about 1e-6).
_PRUNE_SLACK = 1e-5


def _as(values: Sequence[float], like: Tensor) -> Tensor:
    return torch.tensor(values, dtype=like.dtype, device=like.device)


def _mixture(link: str, like: Tensor, *, interaction: bool = False) -> tuple[Tensor, Tensor]:
    """Weights and scales ``(w, s)`` with ``g(z) ~ sum_i w_i Phi(s_i z)`` (exact for probit)."""
    if link == "probit":
        return _as((1.0,), like), _as((1.0,), like)
    if interaction:
        return _as(_INTERACTION_WEIGHTS, like), _as(_INTERACTION_SCALES, like)
    return _as(PROBIT_MIXTURE_WEIGHTS, like), _as(PROBIT_MIXTURE_SCALES, like)


def _entropy(p: Tensor, dim: int = -1) -> Tensor:
    r"""Entropy :math:`-\sum p \log p` over ``dim``.

    Probabilities computed as differences may be ``-1e-17`` or exactly 0; they are clamped
    to ``[0, ...]`` (rounding) and ``log`` is taken of ``max(p, tiny)``, which keeps both
    the value and the gradient finite at ``p = 0`` (where ``p log p`` is continuous).
    """
    p = p.clamp_min(0)
    return -(p * torch.log(p.clamp_min(torch.finfo(p.dtype).tiny))).sum(dim)


def _tail_to_probs(tail: Tensor, total: Tensor | None = None) -> Tensor:
    """Category probabilities ``r x ...`` from ``P(y >= k)``, ``k = 1..r-1`` (first dim)."""
    first = torch.ones_like(tail[:1]) if total is None else total.unsqueeze(0)
    full = torch.cat([first, tail, torch.zeros_like(tail[:1])], dim=0)
    return full[:-1] - full[1:]


def _tails(z: Tensor, variance: Tensor, w: Tensor, s: Tensor) -> Tensor:
    r""":math:`\sum_i w_i \Phi(s_i z / \sqrt{1 + s_i^2 v})` for standardised ``z`` (``K x ...``)."""
    out = torch.zeros_like(z)
    for wi, si in zip(w.tolist(), s.tolist()):
        out = out + wi * ndtr(z * (si * torch.rsqrt(1 + si * si * variance)))
    return out


def _ordinal_entropies(
    mean: Tensor, variance: Tensor, thresholds: Tensor, noise: Tensor, link: str
) -> tuple[Tensor, Tensor]:
    r"""``(H[P(y)], E[H(y | f)])`` for :math:`f \sim N(m, v)`, each of shape ``...``."""
    w, s = _mixture(link, mean)
    # P(y >= k) = E[g((f - b_k)/c)] = sum_i w_i Phi(s_i (m - b_k)/c / sqrt(1 + s_i^2 v / c^2))
    z = (mean - thresholds.view(-1, *([1] * mean.dim()))) / noise
    v = variance / (noise * noise)
    marginal = _entropy(_tail_to_probs(_tails(z, v, w, s)), dim=0)
    table, origin = ordinal_entropy_table(thresholds, noise, link)
    return marginal, table((mean - origin) / noise, v)


def _preference_entropies(
    mean: Tensor, variance: Tensor, noise: Tensor, link: str
) -> tuple[Tensor, Tensor]:
    r"""``(H[P(s)], E[H(s | Delta)])`` for :math:`\Delta \sim N(m, v)`, each of shape ``...``."""
    w, s = _mixture(link, mean)
    z, v = mean / noise, variance / (noise * noise)
    p = _tails(z, v, w, s)
    marginal = _entropy(torch.stack([p, 1 - p]), dim=0)
    return marginal, preference_entropy_table(link)(z, v)


def _interaction_tails(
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
) -> tuple[Tensor, Tensor, Tensor]:
    r"""``(P(s = 1), P(y >= k), P(s = 1, y >= k))`` under the interaction's mixtures.

    With :math:`g_o \approx \sum_i w_i \Phi(s_i\,\cdot)`, :math:`g_p \approx \sum_j u_j
    \Phi(t_j\,\cdot)` (exact for probit),

    .. math::
        P(s = 1, y \ge k) = \sum_{ij} w_i u_j\, P(U_i > 0, V_j > 0),\quad
        U_i = f(x) - b_k + \tfrac{c_o}{s_i}\epsilon_1,\ V_j = \Delta + \tfrac{c_p}{t_j}\epsilon_2,

    a bivariate normal orthant probability with correlation
    :math:`\mathrm{Cov}(f(x), \Delta) / (\sigma_{U_i}\sigma_{V_j})`; the ``r - 1``
    thresholds of one pair ``(i, j)`` share that correlation and are computed in one pass.

    Args:
        m1, v1, md, vd, cov: ``C`` means and variances of ``f(x)`` and ``Delta`` and their
            covariance.
        thresholds: ``K x 1`` thresholds, or ``K x C`` per candidate.

    Returns:
        ``C``, ``(r-1) x C`` and ``(r-1) x C`` probabilities.
    """
    wo, so = _mixture(ordinal_link, m1, interaction=True)
    wp, sp = _mixture(preference_link, m1, interaction=True)
    su = torch.sqrt(v1 + (ordinal_noise / so).unsqueeze(-1) ** 2)  # I x C
    sv = torch.sqrt(vd + (preference_noise / sp).unsqueeze(-1) ** 2)  # J x C
    h = (thresholds.unsqueeze(1) - m1) / su  # K x I x C
    k = -md / sv  # J x C
    rho = cov / (su.unsqueeze(1) * sv)  # I x J x C
    I, J = su.shape[0], sv.shape[0]
    orthants = bivariate_normal_orthants(h.unsqueeze(2), k, rho)  # K x I x J x C
    weights = (wo.unsqueeze(-1) * wp).view(1, I, J, 1)
    joint_tail = (orthants * weights).sum((1, 2))
    p_s = (wp.unsqueeze(-1) * ndtr(-k)).sum(0)
    y_tail = (wo.view(1, I, 1) * ndtr(-h)).sum(1)
    return p_s, y_tail, joint_tail


def _mutual_information(p_s: Tensor, y_tail: Tensor, joint_tail: Tensor) -> Tensor:
    r""":math:`I(s; y)` from ``P(s = 1)``, ``P(y >= k)`` and ``P(s = 1, y >= k)`` (first dim ``k``)."""
    p_y = _tail_to_probs(y_tail)
    p_s1y = _tail_to_probs(joint_tail, total=p_s)
    h_sy = _entropy(torch.cat([p_s1y, p_y - p_s1y], dim=0), dim=0)
    return _entropy(torch.stack([p_s, 1 - p_s]), dim=0) + _entropy(p_y, dim=0) - h_sy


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
    read from a table of :math:`E[H(y \mid f)]` over ``((m - b_1)/c_o, v/c_o^2)`` built once
    for the gaps ``(b_{k+1} - b_k)/c_o`` (about 0.1 s, then cached; interpolation error below
    6e-7 nats, see :mod:`~roial_torch.acquisition.expected_entropy`). Deterministic and
    differentiable in ``mean`` and ``variance`` (not in the thresholds' gaps or ``c_o``
    beyond the table's coordinates). Measured against Monte Carlo: within 5e-4 nats in
    float64 (the probit term on wide posteriors; see the module docstring).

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

    ``I(f; y)`` and ``I(f; s)`` are 1-D quantities (closed-form marginals, tabulated
    conditional entropies); the interaction ``I(s; y)`` uses bivariate normal orthant
    probabilities (see :func:`_interaction_tails`). It is clamped to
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
    terms = _Terms(mean, covariance, thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link)
    blocks = terms.blocks()
    info_y = torch.cat([terms.ordinal(b) for b in blocks]) if use_ordinal else None
    info_s = torch.cat([terms.preference(b) for b in blocks]) if use_preference else None
    if info_s is None:
        out = info_y
    elif info_y is None:
        out = info_s
    else:
        out = torch.cat([terms.joint(info_y[b], info_s[b], b) for b in blocks])
    return out.reshape(terms.batch)


def feedback_probabilities(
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
    r"""The predictive probabilities of a query's outcomes, :math:`E_f P(s, y \mid f)`: ``... x n``.

    Under the same approximations as :func:`ordinal_preference_information`'s interaction
    (the 2-component probit mixture of the logistic; exact for probit links), so that the
    entropies of these probabilities are consistent with each other (what a mixture's Jensen
    gap needs, :func:`~roial_torch.acquisition.mixture.mixture_feedback_information`).

    Args:
        mean, covariance: ``... x 2`` and ``... x 2 x 2``: the posterior of
            :math:`(f(x), f(x_p))` (with ``feedback=("ordinal",)`` only the first coordinate is used).
        thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link, feedback:
            As :func:`ordinal_preference_information`.

    Returns:
        Outcome probabilities summing to 1 over the last dimension: ``r`` labels
        (``("ordinal",)``), ``2`` preferences (``s = 1`` first; ``("preference",)``), or ``2 r``
        joint outcomes (``(s = 1, y = 0..r-1)`` then ``(s = 0, y = 0..r-1)``).
    """
    use_ordinal, use_preference = _check_feedback(feedback)
    terms = _Terms(mean, covariance, thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link)
    p_s, y_tail, joint_tail = _interaction_tails(
        terms.m1, terms.v1, terms.md, terms.vd, terms.cov, terms.thresholds.view(-1, 1), terms.ordinal_noise,
        terms.preference_noise, *terms.links,
    )
    p_y = _tail_to_probs(y_tail)  # r x C
    if use_ordinal and use_preference:
        p_s1y = _tail_to_probs(joint_tail, total=p_s)
        out = torch.cat([p_s1y, p_y - p_s1y], dim=0)
    elif use_ordinal:
        out = p_y
    else:
        out = torch.stack([p_s, 1 - p_s])
    return out.clamp_min(0).T.reshape(*terms.batch, -1)


class _Terms:
    """Shared preprocessing of the bivariate posterior and the three information terms.

    The batch is flattened to ``C`` candidates; each term takes a block of indices (a
    slice or an index tensor) so that its arrays stay in cache.
    """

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
        self.batch = torch.broadcast_shapes(mean.shape[:-1], covariance.shape[:-2])
        mean = mean.expand(*self.batch, 2).reshape(-1, 2)
        covariance = covariance.expand(*self.batch, 2, 2).reshape(-1, 2, 2)
        self.m1, m2 = mean[:, 0], mean[:, 1]
        self.v1, v2 = covariance[:, 0, 0], covariance[:, 1, 1]
        c12 = 0.5 * (covariance[:, 0, 1] + covariance[:, 1, 0])
        self.md = self.m1 - m2
        self.vd = (self.v1 + v2 - 2 * c12).clamp_min(0)  # rounding can make it -1e-17
        self.cov = self.v1 - c12  # Cov(f(x), Delta)

    def blocks(self) -> list[slice]:
        n = self.m1.shape[0]
        return [slice(i, min(i + _CHUNK, n)) for i in range(0, max(n, 1), _CHUNK)]

    def ordinal(self, idx=slice(None)) -> Tensor:
        marginal, conditional = _ordinal_entropies(
            self.m1[idx], self.v1[idx], self.thresholds, self.ordinal_noise, self.links[0]
        )
        return (marginal - conditional).clamp_min(0)

    def preference(self, idx=slice(None)) -> Tensor:
        marginal, conditional = _preference_entropies(self.md[idx], self.vd[idx], self.preference_noise, self.links[1])
        return (marginal - conditional).clamp_min(0)

    def interaction(self, idx=slice(None)) -> Tensor:
        r""":math:`I(s; y)` of the candidates ``idx``."""
        tails = _interaction_tails(
            self.m1[idx], self.v1[idx], self.md[idx], self.vd[idx], self.cov[idx],
            self.thresholds.view(-1, 1), self.ordinal_noise, self.preference_noise, *self.links,
        )
        return _mutual_information(*tails)

    def joint(self, info_y: Tensor, info_s: Tensor, idx=slice(None)) -> Tensor:
        info_sy = torch.minimum(self.interaction(idx).clamp_min(0), torch.minimum(info_y, info_s))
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
    incumbent: float = -math.inf,
) -> tuple[int | None, Tensor]:
    r"""The maximiser of :func:`ordinal_preference_information` over ``N`` candidates, exactly.

    Branch and bound on the costly term, the interaction :math:`I(s; y)` (bivariate orthant
    probabilities, ``4 (r - 1)`` per candidate): the joint value
    ``J = I(f;y) + I(f;s) - I(s;y)`` (the interaction clamped to ``[0, min(I(f;y), I(f;s))]``)
    is at most ``U = I(f;y) + I(f;s)``, from the tabulated single-feedback terms (cheap). The
    exact ``J`` of the ``64`` best ``U`` gives a first incumbent; the others whose ``U``
    reaches it are evaluated in decreasing order of ``U``, in blocks of growing size,
    stopping as soon as no remaining bound reaches the incumbent. A slack of ``1e-5`` nats
    covers the rule errors of the bounded values, so the returned index and value are those
    of ``ordinal_preference_information(...).argmax()`` unless two candidates tie within it.

    **Across blocks.** With an ``incumbent`` (the best value of the candidates scored before,
    e.g. in earlier blocks of a huge space), the candidates whose bound ``U`` cannot reach it
    are discarded before any exact value, and the result is the best candidate whose value
    *exceeds* the incumbent, or ``None`` when none does (a tie keeps the earlier candidate,
    as ``argmax`` keeps the first).

    How much this saves depends on the interaction: measured on the loop's models (8,000
    actions, ROI lambda = -0.45), ``U`` discards 20% of the ROI at 30 and 80 trials and 68%
    at 240 trials. (A tighter bound from coarsening ``y`` to the binary outcome at the
    nearest threshold, valid by data processing, discarded a further 20-70% but cost half
    of the exact term it saved, so it is not used.)

    Args:
        mean: ``N x 2`` means of ``(f(x), f(x_p))``.
        covariance: ``N x 2 x 2`` covariances.
        thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link: As for
            :func:`ordinal_preference_information`.
        incumbent: A value to beat (default ``-inf``: none).

    Returns:
        ``(index, value)``: the maximiser's index and its information gain (nats); with an
        incumbent that no candidate exceeds, ``(None, -inf)``.
    """
    if mean.dim() != 2 or mean.shape[0] < 1:
        raise ValueError(f"mean must be N x 2 with N >= 1, got shape {tuple(mean.shape)}.")
    terms = _Terms(mean, covariance, thresholds, ordinal_noise, preference_noise, ordinal_link, preference_link)
    blocks = terms.blocks()
    info_y = torch.cat([terms.ordinal(b) for b in blocks])
    info_s = torch.cat([terms.preference(b) for b in blocks])
    upper = info_y + info_s
    if incumbent > -math.inf:
        pool = (upper + _PRUNE_SLACK >= incumbent).nonzero().flatten()  # those that may beat it
        if pool.numel() == 0:
            return None, upper.new_tensor(-math.inf)
        first = pool[upper[pool].topk(min(_ARGMAX_FIRST, pool.numel())).indices]
    else:
        first = upper.topk(min(_ARGMAX_FIRST, upper.numel())).indices
    joint_first = terms.joint(info_y[first], info_s[first], first)
    best_at = int(joint_first.argmax())
    best_index, best_value = int(first[best_at]), joint_first[best_at]
    if not bool(best_value > incumbent):
        best_index, best_value = None, upper.new_tensor(incumbent)
    open_ = upper + _PRUNE_SLACK >= best_value
    open_[first] = False
    others = open_.nonzero().flatten()
    if others.numel() == 0:
        return (best_index, best_value) if best_index is not None else (None, upper.new_tensor(-math.inf))
    bound = upper[others]
    order = bound.argsort(descending=True)
    others, bound = others[order], bound[order]
    start, size = 0, _ARGMAX_FIRST
    while start < others.numel() and float(bound[start]) + _PRUNE_SLACK >= float(best_value):
        # the open candidates of the next block (blocks grow geometrically: few iterations)
        stop = start + size
        block = others[start:stop][bound[start:stop] + _PRUNE_SLACK >= best_value]
        values = torch.cat([terms.joint(info_y[b], info_s[b], b) for b in block.split(_CHUNK)])
        if block.numel():
            at = int(values.argmax())
            if values[at] > best_value:
                best_index, best_value = int(block[at]), values[at]
        start, size = stop, min(2 * size, _CHUNK)
    if best_index is None:
        return None, upper.new_tensor(-math.inf)
    return best_index, best_value
