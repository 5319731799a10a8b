r"""How the loop runs a :class:`~roial_torch.presets.RefitPolicy`: :func:`refit`.

The policy is a plain value (when, and which hyperparameters); :func:`refit` turns it into a
fit: :func:`roial_torch.mlls.fit_hyperparameters` over the hyperparameters named in ``learn``
(the others held fixed during the fit). A failed fit must not stop a study: the fit raises
``ModelFittingError``, and the loop records the failure, warns, and goes on with the previous
hyperparameters.

Which hyperparameters can be learned, and why ``b_1`` and the outputscale are fixed by
default, is explained in :mod:`roial_torch.mlls.fitting`.

Example:
    >>> loop = ROIAL(space, refit=RefitPolicy(every=10, learn=("ordinal_noise", "threshold_gaps")))
"""

from __future__ import annotations

from typing import Any

from roial_torch import mlls
from roial_torch.presets import RefitPolicy
from roial_torch.hyperparameters import HYPERPARAMETERS

__all__ = ["HYPERPARAMETERS", "RefitPolicy", "refit"]


def refit(model: Any, policy: RefitPolicy) -> dict[str, Any]:
    """Fit ``model``'s hyperparameters in place as ``policy`` says; returns the fitted values.

    The fit is looked up in :mod:`roial_torch.mlls` when it runs (so a replaced
    ``roial_torch.mlls.fit_hyperparameters`` is the one used).

    Raises:
        botorch.exceptions.ModelFittingError: when the fit fails (the model keeps its previous
            values).
    """
    return mlls.fit_hyperparameters(model, learn=policy.learn, **policy.fit_options)
