r"""Many participants: a population that informs the next participant's study.

- :class:`Population` (``Population.fit(loops_or_stores_or_paths)``): what earlier participants
  share and how they differ: a shared landscape and each one's deviation
  (:class:`PopulationKernel`), their thresholds and noises (:class:`ParticipantOrdinalLikelihood`,
  :class:`ParticipantPreferenceLikelihood`) and the population distribution of each
  (:class:`PopulationPrior`), learned by one Laplace evidence over every answer
  (:class:`PopulationGP`).
- ``ROIAL(space, population=population)``: a new participant's study whose prior is the shared
  landscape (:class:`~roial_torch.population.participant.InformedMean`,
  :class:`~roial_torch.population.participant.InformedKernel`), whose hyperparameter priors are
  the population's, whose first trial is chosen by the acquisition where the population rules
  part of the space out, and whose own share is learned as they answer
  (:data:`POPULATION_POLICY`).

``docs/population.md`` says what is modelled and what it measured.
"""

from roial_torch.population.kernels import PopulationKernel, split_participant_column
from roial_torch.population.likelihoods import ParticipantOrdinalLikelihood, ParticipantPreferenceLikelihood
from roial_torch.population.model import PopulationGP
from roial_torch.population.participant import InformedKernel, InformedMean, ParticipantPrior, SharedLandscape
from roial_torch.population.population import (
    DEFAULT_POPULATION_LEARN,
    POPULATION_POLICY,
    ParticipantData,
    Population,
)
from roial_torch.population.priors import PopulationPrior

__all__ = [
    "DEFAULT_POPULATION_LEARN",
    "InformedKernel",
    "InformedMean",
    "POPULATION_POLICY",
    "ParticipantData",
    "ParticipantOrdinalLikelihood",
    "ParticipantPreferenceLikelihood",
    "ParticipantPrior",
    "Population",
    "PopulationGP",
    "PopulationKernel",
    "PopulationPrior",
    "SharedLandscape",
    "split_participant_column",
]
