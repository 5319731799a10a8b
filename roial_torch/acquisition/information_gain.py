r"""ROIAL's acquisition: the information gain of a query (the optimisers restrict it to the region of interest)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from botorch.models.model import Model
from torch import Tensor

from roial_torch.acquisition.information import (
    argmax_ordinal_preference_information,
    ordinal_information,
    ordinal_preference_information,
)
from roial_torch.acquisition.mixture import mixture_feedback_information
from roial_torch.acquisition.region_of_interest import ROIAcquisitionFunction, RegionOfInterest, roi_batch_mode
from roial_torch.models.fully_bayesian import members, mixture_moments
from roial_torch.vocabulary import FEEDBACK_KINDS, LINKS, check_feedback


class ROIInformationGain(ROIAcquisitionFunction):
    r"""Mutual information between the utility and the feedback on a query.

    For a candidate :math:`x`, the previous trial's action :math:`x_p` and outcomes
    :math:`y` (ordinal label of :math:`x`) and :math:`s` (preference between :math:`x` and
    :math:`x_p`), conditionally independent given :math:`f`,

    .. math::
        I(x) = H\big[\mathbb{E}_f\, P(s, y \mid f)\big] - \mathbb{E}_f\, H\big[P(s, y \mid f)\big]

    in nats, under the model's bivariate Laplace posterior of :math:`(f(x), f(x_p))`. The
    numerics are :func:`~roial_torch.acquisition.information.ordinal_preference_information`
    and :func:`~roial_torch.acquisition.information.ordinal_information`; ``forward`` only
    builds that posterior (one ``model.posterior`` call over the ``q = 2`` joint
    ``[x, x_p]``). ROIAL maximises it over the candidates inside the region of interest: the
    optimisers apply the region (:func:`~roial_torch.optim.maximize_discrete`, or the wrappers
    :class:`~roial_torch.acquisition.ROIRestrictedAcquisitionFunction` for
    ``optimize_acqf_discrete`` and :class:`~roial_torch.acquisition.ROIPenalizedAcquisitionFunction`
    for ``optimize_acqf``), and :meth:`discrete_argmax` finds the maximiser inside a region
    exactly and fast.

    **First trial.** Without ``previous_X`` there is no preference to ask for: only the
    ordinal term is computed and ``"preference"`` in ``feedback`` is dropped silently
    (``active_feedback`` says which terms are used), so the same ``feedback`` setting
    serves the whole loop. ``feedback=("preference",)`` without ``previous_X`` leaves
    nothing to learn and raises a ``ValueError``.

    Args:
        model: An :class:`~roial_torch.models.OrdinalPreferenceGP`; its likelihoods give the
            thresholds, noises and links (read at every call, so refits are followed).
        previous_X: ``1 x d`` (or ``d``) previous action, or ``None`` (first trial).
        feedback: The outcomes the user will be asked for, a subset of
            ``("ordinal", "preference")``.

    Example:
        >>> acqf = ROIInformationGain(model, previous_X=x_prev)
        >>> with torch.no_grad():
        ...     info = acqf(grid.unsqueeze(-2))  # N x 1 x d in, N values in nats out
        >>> choice = maximize_discrete(acqf, grid, roi=RegionOfInterest(-0.45))  # inside the ROI
        >>> x_next = grid[choice.index]
    """

    def __init__(
        self,
        model: Model,
        previous_X: Tensor | None = None,
        *,
        feedback: str | Sequence[str] = FEEDBACK_KINDS,
    ) -> None:
        super().__init__(model)
        self.feedback = check_feedback(feedback)
        # a fully Bayesian model of K > 1 members: their joint posteriors, combined as a mixture
        self._members = members(model)
        self._mixture = self._members.is_mixture
        for which in ("ordinal_likelihood", "preference_likelihood"):
            link = getattr(getattr(model, which, None), "link", None)
            if link not in LINKS:
                raise ValueError(
                    f"ROIInformationGain's closed-form numerics support the links {LINKS}; the model's {which} "
                    f"has link {link!r}. Use an acquisition that needs only the posterior (e.g. "
                    "ROIUncertaintySampling or ROIIntegratedVarianceReduction)."
                )
        d = model.datapoints.shape[-1]
        if previous_X is not None:
            previous_X = torch.as_tensor(previous_X).to(model.datapoints)
            if previous_X.dim() == 1:
                previous_X = previous_X.unsqueeze(0)
            if previous_X.shape != (1, d):
                raise ValueError(f"previous_X must be 1 x d = 1 x {d}, got shape {tuple(previous_X.shape)}.")
            if not torch.isfinite(previous_X).all():
                raise ValueError("previous_X contains NaN or inf.")
        elif self.feedback == ("preference",):
            raise ValueError(
                "feedback=('preference',) needs previous_X: without a previous action there is no "
                "preference to ask for."
            )
        self.register_buffer("previous_X", previous_X)

    @property
    def active_feedback(self) -> tuple[str, ...]:
        """The terms actually computed: ``feedback`` less ``"preference"`` on the first trial."""
        if self.previous_X is None:
            return tuple(k for k in self.feedback if k != "preference")
        return self.feedback

    def joint_posterior(self, X: Tensor) -> tuple[Tensor, Tensor]:
        r"""Mean and covariance of :math:`(f(x), f(x_p))`.

        From the model's one-pass ``predict_with_reference`` where it has one
        (:class:`~roial_torch.models.OrdinalPreferenceGP`), else from one
        ``model.posterior`` call over the ``q = 2`` joint ``[x, x_p]`` (any BoTorch model).

        Args:
            X: ``batch_shape x 1 x d`` candidates.

        Returns:
            ``(mean, covariance)`` of shapes ``batch_shape x k`` and ``batch_shape x k x k``,
            with ``k = 2`` when the preference term is active and ``k = 1`` otherwise.
        """
        model = self.model
        if hasattr(model, "predict_with_reference") and X.shape[-2] == 1:
            # one pass over the candidates instead of a q = 2 posterior per candidate; the
            # members' (K x ...), combined by information() for a mixture
            view = self._members
            if "preference" in self.active_feedback:
                mean, cov = view.predict_with_reference(X[..., 0, :], self.previous_X.to(X))
            else:
                m, v = view.predict(X[..., 0, :])
                mean, cov = m.unsqueeze(-1), v.unsqueeze(-1).unsqueeze(-1)
            return (mean, cov) if self._mixture else (mean[0], cov[0])
        if "preference" in self.active_feedback:
            prev = self.previous_X.to(X).expand(*X.shape[:-2], 1, X.shape[-1])
            X = torch.cat([X, prev], dim=-2)
        posterior = model.posterior(X)
        return posterior.mean.squeeze(-1), posterior.covariance_matrix

    def information(self, mean: Tensor, covariance: Tensor) -> Tensor:
        r"""Mutual information (nats) from ``... x k`` means and ``... x k x k`` covariances (for a
        fully Bayesian model, ``K x ... x k`` and ``K x ... x k x k``: the members', combined by
        :func:`~roial_torch.acquisition.mixture.mixture_feedback_information`)."""
        if self._mixture:
            if mean.shape[-1] == 1:  # the ordinal term alone: the second coordinate is not used
                mean = torch.cat([mean, torch.zeros_like(mean)], -1)
                v = covariance[..., 0, 0]
                covariance = torch.diag_embed(torch.stack([v, torch.ones_like(v)], -1))
            return mixture_feedback_information(mean, covariance, self._members, feedback=self.active_feedback)
        view = self._members
        if "preference" not in self.active_feedback:
            return ordinal_information(
                mean[..., 0],
                covariance[..., 0, 0],
                view.thresholds[0],
                view.ordinal_noise[0],
                link=view.ordinal_link,
            )
        return ordinal_preference_information(
            mean,
            covariance,
            view.thresholds[0],
            view.ordinal_noise[0],
            view.preference_noise[0],
            ordinal_link=view.ordinal_link,
            preference_link=view.preference_link,
            feedback=self.active_feedback,
        )

    @roi_batch_mode
    def forward(self, X: Tensor) -> Tensor:
        r"""Information gain at ``batch_shape x 1 x d`` candidates.

        Returns:
            ``batch_shape`` values in nats.
        """
        mean, cov = self.joint_posterior(X)
        return self.information(mean, cov)

    def discrete_argmax(
        self,
        X: Tensor,
        *,
        roi: RegionOfInterest | None = None,
        chunk_size: int = 8192,
        incumbent: float = -math.inf,
    ) -> tuple[int | None, float, int]:
        r"""The best of ``N`` discrete candidates inside a region of interest, exactly.

        Returns what the ``argmax`` of ``self(X.unsqueeze(-2))`` over the candidates inside
        ``roi`` would give, cheaper (the :class:`~roial_torch.optim.DiscreteArgmax` protocol,
        which :func:`~roial_torch.optim.maximize_discrete` uses): the joint posterior is
        computed once for all candidates (also giving the region's margin), and with both
        feedbacks the interaction term is evaluated only where it can matter (see
        :func:`~roial_torch.acquisition.information.argmax_ordinal_preference_information`).

        Args:
            X: ``N x d`` candidates.
            roi: The region the maximiser must lie in (``None``: all candidates); its penalty
                does not matter, the region is a set here.
            chunk_size: Candidates per posterior pass (bounds memory).
            incumbent: A value to beat, the best of candidates scored before (a block of a
                huge space after others, :func:`~roial_torch.optim.maximize_discrete_blocks`):
                the maximiser is then sought among the candidates whose value exceeds it,
                and the bound prunes the others at once.

        Returns:
            ``(index, value, num_in_roi)``: the maximiser's row in ``X`` (``None`` when no
            candidate is inside the region, or none exceeds the incumbent), its information
            gain in nats (``-inf`` then), and the number of candidates inside the region
            (``N`` without one).
        """
        if X.dim() != 2 or X.shape[0] < 1:
            raise ValueError(f"X must be N x d with N >= 1, got shape {tuple(X.shape)}.")
        with torch.no_grad():
            parts = [self.joint_posterior(c.unsqueeze(-2)) for c in X.split(chunk_size)]
            dim = 1 if self._mixture else 0  # the members' dimension comes first
            mean = torch.cat([p[0] for p in parts], dim)
            cov = torch.cat([p[1] for p in parts], dim)
            if roi is None:
                inside = torch.arange(X.shape[0], device=X.device)
            else:
                m, v = mean[..., 0], cov[..., 0, 0]
                if self._mixture:  # the mixture's mean and variance
                    m, v = mixture_moments(m, v)
                inside = (roi.margin(self.model, m, v) > 0).nonzero().flatten()
            if inside.numel() == 0:
                return None, -math.inf, 0
            mean, cov = (mean[:, inside], cov[:, inside]) if self._mixture else (mean[inside], cov[inside])
            if self.active_feedback == ("ordinal", "preference") and not self._mixture:
                view = self._members
                best, value = argmax_ordinal_preference_information(
                    mean,
                    cov,
                    view.thresholds[0],
                    view.ordinal_noise[0],
                    view.preference_noise[0],
                    ordinal_link=view.ordinal_link,
                    preference_link=view.preference_link,
                    incumbent=incumbent,
                )
            else:
                values = self.information(mean, cov)
                best = int(values.argmax())
                value = values[best]
                if not bool(value > incumbent):
                    best = None
        if best is None:
            return None, -math.inf, int(inside.numel())
        return int(inside[best]), float(value), int(inside.numel())
