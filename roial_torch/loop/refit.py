r"""When the loop refits the hyperparameters, and which: :class:`RefitPolicy`.

A refit maximises the Laplace evidence plus the log priors
(:func:`roial_torch.mlls.fit_hyperparameters`) over the hyperparameters named in ``learn``
(the others are held fixed during the fit), after every ``every``-th training trial from
``start_after`` on. A failed fit must not stop a study: :meth:`RefitPolicy.refit` raises, and
the loop records the failure, warns, and goes on with the previous hyperparameters.

Which hyperparameters can be learned, and why ``b_1`` and the outputscale are fixed by
default, is explained in :mod:`roial_torch.mlls.fitting`.

Example:
    >>> loop = ROIAL(space, refit=RefitPolicy(every=10, learn=("ordinal_noise", "threshold_gaps")))
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from roial_torch.vocabulary import HYPERPARAMETERS, check_refit

__all__ = ["HYPERPARAMETERS", "RefitPolicy", "plain"]


def _raw(model, name: str) -> list[torch.nn.Parameter]:
    ordinal, preference, kernel = model.ordinal_likelihood, model.preference_likelihood, model.covar_module
    base = getattr(kernel, "base_kernel", kernel)
    where = {
        "ordinal_noise": (ordinal, "raw_noise"),
        "threshold_gaps": (ordinal, "raw_threshold_gaps"),
        "first_threshold": (ordinal, "raw_first_threshold"),
        "preference_noise": (preference, "raw_noise"),
        "lengthscales": (base, "raw_lengthscale"),
        "outputscale": (kernel, "raw_outputscale"),
        "utility_noise": (model, "raw_utility_noise"),
    }[name]
    p = getattr(where[0], where[1], None)
    if not isinstance(p, torch.nn.Parameter):
        raise ValueError(f"the model has no {name!r} hyperparameter to refit ({type(where[0]).__name__}.{where[1]}).")
    return [p]




@dataclass(frozen=True)
class RefitPolicy:
    """Refit every ``every`` training trials from ``start_after`` on.

    Args:
        every: Refit after every ``every``-th training trial (counting from the first).
        start_after: No refit before this many training trials.
        learn: Names from :data:`HYPERPARAMETERS` to fit; ``None`` keeps the model's own
            ``requires_grad`` flags (by default ``c_o``, the threshold gaps, ``c_p`` and the
            lengthscales; see :mod:`roial_torch.mlls.fitting`).
        fit_options: Keyword arguments for :func:`~roial_torch.mlls.fit_hyperparameters`.
    """

    every: int
    start_after: int = 0
    learn: Sequence[str] | None = None
    fit_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "learn", check_refit(self.every, self.start_after, self.learn))
        object.__setattr__(self, "fit_options", dict(self.fit_options))

    def due(self, num_training_trials: int) -> bool:
        """Whether a refit follows the ``num_training_trials``-th training trial."""
        n = num_training_trials
        return n >= max(1, self.start_after) and n % self.every == 0

    def refit(self, model) -> dict[str, Any]:
        """Fit ``model``'s hyperparameters in place; returns the fitted values (plain numbers).

        The ``requires_grad`` flags are set from ``learn`` for the fit and restored after it.

        Raises:
            botorch.exceptions.ModelFittingError, RuntimeError: when the fit fails (the model
                keeps its previous values).
        """
        from roial_torch.mlls import fit_hyperparameters

        if self.learn is None:
            return fit_hyperparameters(model, **self.fit_options)
        flags: dict[str, list[tuple[torch.nn.Parameter, bool]]] = {}
        for name in HYPERPARAMETERS:
            try:
                flags[name] = [(p, p.requires_grad) for p in _raw(model, name)]
            except ValueError:
                if name in self.learn:
                    raise
        try:
            for name, params in flags.items():
                for p, _ in params:
                    p.requires_grad_(name in self.learn)
            return fit_hyperparameters(model, **self.fit_options)
        finally:
            for params in flags.values():
                for p, flag in params:
                    p.requires_grad_(flag)


def plain(values: Any) -> Any:
    """Tensors to floats / lists, recursively (for logs and JSON)."""
    if torch.is_tensor(values):
        v = values.detach().cpu()
        return v.item() if v.numel() == 1 else v.tolist()
    if isinstance(values, Mapping):
        return {str(k): plain(v) for k, v in values.items()}
    if isinstance(values, (list, tuple)):
        return [plain(v) for v in values]
    return values
