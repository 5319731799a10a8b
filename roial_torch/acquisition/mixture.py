r"""The information of an ordinal label under a mixture of Gaussian posteriors (a fully Bayesian model).

With ``K`` equally weighted components (hyperparameter samples :math:`\theta_k`), component
``k`` giving :math:`f \sim N(m_k, v_k)` and its own likelihood :math:`P_k(y \mid f)` (its own
thresholds and :math:`c_o`), the label's predictive is the mixture
:math:`\bar P(y) = \tfrac1K \sum_k P_k(y)`, :math:`P_k(y) = E_{f \sim N(m_k, v_k)} P_k(y \mid f)`, and

.. math::
    I = H\Big[\tfrac1K \sum_k P_k(y)\Big] - \tfrac1K \sum_k E_{f \sim N(m_k, v_k)} H\big[P_k(y \mid f)\big],

the mutual information between the label and the pair (utility, hyperparameters)
:math:`I(y; f, \theta)`: what the label says about the utility *and* about which
hyperparameters hold. It is **not** the mean of the components' informations
:math:`\tfrac1K \sum_k I_k`: the two differ by the Jensen gap
:math:`H[\bar P] - \tfrac1K \sum_k H[P_k] \ge 0` (the information the label carries about
:math:`\theta`), zero only when every component predicts the same label probabilities.

Built on :func:`~roial_torch.acquisition.information.ordinal_information` (each component's
:math:`I_k = H[P_k] - E_k H[P_k(y \mid f)]`, read from its tables) and the closed-form
marginals of :func:`~roial_torch.likelihoods.links.expected_cdf`, so the error is that of those
functions per component (below 5e-4 nats against Monte Carlo, their docstrings).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from roial_torch.acquisition.information import (
    feedback_probabilities,
    ordinal_information,
    ordinal_preference_information,
)
from roial_torch.likelihoods.links import expected_cdf, validate_link

__all__ = ["mixture_feedback_information", "mixture_ordinal_information", "ordinal_label_probabilities"]


def _member_rows(members: Any) -> list[tuple[Tensor, Tensor, Tensor, tuple[Any, Any]]]:
    """Each member's ``(thresholds, c_o, c_p, (ordinal link, preference link))``."""
    if hasattr(members, "thresholds") and hasattr(members, "num"):  # a Members view
        links = (members.ordinal_link, members.preference_link)
        return [(members.thresholds[k], members.ordinal_noise[k], members.preference_noise[k], links)
                for k in range(members.num)]
    return [
        (m.ordinal_likelihood.thresholds.detach(), m.ordinal_likelihood.noise.detach().reshape(()),
         m.preference_likelihood.noise.detach().reshape(()), (m.ordinal_likelihood.link, m.preference_likelihood.link))
        for m in members
    ]


def _entropy(p: Tensor) -> Tensor:
    p = p.clamp_min(0)
    return -(p * torch.log(p.clamp_min(torch.finfo(p.dtype).tiny))).sum(-1)


def ordinal_label_probabilities(
    mean: Tensor, variance: Tensor, thresholds: Tensor, noise: Tensor, *, link: str = "logit"
) -> Tensor:
    r""":math:`P(y) = E_{f \sim N(m, v)} P(y \mid f)` for every label: ``... x r``.

    Args:
        mean: Means, shape ``...``.
        variance: Variances, shape ``...``.
        thresholds: ``r - 1`` thresholds.
        noise: :math:`c_o`, one element.
        link: ``"logit"`` or ``"probit"``.
    """
    inf = torch.full((1,), float("inf"), dtype=mean.dtype, device=mean.device)
    b = torch.cat([-inf, thresholds.to(mean), inf])
    c = torch.as_tensor(noise).to(mean).reshape(())
    z = (b - mean.unsqueeze(-1)) / c
    cdfs = expected_cdf(z, (variance / (c * c)).unsqueeze(-1).expand_as(z), link)
    return (cdfs[..., 1:] - cdfs[..., :-1]).clamp_min(0.0)


def mixture_ordinal_information(
    mean: Tensor,
    variance: Tensor,
    thresholds: Tensor,
    noise: Tensor,
    *,
    link: str = "logit",
) -> Tensor:
    r"""The ordinal label's information under an equal-weight mixture (module docstring), in nats.

    Args:
        mean: ``K x ...`` components' means at the candidates.
        variance: ``K x ...`` components' variances.
        thresholds: ``K x (r - 1)`` components' thresholds (or ``r - 1``, shared).
        noise: ``K`` components' :math:`c_o` (or one, shared).
        link: ``"logit"`` or ``"probit"`` (shared).

    Returns:
        ``...``: :math:`H[\bar P(y)] - \tfrac1K \sum_k E_k H[P_k(y \mid f)]`, ``>= 0``.

    Example:
        >>> view = members(fb)  # a FullyBayesianOrdinalPreferenceGP's K members
        >>> means, variances = view.predict(X)
        >>> info = mixture_ordinal_information(means, variances, view.thresholds, view.ordinal_noise)
    """
    validate_link(link)
    K = mean.shape[0]
    thresholds = torch.as_tensor(thresholds).to(mean)
    thresholds = thresholds.expand(K, thresholds.shape[-1]) if thresholds.dim() == 1 else thresholds
    noise = torch.as_tensor(noise).to(mean).reshape(-1).expand(K)
    if variance.shape[0] != K or thresholds.shape[0] != K:
        raise ValueError(
            f"mean, variance, thresholds and noise need one row per component: got {K}, {variance.shape[0]}, "
            f"{thresholds.shape[0]} and {noise.numel()}."
        )
    probs, conditional = [], []
    for k in range(K):
        p_k = ordinal_label_probabilities(mean[k], variance[k], thresholds[k], noise[k], link=link)
        info_k = ordinal_information(mean[k], variance[k], thresholds[k], noise[k], link=link)
        probs.append(p_k)
        conditional.append(_entropy(p_k) - info_k)  # E_k H[P_k(y | f)]
    mixture = torch.stack(probs).mean(0)
    return (_entropy(mixture) - torch.stack(conditional).mean(0)).clamp_min(0)


def mixture_feedback_information(
    means: Tensor, covariances: Tensor, members: Any, *, feedback: Sequence[str] = ("ordinal", "preference")
) -> Tensor:
    r"""A query's information under an equal-weight mixture of models, in nats (module docstring).

    .. math::
        I = \tfrac1K \sum_k I_k + H\Big[\tfrac1K \sum_k P_k(o)\Big] - \tfrac1K \sum_k H[P_k(o)],

    with :math:`I_k` member ``k``'s information of the outcomes ``o`` (the label, the
    preference, or both: :func:`~roial_torch.acquisition.information.ordinal_preference_information`)
    and :math:`P_k(o)` their predictive probabilities
    (:func:`~roial_torch.acquisition.information.feedback_probabilities`): the same as
    :math:`H[\bar P] - \tfrac1K\sum_k E_k H[P_k(o \mid f)]`, the information about the utility
    and the hyperparameters together. The Jensen gap (the last two terms) is ``>= 0``.

    Args:
        means: ``K x ... x 2`` members' means of :math:`(f(x), f(x_p))`.
        covariances: ``K x ... x 2 x 2``.
        members: The members' likelihood parameters: a
            :class:`~roial_torch.models.fully_bayesian.Members` view (``members(fb)`` of a
            :class:`~roial_torch.models.FullyBayesianOrdinalPreferenceGP`), or ``K`` objects with
            ``ordinal_likelihood`` and ``preference_likelihood``.
        feedback: The outcomes, as :func:`~roial_torch.acquisition.information.ordinal_preference_information`.

    Returns:
        ``...`` values, ``>= 0``.
    """
    rows = _member_rows(members)
    infos, probs = [], []
    for k, (b, c_o, c_p, links) in enumerate(rows):
        kw = dict(ordinal_link=links[0], preference_link=links[1], feedback=feedback)
        args = (means[k], covariances[k], b, c_o, c_p)
        infos.append(ordinal_preference_information(*args, **kw))
        probs.append(feedback_probabilities(*args, **kw))
    probs = torch.stack(probs)
    gap = _entropy(probs.mean(0)) - _entropy(probs).mean(0)
    return torch.stack(infos).mean(0) + gap.clamp_min(0)
