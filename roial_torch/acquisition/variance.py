r"""Acquisitions aimed at the label error over the estimated region of interest.

Both rules look ahead one trial with a **Gaussian stand-in for the feedback**: the ordinal label
at a candidate :math:`x` is treated as an observation of :math:`f(x)` with variance
:math:`\tau_o^2 = 1 / \bar W_o(x)` and the preference against the previous action :math:`x_p` as
one of :math:`f(x) - f(x_p)` with variance :math:`\tau_p^2 = 1 / \bar W_p(x)`, where
:math:`\bar W` is the posterior-expected Fisher information of the feedback
(:func:`expected_ordinal_information`, :func:`expected_preference_information`): large near a
threshold (resp. between two actions of similar utility), vanishing where the answer is
certain. For a reference action :math:`r` this gives the variance reduction

.. math::
    \Delta(r; x) = c_r^\top (A \Sigma A^\top + T)^{-1} c_r, \qquad c_r = A\, \mathrm{Cov}\big((f(x), f(x_p)), f(r)\big),

with :math:`A = [[1, 0], [1, -1]]`, :math:`\Sigma` the posterior covariance of
:math:`(f(x), f(x_p))` and :math:`T = \mathrm{diag}(\tau_o^2, \tau_p^2)` (only the first row
without a previous action).

- :class:`ROIIntegratedVarianceReduction`: :math:`a(x) = \mathrm{mean}_{r \in R}\, \Delta(r; x)`
  over the reference actions :math:`R` inside the estimated ROI.
- :class:`ROIExpectedLabelErrorReduction`: the expected drop of the absolute label error
  over :math:`R`. With the label predicted as the category of the posterior mean (which
  minimises the expected absolute error of the noiseless label), the expected error at
  :math:`r` is :math:`\sum_j \Phi(-|\mu_r - b_j| / \sigma_r)`; after the look-ahead the mean
  moves, :math:`\mu_r' \sim N(\mu_r, \Delta)`, and the variance shrinks by :math:`\Delta`,
  so the expected error becomes the probability that :math:`f(r) - b_j` and
  :math:`\mu_r' - b_j` differ in sign, a bivariate normal orthant with correlation
  :math:`\sqrt{\Delta} / \sigma_r`: :math:`\Phi(a) + \Phi(c) - 2\Phi_2(a, c; \rho)` with
  :math:`a = -(\mu_r - b_j)/\sqrt{\Delta}`, :math:`c = -(\mu_r - b_j)/\sigma_r`.

**A fully Bayesian model.** Both rules are expectations over the look-ahead, so under a
mixture of ``K`` members (:func:`~roial_torch.models.fully_bayesian.members`) they are the
members' values averaged, each member's look-ahead on the mixture's reference actions (the
region is the mixture's): one computation with the members first, ``K = 1`` for one model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from botorch.models.model import Model
from botorch.utils.probability.bvn import bvnu
from botorch.utils.probability.utils import ndtr
from torch import Tensor

from roial_torch.acquisition.region_of_interest import ROIAcquisitionFunction, RegionOfInterest, roi_batch_mode
from roial_torch.models.fully_bayesian import members
from roial_torch.vocabulary import FEEDBACK_KINDS, check_feedback

__all__ = [
    "ROIExpectedLabelErrorReduction",
    "ROIIntegratedVarianceReduction",
    "expected_ordinal_information",
    "expected_preference_information",
    "posterior_cross_covariance",
]

#: Scale of the normal density matching the logistic density at its peak, 1/(4 s) = phi(0)/s':
#: sigmoid'(z) ~ phi(z / s) / s with s = 4 / sqrt(2 pi) = 1.596.
_LOGISTIC_SCALE = 4.0 / math.sqrt(2.0 * math.pi)
_SQRT_2PI = math.sqrt(2.0 * math.pi)


def _smoothed_density(z_mean: Tensor, z_var: Tensor, link: str) -> Tensor:
    # E[g'(Z)] for Z ~ N(z_mean, z_var): exact for the probit link (g' = phi), through the
    # normal approximation of the logistic density for the logit link.
    s2 = (_LOGISTIC_SCALE**2 if link == "logit" else 1.0) + z_var
    return torch.exp(-0.5 * z_mean**2 / s2) / (_SQRT_2PI * s2.sqrt())


def expected_ordinal_information(mean: Tensor, variance: Tensor, thresholds: Tensor, noise: Tensor, link: str) -> Tensor:
    r"""Posterior-expected Fisher information of one ordinal label about :math:`f(x)`.

    :math:`\bar W_o = \sum_j E[g'((b_j - f)/c_o)] / c_o^2`: each threshold contributes the
    link's density at the standardised distance, smoothed by the posterior (for the logistic
    link :math:`-\partial_f^2 \log P(y \mid f)` summed over the two edges of a category is
    exactly :math:`\sum_{\text{edges}} \sigma'(\cdot)/c_o^2`; averaging over ``y`` the edges become
    every threshold). Shapes broadcast; returns ``mean``'s shape.
    """
    c = _noise(noise)
    z = (thresholds - mean.unsqueeze(-1)) / c.unsqueeze(-1)
    return _smoothed_density(z, (variance / c**2).unsqueeze(-1), link).sum(-1) / c**2


def expected_preference_information(mean: Tensor, variance: Tensor, noise: Tensor, link: str) -> Tensor:
    r"""Posterior-expected Fisher information of one preference about :math:`\Delta = f(x) - f(x_p)`,
    :math:`E[g'(\Delta / c_p)] / c_p^2` for :math:`\Delta \sim N(\text{mean}, \text{variance})`."""
    c = _noise(noise)
    return _smoothed_density(mean / c, variance / c**2, link) / c**2


def _noise(noise: Tensor) -> Tensor:
    """One noise (a 0-dim tensor), or members' noises shaped to broadcast with ``K x ...`` means."""
    c = torch.as_tensor(noise)
    return c.reshape(()) if c.numel() == 1 else c


def posterior_cross_covariance(model: Model, X: Tensor, R: Tensor) -> Tensor:
    r"""``N x m`` posterior covariances :math:`\mathrm{Cov}(f(x_i), f(r_k))` of a Laplace model
    (:math:`k(X, R) - k(X, X_n) M k(X_n, R)`, the model's :math:`M = (K + W^{-1})^{-1}`); of a
    fully Bayesian model, the members' (``K x N x m``, :meth:`~roial_torch.models.fully_bayesian.Members.cross_covariance`)."""
    view = members(model)
    cov = view.cross_covariance(X, R)
    return cov if view.is_mixture else cov[0]


class _LookAhead(ROIAcquisitionFunction):
    """Shared set-up: reference actions in the estimated ROI and the look-ahead variance reduction."""

    def __init__(
        self,
        model: Model,
        reference_points: Tensor,
        previous_X: Tensor | None = None,
        *,
        feedback: str | Sequence[str] = FEEDBACK_KINDS,
        roi: RegionOfInterest | None = None,
        num_reference: int | None = None,
    ) -> None:
        super().__init__(model)
        self.feedback = check_feedback(feedback)
        self._members = members(model)
        R = torch.as_tensor(reference_points).to(model.datapoints)
        if R.dim() != 2 or R.shape[0] < 1 or R.shape[-1] != model.datapoints.shape[-1]:
            raise ValueError(f"reference_points must be m x d, got shape {tuple(R.shape)}.")
        if roi is not None:
            if not isinstance(roi, RegionOfInterest):
                raise TypeError(f"roi must be a RegionOfInterest or None, got {type(roi).__name__}.")
            inside = roi.mask(model, R)
            if inside.any():
                R = R[inside]
        self.roi = roi
        if num_reference is not None:
            R = R[: int(num_reference)]
        view = self._members
        self.register_buffer("reference_points", R)
        with torch.no_grad():
            mean_r, var_r = view.predict(R)  # K x m: each member's, on the mixture's reference actions
        self.register_buffer("reference_mean", mean_r)
        self.register_buffer("reference_variance", var_r.clamp_min(1e-12))
        if previous_X is not None:
            previous_X = torch.as_tensor(previous_X).to(model.datapoints).reshape(1, -1)
        self.register_buffer("previous_X", previous_X)
        prev_cov = None
        if previous_X is not None and "preference" in self.feedback:
            with torch.no_grad():
                prev_cov = view.cross_covariance(previous_X, R)[:, 0]  # K x m
        self.register_buffer("previous_cross_covariance", prev_cov)

    def variance_reduction(self, X: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(Delta, mean, variance)``: ``K x batch x m`` members' reductions at the reference
        actions and their posterior means and variances of ``f(x)`` (``K x batch``), for
        ``batch x d`` candidates (``K = 1`` for one model)."""
        view = self._members
        b = view.thresholds.unsqueeze(-2)  # K x 1 x (r-1)
        c_o, c_p = view.ordinal_noise.unsqueeze(-1), view.preference_noise.unsqueeze(-1)  # K x 1
        flat = X.reshape(-1, X.shape[-1])
        C = view.cross_covariance(flat, self.reference_points)  # K x B x m
        use_pref = self.previous_cross_covariance is not None
        if use_pref:
            mean2, cov2 = view.predict_with_reference(flat, self.previous_X)  # K x B x 2
            mean, var = mean2[..., 0], cov2[..., 0, 0]
        else:
            mean, var = view.predict(flat)
        var = var.clamp_min(1e-12)
        info_o = expected_ordinal_information(
            mean, var, b, c_o, view.ordinal_link
        ) if "ordinal" in self.feedback else torch.zeros_like(mean)
        if not use_pref:
            delta = C**2 * (info_o / (1 + info_o * var)).unsqueeze(-1)
        else:
            d_mean = mean2[..., 0] - mean2[..., 1]
            d_var = (cov2[..., 0, 0] + cov2[..., 1, 1] - 2 * cov2[..., 0, 1]).clamp_min(1e-12)
            info_p = expected_preference_information(d_mean, d_var, c_p, view.preference_link)
            # Information form: the pseudo-observations' precision matrix in (f(x), f(x_p)) is
            # J = A^T diag(info_o, info_p) A; the reduction is c^T (Sigma^-1 + J)^-1 Sigma^-1 ... computed
            # stably as c^T J (I + Sigma J)^-1 c with c = (Cov(f(x), r), Cov(f(x_p), r)).
            J00 = info_o + info_p
            J01 = -info_p
            J11 = info_p
            S00, S01, S11 = cov2[..., 0, 0], cov2[..., 0, 1], cov2[..., 1, 1]
            # G = I + S J (2x2), then Delta = c^T J G^-1 c, with J G^-1 = (J^-1 + S)^-1 symmetric.
            G00 = 1 + S00 * J00 + S01 * J01
            G01 = S00 * J01 + S01 * J11
            G10 = S01 * J00 + S11 * J01
            G11 = 1 + S01 * J01 + S11 * J11
            det = G00 * G11 - G01 * G10
            # H = J G^-1
            H00 = (J00 * G11 - J01 * G10) / det
            H01 = (-J00 * G01 + J01 * G00) / det
            H11 = (-J01 * G01 + J11 * G00) / det
            c0, c1 = C, self.previous_cross_covariance.unsqueeze(-2)
            delta = H00.unsqueeze(-1) * c0**2 + 2 * H01.unsqueeze(-1) * c0 * c1 + H11.unsqueeze(-1) * c1**2
        delta = torch.minimum(delta.clamp_min(0.0), self.reference_variance.unsqueeze(-2))
        K = view.num
        return delta.reshape(K, *X.shape[:-1], -1), mean.reshape(K, *X.shape[:-1]), var.reshape(K, *X.shape[:-1])


class ROIIntegratedVarianceReduction(_LookAhead):
    r"""Mean posterior-variance reduction over the reference actions in the estimated ROI
    (the module docstring).

    The value depends on the region through the reference actions it averages over; the
    candidates are restricted to the region by whoever optimises it (the loop passes the same
    region to both).

    Args:
        model: An :class:`~roial_torch.models.OrdinalPreferenceGP`.
        reference_points: ``m x d`` actions whose variance counts (e.g. the candidates).
        previous_X: ``1 x d`` previous action (the preference term), or ``None``.
        feedback: Feedback of a trial.
        roi: The :class:`~roial_torch.acquisition.RegionOfInterest` the reference actions are
            restricted to (all of them when none is inside it); ``None``: all reference actions.
        num_reference: Keep only the first this many reference actions (after the region).

    Example:
        >>> roi = RegionOfInterest(-0.45)
        >>> acqf = ROIIntegratedVarianceReduction(model, grid, x_prev, roi=roi)
        >>> choice = maximize_discrete(acqf, grid, roi=roi)
    """

    @roi_batch_mode
    def forward(self, X: Tensor) -> Tensor:
        delta, _, _ = self.variance_reduction(X[..., 0, :])
        return delta.mean(-1).mean(0)  # over the reference actions, then the members


class ROIExpectedLabelErrorReduction(_LookAhead):
    r"""Expected reduction of the absolute label error over the reference actions in the
    estimated ROI (the module docstring). Arguments as :class:`ROIIntegratedVarianceReduction`."""


    def _current_error(self) -> Tensor:
        """``K x m``: each member's expected label error at the reference actions now."""
        b = self._members.thresholds.unsqueeze(-2)  # K x 1 x (r-1)
        z = (self.reference_mean.unsqueeze(-1) - b).abs() / self.reference_variance.sqrt().unsqueeze(-1)
        return ndtr(-z).sum(-1)

    @roi_batch_mode
    def forward(self, X: Tensor) -> Tensor:
        delta, _, _ = self.variance_reduction(X[..., 0, :])  # K x batch x m
        K = delta.shape[0]
        batch = (1,) * (delta.dim() - 2)
        b = self._members.thresholds.reshape(K, *batch, 1, -1)  # K x 1.. x 1 x (r-1)
        m = self.reference_mean.reshape(K, *batch, -1).unsqueeze(-1) - b  # K x 1.. x m x (r-1)
        sd = self.reference_variance.reshape(K, *batch, -1).sqrt().unsqueeze(-1)
        dsd = delta.clamp_min(1e-30).sqrt().unsqueeze(-1)  # K x batch x m x 1
        rho = (dsd / sd).clamp(max=1.0 - 1e-9)
        a = -m / dsd
        c = (-m / sd).expand_as(a)
        after = ndtr(a) + ndtr(c) - 2 * bvnu(rho.expand_as(a), -a, -c)
        current = self._current_error().reshape(K, *batch, -1)
        return (current - after.sum(-1)).mean(-1).mean(0)  # over the reference actions, then the members
