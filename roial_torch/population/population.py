r"""A population learned from earlier participants' studies: :class:`Population`.

:meth:`Population.fit` reads each earlier participant's training answers (from a loop, a
:class:`~roial_torch.studies.StudyStore` or a study file's path), builds one
:class:`~roial_torch.population.PopulationGP` over all of them and maximises its Laplace
evidence plus log priors (:class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood`, BoTorch's
scipy L-BFGS-B) over

============================  ====================================================================
what                          learned by default
============================  ====================================================================
shares :math:`s_p`            yes, with their logit-normal population (median and spread)
ordinal noise :math:`c_{o,p}` yes, with its log-normal population
threshold gaps                yes, each gap with its log-normal population
first threshold :math:`b_1`   yes per participant (their location relative to the others); the
                              population mean is held at the preset's :math:`b_1` (the gauge)
preference noise              yes, with its log-normal population
lengthscales                  yes, pooled: one set for the shared landscape, one for the
                              deviations
outputscales, nugget          no: the unit prior variance of every participant fixes the scale
============================  ====================================================================

The fitted population says what was learned (:meth:`Population.summary`): each participant's
share and hyperparameters, each hyperparameter's population distribution (median and 90 %
interval of a new member), the lengthscales, and the fit's cost and evidence. It predicts the
shared landscape and each participant's deviation (:meth:`Population.shared_landscape`,
:meth:`Population.personal_deviation`), and gives a new participant's prior
(:meth:`Population.participant_prior`, what ``ROIAL(space, population=population)`` uses).

Errors name what is wrong: participants on different spaces, with different label scales
(categories, link), or with no training answer.

**A record.** :meth:`Population.to_record` is the fitted population as plain JSON (every
participant's training answers, the space, the settings the fit started from, the fitted values
and the fit's report) and :meth:`Population.from_record` rebuilds it without fitting: the same
answers, the same values, hence the same Laplace posterior and the same prior for a new
participant (tested). A study whose population comes from earlier studies stores this record
(``roial init``, :mod:`roial_torch.population.studies`), so it never depends on the earlier
files again and a resumed study gives the same suggestions.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from botorch.exceptions.errors import ModelFittingError
from botorch.optim.fit import fit_gpytorch_mll_scipy
from gpytorch.priors import LogNormalPrior, NormalPrior
from linear_operator.utils.errors import NotPSDError
from torch import Tensor

from roial_torch.hyperparameters import (
    PARTICIPANT_LEARNED,
    POPULATION_HYPERPARAMETERS,
    POPULATION_LEARNED,
    hyperparameter_sites,
    prior_entry,
)
from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.loop.history import TrialHistory
from roial_torch.loop.roial import ROIAL
from roial_torch.mlls.laplace_mll import LaplaceMarginalLogLikelihood
from roial_torch.models.ordinal_preference_gp import default_covar_module
from roial_torch.models.setup import ModelSetup
from roial_torch.population.kernels import PopulationKernel
from roial_torch.population.likelihoods import ParticipantOrdinalLikelihood, ParticipantPreferenceLikelihood
from roial_torch.population.model import PopulationGP
from roial_torch.population.participant import InformedKernel, InformedMean, ParticipantPrior, SharedLandscape
from roial_torch.population.priors import PopulationPrior
from roial_torch.presets import HyperparameterPolicy, Preset
from roial_torch.spaces import ActionSpace, space_from_dict
from roial_torch.studies.store import StudyStore
from roial_torch.vocabulary import Trial, check_hyperparameters

__all__ = ["DEFAULT_POPULATION_LEARN", "POPULATION_POLICY", "RECORD_FORMAT", "ParticipantData", "Population"]

#: ``format`` and ``version`` of :meth:`Population.to_record`.
RECORD_FORMAT = ("roial_torch.population", 1)
_DTYPES = {"float64": torch.float64, "float32": torch.float32}

#: What :meth:`Population.fit` learns unless told otherwise
#: (:data:`~roial_torch.hyperparameters.POPULATION_LEARNED`).
DEFAULT_POPULATION_LEARN: tuple[str, ...] = POPULATION_LEARNED
_LEARNABLE = DEFAULT_POPULATION_LEARN

#: The hyperparameter policy of a participant informed by a population, unless the loop is
#: told otherwise: a MAP fit of their own share and first threshold (their location on the label
#: scale, identified against the population's landscape) every 5 training trials from the 5th,
#: used by the queries too (a participant who shares nothing must stop following the
#: population's landscape). Their noises and gaps keep the population's medians: measured,
#: learning them for the queries as well made the trials visit the region of avoidance more
#: often (docs/population.md).
POPULATION_POLICY = HyperparameterPolicy(
    mode="map", queries="learned", every=5, start_after=5, learn=PARTICIPANT_LEARNED,
)

#: Finite spaces up to this many actions have the shared landscape tabulated at every action
#: (``SharedLandscape.tabulate``: ``n`` numbers per action, 15 MB for 8,000 actions and 240 datapoints).
_TABULATE = 50_000
#: Reference actions of a box space for the prior's region of interest.
_BOX_REFERENCE = 4096


@dataclass(frozen=True)
class ParticipantData:
    """One earlier participant's answers, as a population reads them.

    Attributes:
        name: How the participant is named in reports.
        space: Their action space.
        settings: Their study's settings (label scale, link, the model's starting values).
        trials: Their training trials, in order (validation trials never train a model).
    """

    name: str
    space: ActionSpace
    settings: Preset
    trials: tuple[Trial, ...]

    @classmethod
    def from_source(cls, source: Any, name: str | None = None) -> ParticipantData:
        """From an :class:`~roial_torch.loop.ROIAL` loop, a
        :class:`~roial_torch.studies.StudyStore`, a study file's path or a ``ParticipantData``.

        Raises:
            TypeError: For anything else.
        """
        if isinstance(source, ParticipantData):
            return source if name is None else cls(name, source.space, source.settings, source.trials)
        if isinstance(source, ROIAL):
            space, settings, trials, default = source.space, source.settings, source.trials, "loop"
        elif isinstance(source, StudyStore):
            config = source.config
            space, settings, trials, default = config.space, config.settings, source.trials(), config.name
        elif isinstance(source, (str, os.PathLike)):
            with StudyStore.open(source, writable=False) as store:
                return cls.from_source(store, name if name is not None else os.fspath(source))
        else:
            raise TypeError(
                "a population is fitted from ROIAL loops, StudyStores, study file paths or ParticipantData; got "
                f"{type(source).__name__}."
            )
        training = tuple(t for t in trials if t.phase == "training")
        return cls(default if name is None else name, space, settings, training)

    def answers(self) -> list[dict[str, Any]]:
        """The training trials as plain values (``action``, ``label``, ``preference``), in order."""
        return [{"action": list(t.action), "label": t.label, "preference": t.preference} for t in self.trials]

    @property
    def digest(self) -> str:
        """A 16-hex-digit digest of :meth:`answers`: which answers a population was fitted on."""
        text = json.dumps(self.answers(), sort_keys=True, allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _check_compatible(data: Sequence[ParticipantData]) -> None:
    first = data[0]
    r = len(first.settings.thresholds) + 1
    for d in data:
        answers = sum((t.label is not None) + (t.preference is not None) for t in d.trials)
        if answers == 0:
            raise ValueError(f"participant {d.name!r} has no training answer: a population needs each one's answers.")
        if d.space != first.space:
            raise ValueError(
                f"participant {d.name!r} has another action space than {first.name!r} ({d.space!r} against "
                f"{first.space!r}): a population's participants answer about the same actions."
            )
        rd = len(d.settings.thresholds) + 1
        if rd != r:
            raise ValueError(
                f"participant {d.name!r} labels on a {rd}-category scale, {first.name!r} on a {r}-category "
                "scale: a population's participants use one label scale (their thresholds may differ)."
            )
        if d.settings.link != first.settings.link:
            raise ValueError(f"participant {d.name!r} has link {d.settings.link!r}, {first.name!r} "
                             f"{first.settings.link!r}: one link for a population.")
        names, first_names = d.settings.category_names, first.settings.category_names
        if names is not None and first_names is not None and tuple(names) != tuple(first_names):
            raise ValueError(f"participant {d.name!r} names the categories {list(names)}, {first.name!r} "
                             f"{list(first_names)}: one label scale for a population.")


def _feedback(data: Sequence[ParticipantData], dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Every participant's answers as one feedback over ``(action, participant)`` datapoints,
    by the loop's own rules (:class:`~roial_torch.loop.history.TrialHistory`)."""
    rows, idx, labels, comps = [], [], [], []
    offset = 0
    for p, d in enumerate(data):
        history = TrialHistory(d.space, dtype=dtype)
        for t in d.trials:
            x, u, i = history.locate(t.action)
            update = history.update_for(u, i, t.label, t.preference)
            history.commit(Trial(history.num_trials, "training", x, t.label, t.preference,
                                 datapoint=update.datapoint), update, i)
            idx += [offset + j for j in update.ordinal_indices]
            labels += list(update.ordinal_labels)
            comps += [[offset + a, offset + b] for a, b in update.comparisons]
        X = history.datapoint_tensor()
        rows.append(torch.cat([X, torch.full((X.shape[0], 1), float(p), dtype=dtype)], -1))
        offset += X.shape[0]
    return (torch.cat(rows), torch.tensor(idx, dtype=torch.long), torch.tensor(labels, dtype=torch.long),
            torch.tensor(comps, dtype=torch.long).reshape(-1, 2))


def _participant_modules(model: PopulationGP) -> dict[str, Any]:
    """The owners of the participants' hyperparameters (:func:`~roial_torch.hyperparameters.owner_modules`):
    the per-participant likelihoods, whose views the model's solver calls."""
    return {"ordinal": model.participant_ordinal, "preference": model.participant_preference}


def _population_parameters(model: PopulationGP) -> dict[str, list[torch.nn.Parameter]]:
    sites = hyperparameter_sites(model, _participant_modules(model))
    out = {name: [getattr(sites[name].module, sites[name].raw)] for name in POPULATION_HYPERPARAMETERS}
    kernel, raw = model.covar_module, sites["lengthscales"].raw  # the shared and the personal kernel's
    out["lengthscales"] = [getattr(getattr(k, "base_kernel", k), raw)
                           for k in {id(k): k for k in (kernel.shared_kernel, kernel.personal_kernel)}.values()]
    return out


def _population_priors(model: PopulationGP) -> dict[str, PopulationPrior]:
    modules = _participant_modules(model)
    entries = {name: prior_entry(model, name, modules) for name in POPULATION_HYPERPARAMETERS}
    return {name: entry[1] for name, entry in entries.items() if entry is not None}


class Population:
    r"""What earlier participants share and how they differ, learned from their studies.

    Made by :meth:`fit` (the constructor takes a fitted model). The model is
    :math:`f_p = \sqrt{s_p}\, g + \sqrt{1 - s_p}\, h_p` with per-participant thresholds and
    noises (:mod:`roial_torch.population`; ``docs/population.md``).

    Attributes:
        model: The fitted :class:`~roial_torch.population.PopulationGP`.
        participants: The participants' :class:`ParticipantData`, in the model's order.
        space: Their action space.
        settings: The first participant's settings (the label scale, the link, the starting values).
        fit_report: What the fit cost and gained (``seconds``, ``iterations``, ``objective_before``,
            ``objective_after``, ``log_evidence_before``, ``log_evidence_after``, ``message``,
            ``learned``, ``num_datapoints``, ``num_labels``, ``num_comparisons``).

    Example:
        >>> population = Population.fit([loop_1, loop_2, "study-3.db"])     # loops, stores or paths
        >>> population.share, population.shares                            # how much is shared
        >>> print(population)                                               # what was learned
        >>> loop = ROIAL(space, population=population)                      # a new participant
    """

    def __init__(self, model: PopulationGP, participants: Sequence[ParticipantData],
                 fit_report: dict[str, Any] | None = None) -> None:
        if not isinstance(model, PopulationGP):
            raise TypeError(f"model must be a PopulationGP, got {type(model).__name__}.")
        if len(participants) != model.num_participants:
            raise ValueError(f"{len(participants)} participants for a model of {model.num_participants}.")
        self.model = model.eval()
        self.participants = tuple(participants)
        self.space = self.participants[0].space
        self.settings = self.participants[0].settings
        self.fit_report = dict(fit_report or {})
        #: The hyperparameter policy of a loop informed by this population (``ROIAL`` uses it
        #: unless given ``hyperparameters=``).
        self.policy = POPULATION_POLICY

    # ------------------------------------------------------------------ fitting
    @classmethod
    def build(
        cls,
        sources: Iterable[Any],
        *,
        names: Sequence[str] | None = None,
        shares: float = 0.5,
        separate_kernels: bool = True,
        dtype: torch.dtype = torch.float64,
    ) -> Population:
        """The population's model at its starting values, not fitted (what :meth:`fit` starts from).

        Args and errors as :meth:`fit`.
        """
        sources = list(sources)
        if not sources:
            raise ValueError("a population needs at least one earlier participant's study; got none.")
        if names is not None and len(names) != len(sources):
            raise ValueError(f"{len(names)} names for {len(sources)} participants.")
        data = [ParticipantData.from_source(s, None if names is None else names[k]) for k, s in enumerate(sources)]
        if names is None:  # default names: unique in order
            seen: dict[str, int] = {}
            for k, d in enumerate(data):
                seen[d.name] = seen.get(d.name, 0) + 1
            data = [d if seen[d.name] == 1 else ParticipantData(f"{d.name}-{k}", d.space, d.settings, d.trials)
                    for k, d in enumerate(data)]
        _check_compatible(data)
        first = data[0]
        setup = ModelSetup.from_settings(first.settings, first.space)
        P = len(data)
        X, idx, labels, comps = _feedback(data, dtype)
        single_o, single_p = setup.ordinal_likelihood, setup.preference_likelihood
        ordinal = ParticipantOrdinalLikelihood(P, single_o.thresholds.detach().to(dtype),
                                               single_o.noise.detach().to(dtype).reshape(()), link=first.settings.link)
        preference = ParticipantPreferenceLikelihood(P, single_p.noise.detach().to(dtype).reshape(()),
                                                     link=first.settings.link)
        shared = setup.covar_module.to(dtype)
        personal = default_covar_module(first.space.dim, dtype=dtype) if separate_kernels else None
        if personal is not None:
            personal.load_state_dict(shared.state_dict())
        kernel = PopulationKernel(shared, personal, num_participants=P, shares=shares)
        model = PopulationGP(X, idx, labels, comps, ordinal_likelihood=ordinal, preference_likelihood=preference,
                             covar_module=kernel, utility_noise=setup.utility_noise)
        return cls(model, data)

    # ------------------------------------------------------------------ a record
    def to_record(self, *, sources: Sequence[str] | None = None) -> dict[str, Any]:
        """The population as plain JSON: what :meth:`from_record` rebuilds it from.

        Args:
            sources: Where each participant's answers came from (their study files), kept
                beside their names for whoever reads the record; default none.

        Returns:
            A JSON-serialisable dict: ``format``, ``version``, ``space`` and ``settings`` (the
            first participant's, which the fit started from), ``participants`` (each one's
            ``name``, ``source``, ``digest`` and training ``trials``), ``options`` (of
            :meth:`build`: ``separate_kernels``, ``dtype``), ``values`` (every parameter of the model, by name, as nested lists:
            exact, since JSON writes each float so that it reads back bit for bit) and ``fit``
            (:attr:`fit_report`).

        Example:
            >>> record = population.to_record()
            >>> again = Population.from_record(json.loads(json.dumps(record)))   # the same population
        """
        if sources is not None and len(sources) != self.num_participants:
            raise ValueError(f"{len(sources)} sources for {self.num_participants} participants.")
        participants = [{"name": d.name, "source": None if sources is None else str(sources[k]), "digest": d.digest,
                         "trials": d.answers()} for k, d in enumerate(self.participants)]
        values = {name: p.detach().cpu().tolist() for name, p in self.model.named_parameters()}
        kernel = self.model.covar_module
        record = {
            "format": RECORD_FORMAT[0], "version": RECORD_FORMAT[1], "space": self.space.to_dict(),
            "settings": self.settings.to_dict(), "participants": participants,
            "options": {"separate_kernels": kernel.personal_kernel is not kernel.shared_kernel,
                        "dtype": str(self.model.dtype).removeprefix("torch.")},
            "values": values, "fit": dict(self.fit_report),
        }
        json.dumps(record, allow_nan=False)  # plain, finite JSON, or a ValueError here
        return record

    @classmethod
    def from_record(cls, record: Mapping[str, Any]) -> Population:
        """The population of a :meth:`to_record` dict, rebuilt without fitting.

        Raises:
            ValueError: Naming what the record lacks or what does not match (another format or
                version, a participant whose answers no longer match their digest, values of
                another model).

        Example:
            >>> population = Population.from_record(store.config.population.fitted)   # a study's
        """
        if not isinstance(record, Mapping):
            raise ValueError(f"a population record is a mapping, got {type(record).__name__}.")
        fmt, version = record.get("format"), record.get("version")
        if (fmt, version) != RECORD_FORMAT:
            raise ValueError(f"not a population record of this library (format {fmt!r}, version {version!r}; "
                             f"expected {RECORD_FORMAT[0]!r}, {RECORD_FORMAT[1]}).")
        missing = [k for k in ("space", "settings", "participants", "options", "values", "fit") if k not in record]
        if missing:
            raise ValueError(f"the population record has no {missing[0]!r}.")
        try:
            space = space_from_dict(record["space"])
            settings = Preset(**record["settings"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"the population record's space or settings cannot be read: {err}") from None
        data = []
        for k, p in enumerate(record["participants"]):
            trials = tuple(Trial(i, "training", tuple(t["action"]), t["label"], t["preference"])
                           for i, t in enumerate(p["trials"]))
            d = ParticipantData(str(p["name"]), space, settings, trials)
            if p.get("digest") is not None and d.digest != p["digest"]:
                raise ValueError(f"participant {d.name!r} of the population record: the answers do not match their "
                                 f"digest {p['digest']!r} (the record was changed).")
            data.append(d)
        options = dict(record["options"])
        dtype = _DTYPES.get(options.pop("dtype", "float64"))
        if dtype is None:
            raise ValueError(f"the population record's dtype {record['options'].get('dtype')!r} is not one of "
                             f"{list(_DTYPES)}.")
        population = cls.build(data, separate_kernels=bool(options.get("separate_kernels", True)), dtype=dtype)
        params = dict(population.model.named_parameters())
        values = record["values"]
        if set(values) != set(params):
            extra, lacking = sorted(set(values) - set(params)), sorted(set(params) - set(values))
            raise ValueError(f"the population record's values are of another model (unknown {extra[:3]}, "
                             f"missing {lacking[:3]}).")
        with torch.no_grad():
            for name, p in params.items():
                value = torch.as_tensor(values[name], dtype=p.dtype)
                if value.shape != p.shape:
                    raise ValueError(f"the population record's {name} has shape {tuple(value.shape)}, the model's "
                                     f"{tuple(p.shape)}.")
                p.copy_(value)
        population.model.eval()
        population.fit_report = dict(record["fit"])
        return population

    @classmethod
    def fit(
        cls,
        sources: Iterable[Any],
        *,
        names: Sequence[str] | None = None,
        learn: Sequence[str] = DEFAULT_POPULATION_LEARN,
        learn_population: bool = False,
        shares: float = 0.5,
        separate_kernels: bool = True,
        max_iterations: int = 200,
        tolerance: float = 1e-6,
        progress: bool = True,
        dtype: torch.dtype = torch.float64,
    ) -> Population:
        r"""Learn a population from earlier participants' studies.

        Args:
            sources: One per participant: an :class:`~roial_torch.loop.ROIAL` loop, a
                :class:`~roial_torch.studies.StudyStore`, a study file's path or a
                :class:`ParticipantData` (their training trials are used).
            names: The participants' names in reports (default: the studies' names).
            learn: What to learn (module docstring; names of
                :data:`~roial_torch.vocabulary.HYPERPARAMETERS`: ``"population_share"``,
                ``"ordinal_noise"``, ``"threshold_gaps"``, ``"first_threshold"``,
                ``"preference_noise"``, ``"lengthscales"``); the rest stay at the first
                participant's settings.
            learn_population: Whether the population distribution of each learned
                hyperparameter (its median and spread, :class:`PopulationPrior`) is learned in the
                same fit (a hierarchical MAP). Off by default: measured, the joint MAP shrinks
                every spread toward 0 and moves the noises' medians to where the Laplace
                evidence, biased toward small noise, puts them (``docs/population.md``); the
                default fits each participant's values under the single model's priors and
                estimates the population from them (:meth:`distribution`).
            shares: The starting share of every participant.
            separate_kernels: One kernel for the shared landscape and one for the deviations
                (each with its own lengthscales), or one for both (the ``MultiTaskGP`` form).
            max_iterations: L-BFGS-B iterations at most.
            tolerance: L-BFGS-B's relative tolerance on the objective (scipy's ``ftol``): the fit
                stops when a step improves the objective by less than this fraction of it (the
                log evidence of a few hundred answers is a few hundred nats, so ``1e-6`` is a
                few ten-thousandths of a nat).
            progress: Show a tqdm bar (iterations and the objective) on standard error.
            dtype: ``torch.float64`` (recommended) or ``torch.float32``.

        Returns:
            The fitted :class:`Population` (its :attr:`fit_report` and :meth:`summary` say
            what was learned).

        Raises:
            ValueError: Participants on different spaces or label scales, a participant with
                no training answer, no participant, or an unknown name in ``learn``.
            ModelFittingError: The fit failed (a linear-algebra failure, a non-finite value, a
                MAP that did not converge); the message says which.

        Example:
            >>> population = Population.fit(stores, progress=False)
            >>> population.summary()["shares"]
        """
        learn = check_hyperparameters(learn, "learn")
        unknown = [n for n in learn if n not in _LEARNABLE]
        if unknown:
            raise ValueError(f"a population cannot learn {unknown}: choose from {list(_LEARNABLE)} (the outputscales "
                             "and the nugget stay fixed: every participant's prior variance is 1).")
        population = cls.build(sources, names=names, shares=shares, separate_kernels=separate_kernels, dtype=dtype)
        population._fit(learn, learn_population, max_iterations, tolerance, progress)
        population.fit_report.update(max_iterations=int(max_iterations), tolerance=float(tolerance))
        return population

    def _fit(self, learn: Sequence[str], learn_population: bool, max_iterations: int, tolerance: float,
             progress: bool) -> None:
        model = self.model
        for p in model.parameters():
            p.requires_grad_(False)
        for name, params in _population_parameters(model).items():
            for p in params:
                p.requires_grad_(name in learn)
        for name, prior in _population_priors(model).items():
            prior.loc.requires_grad_(learn_population and name in learn and name != "first_threshold")
            prior.raw_scale.requires_grad_(learn_population and name in learn)
        mll = LaplaceMarginalLogLikelihood(model)
        start = {k: v.detach().clone() for k, v in model.state_dict().items()}
        with torch.no_grad():
            evidence_before = mll.log_evidence().item()
            objective_before = evidence_before + mll.log_prior().item()
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=max_iterations, desc=f"population of {model.num_participants}", unit="step", leave=True)
        steps = [0]

        def callback(parameters, result) -> None:
            steps[0] = result.step
            if bar is not None:
                bar.update(1)
                bar.set_postfix(objective=f"{-float(result.fval):.2f}")

        began = time.perf_counter()
        mll.train()
        try:
            result = fit_gpytorch_mll_scipy(mll, options={"maxiter": int(max_iterations), "ftol": float(tolerance)},
                                            callback=callback)
            model.eval()
            state = model.laplace_state()
        except (torch.linalg.LinAlgError, NotPSDError, ModelFittingError) as err:
            model.load_state_dict(start)
            raise ModelFittingError(f"the population fit failed ({type(err).__name__}: {err}); the model keeps its "
                                    "starting values.") from err
        finally:
            if bar is not None:
                bar.close()
            mll.eval()
        seconds = time.perf_counter() - began
        values = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
        if not bool(torch.isfinite(values).all()) or not state.result.converged:
            model.load_state_dict(start)
            raise ModelFittingError("the population fit produced an unusable model (a non-finite value or a Laplace "
                                    "MAP that did not converge); the model keeps its starting values.")
        with torch.no_grad():
            evidence_after = mll.log_evidence().item()
            objective_after = evidence_after + mll.log_prior().item()
        self.fit_report = {
            "seconds": seconds, "iterations": steps[0], "message": result.message, "learned": list(learn),
            "learn_population": learn_population, "objective_before": objective_before,
            "objective_after": objective_after, "log_evidence_before": evidence_before,
            "log_evidence_after": evidence_after, "num_datapoints": model.num_datapoints,
            "num_labels": int(model.ordinal_indices.numel()), "num_comparisons": int(model.comparisons.shape[0]),
        }

    # ------------------------------------------------------------------ what was learned
    @property
    def num_participants(self) -> int:
        return self.model.num_participants

    @property
    def names(self) -> list[str]:
        """The participants' names, in the model's order."""
        return [d.name for d in self.participants]

    @property
    def shares(self) -> Tensor:
        """``P`` shares :math:`s_p` (the shared fraction of each participant's prior variance)."""
        return self.model.covar_module.share.detach().clone()

    @property
    def share(self) -> float:
        """The mean share over the participants: how much of a participant's utility is shared."""
        return float(self.shares.mean())

    def hyperparameters(self) -> list[dict[str, Any]]:
        """Each participant's fitted values in plain units: ``name``, ``share``, ``ordinal_noise``,
        ``thresholds``, ``preference_noise``."""
        ordinal, preference = self.model.participant_ordinal, self.model.participant_preference
        b, c_o, c_p, s = (ordinal.thresholds.detach(), ordinal.noise.detach(), preference.noise.detach(), self.shares)
        return [{"name": d.name, "share": s[p].item(), "ordinal_noise": c_o[p].item(), "thresholds": b[p].tolist(),
                 "preference_noise": c_p[p].item()} for p, d in enumerate(self.participants)]

    def distribution(self, name: str) -> PopulationPrior:
        r"""The population distribution of one hyperparameter (a fixed
        :class:`~roial_torch.population.PopulationPrior` on its log, logit or plain scale).

        When the fit learned the population (``learn_population=True``) it is the learned prior,
        and for a hyperparameter the fit did not learn (or before a fit, :meth:`build`) the
        starting prior; otherwise it is estimated from the participants' fitted values
        :math:`\hat\theta_p`:
        :math:`\mu = \mathrm{mean}_p\, t(\hat\theta_p)` and :math:`\tau` their standard
        deviation (with ``P - 1``; a population of one keeps its prior's :math:`\tau`). Either
        way the participants' values are MAP estimates, so the spread includes each one's
        estimation error.

        Args:
            name: ``"population_share"``, ``"ordinal_noise"``, ``"threshold_gaps"``,
                ``"first_threshold"`` or ``"preference_noise"``.
        """
        priors = _population_priors(self.model)
        if name not in priors:
            raise ValueError(f"no population distribution of {name!r}; choose from {list(priors)}.")
        prior = priors[name]
        learned = self.fit_report.get("learn_population", False) and name in self.fit_report.get("learned", ())
        if learned or name not in self.fit_report.get("learned", ()):  # learned with them, or not fitted
            loc, scale = prior.loc.detach().clone(), prior.scale.detach().clone()
        else:
            values = self._fitted_values(name)
            t, _ = prior.forward_transform(values)
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"the participants' {name} {values.tolist()} include a value at the edge of its "
                                 f"range (a share of exactly 0 or 1), which has no {prior.transform}-normal "
                                 "population.")
            loc = t.mean(0)
            P = t.shape[0]
            scale = t.std(0) if P > 1 else prior.scale.detach().expand_as(loc).clone()
            if name == "first_threshold":
                loc = prior.loc.detach().clone()  # the gauge: the population's location is the preset's
        return PopulationPrior(loc, scale, transform=prior.transform, learn_loc=False, learn_scale=False)

    def _fitted_values(self, name: str) -> Tensor:
        """The participants' values of ``name``, in the units its population distribution is on
        (the value its prior closure reads)."""
        module, _, closure = prior_entry(self.model, name, _participant_modules(self.model))
        return closure(module).detach().clone()

    def distributions(self) -> dict[str, dict[str, Any]]:
        """Each hyperparameter's population distribution (:meth:`distribution`): the ``median``, the
        90 % ``interval`` of the participants and the ``scale`` (the spread on the ``transform``'s scale)."""
        out = {}
        for name in _population_priors(self.model):
            dist = self.distribution(name)
            q = dist.quantiles(torch.tensor([0.05, 0.95], dtype=dist.loc.dtype))
            out[name] = {"median": dist.median().tolist(), "interval": q.T.tolist() if q.dim() > 1 else q.tolist(),
                         "scale": dist.scale.detach().tolist(), "transform": dist.transform}
        return out

    def lengthscales(self) -> dict[str, list[float]]:
        """The pooled lengthscales (unit cube) of the shared landscape and of the deviations."""
        kernel = self.model.covar_module
        read = lambda k: getattr(k, "base_kernel", k).lengthscale.detach().reshape(-1).tolist()  # noqa: E731
        return {"shared": read(kernel.shared_kernel), "personal": read(kernel.personal_kernel)}

    def summary(self) -> dict[str, Any]:
        """Everything learned, JSON-serialisable: ``share``, ``shares``, ``participants``
        (:meth:`hyperparameters`), ``distributions``, ``lengthscales`` and ``fit`` (:attr:`fit_report`)."""
        return {"num_participants": self.num_participants, "share": self.share, "shares": self.shares.tolist(),
                "participants": self.hyperparameters(), "distributions": self.distributions(),
                "lengthscales": self.lengthscales(), "fit": dict(self.fit_report)}

    def __repr__(self) -> str:
        return f"Population({self.num_participants} participants, share {self.share:.2f})"

    def __str__(self) -> str:
        lines = [f"Population of {self.num_participants} participants: mean share {self.share:.3f}"]
        if self.fit_report:
            f = self.fit_report
            lines.append(f"fit: {f['iterations']} iterations, {f['seconds']:.1f} s, objective "
                         f"{f['objective_before']:.2f} -> {f['objective_after']:.2f}")
        lines.append(f"{'participant':<16} {'share':>6} {'c_o':>7} {'c_p':>7}  thresholds")
        for h in self.hyperparameters():
            b = ", ".join(f"{v:.2f}" for v in h["thresholds"])
            lines.append(f"{h['name'][:16]:<16} {h['share']:6.3f} {h['ordinal_noise']:7.4f} "
                         f"{h['preference_noise']:7.4f}  {b}")
        for name, dist in self.distributions().items():
            lines.append(f"{name}: median {_fmt(dist['median'])}, 90% of participants in {_fmt(dist['interval'])}")
        ls = self.lengthscales()
        lines.append(f"lengthscales: shared {_fmt(ls['shared'])}, personal {_fmt(ls['personal'])}")
        return "\n".join(lines)

    # ------------------------------------------------------------------ predictions
    def _unit(self, X: Any) -> Tensor:
        return self.space.normalize(X).to(self.model.dtype)

    def shared_landscape(self, X: Any, *, full_covariance: bool = False) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance (or ``N x N`` covariance) of the shared landscape :math:`g` at
        ``N x d`` actions (user units)."""
        return self.model.shared_posterior(self._unit(X), full_covariance=full_covariance)

    def personal_deviation(self, X: Any, participant: int | str, *,
                           full_covariance: bool = False) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance (or covariance) of a participant's deviation :math:`h_p`
        (by index or name)."""
        return self.model.personal_posterior(self._unit(X), self._index(participant), full_covariance=full_covariance)

    def participant_utility(self, X: Any, participant: int | str) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance of a participant's utility :math:`f_p` at ``N x d`` actions."""
        return self.model.participant_posterior(self._unit(X), self._index(participant))

    def _index(self, participant: int | str) -> int:
        if isinstance(participant, str):
            if participant not in self.names:
                raise ValueError(f"no participant named {participant!r}; the population has {self.names}.")
            return self.names.index(participant)
        return int(participant)

    # ------------------------------------------------------------------ a new participant
    def participant_prior(
        self,
        space: ActionSpace | None = None,
        settings: Preset | None = None,
        *,
        share: float | None = None,
        share_spread: float = 1.0,
        min_excluded_fraction: float = 0.05,
        dtype: torch.dtype = torch.float64,
    ) -> ParticipantPrior:
        r"""The prior of a new participant's study (:mod:`roial_torch.population.participant`).

        Args:
            space: The new study's space (must be the population's; default it).
            settings: The new study's settings (its ``roi_lambda`` and ``utility_noise``; the
                label scale must be the population's). Default the population's.
            share: The starting share (default the population's median share).
            share_spread: Added spread (logit scale) of the new participant's share prior
                beyond the population's: a new person may share less than everyone before
                (the prior's scale is :math:`\sqrt{\tau^2 (1 + 1/P) + \text{spread}^2}`).
            min_excluded_fraction: The share of the actions the prior's region of interest
                must rule out for the first trial to be chosen by the acquisition.
            dtype: The new participant's model's dtype (the loop's: float64), whatever the
                population's.

        Returns:
            A :class:`~roial_torch.population.participant.ParticipantPrior`.

        Raises:
            ValueError: For another space or label scale.
        """
        space = self.space if space is None else space
        settings = self.settings if settings is None else settings
        if space != self.space:
            raise ValueError(f"the new participant's space {space!r} is not the population's {self.space!r}.")
        if len(settings.thresholds) != len(self.settings.thresholds) or settings.link != self.settings.link:
            raise ValueError(
                f"the new study labels on {len(settings.thresholds) + 1} categories with link {settings.link!r}; the "
                f"population on {len(self.settings.thresholds) + 1} with {self.settings.link!r}."
            )
        model = self.model
        P = model.num_participants
        widen = math.sqrt(1.0 + 1.0 / P)  # a new member's predictive: the population's spread and its mean's
        state = model.laplace_state()
        kernel = model.covar_module
        weights = kernel.share.detach().sqrt()[model.participants]
        landscape = SharedLandscape(kernel.shared_kernel, model.transformed_datapoints[:, :-1], weights,
                                    state.alpha, state.M).to(dtype)
        if space.is_finite and space.size <= _TABULATE:
            landscape.tabulate(space.normalize(space.candidates()).to(dtype))
        priors = {name: self.distribution(name) for name in _population_priors(model)}
        s_prior = priors["population_share"]
        s_scale = math.sqrt((float(s_prior.scale) * widen) ** 2 + share_spread ** 2)
        s0 = float(s_prior.median()) if share is None else float(share)
        newcomer_share_prior = PopulationPrior(s_prior.loc.detach().clone().to(dtype),
                                               torch.tensor(s_scale, dtype=dtype), transform="logit",
                                               learn_loc=False, learn_scale=False)
        covar = InformedKernel(landscape, kernel.personal_kernel, s0, newcomer_share_prior).to(dtype)  # on copies
        mean = InformedMean(covar)
        ordinal, preference = (lik.to(dtype) for lik in self._new_likelihoods(priors, widen))
        # the prior's region of interest on reference actions: does the population rule anything out?
        lam = settings.roi_lambda
        excluded = 0.0
        if lam is not None:
            U = self._reference_actions(space).to(dtype)
            with torch.no_grad():
                m = mean(U)
                v = covar(U, diag=True).clamp_min(0.0)
            b1 = float(ordinal.thresholds.detach()[0])
            excluded = float((m + lam * v.sqrt() <= b1).double().mean())
        first = "acquisition" if lam is not None and excluded >= min_excluded_fraction else "random"
        notes = {"num_participants": P, "share": s0, "share_prior_scale": s_scale, "excluded_fraction": excluded,
                 "population_share": self.share}
        return ParticipantPrior(ordinal, preference, covar, mean, settings.utility_noise, first, excluded,
                                POPULATION_POLICY, notes)

    def _new_likelihoods(self, priors: dict[str, PopulationPrior], widen: float):
        dtype = self.model.dtype
        c_o = priors["ordinal_noise"]
        c_p = priors["preference_noise"]
        b1 = priors["first_threshold"]
        loc_b1 = b1.loc.detach().reshape(1).clone()
        gaps = priors.get("threshold_gaps")
        thresholds = loc_b1 if gaps is None else torch.cat([loc_b1, loc_b1 + gaps.median().reshape(-1).cumsum(0)])
        ordinal = OrdinalLikelihood(
            thresholds.to(dtype), c_o.median().to(dtype), link=self.settings.link,
            noise_prior=LogNormalPrior(c_o.loc.detach().reshape(1).clone(), (c_o.scale.detach() * widen).reshape(1)),
            threshold_gaps_prior=None if gaps is None else LogNormalPrior(gaps.loc.detach().clone(),
                                                                           gaps.scale.detach() * widen),
            first_threshold_prior=NormalPrior(loc_b1, (b1.scale.detach() * widen).reshape(1)),
        )
        preference = PreferenceLikelihood(
            c_p.median().to(dtype), link=self.settings.link,
            noise_prior=LogNormalPrior(c_p.loc.detach().reshape(1).clone(), (c_p.scale.detach() * widen).reshape(1)),
        )
        return ordinal, preference

    def _reference_actions(self, space: ActionSpace) -> Tensor:
        if space.is_finite and space.size <= 50_000:
            return space.normalize(space.candidates()).to(self.model.dtype)
        g = torch.Generator().manual_seed(0)
        return torch.rand(_BOX_REFERENCE, space.dim, generator=g, dtype=self.model.dtype)


def _fmt(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return f"{value:.3g}"
