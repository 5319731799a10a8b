r"""What a hyperparameter fit says about itself: a value far out in its prior, a direction the data cannot fix.

Two checks, each a :class:`HyperparameterWarning` naming the hyperparameter and its value:

- **Far from the prior.** After a fit, a learned value outside its prior's central
  :data:`PRIOR_INTERVAL` (0.5 % to 99.5 % quantiles) means the data pulled it where the prior
  says it almost never is: the prior is wrong for this user, or the value is set by a direction
  the evidence hardly constrains. Priors without a quantile function (``icdf``) are not checked.
- **Against identifiability.** Multiplying the utility (outputscale by :math:`a^2`), both
  noises, the nugget and *every* threshold by :math:`a > 0` leaves each likelihood unchanged,
  so with the outputscale and the first threshold ``b_1`` both learned, the scale is fixed by
  the priors alone (:mod:`roial_torch.mlls.fitting` holds them fixed by default for this
  reason). Checked before the fit, from the set being learned (:func:`check_gauge`): every
  fit of a :class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood` starts with
  ``mll.train()``, which runs it, so ``fit_hyperparameters``, BoTorch's ``fit_gpytorch_mll``
  and a hand-written optimiser loop warn alike.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable

import torch

from roial_torch.hyperparameters import GAUGE_HYPERPARAMETERS, learned_hyperparameters, prior_entry, prior_of
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP

__all__ = [
    "HyperparameterWarning", "PRIOR_INTERVAL", "check_gauge", "check_identifiable", "check_within_priors",
    "learned_hyperparameters", "prior_entry", "prior_of",
]

#: The prior quantiles outside which a fitted value is reported.
PRIOR_INTERVAL = (0.005, 0.995)


class HyperparameterWarning(UserWarning):
    """A fit moved a hyperparameter far out in its prior, or learned a set the data cannot identify."""


def check_within_priors(model: OrdinalPreferenceGP, names: Iterable[str]) -> list[str]:
    """Warn (:class:`HyperparameterWarning`) for each named hyperparameter outside its prior's
    :data:`PRIOR_INTERVAL`, and return the messages."""
    lo_q, hi_q = PRIOR_INTERVAL
    messages = []
    for name in names:
        found = prior_of(model, name)
        if found is None:
            continue
        prior, value = found
        try:
            lo = prior.icdf(torch.tensor(lo_q, dtype=value.dtype)).expand_as(value)
            hi = prior.icdf(torch.tensor(hi_q, dtype=value.dtype)).expand_as(value)
        except NotImplementedError:
            continue
        outside = (value < lo) | (value > hi)
        for i in outside.reshape(-1).nonzero().flatten().tolist():
            v, a, b = value.reshape(-1)[i].item(), lo.reshape(-1)[i].item(), hi.reshape(-1)[i].item()
            where = f"{name}[{i}]" if value.numel() > 1 else name
            messages.append(
                f"the fit moved {where} to {v:.4g}, outside its prior's {100 * (hi_q - lo_q):g}% interval "
                f"[{a:.4g}, {b:.4g}]: the prior does not fit this user, or the data hardly constrain it."
            )
    for message in messages:
        warnings.warn(message, HyperparameterWarning, stacklevel=4)
    return messages


def check_gauge(model: OrdinalPreferenceGP, *, stacklevel: int = 4) -> list[str]:
    """:func:`check_identifiable` on the hyperparameters ``model`` learns now (the one check
    before a fit, run by ``LaplaceMarginalLogLikelihood.train()``)."""
    return check_identifiable(learned_hyperparameters(model), stacklevel=stacklevel)


def check_identifiable(names: Iterable[str], *, stacklevel: int = 4) -> list[str]:
    """Warn (:class:`HyperparameterWarning`) when the learned set leaves the utility's scale to the
    priors (outputscale and first threshold both learned), and return the messages."""
    names = set(names)
    messages = []
    if set(GAUGE_HYPERPARAMETERS) <= names:
        messages.append(
            "learning both 'outputscale' and 'first_threshold': scaling the utility, the noises and every "
            "threshold together leaves the likelihood unchanged, so only the priors fix the scale; hold one "
            "of them fixed (the default holds both)."
        )
    for message in messages:
        warnings.warn(message, HyperparameterWarning, stacklevel=stacklevel)
    return messages
