r"""The landscape the live page draws: the loop's posterior on a slice through two parameters.

Over a grid of values of two parameters ``x`` and ``y``, with every other parameter at its
value in one action, the **cut**: the pending suggestion (``at="pending"``, the default while
one is pending) or the **best predicted action** (``at="best"``, the action of highest
posterior mean; also what a complete study shows). The loop's own
:meth:`~roial_torch.loop.ROIAL.predict` gives the posterior mean and standard deviation of the
utility and :meth:`~roial_torch.loop.ROIAL.roi_mask` whether each action is in the region of
interest (mu + lambda sigma > b_1). Nothing here computes a posterior of its own.

An action (tried, pending or the best) is **on the slice** when each of its other parameters
is within :data:`SLICE_TOLERANCE` of that parameter's range of the cut's value; the page draws
the others apart (faded), since the slice does not show their posterior.

The grid is the space's own values: a grid space's values of each parameter, a finite
space's distinct values in its actions (a pair of values that is no action of a finite space
is ``null``), or evenly spaced values across a continuous parameter's range; at most
:data:`MAX_AXIS_VALUES` of them per axis (evenly spaced among the space's values).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from roial_torch.server.errors import InvalidRequestError, quote

__all__ = ["CUTS", "MAX_AXIS_VALUES", "PREDICT_BLOCK", "SLICE_TOLERANCE", "axis_values", "best_predicted_action",
           "landscape"]

#: The most values of one parameter a landscape shows.
MAX_AXIS_VALUES = 41
#: How far (a fraction of its range) an action's other parameter may be from the cut's value
#: for the action to count as on the slice.
SLICE_TOLERANCE = 0.01
#: Where the slice may be cut: at the pending suggestion or at the best predicted action.
CUTS = ("pending", "best")
#: Actions predicted at a time when the best predicted action is searched in a finite space.
PREDICT_BLOCK = 65_536


def best_predicted_action(loop: Any) -> tuple[float, ...]:
    """The action of highest posterior mean: over every action of a finite space (a block of
    :data:`PREDICT_BLOCK` at a time), else over the training actions tried so far (the middle
    of the space before any)."""
    space = loop.space
    if space.is_finite:
        best, best_mean = 0, -math.inf
        for start in range(0, space.size, PREDICT_BLOCK):
            index = torch.arange(start, min(start + PREDICT_BLOCK, space.size))
            mean, _ = loop.predict(space.candidates_at(index))
            k = int(mean.argmax())
            if float(mean[k]) > best_mean:
                best, best_mean = start + k, float(mean[k])
        return tuple(space.candidates_at(torch.tensor([best]))[0].tolist())
    tried = loop.sampled_actions
    if tried.shape[0] == 0:
        lower, upper = space.bounds
        return tuple(((lower + upper) / 2).tolist())
    mean, _ = loop.predict(tried)
    return tuple(tried[int(mean.argmax())].tolist())


def axis_values(space: Any, k: int, max_values: int = MAX_AXIS_VALUES) -> Tensor:
    """The values of parameter ``k`` a landscape shows (see the module docstring)."""
    if not space.is_finite:
        lower, upper = space.bounds[:, k].tolist()
        return torch.linspace(lower, upper, max_values, dtype=torch.float64)
    values = space.values(k) if hasattr(space, "values") else torch.unique(space.candidates()[:, k], sorted=True)
    if values.numel() > max_values:
        values = values[torch.linspace(0, values.numel() - 1, max_values).round().long().unique()]
    return values


def _parameter(names: Sequence[str], name: str | None, field: str, default: int) -> int:
    if name is None:
        return default
    if name not in names:
        raise InvalidRequestError(field, f"{quote(name)} is not a parameter of the study; its parameters: {list(names)}")
    return list(names).index(name)


def _rows(values: Tensor, inside: Tensor) -> list[list[float | None]]:
    return [[float(v) if ok else None for v, ok in zip(row, keep)]
            for row, keep in zip(values.tolist(), inside.tolist())]


def landscape(loop: Any, x: str | None = None, y: str | None = None, *,
              pending: Sequence[float] | None = None, at: str | None = None) -> dict[str, Any]:
    """The posterior over parameters ``x`` and ``y`` (names; default the first two), as JSON.

    Args:
        loop: A :class:`~roial_torch.loop.ROIAL` loop.
        x, y: Parameter names of the horizontal and vertical axes (a 1-D space has no ``y``).
        pending: The pending suggestion's action, if there is one.
        at: Where the slice is cut: ``"pending"`` (the default; the best predicted action
            when nothing is pending) or ``"best"``.

    Returns:
        ``{"x": {"name", "units", "values"}, "y": ... | None, "cut_at": "pending" | "best",
        "fixed": {name: value}`` (the cut: its values set every other parameter),
        ``"slice_tolerance"``, ``"mean"``, ``"std"``, ``"roi"``: ``len(y values) x len(x values)``
        lists (rows: ``y``; ``null`` where the pair is no action of the space),
        ``"thresholds"``, ``"roi_lambda"``, ``"num_trials"``, ``"tried"``: ``[{"index", "phase",
        "x", "y", "label", "on_slice"}]``, ``"pending"`` and ``"best"`` (the best predicted
        action): ``{"x", "y", "on_slice"}``, ``pending`` ``None`` when nothing is pending}.

    Raises:
        InvalidRequestError: naming ``x`` or ``y`` when it is not a parameter, or both are the
            same; naming ``at`` when it is not one of :data:`CUTS`.
    """
    space = loop.space
    names = space.names
    i = _parameter(names, x, "x", 0)
    j = None if space.dim == 1 else _parameter(names, y, "y", 1 if i != 1 else 0)
    if j == i:
        raise InvalidRequestError("y", f"x and y are both {names[i]!r}: choose two different parameters")
    if at is not None and at not in CUTS:
        raise InvalidRequestError("at", f"must be 'pending' or 'best', got {quote(at)}")
    best = best_predicted_action(loop)
    cut_at = "best" if at == "best" or pending is None else "pending"
    cut = tuple(float(v) for v in (best if cut_at == "best" else pending))
    xs = axis_values(space, i)
    ys = axis_values(space, j) if j is not None else torch.zeros(1, dtype=torch.float64)
    X = torch.tensor(cut, dtype=torch.float64).repeat(ys.numel(), xs.numel(), 1)
    X[..., i] = xs.unsqueeze(0)
    if j is not None:
        X[..., j] = ys.unsqueeze(1)
    flat = X.reshape(-1, space.dim)
    with torch.no_grad():
        mean, variance = loop.predict(flat)
        roi = loop.roi_mask(flat)
    inside = space.contains(flat) if space.is_finite else torch.ones(flat.shape[0], dtype=torch.bool)
    shape = (ys.numel(), xs.numel())
    inside = inside.reshape(shape)
    lower, upper = space.bounds.tolist()
    others = [k for k in range(space.dim) if k not in (i, j)]

    def axis(k: int | None, values: Tensor) -> dict[str, Any] | None:
        return None if k is None else {"name": names[k], "units": space.units[k], "values": values.tolist()}

    def on_slice(action: Sequence[float]) -> bool:
        return all(abs(float(action[k]) - cut[k]) <= SLICE_TOLERANCE * (upper[k] - lower[k]) for k in others)

    def at_(action: Sequence[float]) -> dict[str, Any]:
        return {"x": float(action[i]), "y": None if j is None else float(action[j]), "on_slice": on_slice(action)}

    return {
        "x": axis(i, xs),
        "y": axis(j, ys),
        "cut_at": cut_at,
        "fixed": dict(zip(names, cut)),
        "slice_tolerance": SLICE_TOLERANCE,
        "mean": _rows(mean.reshape(shape), inside),
        "std": _rows(variance.clamp_min(0).sqrt().reshape(shape), inside),
        "roi": [[bool(r) if ok else None for r, ok in zip(row, keep)]
                for row, keep in zip(roi.reshape(shape).tolist(), inside.tolist())],
        "thresholds": loop.thresholds.tolist(),
        "roi_lambda": loop.roi_lambda,
        "num_trials": loop.num_trials,
        "tried": [{"index": t.index, "phase": t.phase, "label": t.label, **at_(t.action)} for t in loop.trials],
        "pending": None if pending is None else at_(pending),
        "best": at_(best),
    }
