r"""The region of interest (ROI): actions whose utility may exceed the first threshold.

ROIAL restricts its queries to

.. math::
    \mathcal{R}_\lambda = \{x : \mu(x) + \lambda \sigma(x) > b_1\},

where :math:`\mu, \sigma^2` are the posterior mean and variance of the latent utility and
:math:`b_1` is the first ordinal threshold (the boundary of the lowest category, the
"region of avoidance"). A positive :math:`\lambda` is optimistic (uncertain actions are
kept), a negative one conservative (the paper's simulations use :math:`\lambda = -0.45`,
its exoskeleton study :math:`+0.45`).
"""

from __future__ import annotations

import functools
import math
import os
import sys
from typing import Any, Callable

import torch
from botorch.acquisition.analytic import AnalyticAcquisitionFunction
from botorch.models.model import Model
from botorch.utils.transforms import t_batch_mode_transform
from torch import Tensor

from roial_torch.likelihoods.links import logsigmoid

#: Rows per call to ``model.predict`` in :func:`region_of_interest` (bounds the
#: ``n_data x chunk`` cross-covariance held in memory at once).
ROI_CHUNK_SIZE = 2**14


def check_roi_lambda(roi_lambda, name: str = "roi_lambda") -> float:
    """``roi_lambda`` as a finite Python float, or a ``ValueError`` naming the problem."""
    if isinstance(roi_lambda, bool):
        raise TypeError(f"{name} must be a real number, got a bool.")
    if torch.is_tensor(roi_lambda):
        if roi_lambda.numel() != 1:
            raise ValueError(f"{name} must be a scalar, got a tensor of shape {tuple(roi_lambda.shape)}.")
        roi_lambda = roi_lambda.item()
    try:
        value = float(roi_lambda)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {type(roi_lambda).__name__}.") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}.")
    return value


def roi_threshold(model: Model, threshold=None) -> Tensor:
    r"""The ROI boundary: ``threshold`` if given, else the model's first threshold :math:`b_1`.

    Returns a 0-dim tensor in the model's dtype and device.
    """
    if threshold is None:
        return model.ordinal_likelihood.thresholds[0]
    value = check_roi_lambda(threshold, name="threshold")
    ref = model.ordinal_likelihood.thresholds
    return torch.tensor(value, dtype=ref.dtype, device=ref.device)


def roi_margin(mean: Tensor, variance: Tensor, roi_lambda: float, threshold: Tensor | float) -> Tensor:
    r"""Signed distance to the ROI boundary, :math:`\mu + \lambda \sigma - b_1`.

    Positive inside the region of interest. The variance is clamped at ``1e-12`` before the
    square root so that the gradient stays finite at the datapoints, where the posterior
    variance can vanish.

    Args:
        mean: Posterior means, any shape ``...``.
        variance: Posterior variances, the same shape.
        roi_lambda: The (finite) ROI parameter :math:`\lambda`.
        threshold: The boundary :math:`b_1` (scalar).

    Returns:
        A tensor of shape ``...``.
    """
    return mean + roi_lambda * variance.clamp_min(1e-12).sqrt() - threshold


def region_of_interest(model: Model, X: Tensor, roi_lambda: float, threshold: float | None = None) -> Tensor:
    r"""Boolean mask of the actions inside the region of interest.

    .. math::
        \mathrm{ROI}(x) = \big[\mu(x) + \lambda\,\sigma(x) > b_1\big],

    with :math:`\mu, \sigma^2` the marginal posterior mean and variance of the utility
    (computed with the model's fast ``predict``, in chunks of :data:`ROI_CHUNK_SIZE` rows, so
    no covariance is formed) and :math:`b_1` = ``model.ordinal_likelihood.thresholds[0]``
    unless ``threshold`` is given. The comparison is strict: an action exactly on the
    boundary is outside.

    When no candidate is inside the ROI, ROIAL falls back to all candidates; that decision
    belongs to the caller (``mask.any()`` tells).

    Args:
        model: An :class:`~roial_torch.models.OrdinalPreferenceGP` (anything with
            ``predict(X) -> (mean, variance)``, ``datapoints`` and ``ordinal_likelihood``).
        X: ``n x d`` actions, or ``batch_shape x q x d`` (as BoTorch acquisitions take them).
        roi_lambda: The finite ROI parameter :math:`\lambda` (positive: optimistic).
        threshold: Optional boundary replacing :math:`b_1`.

    Returns:
        A ``bool`` tensor of shape ``X.shape[:-1]`` (``n``, or ``batch_shape x q``).

    Example:
        >>> grid = torch.linspace(0, 1, 101, dtype=torch.float64).unsqueeze(-1)
        >>> mask = region_of_interest(model, grid, roi_lambda=-0.45)
        >>> candidates = grid[mask] if mask.any() else grid
    """
    lam = check_roi_lambda(roi_lambda)
    b1 = roi_threshold(model, threshold)
    if not torch.is_tensor(X):
        raise TypeError(f"X must be a tensor, got {type(X).__name__}.")
    if X.dim() < 2:
        raise ValueError(
            f"X must be n x d or batch_shape x q x d, got shape {tuple(X.shape)} "
            "(for 1-d actions use X.unsqueeze(-1))."
        )
    d = model.datapoints.shape[-1]
    if X.shape[-1] != d:
        raise ValueError(f"X must have d = {d} columns (the model's input dimension), got {X.shape[-1]}.")
    if not X.is_floating_point():
        raise ValueError(f"X must be a floating-point tensor, got dtype {X.dtype}.")
    flat = X.reshape(-1, d)
    if flat.shape[0] == 0:
        return torch.zeros(X.shape[:-1], dtype=torch.bool, device=X.device)
    masks = []
    with torch.no_grad():
        for chunk in flat.split(ROI_CHUNK_SIZE):
            mean, variance = model.predict(chunk)
            masks.append(roi_margin(mean, variance, lam, b1) > 0)
    return torch.cat(masks).reshape(X.shape[:-1])


ROI_PENALTIES = ("hard", "soft")


def check_candidates(X: Tensor) -> None:
    r"""Refuse candidates an acquisition cannot score, with an error naming the problem.

    Args:
        X: ``batch_shape x 1 x d`` candidates (BoTorch's ``q = 1`` layout; ``1 x d`` is one
            candidate).

    Raises:
        TypeError: if ``X`` is not a floating-point tensor.
        ValueError: if ``X`` is ``N x d`` (no ``q`` dimension), has ``q > 1``, or contains
            NaN or inf (naming the rows).
    """
    if not torch.is_tensor(X) or not X.is_floating_point():
        raise TypeError(f"X must be a floating-point tensor, got {type(X).__name__} {getattr(X, 'dtype', '')}.")
    if X.dim() < 2 or X.shape[-2] != 1:
        shape = tuple(X.shape)
        hint = " (for N candidates pass X.unsqueeze(-2), N x 1 x d)" if X.dim() == 2 else ""
        raise ValueError(
            f"X must be batch_shape x 1 x d (one action per candidate, q = 1), got shape {shape}{hint}."
        )
    bad = ~torch.isfinite(X).all(-1).all(-1)
    if bad.any():
        rows = bad.reshape(-1).nonzero().flatten()
        raise ValueError(
            f"X contains NaN or inf in {rows.numel()} candidate(s) (flattened batch rows {rows[:10].tolist()}"
            f"{', ...' if rows.numel() > 10 else ''})."
        )


def roi_batch_mode(forward: Callable[[Any, Tensor], Tensor]) -> Callable[[Any, Tensor], Tensor]:
    """Decorator of ``forward`` for ``q = 1`` ROI acquisitions: :func:`check_candidates`, then
    BoTorch's ``t_batch_mode_transform(expected_q=1)`` (which also applies the model's input
    transforms), so a wrong input is a ``ValueError`` naming it, never a bare ``AssertionError``."""
    transformed = t_batch_mode_transform(expected_q=1)(forward)

    @functools.wraps(forward)
    def wrapper(self: Any, X: Tensor) -> Tensor:
        check_candidates(X)
        return transformed(self, X)

    return wrapper


#: BoTorch's modules that optimise an acquisition over a box (random-restart initialisation
#: and the L-BFGS-B candidate generation), which a hard ROI cannot serve.
_BOX_OPTIMISERS = ("botorch/optim/initializers.py", "botorch/generation/gen.py")


def _called_by_box_optimiser() -> bool:
    """Whether ``optimize_acqf``'s initialiser or candidate generator is the caller."""
    frame = sys._getframe(2)
    for _ in range(12):
        if frame is None:
            return False
        name = frame.f_code.co_filename.replace(os.sep, "/")
        if name.endswith(_BOX_OPTIMISERS):
            return True
        frame = frame.f_back
    return False


class ROIAcquisitionFunction(AnalyticAcquisitionFunction):
    r"""Base class of the analytic acquisition functions restricted to the ROI.

    **Extending it.** A subclass computes a score :math:`a(x)` in ``forward`` (decorated with
    :func:`roi_batch_mode`) and hands it to :meth:`restrict_to_roi` together with the ROI
    margin :meth:`roi_margin` :math:`m(x) = \mu(x) + \lambda\sigma(x) - b_1`. Its ``__init__``
    takes ``roi_lambda``, ``roi_penalty`` (and the other ``roi_*`` keywords) and passes them on;
    :class:`~roial_torch.loop.ROIAL` then supplies them (``roi_penalty="soft"`` on a box,
    where ``optimize_acqf`` needs gradients). The ROI rule:

    - ``roi_lambda=None``: no restriction, the value is :math:`a(x)`.
    - ``roi_penalty="hard"`` (default): :math:`a(x)` inside the ROI (:math:`m(x) > 0`) and
      :math:`-\infty` outside, so ``optimize_acqf_discrete`` never picks an outside
      candidate (unless every candidate is outside; check :func:`region_of_interest` first
      and fall back to ``roi_lambda=None``, as ROIAL does). The score is computed only
      for the candidates inside. Use it for discrete candidate sets; on a box it has no
      gradient and ``optimize_acqf`` refuses it with an error naming ``roi_penalty="soft"``.
    - ``roi_penalty="soft"``: :math:`a(x) + \log \sigma_{\mathrm{logistic}}(m(x) / \tau)`, a
      smooth relaxation of the hard rule for gradient-based optimisation
      (``optimize_acqf``): the penalty is :math:`\approx 0` well inside the ROI,
      :math:`-\log 2` on its boundary and :math:`\approx m(x)/\tau` (linear, with a
      gradient pointing back into the ROI) far outside; as :math:`\tau \to 0` it tends to
      the hard rule. The default temperature :math:`\tau` is the ordinal noise
      :math:`c_o` (read at every call): with the logistic link the penalty is then
      :math:`\log P(y \ne 0 \mid f = \mu + \lambda\sigma)`, the log-probability that an
      action of utility :math:`\mu + \lambda\sigma` is *not* rated in the lowest category.

    These acquisitions choose one action at a time (``q = 1``): pending points
    (``X_pending``, ``optimize_acqf(..., q > 1, sequential=True)``) are refused.

    Args:
        model: An :class:`~roial_torch.models.OrdinalPreferenceGP` (any model with
            ``posterior``, ``predict`` and an ``ordinal_likelihood`` for the ROI).
        roi_lambda: ROI parameter :math:`\lambda` (finite), or ``None`` for no restriction.
        roi_threshold: Boundary replacing :math:`b_1` (default: the model's first threshold,
            read at every call).
        roi_penalty: ``"hard"`` or ``"soft"``.
        roi_temperature: :math:`\tau > 0` of the soft penalty (default :math:`c_o`).

    Example:
        An ROI-restricted upper confidence bound:

        >>> class ROIUpperConfidenceBound(ROIAcquisitionFunction):
        ...     def __init__(self, model, *, beta=2.0, **roi):
        ...         super().__init__(model, **roi)
        ...         self.beta = beta
        ...
        ...     @roi_batch_mode
        ...     def forward(self, X):
        ...         mean, variance = self.model.predict(X[..., 0, :])
        ...         ucb = mean + self.beta**0.5 * variance.sqrt()
        ...         return self.restrict_to_roi(
        ...             lambda inside: ucb if inside is None else ucb[inside],
        ...             self.roi_margin(mean, variance),
        ...         )
    """

    def __init__(
        self,
        model: Model,
        *,
        roi_lambda: float | None = None,
        roi_threshold: float | None = None,
        roi_penalty: str = "hard",
        roi_temperature: float | None = None,
    ) -> None:
        super().__init__(model=model)
        self.roi_lambda = None if roi_lambda is None else check_roi_lambda(roi_lambda)
        self.roi_threshold = None if roi_threshold is None else check_roi_lambda(roi_threshold, "roi_threshold")
        if roi_penalty not in ROI_PENALTIES:
            raise ValueError(f"roi_penalty must be one of {ROI_PENALTIES}, got {roi_penalty!r}.")
        self.roi_penalty = roi_penalty
        if roi_temperature is not None:
            roi_temperature = check_roi_lambda(roi_temperature, "roi_temperature")
            if roi_temperature <= 0:
                raise ValueError(f"roi_temperature must be positive, got {roi_temperature}.")
        self.roi_temperature = roi_temperature
        self.X_pending = None

    def set_X_pending(self, X_pending: Tensor | None = None) -> None:
        """Pending points are not supported (one action at a time); ``None`` is accepted."""
        if X_pending is not None:
            from botorch.exceptions.errors import UnsupportedError

            raise UnsupportedError(
                f"{type(self).__name__} chooses one action at a time (q = 1) and cannot account for "
                "pending points (X_pending); optimise with q=1."
            )
        self.X_pending = None

    def roi_margin(self, mean: Tensor, variance: Tensor) -> Tensor | None:
        r"""The ROI margin :math:`\mu + \lambda\sigma - b_1` (:func:`roi_margin`) at marginal
        ``mean`` / ``variance`` of any shape; ``None`` without an ROI (``roi_lambda=None``)."""
        if self.roi_lambda is None:
            return None
        return roi_margin(mean, variance, self.roi_lambda, roi_threshold(self.model, self.roi_threshold))

    def restrict_to_roi(self, score: Callable[[Tensor | None], Tensor], margin: Tensor | None) -> Tensor:
        r"""Apply the ROI rule (the class docstring) to ``score``.

        Args:
            score: Computes the unrestricted values; called with ``None`` (all candidates,
                returns ``batch_shape``) or with a boolean ``batch_shape`` mask (returns the
                values at the masked candidates only, ``k``), so that an expensive score is
                computed only inside a hard ROI.
            margin: ``batch_shape`` ROI margins from :meth:`roi_margin`, or ``None`` (no
                restriction).

        Returns:
            ``batch_shape`` values.

        Raises:
            ValueError: for a hard ROI under gradient-based optimisation (``optimize_acqf``),
                which needs ``roi_penalty="soft"``.
        """
        if margin is None:
            return score(None)
        if self.roi_penalty == "soft":
            tau = self.roi_temperature
            if tau is None:
                tau = self.model.ordinal_likelihood.noise.reshape(())
            return score(None) + logsigmoid(margin / tau)
        inside = margin > 0
        if _called_by_box_optimiser():
            raise ValueError(
                f"{type(self).__name__} with roi_penalty='hard' is -inf outside the region of interest and has "
                "no gradient there: it cannot be optimised over a box with optimize_acqf. Use "
                "roi_penalty='soft' for optimize_acqf, or the hard rule with optimize_acqf_discrete."
            )
        out = torch.full(margin.shape, -math.inf, dtype=margin.dtype, device=margin.device)
        if inside.any():
            out = out.index_put((inside,), score(inside).to(out))
        return out
