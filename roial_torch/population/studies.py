r"""A study informed by a population: the earlier studies a study file names, fitted once.

A study file names the earlier participants' studies its population comes from, relative to the
study file::

    [population]
    studies = ["p01.roial", "p02.roial", "p03.roial"]

:func:`prepare_study_config` (what ``roial init`` runs) reads each one read-only, checks that it
is a study of the same space and label scale (the same category names and link), fits the
population (:meth:`Population.fit <roial_torch.population.Population.fit>`, with a progress bar)
and returns the configuration with the fitted population's record
(:meth:`Population.to_record <roial_torch.population.Population.to_record>`) in
``population.fitted``; :meth:`StudyStore.create <roial_torch.studies.StudyStore.create>` stores
it with the configuration, atomically with the new file.

**Stored, not refitted.** Every later opening (``roial run``, ``roial serve``, ``roial status``,
:class:`~roial_torch.studies.session.StudySession`) rebuilds the population from that record
(:func:`study_population`: the same answers and fitted values, no fit), so

- a resumed study gives the same next suggestion as the uninterrupted one (the record is data,
  the rebuild deterministic; tested as the study store's other contracts are);
- the earlier studies may be moved, amended or deleted afterwards without changing this one (a
  refit when the study opens would change its suggestions, and would cost the fit's seconds on
  every opening);
- the record names where each participant's answers came from (``source``) and a digest of
  them (``digest``), so a reader can tell which answers the population was fitted on.

To fit the population again from the earlier studies as they are now, create a new study.

Example:
    >>> config = prepare_study_config(load_study_file("p07.toml"))     # fits the population
    >>> store = StudyStore.create("p07.roial", config)
    >>> study_population(store.config)                                 # rebuilt, not refitted
"""

from __future__ import annotations

import os
from botorch.exceptions.errors import ModelFittingError

from roial_torch.population.population import ParticipantData, Population
from roial_torch.studies.config import StudyConfig
from roial_torch.studies.errors import StudyFileError
from roial_torch.studies.outline import StudyConfigError
from roial_torch.studies.store import StudyStore

__all__ = ["prepare_study_config", "study_population"]


def _earlier(config: StudyConfig, path: str | os.PathLike | None) -> list[ParticipantData]:
    """Each earlier study's training answers, checked against ``config`` (errors name the key)."""
    pop = config.population
    data = []
    for k, (written, where) in enumerate(zip(pop.studies, pop.paths)):
        key = f"population.studies[{k}]"

        def fail(problem: str) -> StudyConfigError:
            return StudyConfigError(f"{written!r} ({where}): {problem}", key=key, path=path)

        try:
            with StudyStore.open(where, writable=False) as store:
                other = store.config
                if other.space != config.space:
                    raise fail(f"a study of another action space ({', '.join(other.space.names)}: "
                               f"{other.space!r}) than this one's ({config.space!r})")
                if other.category_names != config.category_names:
                    raise fail(f"labels on another scale: categories {list(other.category_names)}, this study's "
                               f"{list(config.category_names)}")
                if other.settings.link != config.settings.link:
                    raise fail(f"has link {other.settings.link!r}, this study {config.settings.link!r}")
                d = ParticipantData.from_source(store, written)
        except FileNotFoundError:
            raise fail("no study file there") from None
        except StudyFileError as err:
            raise fail(str(err)) from None
        if not any(t.label is not None or t.preference is not None for t in d.trials):
            raise fail("has no answered training trial yet: a population learns from each one's answers")
        data.append(d)
    return data


def prepare_study_config(
    config: StudyConfig,
    *,
    path: str | os.PathLike | None = None,
    progress: bool = True,
    max_iterations: int = 200,
) -> StudyConfig:
    """The configuration ready for :meth:`StudyStore.create <roial_torch.studies.StudyStore.create>`:
    its population fitted from the studies it names (module docstring).

    Args:
        config: A study's configuration (:func:`~roial_torch.studies.load_study_file`). Without
            ``[population]``, or with it fitted already, it is returned as it is.
        path: The study file, named in errors.
        progress: Show the fit's progress bar (tqdm, on standard error).
        max_iterations: L-BFGS-B iterations of the fit at most.

    Returns:
        The configuration with ``population.fitted``, the fitted population's record.

    Raises:
        StudyConfigError: Naming the key ``population.studies[k]`` and the file: no study file
            there, not a study, another action space or label scale, no answered training
            trial; or ``population`` when the fit fails (its reason in the message).

    Example:
        >>> config = prepare_study_config(load_study_file("p07.toml"), path="p07.toml")
        >>> config.population.fitted["participants"][0]["name"]
        'p01.roial'
    """
    pop = config.population
    if pop is None or pop.fitted is not None:
        return config
    data = _earlier(config, path)
    try:
        population = Population.fit(data, names=list(pop.studies), progress=progress,
                                    max_iterations=max_iterations)
    except (ModelFittingError, ValueError) as err:
        raise StudyConfigError(f"the population of the earlier studies could not be fitted: {err}",
                               key="population", path=path) from None
    record = population.to_record(sources=[os.path.abspath(p) for p in pop.paths])
    return config.with_population(record)


def study_population(config: StudyConfig) -> Population | None:
    """The population of a study's configuration, rebuilt from its stored record (no fit), or
    ``None`` for a study of one participant.

    Raises:
        StudyConfigError: If the population is not fitted yet (a configuration straight from a
            study file: :func:`prepare_study_config`), or its record cannot be rebuilt.

    Example:
        >>> with StudyStore.open("p07.roial", writable=False) as store:
        ...     population = study_population(store.config)     # the population the study stored
    """
    pop = config.population
    if pop is None:
        return None
    if pop.fitted is None:
        raise StudyConfigError("the population of the earlier studies is not fitted yet (roial init fits it: "
                               "prepare_study_config)", key="population")
    try:
        return Population.from_record(pop.fitted)
    except (ValueError, TypeError, KeyError) as err:
        raise StudyConfigError(f"the stored population cannot be rebuilt: {err}", key="population.fitted") from None

