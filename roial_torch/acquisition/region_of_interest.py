r"""The region of interest (ROI): actions whose utility may exceed the first threshold.

ROIAL restricts its queries to

.. math::
    \mathcal{R}_\lambda = \{x : \mu(x) + \lambda \sigma(x) > b_1\},

where :math:`\mu, \sigma^2` are the posterior mean and variance of the latent utility and
:math:`b_1` is the first ordinal threshold (the boundary of the lowest category, the
"region of avoidance"). A positive :math:`\lambda` is optimistic (uncertain actions are
kept), a negative one conservative (the paper's simulations use :math:`\lambda = -0.45`,
its exoskeleton study :math:`+0.45`).

The region is one value, :class:`RegionOfInterest` (:math:`\lambda`, the boundary, hard or
soft), and the optimisers apply it, as BoTorch hands a constraint to its optimiser rather
than to the acquisition:

- over **discrete candidates** the hard region filters them:
  :func:`~roial_torch.optim.maximize_discrete` (which falls back to all candidates, and says
  so, when none is inside) or, for BoTorch's ``optimize_acqf_discrete``, the wrapper
  :class:`ROIRestrictedAcquisitionFunction` (:math:`-\infty` outside);
- on a **box**, ``optimize_acqf`` needs gradients: :class:`ROIPenalizedAcquisitionFunction`
  (a BoTorch ``PenalizedAcquisitionFunction``) adds the soft log-margin of a soft region and
  refuses a hard one by name.

An acquisition itself never applies the region; the few whose *value* depends on it (the
ROI-integrated variance reduction integrates over the estimated region) take the
:class:`RegionOfInterest` as one argument.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Any, Callable

import torch
from botorch.acquisition.acquisition import AcquisitionFunction
from botorch.acquisition.analytic import AnalyticAcquisitionFunction
from botorch.acquisition.penalized import PenalizedAcquisitionFunction
from botorch.exceptions.errors import UnsupportedError
from botorch.models.model import Model
from botorch.utils.transforms import t_batch_mode_transform
from torch import Tensor

from roial_torch.checks import as_number
from roial_torch.likelihoods.links import logsigmoid
from roial_torch.models.fully_bayesian import members

__all__ = [
    "ROI_CHUNK_SIZE",
    "ROI_PENALTIES",
    "ROIAcquisitionFunction",
    "ROIPenalizedAcquisitionFunction",
    "ROIPenalty",
    "ROIRestrictedAcquisitionFunction",
    "RegionOfInterest",
    "check_candidates",
    "check_roi_lambda",
    "region_of_interest",
    "roi_batch_mode",
    "roi_margin",
]

#: Rows per call to ``model.predict`` in :func:`region_of_interest` (bounds the
#: ``n_data x chunk`` cross-covariance held in memory at once).
ROI_CHUNK_SIZE = 2**14

#: How a region restricts an acquisition: ``"hard"`` (a set: outside is excluded) or
#: ``"soft"`` (a smooth log-margin penalty, for gradient-based optimisers).
ROI_PENALTIES = ("hard", "soft")


def check_roi_lambda(roi_lambda, name: str = "roi_lambda") -> float:
    """``roi_lambda`` as a finite Python float: a number (:func:`~roial_torch.checks.as_number`:
    a Python or NumPy one, or a one-element tensor; never a ``bool`` or a string).

    Raises:
        TypeError: for anything that is not a number.
        ValueError: for a tensor of several elements, or a number that is not finite.
    """
    if torch.is_tensor(roi_lambda) and roi_lambda.numel() != 1:
        raise ValueError(f"{name} must be a scalar, got a tensor of shape {tuple(roi_lambda.shape)}.")
    value = as_number(roi_lambda)
    if value is None:
        raise TypeError(f"{name} must be a real number, got {type(roi_lambda).__name__}.")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}.")
    return value


def _boundary(model: Model, threshold: float | None) -> Tensor:
    r"""``threshold`` (a finite float) or the model's first threshold :math:`b_1`, as a 0-dim
    tensor in the model's dtype and device."""
    ref = members(model).first_threshold  # a mixture's members share b_1 (the gauge)
    if threshold is None:
        return ref
    return torch.tensor(threshold, dtype=ref.dtype, device=ref.device)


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


def _check_inputs(model: Model, X: Tensor) -> int:
    """The model's input dimension ``d``, after refusing an ``X`` that cannot be ``... x d`` actions."""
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
    return d


def region_of_interest(model: Model, X: Tensor, roi_lambda: float, threshold: float | None = None) -> Tensor:
    r"""Boolean mask of the actions inside the region of interest.

    .. math::
        \mathrm{ROI}(x) = \big[\mu(x) + \lambda\,\sigma(x) > b_1\big],

    with :math:`\mu, \sigma^2` the marginal posterior mean and variance of the utility
    (computed with the model's fast ``predict``, in chunks of :data:`ROI_CHUNK_SIZE` rows, so
    no covariance is formed) and :math:`b_1` = ``model.ordinal_likelihood.thresholds[0]``
    unless ``threshold`` is given. The comparison is strict: an action exactly on the
    boundary is outside. The same as ``RegionOfInterest(roi_lambda, threshold=threshold).mask(model, X)``.

    When no candidate is inside the ROI, ROIAL falls back to all candidates; that decision
    belongs to the caller (``mask.any()`` tells; :func:`~roial_torch.optim.maximize_discrete`
    makes it and reports it).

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
    b1 = _boundary(model, None if threshold is None else check_roi_lambda(threshold, "threshold"))
    d = _check_inputs(model, X)
    flat = X.reshape(-1, d)
    if flat.shape[0] == 0:
        return torch.zeros(X.shape[:-1], dtype=torch.bool, device=X.device)
    masks = []
    with torch.no_grad():
        for chunk in flat.split(ROI_CHUNK_SIZE):
            mean, variance = model.predict(chunk)
            masks.append(roi_margin(mean, variance, lam, b1) > 0)
    return torch.cat(masks).reshape(X.shape[:-1])


@dataclass(frozen=True)
class RegionOfInterest:
    r"""The region of interest :math:`\{x : \mu(x) + \lambda\sigma(x) > b_1\}` of a model, as one value.

    The optimisers apply it (the module docstring): the discrete maximisers filter their
    candidates by :meth:`mask`, ``optimize_acqf_discrete`` takes an acquisition wrapped in
    :class:`ROIRestrictedAcquisitionFunction`, ``optimize_acqf`` one wrapped in
    :class:`ROIPenalizedAcquisitionFunction` (a soft region only). The value holds no model:
    the boundary :math:`b_1` and the temperature :math:`c_o` are read from the model at every
    use, so refits are followed.

    **Hard and soft.** A hard region is a set: outside it the acquisition is excluded
    (:math:`-\infty`). A soft one relaxes it for gradient-based optimisation: the acquisition
    gets :math:`+ \log \sigma_{\mathrm{logistic}}(m(x) / \tau)` with the margin
    :math:`m(x) = \mu(x) + \lambda\sigma(x) - b_1` (:meth:`log_penalty`): :math:`\approx 0`
    well inside, :math:`-\log 2` on the boundary and :math:`\approx m(x)/\tau` (linear, with a
    gradient pointing back into the region) far outside; as :math:`\tau \to 0` it tends to
    the hard rule. The default temperature :math:`\tau` is the ordinal noise :math:`c_o`:
    with the logistic link the penalty is then :math:`\log P(y \ne 0 \mid f = \mu +
    \lambda\sigma)`, the log-probability that an action of utility :math:`\mu + \lambda\sigma`
    is *not* rated in the lowest category. The discrete maximisers filter by the region
    whatever its penalty.

    Args:
        roi_lambda: :math:`\lambda`, finite (positive: optimistic).
        threshold: A boundary replacing the model's :math:`b_1` (``None``: the model's first
            threshold, read at every use).
        penalty: ``"hard"`` (default) or ``"soft"``.
        temperature: :math:`\tau > 0` of the soft penalty (``None``: the model's :math:`c_o`).

    Raises:
        ValueError: for a non-finite ``roi_lambda`` or ``threshold``, an unknown ``penalty``
            or a non-positive ``temperature``.

    Example:
        >>> roi = RegionOfInterest(-0.45)
        >>> inside = roi.mask(model, grid)                             # N booleans
        >>> choice = maximize_discrete(acqf, grid, roi=roi)            # filtered, fallback reported
        >>> x, _ = optimize_acqf(ROIPenalizedAcquisitionFunction(acqf, roi.soft()), bounds=bounds,
        ...                      q=1, num_restarts=4, raw_samples=256)
    """

    roi_lambda: float
    threshold: float | None = None
    penalty: str = "hard"
    temperature: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "roi_lambda", check_roi_lambda(self.roi_lambda))
        if self.threshold is not None:
            object.__setattr__(self, "threshold", check_roi_lambda(self.threshold, "threshold"))
        if self.penalty not in ROI_PENALTIES:
            raise ValueError(f"penalty must be one of {ROI_PENALTIES}, got {self.penalty!r}.")
        if self.temperature is not None:
            tau = check_roi_lambda(self.temperature, "temperature")
            if tau <= 0:
                raise ValueError(f"temperature must be positive, got {tau}.")
            object.__setattr__(self, "temperature", tau)

    @property
    def is_soft(self) -> bool:
        """Whether the penalty is ``"soft"``."""
        return self.penalty == "soft"

    def soft(self, temperature: float | None = None) -> RegionOfInterest:
        """The same region with the soft penalty (``temperature``: :math:`\\tau`, default this one's)."""
        return replace(self, penalty="soft", temperature=self.temperature if temperature is None else temperature)

    def hard(self) -> RegionOfInterest:
        """The same region with the hard penalty."""
        return replace(self, penalty="hard")

    def boundary(self, model: Model) -> Tensor:
        r"""The boundary: ``threshold``, or the model's first threshold :math:`b_1` (0-dim tensor)."""
        return _boundary(model, self.threshold)

    def margin(self, model: Model, mean: Tensor, variance: Tensor) -> Tensor:
        r"""The margin :math:`\mu + \lambda\sigma - b_1` (:func:`roi_margin`) at marginal ``mean`` and
        ``variance`` of any shape, positive inside."""
        return roi_margin(mean, variance, self.roi_lambda, self.boundary(model))

    def margin_at(self, model: Model, X: Tensor) -> Tensor:
        r"""The margin at ``... x d`` actions, from ``model.predict`` (differentiable in ``X``
        when ``X.requires_grad``); shape ``X.shape[:-1]``."""
        d = _check_inputs(model, X)
        mean, variance = model.predict(X.reshape(-1, d))
        return self.margin(model, mean, variance).reshape(X.shape[:-1])

    def mask(self, model: Model, X: Tensor) -> Tensor:
        """Which of the ``... x d`` actions ``X`` are inside (:func:`region_of_interest`), shape ``X.shape[:-1]``."""
        return region_of_interest(model, X, self.roi_lambda, self.threshold)

    def log_penalty(self, model: Model, margin: Tensor) -> Tensor:
        r"""The soft penalty :math:`\log \sigma_{\mathrm{logistic}}(m / \tau)` of margins ``m``
        (:math:`\tau` = ``temperature`` or the model's :math:`c_o`, read now); at most 0."""
        tau = self.temperature
        if tau is None:  # the members' mean c_o (the model's own for one model)
            view = members(model)
            tau = view.model.ordinal_likelihood.noise.reshape(view.num).mean()
        return logsigmoid(margin / tau)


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
    """Decorator of ``forward`` for ``q = 1`` acquisitions: :func:`check_candidates`, then
    BoTorch's ``t_batch_mode_transform(expected_q=1)`` (which also applies the model's input
    transforms), so a wrong input is a ``ValueError`` naming it, never a bare ``AssertionError``."""
    transformed = t_batch_mode_transform(expected_q=1)(forward)

    @functools.wraps(forward)
    def wrapper(self: Any, X: Tensor) -> Tensor:
        check_candidates(X)
        return transformed(self, X)

    return wrapper


def _t_batch(X: Tensor) -> Tensor:
    """Checked ``q = 1`` candidates with a batch dimension (``1 x d`` becomes ``1 x 1 x d``, as in
    BoTorch's ``t_batch_mode_transform``)."""
    check_candidates(X)
    return X.unsqueeze(0) if X.dim() == 2 else X


def _refuse_pending(owner: Any, X_pending: Tensor | None) -> None:
    if X_pending is not None:
        raise UnsupportedError(
            f"{type(owner).__name__} chooses one action at a time (q = 1) and cannot account for "
            "pending points (X_pending); optimise with q=1."
        )


class ROIAcquisitionFunction(AnalyticAcquisitionFunction):
    r"""Base class of ROIAL's analytic acquisitions, which choose one action at a time (``q = 1``).

    **Extending it.** A subclass computes its score :math:`a(x)` in ``forward``, decorated
    with :func:`roi_batch_mode` (``batch_shape x 1 x d`` in, ``batch_shape`` out; malformed
    inputs refused by name). It does not apply the region of interest: whoever optimises it
    does (:class:`~roial_torch.loop.ROIAL` and :func:`~roial_torch.optim.maximize_discrete`
    filter the candidates; for BoTorch's optimisers wrap it in
    :class:`ROIRestrictedAcquisitionFunction` over discrete candidates or
    :class:`ROIPenalizedAcquisitionFunction` on a box). An acquisition whose *value* depends
    on the region (it integrates over it, say) takes ``roi`` (a :class:`RegionOfInterest` or
    ``None``) in its ``__init__``, and the loop passes the region it uses.

    Pending points (``X_pending``, ``optimize_acqf(..., q > 1, sequential=True)``) are
    refused.

    Args:
        model: An :class:`~roial_torch.models.OrdinalPreferenceGP` (any model with
            ``posterior``; ``predict`` and an ``ordinal_likelihood`` for the ROI).

    Example:
        An upper confidence bound, then restricted to the ROI for BoTorch's discrete optimiser:

        >>> class UCB(ROIAcquisitionFunction):
        ...     def __init__(self, model, *, beta=2.0):
        ...         super().__init__(model)
        ...         self.beta = beta
        ...
        ...     @roi_batch_mode
        ...     def forward(self, X):
        ...         mean, variance = self.model.predict(X[..., 0, :])
        ...         return mean + self.beta**0.5 * variance.sqrt()
        >>> acqf = ROIRestrictedAcquisitionFunction(UCB(model), RegionOfInterest(-0.45))
        >>> x_next, _ = optimize_acqf_discrete(acqf, q=1, choices=grid)
    """

    def __init__(self, model: Model) -> None:
        super().__init__(model=model)
        self.X_pending = None

    def set_X_pending(self, X_pending: Tensor | None = None) -> None:
        """Pending points are not supported (one action at a time); ``None`` is accepted."""
        _refuse_pending(self, X_pending)
        self.X_pending = None


def _check_roi(roi: Any) -> RegionOfInterest:
    if not isinstance(roi, RegionOfInterest):
        raise TypeError(f"roi must be a RegionOfInterest, got {type(roi).__name__}.")
    return roi


def _hard_on_a_box(name: str) -> str:
    return (
        f"{name} restricted to a hard region of interest is -inf outside it and has no gradient there: it "
        "cannot be optimised over a box with optimize_acqf. For optimize_acqf use "
        "ROIPenalizedAcquisitionFunction(acqf, roi.soft()) (a soft region, RegionOfInterest(..., "
        "penalty='soft')); keep the hard region for discrete candidates (optimize_acqf_discrete with "
        "ROIRestrictedAcquisitionFunction, or roial_torch.optim.maximize_discrete)."
    )


class ROIRestrictedAcquisitionFunction(AcquisitionFunction):
    r"""An acquisition restricted to a hard region of interest, for discrete candidates.

    .. math::
        a_{\mathcal{R}}(x) = a(x) \text{ if } \mu(x) + \lambda\sigma(x) > b_1, \qquad -\infty \text{ otherwise},

    so BoTorch's ``optimize_acqf_discrete`` picks a candidate inside the region (unless none
    is: then every value is :math:`-\infty`; check ``roi.mask(model, choices).any()`` first,
    or use :func:`~roial_torch.optim.maximize_discrete`, which falls back to all candidates
    and says so). The raw acquisition is evaluated at the candidates inside only.

    It is for discrete candidates only: it has no gradient, and an input that requires one (the
    L-BFGS-B step of ``optimize_acqf``) is refused, naming :class:`ROIPenalizedAcquisitionFunction`,
    the route for a box. (Before that step, BoTorch's random-restart initialiser fails on
    :math:`-\infty` values with its own ``RuntimeError`` as soon as a raw sample falls outside
    the region.)

    Args:
        raw_acqf: Any ``q = 1`` acquisition.
        roi: A hard :class:`RegionOfInterest`.
        model: The model whose region it is (default: ``raw_acqf.model``).

    Raises:
        ValueError: for a soft region (it belongs to :class:`ROIPenalizedAcquisitionFunction`).

    Example:
        >>> acqf = ROIRestrictedAcquisitionFunction(UpperConfidenceBound(model, beta=4.0), RegionOfInterest(-0.45))
        >>> x_next, value = optimize_acqf_discrete(acqf, q=1, choices=grid)
    """

    def __init__(self, raw_acqf: AcquisitionFunction, roi: RegionOfInterest, *, model: Model | None = None) -> None:
        roi = _check_roi(roi)
        if roi.is_soft:
            raise ValueError(
                "ROIRestrictedAcquisitionFunction applies a hard region (-inf outside); a soft region is a "
                "penalty for gradient-based optimisers: use ROIPenalizedAcquisitionFunction, or roi.hard()."
            )
        super().__init__(model=raw_acqf.model if model is None else model)
        self.raw_acqf = raw_acqf
        self.roi = roi

    def forward(self, X: Tensor) -> Tensor:
        r"""Values at ``batch_shape x 1 x d`` candidates, :math:`-\infty` outside the region (``batch_shape``)."""
        X = _t_batch(X)
        if X.requires_grad:
            raise ValueError(_hard_on_a_box(type(self.raw_acqf).__name__))
        inside = self.roi.mask(self.model, X)[..., 0]
        out = torch.full(inside.shape, -math.inf, dtype=X.dtype, device=X.device)
        if inside.any():
            out[inside] = self.raw_acqf(X[inside]).to(out)
        return out

    @property
    def X_pending(self) -> Tensor | None:
        return self.raw_acqf.X_pending

    def set_X_pending(self, X_pending: Tensor | None = None) -> None:
        """The raw acquisition's rule (ROIAL's acquisitions refuse pending points)."""
        self.raw_acqf.set_X_pending(X_pending)


class ROIPenalty(torch.nn.Module):
    r"""The soft region's penalty :math:`-\log \sigma_{\mathrm{logistic}}(m(x) / \tau) \ge 0`
    (:meth:`RegionOfInterest.log_penalty`), a ``penalty_func`` of BoTorch's
    ``PenalizedAcquisitionFunction``.

    Args:
        model: The model whose region it is.
        roi: A :class:`RegionOfInterest` (its temperature is used, whatever its penalty).
    """

    def __init__(self, model: Model, roi: RegionOfInterest) -> None:
        super().__init__()
        self.model = model
        self.roi = _check_roi(roi)

    def forward(self, X: Tensor) -> Tensor:
        """Penalties at ``batch_shape x 1 x d`` inputs, shape ``batch_shape`` (differentiable)."""
        X = _t_batch(X)
        return -self.roi.log_penalty(self.model, self.roi.margin_at(self.model, X[..., 0, :]))


class ROIPenalizedAcquisitionFunction(PenalizedAcquisitionFunction):
    r"""An acquisition with the soft region-of-interest penalty, for ``optimize_acqf`` on a box.

    .. math::
        a_{\mathcal{R}}(x) = a(x) + \log \sigma_{\mathrm{logistic}}\big(m(x) / \tau\big),
        \qquad m(x) = \mu(x) + \lambda\sigma(x) - b_1,

    BoTorch's ``PenalizedAcquisitionFunction`` with :class:`ROIPenalty` and regularisation
    parameter 1: smooth wherever :math:`a` is, about :math:`a(x)` well inside the region, a
    gradient pointing back into it outside (:class:`RegionOfInterest` describes the penalty).
    A hard region is refused: it has no gradient.

    Args:
        raw_acqf: A differentiable ``q = 1`` acquisition.
        roi: A soft :class:`RegionOfInterest` (``roi.soft()``).
        model: The model whose region it is (default: ``raw_acqf.model``).

    Raises:
        ValueError: for a hard region, naming the soft one and the discrete route.

    Example:
        >>> roi = RegionOfInterest(-0.45, penalty="soft")
        >>> acqf = ROIPenalizedAcquisitionFunction(ROIInformationGain(model, x_prev), roi)
        >>> x_next, _ = optimize_acqf(acqf, bounds=bounds, q=1, num_restarts=4, raw_samples=256)
    """

    def __init__(self, raw_acqf: AcquisitionFunction, roi: RegionOfInterest, *, model: Model | None = None) -> None:
        roi = _check_roi(roi)
        if not roi.is_soft:
            raise ValueError(_hard_on_a_box(type(raw_acqf).__name__))
        super().__init__(
            raw_acqf=raw_acqf,
            penalty_func=ROIPenalty(raw_acqf.model if model is None else model, roi),
            regularization_parameter=1.0,
        )
        self.roi = roi

    def forward(self, X: Tensor) -> Tensor:
        r"""Penalised values at ``batch_shape x 1 x d`` inputs, shape ``batch_shape``."""
        return super().forward(_t_batch(X))

    def set_X_pending(self, X_pending: Tensor | None = None) -> None:
        """The raw acquisition's rule (ROIAL's acquisitions refuse pending points)."""
        self.raw_acqf.set_X_pending(X_pending)
