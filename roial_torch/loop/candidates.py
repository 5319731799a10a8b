r"""The candidate actions scored on one trial.

Finite spaces: every action when the space has at most ``max_candidates`` of them and
``subset_size`` is ``"all"`` (the default; ``max_candidates=None``: every action of any
space), otherwise ``M`` random actions not yet tried plus every tried one (the paper's
device; ``M = max_candidates`` for a too-large space under ``"all"``). Box spaces: ``M``
uniform random points of the unit cube (1,024 under ``"all"``) plus the tried actions; the
best of them is then refined by a local optimiser.

**Huge finite spaces.** Candidates are chosen by index (:func:`finite_candidate_indices`) and
turned into points only where they are scored: a set of more than ``block_size``
candidates is scored block by block (:func:`~roial_torch.optim.maximize_discrete_blocks`), each
block's actions computed from its indices (:meth:`~roial_torch.spaces.ActionSpace.candidates_at`),
so scoring every action of a 10^6-action grid holds one block of points and posteriors at a
time, never the grid. Random subsets of a space above :data:`DEFAULT_MAX_CANDIDATES` actions
are drawn in ``O(M log M)`` (:func:`random_indices`) instead of a permutation of the whole
space; up to that size they are a prefix of a random permutation of the untried actions.

The random draws come from the generator the caller passes (the loop seeds it from the seed
and the trial number), so the candidates of a trial are reproducible.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "BOX_CANDIDATES", "DEFAULT_BLOCK_SIZE", "DEFAULT_MAX_CANDIDATES", "REFERENCE_POINTS", "box_candidates",
    "finite_candidate_indices", "random_indices", "reference_indices", "reference_points",
]

#: Largest finite space scored exhaustively when ``subset_size`` is ``"all"``.
DEFAULT_MAX_CANDIDATES = 50_000
#: Candidates scored per block; larger candidate sets are scored block by block (memory
#: bound). Above :data:`DEFAULT_MAX_CANDIDATES`, so that every candidate set of the default
#: policy is scored in one pass.
DEFAULT_BLOCK_SIZE = 65_536
#: Random points scored on a box under ``subset_size="all"``.
BOX_CANDIDATES = 1024
#: Reference actions standing for the space in integrated acquisitions.
REFERENCE_POINTS = 1024


def random_indices(size: int, num: int, generator: torch.Generator, *, exclude: Tensor | None = None) -> Tensor:
    r"""``min(num, size - len(exclude))`` distinct uniformly random indices of ``0 .. size - 1``.

    A uniformly random subset, in random order, of the indices not in ``exclude``. Up to
    :data:`DEFAULT_MAX_CANDIDATES` (or when ``num`` is a large part of the indices left) it
    is a prefix of ``randperm`` of the indices left; above,
    the first ``num`` distinct values of a stream of uniform integers, ``O(num log num)``
    time and memory instead of ``O(size)`` (the set of the first ``num`` distinct values of
    i.i.d. uniform draws is a uniformly random ``num``-subset).

    Args:
        size: Number of indices ``N``.
        num: How many to draw.
        generator: Source of the randomness.
        exclude: Sorted distinct long indices that may not be drawn (the tried actions).

    Returns:
        A long tensor of the drawn indices.
    """
    exclude = torch.zeros(0, dtype=torch.long) if exclude is None else exclude
    left = size - exclude.numel()
    num = max(0, min(int(num), left))
    if size <= DEFAULT_MAX_CANDIDATES or 4 * num >= left:
        free = torch.ones(size, dtype=torch.bool)
        free[exclude] = False
        free_idx = free.nonzero().flatten()
        return free_idx[torch.randperm(free_idx.numel(), generator=generator)[:num]]
    picked = torch.zeros(0, dtype=torch.long)
    while picked.numel() < num:
        draw = torch.randint(size, (2 * (num - picked.numel()) + 16,), generator=generator)
        if exclude.numel():
            at = torch.searchsorted(exclude, draw).clamp_max(exclude.numel() - 1)
            draw = draw[exclude[at] != draw]
        stream = torch.cat([picked, draw])
        # first occurrences, in stream order
        values, inverse = torch.unique(stream, return_inverse=True)
        first = torch.full((values.numel(),), stream.numel(), dtype=torch.long)
        first.scatter_reduce_(0, inverse, torch.arange(stream.numel()), reduce="amin")
        picked = stream[first.sort().values]
    return picked[:num]


def finite_candidate_indices(
    size: int,
    sampled: Tensor,
    subset_size: int | str,
    generator: torch.Generator,
    *,
    max_candidates: int | None = DEFAULT_MAX_CANDIDATES,
) -> Tensor | None:
    """The indices of a trial's candidates in a finite space, ``None`` for every action.

    Args:
        size: Number of actions ``N``.
        sampled: Sorted long indices of the actions already tried.
        subset_size: ``"all"`` or ``M``.
        generator: Source of the random subset.
        max_candidates: Largest space scored whole under ``"all"`` (``None``: any space).

    Returns:
        ``None`` (all ``N`` actions, in index order), or ``M`` random untried indices
        followed by ``sampled``.
    """
    M = subset_size
    if M == "all":
        if max_candidates is None or size <= max_candidates:
            return None
        M = max_candidates
    pick = random_indices(size, int(M), generator, exclude=sampled)
    return torch.cat([pick, sampled])


def reference_indices(size: int, generator: torch.Generator, *, num: int = REFERENCE_POINTS) -> Tensor:
    """Indices of at most ``num`` of ``size`` actions: all when there are no more, else a seeded
    random subset (:func:`random_indices`)."""
    if size <= num:
        return torch.arange(size)
    return random_indices(size, num, generator)


def reference_points(points: Tensor, generator: torch.Generator, *, size: int = REFERENCE_POINTS) -> Tensor:
    """At most ``size`` of ``points`` (``N x d``), a seeded random subset when there are more."""
    if points.shape[0] <= size:
        return points
    return points[torch.randperm(points.shape[0], generator=generator)[:size]]


def box_candidates(
    dim: int, subset_size: int | str, generator: torch.Generator, datapoints: Tensor | None, *, dtype: torch.dtype
) -> Tensor:
    """``m x d`` unit-cube candidates: ``M`` random points plus the tried actions."""
    M = BOX_CANDIDATES if subset_size == "all" else int(subset_size)
    U = torch.rand(M, dim, generator=generator, dtype=dtype)
    return U if datapoints is None else torch.cat([U, datapoints])
