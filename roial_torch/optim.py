r"""Maximising any acquisition over discrete candidates or a box, restricted to the ROI.

These functions sit below the loop, beside the acquisitions: they take an acquisition and
candidates and return a choice, and know nothing of their caller.

- :func:`maximize_discrete`: the best of ``N`` candidates for *any* BoTorch
  ``AcquisitionFunction`` with ``q = 1`` (chunked, without autograd), optionally restricted
  to the region of interest of a model, in the spirit of BoTorch's ``optimize_acqf_discrete``.
  An acquisition that can find its discrete maximiser faster than by scoring every candidate
  says so by implementing the :class:`DiscreteArgmax` protocol (as
  :class:`~roial_torch.acquisition.ROIInformationGain` does); no ``isinstance`` check.
- :func:`maximize_discrete_blocks`: the same over ``N`` candidates that are materialised one
  block at a time (a huge finite space scored by blocks of its index range), the argmax kept
  across blocks; an acquisition whose ``discrete_argmax`` takes an ``incumbent`` prunes each
  block by the best value of the blocks before it.
- :func:`score_candidates`: the values of ``N`` candidates, chunked, with a clear error for
  NaN values.
- :func:`polish_on_box`: local L-BFGS-B refinement with BoTorch's ``optimize_acqf`` from
  given starting points.

**The region of interest.** An acquisition that applies the ROI itself (it has a
``roi_lambda`` attribute that is not ``None``, as every
:class:`~roial_torch.acquisition.ROIAcquisitionFunction` with an ROI has) marks candidates
outside with ``-inf``; for any other acquisition (a plain ``UpperConfidenceBound``, say)
:func:`maximize_discrete` restricts the candidates to
``region_of_interest(model, X, roi_lambda)`` before scoring. Either way, when no candidate
is eligible the result has ``index=None`` and the caller decides what to do (ROIAL scores all
candidates without the ROI and reports ``roi_fallback``).
"""

from __future__ import annotations

import inspect
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import torch
from botorch.acquisition import AcquisitionFunction
from torch import Tensor

from roial_torch.acquisition.region_of_interest import check_candidates, region_of_interest

__all__ = [
    "DiscreteArgmax", "DiscreteChoice", "maximize_discrete", "maximize_discrete_blocks", "polish_on_box",
    "score_candidates",
]

#: Candidates per acquisition call (bounds the memory of one call).
DEFAULT_CHUNK_SIZE = 8192


@dataclass(frozen=True)
class DiscreteChoice:
    """The best discrete candidate.

    Attributes:
        index: Row of the maximiser in the candidates, or ``None`` when no candidate was
            eligible (all outside the region of interest).
        value: Its acquisition value (``-inf`` when ``index`` is ``None``).
        num_scored: Candidates eligible for scoring (inside the ROI, or all).
        num_in_roi: Candidates inside the ROI (``None`` when no ROI applied).
    """

    index: int | None
    value: float
    num_scored: int
    num_in_roi: int | None


class DiscreteArgmax(Protocol):
    """An acquisition that finds its own exact maximiser over discrete candidates.

    ``discrete_argmax(X)`` must return what ``acq(X.unsqueeze(-2))`` followed by an argmax
    would give, under the acquisition's own (hard) region-of-interest rule: ``(index, value,
    num_in_roi)`` with ``index`` the row of the best candidate in the ``N x d`` tensor ``X``
    (``None`` when no candidate is inside the ROI), ``value`` its value and ``num_in_roi``
    the number of candidates inside the ROI (``N`` without an ROI).

    It may also take a keyword ``incumbent`` (a float, default ``-inf``), the best value of
    candidates scored before: it then returns the best candidate whose value *exceeds* the
    incumbent (``None`` when none does, ``num_in_roi`` still counting all of ``X``), which
    lets it prune by bounds; :func:`maximize_discrete_blocks` passes it when the signature
    has it.
    """

    def discrete_argmax(self, X: Tensor) -> tuple[int | None, float, int]: ...


def _uses_own_roi(acquisition: Any) -> bool:
    return getattr(acquisition, "roi_lambda", None) is not None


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


def maximize_discrete(
    acquisition: AcquisitionFunction,
    X: Tensor,
    *,
    model: Any = None,
    roi_lambda: float | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> DiscreteChoice:
    r"""The maximiser of an acquisition over ``N x d`` discrete candidates.

    Args:
        acquisition: Any ``q = 1`` BoTorch acquisition; one with ``discrete_argmax``
            (:class:`DiscreteArgmax`) is asked for its maximiser directly.
        X: ``N x d`` candidates, in the model's input space.
        model: The model whose region of interest restricts an acquisition that does not
            apply it itself (needed only with ``roi_lambda``).
        roi_lambda: ``lambda`` of that region :math:`\mu + \lambda\sigma > b_1`; ``None``: the
            acquisition's own rule only.
        chunk_size: Candidates per acquisition call.

    Returns:
        A :class:`DiscreteChoice`.

    Example:
        >>> choice = maximize_discrete(UpperConfidenceBound(model, beta=4.0), grid, model=model,
        ...                            roi_lambda=-0.45)
        >>> x_next = grid[choice.index] if choice.index is not None else None
    """
    if X.dim() != 2 or X.shape[0] < 1:
        raise ValueError(f"candidates must be an N x d tensor with N >= 1, got shape {tuple(X.shape)}.")
    if roi_lambda is not None and not _uses_own_roi(acquisition) and model is None:
        raise ValueError("maximize_discrete needs the model to restrict candidates to its region of interest.")
    index, value, scored, num_in_roi = _maximize_block(acquisition, X, model, roi_lambda, chunk_size)
    if index is None:
        return DiscreteChoice(None, -math.inf, 0, num_in_roi)
    return DiscreteChoice(index, value, scored, num_in_roi)


def _takes_incumbent(fast: Any) -> bool:
    try:
        return "incumbent" in inspect.signature(fast).parameters
    except (TypeError, ValueError):  # pragma: no cover - builtins without a signature
        return False


def _maximize_block(
    acquisition: AcquisitionFunction,
    X: Tensor,
    model: Any,
    roi_lambda: float | None,
    chunk_size: int,
    incumbent: float = -math.inf,
) -> tuple[int | None, float, int, int | None]:
    """``(row, value, num_scored, num_in_roi)`` of the best of ``X`` (``N x d``) whose value
    exceeds ``incumbent`` (``row=None``, value ``-inf``, when none does)."""
    check_candidates(X.unsqueeze(-2))
    rows = None  # rows of X kept by the ROI restriction applied here, if any
    num_in_roi: int | None = None
    if roi_lambda is not None and not _uses_own_roi(acquisition):
        rows = region_of_interest(model, X, roi_lambda).nonzero().flatten()
        num_in_roi = int(rows.numel())
        if num_in_roi == 0:
            return None, -math.inf, 0, 0
        X = X[rows]
    fast = getattr(acquisition, "discrete_argmax", None)
    if callable(fast):
        if incumbent > -math.inf and _takes_incumbent(fast):
            best, value, inside = fast(X, incumbent=incumbent)
        else:
            best, value, inside = fast(X)
        if _uses_own_roi(acquisition):
            num_in_roi = int(inside)
        if best is not None and math.isnan(value):
            raise ValueError(f"{type(acquisition).__name__}.discrete_argmax returned a NaN value.")
    else:
        values = score_candidates(acquisition, X, chunk_size=chunk_size)
        if _uses_own_roi(acquisition):
            num_in_roi = int((values > -math.inf).sum())
        best = int(values.argmax()) if bool((values > -math.inf).any()) else None
        value = float(values[best]) if best is not None else -math.inf
    scored = X.shape[0] if num_in_roi is None else num_in_roi
    if best is None or not float(value) > incumbent:
        return None, -math.inf, scored, num_in_roi
    index = int(best) if rows is None else int(rows[best])
    return index, float(value), scored, num_in_roi


def _check_size(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}.")
    return value


def maximize_discrete_blocks(
    acquisition: AcquisitionFunction,
    candidates: Callable[[Tensor], Tensor],
    num_candidates: int,
    *,
    block_size: int,
    model: Any = None,
    roi_lambda: float | None = None,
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
    by bounds the candidates of a block that cannot beat it.

    Args:
        acquisition: Any ``q = 1`` BoTorch acquisition (as for :func:`maximize_discrete`).
        candidates: Maps ``k`` long row indices (a contiguous range, ``k <= block_size``) to
            the ``k x d`` candidates of those rows, in the model's input space (e.g. a grid's
            actions computed from their indices, never the whole grid).
        num_candidates: ``N >= 1``.
        block_size: Candidates per block (bounds memory).
        model: As for :func:`maximize_discrete`.
        roi_lambda: As for :func:`maximize_discrete`.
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
        >>> choice = maximize_discrete_blocks(acqf, points, space.size, block_size=65_536)
        >>> x_next = space.candidates_at([choice.index])[0]
    """
    N = _check_size(num_candidates, "num_candidates")
    block_size = _check_size(block_size, "block_size")
    if roi_lambda is not None and not _uses_own_roi(acquisition) and model is None:
        raise ValueError("maximize_discrete_blocks needs the model to restrict candidates to its region of interest.")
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
            acquisition, X, model, roi_lambda, chunk_size, best_value
        )
        scored += block_scored
        if block_in_roi is not None:
            in_roi = (in_roi or 0) + block_in_roi
        if index is not None:
            best, best_value = start + index, value
    if best is None:
        return DiscreteChoice(None, -math.inf, 0, in_roi)
    return DiscreteChoice(best, best_value, scored, in_roi)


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
            ``roi_penalty="soft"``).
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
