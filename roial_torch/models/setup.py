r"""The modules a model is built from, before its first datapoint: :class:`ModelSetup`.

:meth:`ModelSetup.from_settings` turns a :class:`~roial_torch.presets.Preset` (plain numbers)
and an action space into the likelihoods and the kernel of an
:class:`~roial_torch.models.OrdinalPreferenceGP`; the hyperparameters live in those modules,
so a refit changes them for every later model. :meth:`ModelSetup.apply` adds one trial's
feedback (a :class:`FeedbackUpdate`, which :class:`~roial_torch.loop.history.TrialHistory`
computes): a new model on the first datapoint, else one conditioned on the previous.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP, default_covar_module
from roial_torch.presets import Preset
from roial_torch.spaces import ActionSpace

__all__ = ["FeedbackUpdate", "ModelSetup"]


@dataclass(frozen=True)
class FeedbackUpdate:
    """The feedback one training trial adds to the model.

    Attributes:
        datapoint: Index of the trial's datapoint (new or existing).
        new_point: ``d`` unit-cube coordinates when the action is new, else ``None``.
        ordinal_indices: Datapoints labelled (``[datapoint]``, or ``[]`` if declined).
        ordinal_labels: Their labels.
        comparisons: ``[winner, loser]`` rows (at most one).
    """

    datapoint: int
    new_point: Tensor | None
    ordinal_indices: list[int] = field(default_factory=list)
    ordinal_labels: list[int] = field(default_factory=list)
    comparisons: list[list[int]] = field(default_factory=list)


@dataclass
class ModelSetup:
    """The modules a model is built from before its first datapoint (hyperparameters live there).

    Attributes:
        ordinal_likelihood: The ordinal likelihood.
        preference_likelihood: The preference likelihood.
        covar_module: The kernel on the unit cube.
        utility_noise: The nugget on the prior at the datapoints.
        mean_module: The prior mean on the unit cube (``None``: zero; a population's shared
            landscape for a participant informed by it, :mod:`roial_torch.population`).
    """

    ordinal_likelihood: torch.nn.Module
    preference_likelihood: torch.nn.Module
    covar_module: torch.nn.Module
    utility_noise: float
    mean_module: torch.nn.Module | None = None

    @classmethod
    def from_settings(
        cls, settings: Preset, space: ActionSpace, *, ordinal=None, preference=None, kernel=None
    ) -> ModelSetup:
        """The modules of ``settings`` (float64), except those given.

        Lengthscales: one number is a fraction of every parameter's range (a unit-cube
        lengthscale), a tuple one lengthscale per parameter in its units; the lengthscale prior
        (:func:`~roial_torch.models.default_covar_module`) is centred on them.
        """
        dtype = torch.float64
        if ordinal is None:
            ordinal = OrdinalLikelihood(
                torch.tensor(settings.thresholds, dtype=dtype), torch.tensor(settings.ordinal_noise, dtype=dtype),
                link=settings.link,
            )
        if preference is None:
            preference = PreferenceLikelihood(torch.tensor(settings.preference_noise, dtype=dtype), link=settings.link)
        if kernel is None:
            ls = torch.as_tensor(settings.lengthscales, dtype=dtype).reshape(-1)
            if not isinstance(settings.lengthscales, tuple):
                ls = ls.expand(space.dim)
            elif ls.numel() == space.dim:  # user units -> unit cube
                ls = ls / (space.bounds[1] - space.bounds[0]).to(dtype)
            else:
                raise ValueError(f"lengthscales needs {space.dim} values (one per parameter), got {ls.numel()}.")
            # the lengthscale prior is centred on the preset's lengthscales
            kernel = default_covar_module(space.dim, lengthscale=ls, dtype=dtype)
            kernel.outputscale = torch.tensor(settings.outputscale, dtype=dtype)
        return cls(ordinal, preference, kernel, settings.utility_noise)

    @property
    def prior_variance(self) -> float:
        """The prior variance of the utility (the kernel's outputscale; 1 without one)."""
        return float(getattr(self.covar_module, "outputscale", 1.0))

    def prior_model(self, dim: int) -> OrdinalPreferenceGP:
        """The model of no answer yet (``0 x dim`` datapoints): the prior, which a population's
        informed prior makes worth acquiring on (:meth:`apply` conditions it on the first answer)."""
        return OrdinalPreferenceGP(
            torch.zeros(0, dim, dtype=torch.float64),
            ordinal_likelihood=self.ordinal_likelihood,
            preference_likelihood=self.preference_likelihood,
            covar_module=self.covar_module,
            mean_module=self.mean_module,
            utility_noise=self.utility_noise,
        )

    def apply(self, model: OrdinalPreferenceGP | None, update: FeedbackUpdate) -> OrdinalPreferenceGP:
        """The model with ``update`` added (a new model on the first datapoint, else warm-started)."""
        kw = dict(
            ordinal_indices=torch.tensor(update.ordinal_indices, dtype=torch.long),
            ordinal_labels=torch.tensor(update.ordinal_labels, dtype=torch.long),
            comparisons=torch.tensor(update.comparisons, dtype=torch.long).reshape(-1, 2),
        )
        new = None if update.new_point is None else update.new_point.unsqueeze(0)
        if model is None:
            return OrdinalPreferenceGP(
                new,
                ordinal_likelihood=self.ordinal_likelihood,
                preference_likelihood=self.preference_likelihood,
                covar_module=self.covar_module,
                mean_module=self.mean_module,
                utility_noise=self.utility_noise,
                **kw,
            )
        return model.condition_on_feedback(datapoints=new, **kw)
