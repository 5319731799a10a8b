r"""The candidate actions scored on one trial.

Finite spaces: every action when the space has at most ``max_candidates`` of them and
``subset_size`` is ``"all"`` (the default), otherwise ``M`` random actions not yet tried plus
every tried one (the paper's device; ``M = max_candidates`` for a too-large space under
``"all"``). Box spaces: ``M`` uniform random points of the unit cube (1,024 under ``"all"``)
plus the tried actions; the best of them is then refined by a local optimiser.

The random draws come from the generator the caller passes (the loop seeds it from the seed
and the trial number), so the candidates of a trial are reproducible.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "BOX_CANDIDATES", "DEFAULT_MAX_CANDIDATES", "REFERENCE_POINTS", "box_candidates", "finite_candidates",
    "reference_points",
]

#: Largest finite space scored exhaustively when ``subset_size`` is ``"all"``.
DEFAULT_MAX_CANDIDATES = 50_000
#: Random points scored on a box under ``subset_size="all"``.
BOX_CANDIDATES = 1024
#: Reference actions standing for the space in integrated acquisitions.
REFERENCE_POINTS = 1024


def reference_points(points: Tensor, generator: torch.Generator, *, size: int = REFERENCE_POINTS) -> Tensor:
    """At most ``size`` of ``points`` (``N x d``), a seeded random subset when there are more."""
    if points.shape[0] <= size:
        return points
    return points[torch.randperm(points.shape[0], generator=generator)[:size]]


def finite_candidates(
    unit_candidates: Tensor,
    sampled: Tensor,
    subset_size: int | str,
    generator: torch.Generator,
    *,
    max_candidates: int = DEFAULT_MAX_CANDIDATES,
) -> tuple[Tensor, Tensor]:
    """``(U, idx)``: unit-cube candidates ``m x d`` and their indices in the space.

    Args:
        unit_candidates: ``N x d`` the space's actions on the unit cube.
        sampled: Sorted long indices of the actions already tried.
        subset_size: ``"all"`` or ``M``.
        generator: Source of the random subset.
        max_candidates: See the module docstring.
    """
    N = unit_candidates.shape[0]
    M = subset_size
    if M == "all":
        if N <= max_candidates:
            return unit_candidates, torch.arange(N)
        M = max_candidates
    free = torch.ones(N, dtype=torch.bool)
    free[sampled] = False
    free_idx = free.nonzero().flatten()
    pick = free_idx[torch.randperm(free_idx.numel(), generator=generator)[: min(int(M), free_idx.numel())]]
    idx = torch.cat([pick, sampled])
    return unit_candidates[idx], idx


def box_candidates(
    dim: int, subset_size: int | str, generator: torch.Generator, datapoints: Tensor | None, *, dtype: torch.dtype
) -> Tensor:
    """``m x d`` unit-cube candidates: ``M`` random points plus the tried actions."""
    M = BOX_CANDIDATES if subset_size == "all" else int(subset_size)
    U = torch.rand(M, dim, generator=generator, dtype=dtype)
    return U if datapoints is None else torch.cat([U, datapoints])
