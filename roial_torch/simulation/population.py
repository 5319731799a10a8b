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

A sweep runs simulated populations through :class:`PopulationCell` (the ``[population]`` table of
a sweep file, :mod:`roial_torch.simulation.sweep`): each cell's participant is a new member of
one, informed by its earlier participants or alone.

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

__all__ = ["NEWCOMERS", "NEWCOMER_BASE", "MixedLandscape", "PopulationCell", "SimulatedPopulation"]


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




#: What a new participant of a sweep's population shares: the population's part (``"sharing"``)
#: or nothing (``"stranger"``, a landscape of their own alone).
NEWCOMERS = ("sharing", "stranger")
#: The index of a sweep's new participant ``seed`` in their population: ``NEWCOMER_BASE + seed``,
#: apart from the earlier participants ``0 .. P-1`` (so the same new participants meet 3 or 6
#: earlier ones).
NEWCOMER_BASE = 1000


def _lengthscale(value: Any, name: str) -> float | tuple[float, ...]:
    if isinstance(value, (list, tuple)):
        out = tuple(float(v) for v in value)
        if not out or not all(v > 0 and math.isfinite(v) for v in out):
            raise ValueError(f"{name} must be positive numbers, got {value!r}.")
        return out
    v = float(value)
    if not (v > 0 and math.isfinite(v)):
        raise ValueError(f"{name} must be a positive number, got {value!r}.")
    return v


@dataclass(frozen=True)
class PopulationCell:
    r"""The simulated population a sweep cell's participant belongs to (a
    :class:`~roial_torch.simulation.runner.SimulatedStudy`'s ``population``; plain values).

    The cell's function ``k`` is population ``k`` (its shared landscape and every participant's
    own, :class:`SimulatedPopulation` seeded from the benchmark and ``k``), its seed ``i`` the new
    participant ``NEWCOMER_BASE + i`` (their landscape, answers and loop). ``participants``
    earlier participants (``0 .. P-1``) each run ``trials`` trials of the benchmark's own study
    (its preset), and their population (:meth:`Population.fit
    <roial_torch.population.Population.fit>`, once per process and population) informs the new
    participant's loop, ``ROIAL(space, population=...)``; ``participants = 0`` is the new
    participant alone, the paired baseline.

    Attributes:
        share: The shared part of each participant's variance.
        participants: Earlier participants (0: the new participant's loop is alone).
        trials: Each earlier participant's trials (0 when alone).
        newcomer: ``"sharing"`` (the new participant's share is the population's) or
            ``"stranger"`` (they share nothing with the others).
        shared_lengthscale: The shared landscape's lengthscale(s) (one, or one per parameter).
        personal_lengthscale: Each one's own landscape's lengthscale(s).

    Example:
        >>> PopulationCell(share=0.7, participants=6, trials=40).informed
        True
    """

    share: float = 0.7
    participants: int = 6
    trials: int = 40
    newcomer: str = "sharing"
    shared_lengthscale: float | tuple[float, ...] = 0.15
    personal_lengthscale: float | tuple[float, ...] = 0.15

    def __post_init__(self) -> None:
        from roial_torch.checks import check_integer

        share = float(self.share)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"share must lie in [0, 1], got {self.share!r}.")
        object.__setattr__(self, "share", share)
        check_integer(self.participants, "participants", minimum=0)
        check_integer(self.trials, "trials", minimum=0)
        if self.newcomer not in NEWCOMERS:
            raise ValueError(f"newcomer must be one of {list(NEWCOMERS)}, got {self.newcomer!r}.")
        if (self.participants == 0) != (self.trials == 0):
            raise ValueError("participants and trials are both 0 (the new participant alone) or both positive, got "
                             f"{self.participants} and {self.trials}.")
        object.__setattr__(self, "shared_lengthscale", _lengthscale(self.shared_lengthscale, "shared_lengthscale"))
        object.__setattr__(self, "personal_lengthscale",
                           _lengthscale(self.personal_lengthscale, "personal_lengthscale"))

    @property
    def informed(self) -> bool:
        """Whether the new participant's loop is informed by earlier participants."""
        return self.participants > 0

    def alone(self) -> PopulationCell:
        """The same new participant without earlier ones (the paired baseline)."""
        return PopulationCell(self.share, 0, 0, self.newcomer, self.shared_lengthscale, self.personal_lengthscale)

    def simulated(self, benchmark: str, function: int, ordinal_noise: float, preference_noise: float
                  ) -> SimulatedPopulation:
        """Population ``function`` of the benchmark, with the cell's user noises for everyone."""
        return SimulatedPopulation(
            benchmark=benchmark, share=self.share, seed=derived_seed(function, "sweep-population"),
            ordinal_noise=ordinal_noise, preference_noise=preference_noise,
            shared_lengthscale=self.shared_lengthscale, personal_lengthscale=self.personal_lengthscale)

    def newcomer_share(self) -> float | None:
        """The new participant's share: ``None`` (the population's) or 0 for a stranger."""
        return 0.0 if self.newcomer == "stranger" else None

    def to_dict(self) -> dict[str, Any]:
        return {"share": self.share, "participants": self.participants, "trials": self.trials,
                "newcomer": self.newcomer, "shared_lengthscale": self.shared_lengthscale,
                "personal_lengthscale": self.personal_lengthscale}
