r"""Maximising any acquisition over discrete candidates or a box, restricted to the ROI.

These functions sit below the loop, beside the acquisitions: they take an acquisition,
candidates and a :class:`~roial_torch.acquisition.RegionOfInterest`, and return a choice; they
know nothing of their caller. They are where the region of interest is applied.

- :func:`maximize_discrete`: the best of ``N`` candidates for *any* BoTorch
  ``AcquisitionFunction`` with ``q = 1`` (chunked, without autograd), in the spirit of
  BoTorch's ``optimize_acqf_discrete``. An acquisition that can find its discrete maximiser
  faster than by scoring every candidate says so by implementing the :class:`DiscreteArgmax`
  protocol (as :class:`~roial_torch.acquisition.ROIInformationGain` does); no ``isinstance``
  check.
- :func:`maximize_discrete_blocks`: the same over ``N`` candidates that are materialised one
  block at a time (a huge finite space scored by blocks of its index range), the argmax kept
  across blocks; an acquisition whose ``discrete_argmax`` takes an ``incumbent`` prunes each
  block by the best value of the blocks before it.
- :func:`maximize_on_box`: the best of random candidates on a box, refined by L-BFGS-B from
  the best of them (:func:`polish_on_box`) on the soft relaxation of the region.
- :func:`score_candidates`: the values of ``N`` candidates, chunked, with a clear error for
  NaN values.

**The region of interest.** With ``roi``, the candidates are restricted to the region
:math:`\mu + \lambda\sigma > b_1` of the model (``roi.mask``; an acquisition whose
``discrete_argmax`` takes ``roi`` restricts them itself, from the posterior it computes
anyway). When no candidate is inside, all candidates are scored instead, by
``fallback_acquisition`` when given (an acquisition whose value depends on the region, built
without it), and the choice says so: ``roi_fallback=True``, ``num_in_roi=0``.
"""

from __future__ import annotations

import inspect
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, Union

import torch
from botorch.acquisition import AcquisitionFunction
from torch import Tensor

from roial_torch.acquisition.region_of_interest import (
    ROIPenalizedAcquisitionFunction,
    RegionOfInterest,
    check_candidates,
)
from roial_torch.checks import check_integer

__all__ = [
    "BoxChoice", "DiscreteArgmax", "DiscreteChoice", "maximize_discrete", "maximize_discrete_blocks",
    "maximize_on_box", "polish_on_box", "score_candidates",
]

#: Candidates per acquisition call (bounds the memory of one call).
DEFAULT_CHUNK_SIZE = 8192

#: An acquisition, or a function of no arguments that builds one (called only when needed).
LazyAcquisition = Union[AcquisitionFunction, Callable[[], AcquisitionFunction]]


@dataclass(frozen=True)
class DiscreteChoice:
    """The best discrete candidate.

    Attributes:
        index: Row of the maximiser in the candidates, or ``None`` when the acquisition is
            ``-inf`` at every candidate scored.
        value: Its acquisition value (``-inf`` when ``index`` is ``None``).
        num_scored: Candidates scored (those inside the ROI, or all).
        num_in_roi: Candidates inside the ROI (``None`` when no ROI applied).
        roi_fallback: ``True`` when no candidate was inside the ROI, so all were scored.
    """

    index: int | None
    value: float
    num_scored: int
    num_in_roi: int | None
    roi_fallback: bool = False


@dataclass(frozen=True)
class BoxChoice:
    """The best point found on a box.

    Attributes:
        x: The ``d`` point (in the candidates' space).
        value: Its acquisition value.
        num_scored: Random candidates scored (those inside the ROI, or all).
        num_in_roi: Random candidates inside the ROI (``None`` when no ROI applied).
        roi_fallback: ``True`` when no random candidate was inside the ROI, so all were scored.
        polish_error: The local optimiser's failure, when it failed (the best candidate is
            kept), else ``None``.
    """

    x: Tensor
    value: float
    num_scored: int
    num_in_roi: int | None
    roi_fallback: bool = False
    polish_error: str | None = None


class DiscreteArgmax(Protocol):
    """An acquisition that finds its own exact maximiser over discrete candidates.

    ``discrete_argmax(X)`` must return what ``acq(X.unsqueeze(-2))`` followed by an argmax
    would give: ``(index, value, num_in_roi)`` with ``index`` the row of the best candidate in
    the ``N x d`` tensor ``X`` (``None`` when no candidate is eligible), ``value`` its value and
    ``num_in_roi`` the number of candidates inside the region (``N`` without one).

    It may take keywords: ``roi`` (a :class:`~roial_torch.acquisition.RegionOfInterest`), the
    region the maximiser must lie in (the maximisers then leave the restriction to it; without
    the keyword they filter ``X`` first); ``incumbent`` (a float, default ``-inf``), the best
    value of candidates scored before: it then returns the best candidate whose value
    *exceeds* the incumbent (``None`` when none does, ``num_in_roi`` still counting all of
    ``X``), which lets it prune by bounds (:func:`maximize_discrete_blocks` passes it).
    """

    def discrete_argmax(self, X: Tensor) -> tuple[int | None, float, int]: ...


def score_candidates(acquisition: AcquisitionFunction, X: Tensor, *, chunk_size: int = DEFAULT_CHUNK_SIZE) -> Tensor:
    """Acquisition values of ``N x d`` candidates, scored ``chunk_size`` at a time without autograd.

    Raises:
        ValueError: if a candidate is not finite, or an acquisition value is NaN (naming rows).
    """
    if X.dim() != 2:
        raise ValueError(f"candidates must be an N x d tensor, got shape {tuple(X.shape)}.")
    check_candidates(X.unsqueeze(-2))
    with torch.no_grad():
        values = torch.cat([acquisition(c.unsqueeze(-2)).reshape(-1) for c in X.split(chunk_size)])
    if values.shape != X.shape[:1]:
        raise ValueError(
            f"{type(acquisition).__name__} returned {tuple(values.shape)} values for {X.shape[0]} candidates: "
            "it must return one value per q = 1 candidate."
        )
    nan = values.isnan()
    if nan.any():
        rows = nan.nonzero().flatten()
        raise ValueError(
            f"{type(acquisition).__name__} returned NaN at {rows.numel()} candidate(s) (rows {rows[:10].tolist()})."
        )
    return values


def _roi_model(acquisition: Any, model: Any, roi: RegionOfInterest | None, caller: str) -> Any:
    """The model whose region restricts the candidates (``model``, else the acquisition's)."""
    if roi is None:
        return model
    if not isinstance(roi, RegionOfInterest):
        raise TypeError(f"roi must be a RegionOfInterest or None, got {type(roi).__name__}.")
    model = getattr(acquisition, "model", None) if model is None else model
    if model is None:
        raise ValueError(f"{caller} needs the model to restrict candidates to its region of interest.")
    return model


def _build(acquisition: LazyAcquisition) -> AcquisitionFunction:
    return acquisition if isinstance(acquisition, AcquisitionFunction) else acquisition()


def _takes(fast: Any, name: str) -> bool:
    try:
        return name in inspect.signature(fast).parameters
    except (TypeError, ValueError):  # pragma: no cover - builtins without a signature
        return False


def _maximize_block(
    acquisition: AcquisitionFunction,
    X: Tensor,
    model: Any,
    roi: RegionOfInterest | None,
    chunk_size: int,
    incumbent: float = -math.inf,
) -> tuple[int | None, float, int, int | None]:
    """``(row, value, num_scored, num_in_roi)`` of the best of ``X`` (``N x d``) inside ``roi``
    whose value exceeds ``incumbent`` (``row=None``, value ``-inf``, when none does)."""
    check_candidates(X.unsqueeze(-2))
    fast = getattr(acquisition, "discrete_argmax", None)
    fast = fast if callable(fast) else None
    rows = None  # rows of X kept by the region, when it is applied here
    num_in_roi: int | None = None
    if roi is not None and not (fast is not None and _takes(fast, "roi")):
        rows = roi.mask(model, X).nonzero().flatten()
        num_in_roi = int(rows.numel())
        if num_in_roi == 0:
            return None, -math.inf, 0, 0
        X = X[rows]
    if fast is not None:
        kwargs: dict[str, Any] = {}
        if rows is None and roi is not None:
            kwargs["roi"] = roi
        if incumbent > -math.inf and _takes(fast, "incumbent"):
            kwargs["incumbent"] = incumbent
        best, value, inside = fast(X, **kwargs)
        if rows is None and roi is not None:
            num_in_roi = int(inside)
        if best is not None and math.isnan(value):
            raise ValueError(f"{type(acquisition).__name__}.discrete_argmax returned a NaN value.")
    else:
        values = score_candidates(acquisition, X, chunk_size=chunk_size)
        best = int(values.argmax()) if bool((values > -math.inf).any()) else None
        value = float(values[best]) if best is not None else -math.inf
    scored = X.shape[0] if num_in_roi is None else num_in_roi
    if best is None or not float(value) > incumbent:
        return None, -math.inf, scored, num_in_roi
    index = int(best) if rows is None else int(rows[best])
    return index, float(value), scored, num_in_roi


def maximize_discrete(
    acquisition: AcquisitionFunction,
    X: Tensor,
    *,
    roi: RegionOfInterest | None = None,
    model: Any = None,
    fallback_acquisition: LazyAcquisition | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> DiscreteChoice:
    r"""The maximiser of an acquisition over ``N x d`` discrete candidates, inside a region of interest.

    Args:
        acquisition: Any ``q = 1`` BoTorch acquisition; one with ``discrete_argmax``
            (:class:`DiscreteArgmax`) is asked for its maximiser directly.
        X: ``N x d`` candidates, in the model's input space.
        roi: The :class:`~roial_torch.acquisition.RegionOfInterest` the maximiser must lie in
            (its penalty does not matter: over discrete candidates the region is a set);
            ``None``: all candidates.
        model: The model whose region it is (default: ``acquisition.model``).
        fallback_acquisition: What scores all candidates when none is inside the region (an
            acquisition, or a function of no arguments building one, called only then);
            default ``acquisition``.
        chunk_size: Candidates per acquisition call.

    Returns:
        A :class:`DiscreteChoice`; ``roi_fallback`` says whether no candidate was inside.

    Raises:
        ValueError: for candidates that are not ``N x d`` with ``N >= 1`` or not finite, NaN
            values, or a region without a model.

    Example:
        >>> roi = RegionOfInterest(-0.45)
        >>> choice = maximize_discrete(UpperConfidenceBound(model, beta=4.0), grid, roi=roi)
        >>> x_next = grid[choice.index]             # inside the ROI unless choice.roi_fallback
    """
    if X.dim() != 2 or X.shape[0] < 1:
        raise ValueError(f"candidates must be an N x d tensor with N >= 1, got shape {tuple(X.shape)}.")
    model = _roi_model(acquisition, model, roi, "maximize_discrete")
    index, value, scored, num_in_roi = _maximize_block(acquisition, X, model, roi, chunk_size)
    if roi is not None and num_in_roi == 0:
        fallback = acquisition if fallback_acquisition is None else _build(fallback_acquisition)
        index, value, scored, _ = _maximize_block(fallback, X, model, None, chunk_size)
        return DiscreteChoice(index, value, scored, 0, roi_fallback=True)
    if index is None:
        return DiscreteChoice(None, -math.inf, scored, num_in_roi)
    return DiscreteChoice(index, value, scored, num_in_roi)


def _check_size(value: Any, name: str) -> int:
    return check_integer(value, name, minimum=1)


def _over_blocks(
    acquisition: AcquisitionFunction,
    candidates: Callable[[Tensor], Tensor],
    N: int,
    block_size: int,
    model: Any,
    roi: RegionOfInterest | None,
    chunk_size: int,
) -> tuple[int | None, float, int, int | None]:
    best, best_value, scored, in_roi = None, -math.inf, 0, None
    for start in range(0, N, block_size):
        rows = torch.arange(start, min(start + block_size, N))
        X = candidates(rows)
        if not torch.is_tensor(X) or X.dim() != 2 or X.shape[0] != rows.numel():
            raise ValueError(
                f"candidates(rows) must return a {rows.numel()} x d tensor for {rows.numel()} rows, got "
                f"{tuple(X.shape) if torch.is_tensor(X) else type(X).__name__}."
            )
        index, value, block_scored, block_in_roi = _maximize_block(
            acquisition, X, model, roi, chunk_size, best_value
        )
        scored += block_scored
        if block_in_roi is not None:
            in_roi = (in_roi or 0) + block_in_roi
        if index is not None:
            best, best_value = start + index, value
    return best, best_value, scored, in_roi


def maximize_discrete_blocks(
    acquisition: AcquisitionFunction,
    candidates: Callable[[Tensor], Tensor],
    num_candidates: int,
    *,
    block_size: int,
    roi: RegionOfInterest | None = None,
    model: Any = None,
    fallback_acquisition: LazyAcquisition | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> DiscreteChoice:
    r"""The maximiser of an acquisition over ``N`` discrete candidates made a block at a time.

    The result of :func:`maximize_discrete` on all ``N`` candidates stacked (up to the
    rounding of the posteriors, which are computed per block), holding only one block of
    ``block_size`` candidates, their posteriors and values at a time: memory does not grow
    with ``N``. Blocks are rows ``0 .. block_size - 1``, then the next ``block_size``, ...;
    the best value so far is kept across blocks, and a tie keeps the earlier row (as
    ``argmax`` keeps the first). An acquisition whose ``discrete_argmax`` takes an
    ``incumbent`` (:class:`DiscreteArgmax`) is given the best value so far, so it can discard
    by bounds the candidates of a block that cannot beat it. When no candidate of any block
    is inside ``roi``, the blocks are scored again without it (by ``fallback_acquisition``).

    Args:
        acquisition: Any ``q = 1`` BoTorch acquisition (as for :func:`maximize_discrete`).
        candidates: Maps ``k`` long row indices (a contiguous range, ``k <= block_size``) to
            the ``k x d`` candidates of those rows, in the model's input space (e.g. a grid's
            actions computed from their indices, never the whole grid).
        num_candidates: ``N >= 1``.
        block_size: Candidates per block (bounds memory).
        roi: As for :func:`maximize_discrete`.
        model: As for :func:`maximize_discrete`.
        fallback_acquisition: As for :func:`maximize_discrete`.
        chunk_size: Candidates per acquisition call within a block.

    Returns:
        A :class:`DiscreteChoice` whose ``index`` is a row in ``0 .. N - 1`` and whose counts
        are over all blocks.

    Raises:
        ValueError: for a ``num_candidates`` or ``block_size`` that is not a positive integer,
            a block of the wrong shape, or what :func:`maximize_discrete` refuses.

    Example:
        >>> space = unit_grid(6, 10)                                  # 10^6 actions
        >>> points = lambda rows: space.normalize(space.candidates_at(rows))
        >>> choice = maximize_discrete_blocks(acqf, points, space.size, block_size=65_536,
        ...                                   roi=RegionOfInterest(-0.45))
        >>> x_next = space.candidates_at([choice.index])[0]
    """
    N = _check_size(num_candidates, "num_candidates")
    block_size = _check_size(block_size, "block_size")
    model = _roi_model(acquisition, model, roi, "maximize_discrete_blocks")
    best, value, scored, in_roi = _over_blocks(acquisition, candidates, N, block_size, model, roi, chunk_size)
    if roi is not None and in_roi == 0:
        fallback = acquisition if fallback_acquisition is None else _build(fallback_acquisition)
        best, value, scored, _ = _over_blocks(fallback, candidates, N, block_size, model, None, chunk_size)
        return DiscreteChoice(best, value if best is not None else -math.inf, scored, 0, roi_fallback=True)
    if best is None:
        return DiscreteChoice(None, -math.inf, scored, in_roi)
    return DiscreteChoice(best, value, scored, in_roi)


def polish_on_box(
    acquisition: AcquisitionFunction,
    starts: Tensor,
    *,
    bounds: Tensor,
    maxiter: int = 50,
) -> tuple[Tensor | None, str | None]:
    r"""Refine starting points with BoTorch's ``optimize_acqf`` (L-BFGS-B within ``bounds``).

    Args:
        acquisition: A differentiable ``q = 1`` acquisition (for an ROI, a soft one:
            :class:`~roial_torch.acquisition.ROIPenalizedAcquisitionFunction`).
        starts: ``k x d`` starting points.
        bounds: ``2 x d`` box.
        maxiter: L-BFGS-B iterations per start.

    Returns:
        ``(x, None)`` with the best refined ``d`` point, or ``(None, message)`` when the
        optimiser failed: the failure is reported (and warned about), never swallowed.
    """
    from botorch.optim import optimize_acqf

    try:
        cand, _ = optimize_acqf(
            acquisition,
            bounds=bounds,
            q=1,
            num_restarts=starts.shape[0],
            batch_initial_conditions=starts.unsqueeze(-2),
            options={"maxiter": maxiter},
        )
    except (RuntimeError, ValueError, ArithmeticError) as err:
        message = f"{type(err).__name__}: {err}"
        warnings.warn(f"Continuous polish of the acquisition failed; keeping the best discrete point. {message}",
                      RuntimeWarning, stacklevel=2)
        return None, message
    return cand.reshape(-1).detach(), None


def maximize_on_box(
    acquisition: AcquisitionFunction,
    X: Tensor,
    *,
    bounds: Tensor,
    roi: RegionOfInterest | None = None,
    model: Any = None,
    polish_acquisition: LazyAcquisition | None = None,
    num_polish_starts: int = 4,
    maxiter: int = 50,
) -> BoxChoice:
    r"""The best of random candidates on a box, refined by L-BFGS-B, inside a region of interest.

    The candidates inside ``roi`` (all of them when none is: ``roi_fallback``) are scored;
    the best ``num_polish_starts`` of them start :func:`polish_on_box` on the soft relaxation
    of the region (:class:`~roial_torch.acquisition.ROIPenalizedAcquisitionFunction` with
    ``roi.soft()``; no penalty without a region or after a fallback), and the refined point is
    kept if it is inside the region and better under ``acquisition``.

    Args:
        acquisition: A ``q = 1`` acquisition; it scores the candidates and the refined point.
        X: ``N x d`` random candidates within ``bounds``.
        bounds: ``2 x d`` box.
        roi: The region of interest (``None``: the whole box).
        model: The model whose region it is (default: ``acquisition.model``).
        polish_acquisition: The acquisition whose soft-penalised value L-BFGS-B maximises
            inside the region (an acquisition, or a function of no arguments building one,
            called only then); default ``acquisition``.
        num_polish_starts: Starting points of the refinement (0: none, e.g. for an acquisition
            without gradients).
        maxiter: L-BFGS-B iterations per start.

    Returns:
        A :class:`BoxChoice`.

    Example:
        >>> U = torch.rand(256, 2, dtype=torch.float64)
        >>> choice = maximize_on_box(ROIInformationGain(model, x_prev), U, bounds=unit_box,
        ...                          roi=RegionOfInterest(-0.45))
    """
    if X.dim() != 2 or X.shape[0] < 1:
        raise ValueError(f"candidates must be an N x d tensor with N >= 1, got shape {tuple(X.shape)}.")
    model = _roi_model(acquisition, model, roi, "maximize_on_box")
    num_in_roi, fallback, eligible = None, False, torch.arange(X.shape[0])
    if roi is not None:
        mask = roi.mask(model, X)
        num_in_roi = int(mask.sum())
        fallback = num_in_roi == 0
        if not fallback:
            eligible = mask.nonzero().flatten()
    values = score_candidates(acquisition, X[eligible])
    best = int(values.argmax())
    x, value = X[eligible[best]], float(values[best])
    error = None
    if num_polish_starts > 0:
        if roi is None or fallback:
            smooth = acquisition
        else:
            raw = acquisition if polish_acquisition is None else _build(polish_acquisition)
            smooth = ROIPenalizedAcquisitionFunction(raw, roi.soft(), model=model)
        starts = X[eligible][values.topk(min(num_polish_starts, values.numel())).indices]
        cand, error = polish_on_box(smooth, starts, bounds=bounds, maxiter=maxiter)
        if error is None:
            val = float(score_candidates(acquisition, cand.unsqueeze(0))[0])
            inside = roi is None or fallback or bool(roi.mask(model, cand.unsqueeze(0))[0])
            if inside and math.isfinite(val) and val > value:
                x, value = cand, val
    return BoxChoice(x, value, int(eligible.numel()), num_in_roi, roi_fallback=fallback, polish_error=error)
