r"""Simulated populations: participants who share part of their utility landscape.

Participant ``k`` of a :class:`SimulatedPopulation` has the true utility

.. math::
    f_k(x) = \sqrt{s_k}\, g(x) + \sqrt{1 - s_k}\, h_k(x),

with :math:`g` (shared) and :math:`h_k` (their own) independent GP-prior draws of unit variance
(:class:`~roial_torch.simulation.GPPriorLandscape`, seeded from the population's seed), so the
shared part is a fraction :math:`s_k` of the variance of their utility. Their thresholds sit at
the paper's fractions of their own utility's range over the benchmark's evaluation actions, as
every simulated user's (:mod:`roial_torch.simulation.users`), and their noises are the
population's (one value, or a seeded log-uniform draw from a range per participant).

A new participant who shares nothing with the others is ``population.user(k, share=0.0)``: a
fresh draw :math:`h_k` alone.

Example:
    >>> population = SimulatedPopulation(share=0.7, seed=3)
    >>> users = [population.user(k) for k in range(6)]              # six earlier participants
    >>> newcomer, stranger = population.user(6), population.user(7, share=0.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from roial_torch.loop.seeds import derived_seed, generator
from roial_torch.simulation.benchmarks import get_benchmark
from roial_torch.simulation.landscapes import GPPriorLandscape, Landscape
from roial_torch.simulation.users import SimulatedUser

__all__ = ["MixedLandscape", "SimulatedPopulation"]


class MixedLandscape(Landscape):
    r""":math:`\sqrt{s}\, g(x) + \sqrt{1 - s}\, h(x)`: a share ``s`` of a shared landscape plus one's own."""

    def __init__(self, shared: Landscape, personal: Landscape, share: float) -> None:
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"share must lie in [0, 1], got {share!r}.")
        self.shared, self.personal, self.share = shared, personal, float(share)
        self.dim = shared.dim

    def forward(self, X: Tensor) -> Tensor:
        return math.sqrt(self.share) * self.shared(X) + math.sqrt(1.0 - self.share) * self.personal(X)


def _noise(value: float | tuple[float, float], seed: int, what: str, k: int) -> float:
    if isinstance(value, (tuple, list)):
        lo, hi = float(value[0]), float(value[1])
        if not 0 < lo <= hi:
            raise ValueError(f"{what} range must be 0 < low <= high, got {value!r}.")
        u = float(torch.rand(1, generator=generator(seed, what, k), dtype=torch.float64))
        return math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
    return float(value)


@dataclass(frozen=True)
class SimulatedPopulation:
    """Simulated participants sharing a landscape (module docstring); plain values, so it hashes.

    Attributes:
        benchmark: The benchmark whose space, evaluation actions, label scale and link the
            participants use (default the paper's 3-D grid, ``"paper-3d"``).
        share: Each participant's shared fraction of the variance (one for all, or one per
            participant ``k`` for ``k`` below its length; later ones get the last).
        seed: Seeds the shared landscape, each one's own and their noises.
        ordinal_noise: ``c~_o``: a value, or ``(low, high)`` for a log-uniform draw per participant.
        preference_noise: ``c~_p`` likewise.
        shared_lengthscale: Lengthscale(s) of the shared landscape (one or ``d``, unit cube).
        personal_lengthscale: Lengthscale(s) of each one's own landscape.
    """

    benchmark: str = "paper-3d"
    share: float | tuple[float, ...] = 0.7
    seed: int = 0
    ordinal_noise: float | tuple[float, float] = 0.1
    preference_noise: float | tuple[float, float] = 0.02
    shared_lengthscale: float | tuple[float, ...] = 0.15
    personal_lengthscale: float | tuple[float, ...] = 0.15

    def share_of(self, participant: int) -> float:
        """The share of participant ``k``."""
        if isinstance(self.share, (tuple, list)):
            return float(self.share[min(participant, len(self.share) - 1)])
        return float(self.share)

    @property
    def space(self):
        return get_benchmark(self.benchmark).space

    def shared_landscape(self) -> GPPriorLandscape:
        """The landscape :math:`g` everyone shares (unit cube)."""
        bench = get_benchmark(self.benchmark)
        return GPPriorLandscape(bench.space.dim, lengthscale=self.shared_lengthscale,
                                seed=derived_seed(self.seed, "population-shared"))

    def personal_landscape(self, participant: int) -> GPPriorLandscape:
        """Participant ``k``'s own landscape :math:`h_k` (unit cube)."""
        bench = get_benchmark(self.benchmark)
        return GPPriorLandscape(bench.space.dim, lengthscale=self.personal_lengthscale,
                                seed=derived_seed(self.seed, "population-personal", participant))

    def utility(self, participant: int, *, share: float | None = None) -> MixedLandscape:
        """Participant ``k``'s true utility (``share`` overrides theirs, e.g. 0 for a stranger)."""
        s = self.share_of(participant) if share is None else float(share)
        return MixedLandscape(self.shared_landscape(), self.personal_landscape(participant), s)

    def user(self, participant: int, *, share: float | None = None, seed: int | None = None) -> SimulatedUser:
        """Participant ``k`` as a :class:`~roial_torch.simulation.SimulatedUser` in the benchmark's
        user units (thresholds at the paper's fractions of their utility's range; answers seeded
        from ``seed``, default from the population's seed and ``k``)."""
        bench = get_benchmark(self.benchmark)
        return SimulatedUser(
            self.utility(participant, share=share), num_categories=bench.num_categories,
            ordinal_noise=_noise(self.ordinal_noise, self.seed, "population-ordinal-noise", participant),
            preference_noise=_noise(self.preference_noise, self.seed, "population-preference-noise", participant),
            link=bench.preset.link,
            seed=derived_seed(self.seed, "population-answers", participant) if seed is None else seed,
            reference_points=bench.evaluation_actions(), space=bench.space,
        )

    def users(self, count: int, *, start: int = 0) -> list[SimulatedUser]:
        """Participants ``start .. start + count - 1``."""
        return [self.user(k) for k in range(start, start + count)]

    def to_dict(self) -> dict[str, Any]:
        return {"benchmark": self.benchmark, "share": self.share, "seed": self.seed,
                "ordinal_noise": self.ordinal_noise, "preference_noise": self.preference_noise,
                "shared_lengthscale": self.shared_lengthscale, "personal_lengthscale": self.personal_lengthscale}


