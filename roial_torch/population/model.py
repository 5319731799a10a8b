r"""One Laplace-approximation GP over every participant's answers: :class:`PopulationGP`.

The datapoints are ``(action, participant)`` pairs, the participant as the last column (BoTorch's
task feature); the prior covariance is a :class:`~roial_torch.population.PopulationKernel`
(shared landscape plus personal deviations) and each answer is judged with its participant's
thresholds and noise (:mod:`roial_torch.population.likelihoods`). It *is* an
:class:`~roial_torch.models.OrdinalPreferenceGP`: the same whitened Newton solver, the same
Laplace state and predictions, the same evidence
(:class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood`) and warm-started
``condition_on_feedback``; only the kernel and the likelihoods differ. A population of one, or
participants with no share, is the single model exactly (tested).

What it adds: the posterior of the shared landscape :math:`g` and of each participant's
deviation :math:`h_q` at any actions (:meth:`PopulationGP.shared_posterior`,
:meth:`PopulationGP.personal_posterior`), by the same Laplace predictive with the cross
covariances of :class:`~roial_torch.population.PopulationKernel`:
:math:`\mu = c^\top \alpha`, :math:`\mathrm{var} = k(x, x) - c^\top M c` with
:math:`M = (K + W^{-1})^{-1}`.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP
from roial_torch.population.kernels import PopulationKernel, split_participant_column
from roial_torch.population.likelihoods import (
    BoundOrdinalLikelihood,
    BoundPreferenceLikelihood,
    ParticipantOrdinalLikelihood,
    ParticipantPreferenceLikelihood,
)

__all__ = ["PopulationGP"]


class PopulationGP(OrdinalPreferenceGP):
    r"""Laplace GP over ``(action, participant)`` datapoints with per-participant likelihoods.

    Args:
        datapoints: ``n x (d + 1)``: unit-cube actions, then the participant index
            ``0..P-1`` (a float column, as BoTorch's task feature).
        ordinal_indices: ``n_o`` datapoints labelled.
        ordinal_labels: ``n_o`` labels ``0..r-1``.
        comparisons: ``m x 2`` ``[winner, loser]`` rows; both of one participant.
        ordinal_likelihood: A :class:`~roial_torch.population.ParticipantOrdinalLikelihood`.
        preference_likelihood: A :class:`~roial_torch.population.ParticipantPreferenceLikelihood`.
        covar_module: A :class:`~roial_torch.population.PopulationKernel`.
        **kwargs: The other keywords of :class:`~roial_torch.models.OrdinalPreferenceGP`
            (``utility_noise``, ``newton_tolerance``, ...).

    After construction ``model.ordinal_likelihood`` and ``model.preference_likelihood`` are the
    views bound to this feedback's participants (what the solver calls); the per-participant
    modules are :attr:`participant_ordinal` and :attr:`participant_preference`.

    Raises:
        ValueError: naming the mismatch (participant counts, a comparison across
            participants, a participant column that is not an index).

    Example:
        >>> X = torch.cat([actions, participants.unsqueeze(-1).double()], -1)    # n x (d + 1)
        >>> model = PopulationGP(X, idx, labels, comps, ordinal_likelihood=ParticipantOrdinalLikelihood(P, b, 0.1),
        ...                      preference_likelihood=ParticipantPreferenceLikelihood(P, 0.02),
        ...                      covar_module=PopulationKernel(default_covar_module(d), num_participants=P))
        >>> mean, var = model.shared_posterior(grid)       # the landscape everyone shares
    """

    def __init__(
        self,
        datapoints: Tensor,
        ordinal_indices: Tensor | None = None,
        ordinal_labels: Tensor | None = None,
        comparisons: Tensor | None = None,
        *,
        ordinal_likelihood: ParticipantOrdinalLikelihood,
        preference_likelihood: ParticipantPreferenceLikelihood,
        covar_module: PopulationKernel,
        **kwargs: Any,
    ) -> None:
        if not isinstance(covar_module, PopulationKernel):
            raise TypeError(f"covar_module must be a PopulationKernel, got {type(covar_module).__name__}.")
        for name, lik, kind in (("ordinal_likelihood", ordinal_likelihood, ParticipantOrdinalLikelihood),
                                ("preference_likelihood", preference_likelihood, ParticipantPreferenceLikelihood)):
            if not isinstance(lik, kind):
                raise TypeError(f"{name} must be a {kind.__name__}, got {type(lik).__name__}.")
            if lik.num_participants != covar_module.num_participants:
                raise ValueError(
                    f"{name} has {lik.num_participants} participants but the kernel has "
                    f"{covar_module.num_participants}."
                )
        if kwargs.get("mean_module") is not None or kwargs.get("input_transform") is not None:
            raise TypeError("PopulationGP takes no mean_module or input_transform (inputs are unit-cube actions "
                            "plus the participant column).")
        self.num_participants = covar_module.num_participants
        super().__init__(datapoints, ordinal_indices, ordinal_labels, comparisons,
                         ordinal_likelihood=ordinal_likelihood, preference_likelihood=preference_likelihood,
                         covar_module=covar_module, **kwargs)

    # ------------------------------------------------------------------ data
    def _set_data(self, datapoints, ordinal_indices, ordinal_labels, comparisons) -> None:
        super()._set_data(datapoints, ordinal_indices, ordinal_labels, comparisons)
        _, p = split_participant_column(self.datapoints, self.num_participants)
        if self.comparisons.numel():
            pw, pl = p[self.comparisons[:, 0]], p[self.comparisons[:, 1]]
            bad = (pw != pl).nonzero().flatten().tolist()
            if bad:
                raise ValueError(f"comparisons {bad} compare datapoints of different participants.")
        # the likelihoods as the solver calls them: bound to this feedback's participants (the
        # per-participant modules are their only copies, so every prior is counted once)
        self.ordinal_likelihood = self.participant_ordinal.bind(p[self.ordinal_indices])
        self.preference_likelihood = self.participant_preference.bind(p[self.comparisons[:, 0]])

    @property
    def participant_ordinal(self) -> ParticipantOrdinalLikelihood:
        """The per-participant ordinal likelihood (thresholds ``P x (r - 1)``, noise ``P``)."""
        lik = self.ordinal_likelihood
        return lik.likelihood if isinstance(lik, BoundOrdinalLikelihood) else lik

    @property
    def participant_preference(self) -> ParticipantPreferenceLikelihood:
        """The per-participant preference likelihood (noise ``P``)."""
        lik = self.preference_likelihood
        return lik.likelihood if isinstance(lik, BoundPreferenceLikelihood) else lik

    @property
    def participants(self) -> Tensor:
        """``n`` participant index of each datapoint."""
        return split_participant_column(self.datapoints, self.num_participants)[1]

    @property
    def action_dim(self) -> int:
        """``d``, the actions' dimension (the datapoints have ``d + 1`` columns)."""
        return self.datapoints.shape[-1] - 1

    # ------------------------------------------------------------------ shared and personal parts
    def _component_posterior(self, cross: Tensor, prior: Tensor, full: bool) -> tuple[Tensor, Tensor]:
        state = self.laplace_state()
        mean = cross @ state.alpha
        if full:
            cov = prior - cross @ state.M @ cross.T
            return mean, 0.5 * (cov + cov.T)
        return mean, prior - (cross * (cross @ state.M)).sum(-1)

    def _check_actions(self, actions: Tensor) -> Tensor:
        self._check_dtype(actions, "actions")
        if actions.dim() != 2 or actions.shape[-1] != self.action_dim:
            raise ValueError(f"actions must be N x {self.action_dim} (unit cube), got shape {tuple(actions.shape)}.")
        return actions

    def shared_posterior(self, actions: Tensor, *, full_covariance: bool = False) -> tuple[Tensor, Tensor]:
        r"""Posterior mean and variance of the shared landscape :math:`g` at ``N x d`` unit-cube actions.

        Args:
            actions: ``N x d`` unit-cube actions.
            full_covariance: Return the ``N x N`` posterior covariance instead of the variances
                (what joint samples of :math:`g`, e.g. for intervals of its importances, need).

        Returns:
            ``(mean, variance)``, ``N`` each (or ``N`` and ``N x N``); the prior is
            :math:`N(0, k_s)`.
        """
        actions = self._check_actions(actions)
        with torch.no_grad():
            kern = self.covar_module
            cross = kern.shared_cross_covariance(actions, self.transformed_datapoints)
            k = kern.shared_kernel
            prior = k(actions).to_dense() if full_covariance else k(actions, diag=True)
            return self._component_posterior(cross, prior, full_covariance)

    def personal_posterior(self, actions: Tensor, participant: int, *,
                           full_covariance: bool = False) -> tuple[Tensor, Tensor]:
        r"""Posterior mean and variance (or ``N x N`` covariance) of participant ``q``'s deviation
        :math:`h_q` (not scaled by :math:`\sqrt{1 - s_q}`) at ``N x d`` unit-cube actions."""
        actions = self._check_actions(actions)
        q = int(participant)
        if not 0 <= q < self.num_participants:
            raise ValueError(f"participant must be in 0..{self.num_participants - 1}, got {participant!r}.")
        with torch.no_grad():
            kern = self.covar_module
            cross = kern.personal_cross_covariance(actions, q, self.transformed_datapoints)
            k = kern.personal_kernel
            return self._component_posterior(cross, k(actions).to_dense() if full_covariance else k(actions, diag=True),
                                              full_covariance)

    def participant_posterior(self, actions: Tensor, participant: int) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance of participant ``q``'s utility :math:`f_q` at ``N x d`` actions."""
        actions = self._check_actions(actions)
        column = torch.full((actions.shape[0], 1), float(participant), dtype=actions.dtype, device=actions.device)
        return self.predict(torch.cat([actions, column], -1))
