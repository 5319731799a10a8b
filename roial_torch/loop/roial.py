r"""The ROIAL loop (Algorithm 1 of the paper) as an ask/tell orchestrator: :class:`ROIAL`.

One trial is ``suggest()`` (which action to try next) followed by ``observe(action,
ordinal=..., preference=..., trial_index=...)`` (what the participant said, for which trial:
with ``trial_index`` the answer is checked against the pending suggestion, as Ax's
``complete_trial(index)``). ``ROIAL`` only orchestrates:

- the **settings** are a :class:`~roial_torch.presets.Preset` (:data:`~roial_torch.presets.DEFAULT`
  unless ``preset=`` names another), with any setting overridden by keyword;
- **which action** comes from a :class:`~roial_torch.loop.strategy.GenerationStrategy`
  (default :func:`~roial_torch.loop.strategy.roial_strategy`: one random trial, then the
  ``acquisition`` maximised over the region of interest, then the validation phase when
  ``training_trials`` is set); any BoTorch acquisition can drive it
  (:mod:`roial_torch.acquisition.factory`);
- **what is learned of the participant** is a :class:`~roial_torch.presets.HyperparameterPolicy`
  (``hyperparameters="fixed" | "map" | "posterior"`` or a policy value; run by
  :mod:`roial_torch.loop.learning`): the loop keeps a *query model* that chooses the actions
  (fixed hyperparameters unless the policy's ``queries="learned"``) and gives the user the
  *prediction model* (:attr:`ROIAL.model`: learned hyperparameters, MAP or a posterior
  mixture). Refreshes run when a learned model is next needed, never inside :meth:`ROIAL.observe`;
  a :class:`~roial_torch.presets.RefitPolicy` (``refit=``) is the policy of MAP fits used by the
  queries;
- the **answers** go to a :class:`~roial_torch.loop.history.TrialHistory` and update the
  model warm-started (``condition_on_feedback``); labels and preferences are parsed by the
  library's one parser (:mod:`roial_torch.vocabulary`).

**Determinism.** Every random choice of trial ``i`` uses a generator seeded from
``(seed, purpose, i)``, so :meth:`ROIAL.suggest` is a pure function of the seed and the
answers so far: the same seed and the same answers give the same suggestions, and
:meth:`ROIAL.replay` (``observe`` on each stored trial in order, refits included) rebuilds
exactly the model an uninterrupted run had.

**Validation phase** (the paper's exoskeleton study): trials after the first
``training_trials`` are validation trials: the model is frozen (their answers are recorded but
do not train it), the suggestions follow :meth:`ROIAL.suggest_validation`, and
:meth:`ROIAL.validation_report` compares predicted with reported labels.

Coordinates: the public API takes and returns actions in the space's user units; the model
lives on the unit cube (``space.normalize``).

Example:
    >>> from roial_torch.spaces import unit_grid
    >>> loop = ROIAL(unit_grid(2, 20), seed=0)                      # the paper's method
    >>> s = loop.suggest()
    >>> loop.observe(s.action, ordinal=2)
    >>> s = loop.suggest()
    >>> loop.observe(s.action, ordinal=3, preference="better" if s.ask_preference else None, trial_index=s.trial_index)
    >>> from botorch.acquisition import UpperConfidenceBound
    >>> ucb = ROIAL(unit_grid(2, 20), acquisition=UpperConfidenceBound, acquisition_options={"beta": 4.0})
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Any, Literal

import torch
from torch import Tensor

from roial_torch.acquisition.region_of_interest import region_of_interest
from roial_torch.checks import as_integer
from roial_torch.loop.history import ModelSetup, TrialHistory
from roial_torch.loop.learning import HyperparameterLearner, ValuesInForce, plain_values
from roial_torch.loop.refit import RefitPolicy
from roial_torch.loop.refit import refit as run_refit
from roial_torch.loop.strategy import GenerationContext, GenerationStrategy, ValidationStep, roial_strategy
from roial_torch.loop.validation import ValidationReport, predict_labels, validation_report
from roial_torch.models.fully_bayesian import members
from roial_torch.presets import HyperparameterPolicy, Preset, get_preset
from roial_torch.spaces import ActionSpace
from roial_torch.vocabulary import (
    FEEDBACK_KINDS,
    Phase,
    Suggestion,
    Trial,
    TrialConflictError,
    check_category_names,
    check_feedback,
    check_trial_answer,
    check_trial_index,
    check_trial_phase,
    parse_answer,
    same_action,
)

__all__ = ["ROIAL"]

#: Keywords that name parts of a refit policy: ROIAL refuses them by name and takes the policy as
#: one argument, ``refit=``.
_REFIT_FIELDS = ("refit_every", "refit_start_after", "refit_learn")


class ROIAL:
    r"""Region of Interest Active Learning over an action space, ask/tell style.

    Args:
        space: The action space (:mod:`roial_torch.spaces`).
        acquisition: What the default strategy maximises: a built-in name
            (:data:`~roial_torch.vocabulary.ACQUISITION_NAMES`), ``"module:attr"``, a BoTorch
            ``AcquisitionFunction`` class or a factory ``(model, context) -> acquisition``
            (:mod:`roial_torch.acquisition.factory`); ``None``: the preset's
            (:attr:`Preset.acquisition <roial_torch.presets.Preset.acquisition>`; for the
            default preset ``"roi-variance"``, chosen for its ``roi_lambda = -0.45``: with
            ``roi_lambda >= 0`` prefer ``"roial"``, see ``docs/learning.md``). Not with
            ``strategy``.
        acquisition_options: Keyword arguments for an acquisition class.
        strategy: A :class:`~roial_torch.loop.strategy.GenerationStrategy` (or its list of
            steps) instead of the default :func:`~roial_torch.loop.strategy.roial_strategy`.
        refit: A :class:`~roial_torch.loop.RefitPolicy` (MAP refits that the queries use, read
            as :meth:`HyperparameterPolicy.from_refit <roial_torch.presets.HyperparameterPolicy.from_refit>`),
            ``None`` (nothing learned, unless ``hyperparameters=`` says otherwise) or ``"preset"``
            (the default: the preset's).
        preset: Settings by name or :class:`~roial_torch.presets.Preset` (default
            ``"roial"``, :data:`~roial_torch.presets.DEFAULT`).
        seed: Seed of every random choice (an integer).
        feedback: Feedback the acquisition expects, ``("ordinal", "preference")`` or one of them.
        category_names: Names of the ``r`` categories (``observe`` accepts them as labels).
        ordinal_likelihood: An ordinal likelihood instead of the preset's thresholds, noise
            and link.
        preference_likelihood: A preference likelihood instead of the preset's.
        covar_module: A kernel on the unit cube instead of the preset's squared exponential.
        population: Earlier participants (a :class:`~roial_torch.population.Population`, or
            anything with its ``participant_prior(space, settings)`` and ``policy``): the new
            participant's prior is the population's shared landscape and its hyperparameter
            priors the population's; the first trial is chosen by the acquisition where that
            prior rules part of the space out (``prior.first_trial``), else at random; unless
            ``hyperparameters=`` says otherwise the policy is the population's (it learns the
            participant's own share, ``"population_share"``). Not with the three modules above.
        **settings: Any :class:`~roial_torch.presets.Preset` field: ``thresholds``,
            ``ordinal_noise``, ``preference_noise``, ``link``, ``lengthscales`` (one number: a
            fraction of every range; one per parameter: user units), ``outputscale``,
            ``utility_noise``, ``roi_lambda`` (``None``: no ROI), ``subset_size`` (``"all"``
            or ``M``), ``training_trials``, ``validation_trials``, ``hyperparameters`` (a
            :class:`~roial_torch.presets.HyperparameterPolicy` or its name: ``"fixed"``,
            ``"map"``, ``"posterior"``; default the preset's).
    """

    def __init__(
        self,
        space: ActionSpace,
        *,
        acquisition: Any = None,
        acquisition_options: Mapping[str, Any] | None = None,
        strategy: GenerationStrategy | Sequence[Any] | None = None,
        refit: RefitPolicy | Literal["preset"] | None = "preset",
        preset: str | Preset | None = None,
        seed: int = 0,
        feedback: str | Sequence[str] = FEEDBACK_KINDS,
        category_names: Sequence[str] | None = None,
        ordinal_likelihood: Any = None,
        preference_likelihood: Any = None,
        covar_module: Any = None,
        population: Any = None,
        **settings: Any,
    ) -> None:
        if not isinstance(space, ActionSpace):
            raise TypeError(f"space must be an ActionSpace, got {type(space).__name__}.")
        given = [k for k in _REFIT_FIELDS if k in settings]
        if given:
            raise TypeError(
                f"{', '.join(given)}: ROIAL takes the refit policy as refit=RefitPolicy(every=k, start_after=n, "
                "learn=...), or the preset's with refit='preset'."
            )
        if settings.get("subset_size", "all") is None:
            settings["subset_size"] = "all"
        if category_names is not None:
            names = check_category_names(category_names)
            settings["categories"] = tuple((n, "") for n in names)
        base = get_preset(preset)
        if population is not None:
            given = [n for n, m in (("ordinal_likelihood", ordinal_likelihood), ("preference_likelihood",
                     preference_likelihood), ("covar_module", covar_module)) if m is not None]
            if given:
                raise TypeError(f"give population= or {', '.join(given)}, not both: the population's prior sets them.")
            if "hyperparameters" not in settings and not isinstance(refit, RefitPolicy) and refit is not None:
                settings["hyperparameters"] = population.policy
        if isinstance(refit, RefitPolicy):
            if settings.get("hyperparameters") not in (None, "fixed"):
                raise TypeError("give refit= or hyperparameters=, not both (a RefitPolicy is a hyperparameter policy).")
            settings.update(refit=refit, hyperparameters="fixed")
        elif refit is None:
            settings["refit"] = None
            settings.setdefault("hyperparameters", "fixed")
        elif not (isinstance(refit, str) and refit == "preset"):
            raise TypeError(f"refit must be a RefitPolicy, None (never) or 'preset', got {refit!r}.")
        elif "hyperparameters" in settings and base.refit is not None:
            settings["refit"] = None  # the policy given replaces the preset's refit policy
        self.settings: Preset = base.replace(**settings)
        held = as_integer(seed)  # an int, or a NumPy or torch integer holding one
        if held is None:
            raise TypeError(f"seed must be an integer, got {seed!r}.")
        seed = held
        self.space, self.seed, self.refit_policy = space, seed, self.settings.refit
        self.policy = self.settings.policy
        self._learner = HyperparameterLearner(self.policy, seed)
        self._manual_refits: list[dict[str, Any]] = []
        self._refit_model = None  # the query model the last refit() fitted (on the answers up to it)
        self.feedback = check_feedback(feedback)
        self.population = population
        self.population_prior = None if population is None else population.participant_prior(space, self.settings)
        if self.population_prior is None:
            self._setup = ModelSetup.from_settings(
                self.settings, space, ordinal=ordinal_likelihood, preference=preference_likelihood, kernel=covar_module
            )
        else:
            prior = self.population_prior
            self._setup = ModelSetup(prior.ordinal_likelihood, prior.preference_likelihood, prior.covar_module,
                                     prior.utility_noise, prior.mean_module)
        self.num_categories = int(self._setup.ordinal_likelihood.num_categories)
        names = self.settings.category_names
        if names is not None and len(names) != self.num_categories:
            raise ValueError(f"{self.num_categories} categories, but {len(names)} category names.")
        self.category_names = None if names is None else check_category_names(names)
        if strategy is None:
            strategy = roial_strategy(
                self.settings.acquisition if acquisition is None else acquisition,
                options=acquisition_options,
                initial_random=0 if getattr(self.population_prior, "first_trial", "random") == "acquisition" else 1,
                training_trials=self.settings.training_trials,
                validation_trials=self.settings.validation_trials,
            )
        elif acquisition is not None or acquisition_options is not None:
            raise TypeError("give either acquisition= or strategy= (whose steps name their acquisitions), not both.")
        self.strategy = strategy if isinstance(strategy, GenerationStrategy) else GenerationStrategy(strategy)
        # with a population the prior itself is informative: a model of no answer yet
        self._model = None if self.population_prior is None else self._setup.prior_model(space.dim)
        self._history = TrialHistory(space)
        self._cache: dict = {}
        self._suggested: Suggestion | None = None

    @classmethod
    def from_config(cls, config: Any, **overrides: Any) -> ROIAL:
        """A loop with a :class:`~roial_torch.studies.StudyConfig`'s settings (its lengthscales
        are in user units); ``overrides`` replace any keyword argument."""
        kwargs: dict[str, Any] = dict(config.loop_arguments())
        kwargs.update(overrides)
        return cls(config.space, **kwargs)

    def replay(self, trials: Iterable[Any]) -> ROIAL:
        """Observe stored trials in order (:class:`~roial_torch.vocabulary.Trial` objects,
        mappings with ``action``/``label``/``preference``, or ``(action, label, preference)``
        tuples); returns ``self``. On a fresh loop this rebuilds the run that produced them."""
        for t in trials:
            if isinstance(t, Mapping):
                action, label, pref, phase = t["action"], t.get("label"), t.get("preference"), t.get("phase")
            elif isinstance(t, tuple) and not hasattr(t, "action"):
                action, label, pref = t[:3]
                phase = t[3] if len(t) > 3 else None
            else:
                action, label, pref, phase = t.action, t.label, t.preference, getattr(t, "phase", None)
            self.observe(action, ordinal=label, preference=pref, phase=phase)
        return self

    # ------------------------------------------------------------------ state
    @property
    def model(self):
        """The model the user sees (``None`` before any trial): the query model with the policy's
        learned hyperparameters: an :class:`~roial_torch.models.OrdinalPreferenceGP` (``"fixed"``,
        ``"map"``) or a :class:`~roial_torch.models.FullyBayesianOrdinalPreferenceGP`
        (``"posterior"``). Computes a due refresh first."""
        self._refresh_queries()
        return self._learner.prediction_model(self._model)

    @property
    def query_model(self):
        """The model that chooses the actions: the :class:`~roial_torch.models.OrdinalPreferenceGP`
        with the preset's hyperparameters unless the policy's queries are learned (refitted in
        place with ``mode="map"``; with ``mode="posterior"``, the mixture the user sees)."""
        self._refresh_queries()
        if self._learner.mixture_queries:
            return self._learner.prediction_model(self._model)
        return self._model

    def _refresh_queries(self) -> None:
        """Run a due in-place refit of the queries' model (``queries="learned"``, ``mode="map"``)."""
        if self._learner.refresh_query_model(self._model):
            self._cache.clear()

    @property
    def refits(self) -> list[dict[str, Any]]:
        """The refits of the query model (a :class:`~roial_torch.presets.RefitPolicy`'s, and
        :meth:`refit`'s): ``after_trial`` (index of the last trial used) and ``values`` or
        ``failed``. Computes a due one first."""
        self._refresh_queries()
        entries = [
            {"after_trial": e["trial_index"], **{k: e[k] for k in ("values", "failed") if k in e}}
            for e in self._learner.refreshes if self.policy.queries == "learned"
        ]
        return sorted(entries + self._manual_refits, key=lambda e: e["after_trial"])

    def hyperparameter_report(self) -> dict[str, Any]:
        """The policy, its cost so far (``seconds`` of refreshes), and the hyperparameters in force
        for the queries (``query``) and for what the user sees (``last``: the last refresh's
        values; ``None`` while the fixed values hold). JSON-serialisable."""
        from roial_torch.hyperparameters import hyperparameter_values

        model = self.query_model
        out = self._learner.report()
        out["query"] = None if model is None else hyperparameter_values(model)
        return out

    def hyperparameters_in_force(self) -> ValuesInForce:
        """The hyperparameters of :attr:`model`, the model the user sees, and where they come from.

        The one record of them: the policy; the source (``"refresh"``: the policy's last refresh,
        ``"refit"``: the last :meth:`refit`, ``"preset"``: nothing learned yet); the training trials
        they were fitted on and the last trial's index; the values (for a posterior mixture, its
        members' medians and 90% intervals); and the model on the answers they were fitted on,
        holding them (with a posterior's samples). :func:`~roial_torch.mlls.noise_report`,
        ``roial status``, ``/api/status`` and the server's page show these values. Computes a due
        refresh first, as :attr:`model` does.

        Example:
            >>> loop.hyperparameters_in_force().describe()  # doctest: +SKIP
            'policy map: c_o 0.0915, c_p 0.012, gaps 1.04 / 0.281 / 0.343 (MAP, fitted on the answers up to trial #20)'
        """
        _ = self.model  # a due refresh first
        query, p = self.query_model, self.policy
        fitted = self._learner.fitted() if p.learns else None
        last = self._learner.report()["last"]
        manual = self._manual_refits[-1] if self._manual_refits else None
        first = max(self.num_training_trials + 1, p.start_after, 1)  # the next due count: a multiple of every
        upcoming = first + (-first) % p.every if p.learns else None
        head = {"policy": p.name, "mode": p.mode, "queries": p.queries, "next_refresh": upcoming}
        if fitted is not None and (manual is None or manual["after_trial"] <= last["trial_index"]):
            model, samples = fitted
            values, intervals = plain_values(model), None
            if samples is not None:
                intervals = {}
                for name, v in samples.values.items():
                    q = torch.quantile(v.double(), torch.tensor([0.05, 0.5, 0.95], dtype=torch.float64), dim=0)
                    values[name] = q[1].tolist()[0] if v.shape[-1] == 1 else q[1].tolist()
                    intervals[name] = q[[0, 2]].T.tolist()
                values.pop("thresholds", None)  # not a quantity of the members: b_1 + their gaps differ
            return ValuesInForce(**head, source="refresh", after_trial=last["after_trial"],
                                 trial_index=last["trial_index"], learned=p.names, values=values,
                                 intervals=intervals, model=model, samples=samples)
        if manual is not None:
            index = manual["after_trial"]
            learned = HyperparameterPolicy.from_refit(self.refit_policy or RefitPolicy(every=1)).names
            after = sum(t.phase == "training" for t in self.trials[: index + 1])
            return ValuesInForce(**head, source="refit", after_trial=after, trial_index=index, learned=learned,
                                 values=plain_values(self._refit_model), model=self._refit_model)
        return ValuesInForce(**head, source="preset", after_trial=None, trial_index=None, learned=(),
                             values=plain_values(query, fallback=self._setup), model=query)

    @property
    def trials(self) -> list[Trial]:
        """The answered trials, in order."""
        return self._history.trials

    @property
    def num_trials(self) -> int:
        return self._history.num_trials

    @property
    def num_training_trials(self) -> int:
        return self._history.num_training_trials

    @property
    def roi_lambda(self) -> float | None:
        return self.settings.roi_lambda

    @property
    def validation_trials(self) -> int:
        """The settings' number of validation trials."""
        return self.settings.validation_trials

    @property
    def training_trials(self) -> int | None:
        """The strategy's number of training trials (``None``: open-ended)."""
        return self.strategy.training_trials

    def phase_of(self, trial_index: int) -> Phase:
        return self.strategy.phase_of(trial_index)

    @property
    def phase(self) -> Phase:
        """Phase of the next trial."""
        return self.phase_of(self.num_trials)

    @property
    def thresholds(self) -> Tensor:
        """The thresholds of the model the user sees (after any refresh; for a posterior
        mixture, the members' mean)."""
        model = self.model
        if model is None:
            return self._setup.ordinal_likelihood.thresholds.detach().clone()
        return members(model).thresholds.mean(0)

    @property
    def sampled_actions(self) -> Tensor:
        """``n x d`` actions of the training trials, in user units (``0 x d`` before any)."""
        rows = [t.as_tensor() for t in self.trials if t.phase == "training"]
        return torch.stack(rows) if rows else torch.zeros(0, self.space.dim, dtype=torch.float64)

    def _context(self, trial_index: int, *, predictions: bool = False) -> GenerationContext:
        _, first = self.strategy.step_at(trial_index)
        model = self.query_model
        return GenerationContext(
            space=self.space, model=model, history=self._history, settings=self.settings,
            feedback=self.feedback, seed=self.seed, trial_index=trial_index, first_trial=first,
            training_trials=self.strategy.training_trials, ordinal_likelihood=self._setup.ordinal_likelihood
            if model is None else model.ordinal_likelihood,
            prior_variance=self._setup.prior_variance, cache=self._cache,
            prediction_model=self.model if predictions else None,
        )

    # ------------------------------------------------------------------ ask
    def suggest(self) -> Suggestion:
        """The action for the next trial (a pure function of the seed and the answers so far).

        Its ``trial_index`` is the pending trial's; ``ask_preference`` is ``False`` on the
        first trial and when the action repeats the previous one
        (:func:`~roial_torch.vocabulary.same_action`), where no preference can be given.
        """
        n = self.num_trials
        step, _ = self.strategy.step_at(n)
        s = step.generate(self._context(n, predictions=step.phase == "validation"))
        prev = self.trials[-1].action if self.trials else None
        ask = prev is not None and not same_action(prev, s.action)
        notes = {**s.notes, "hyperparameters": self._suggestion_note()}
        self._suggested = replace(s, trial_index=n, phase=step.phase, ask_preference=ask, notes=notes)
        return self._suggested

    def _suggestion_note(self) -> dict[str, Any]:
        """What a suggestion says of the hyperparameters: the policy, the values that chose it
        (``queries_from``: the training trials of the refit in force, ``None``: the preset's
        values), and the refreshes' cost so far (``refresh_seconds``)."""
        report = self._learner.report()
        learned = self.policy.queries == "learned"
        last = report["last"]
        return {
            "policy": report["policy"], "mode": report["mode"], "queries": report["queries"],
            "queries_from": last["after_trial"] if learned and last is not None else None,
            "refreshes": report["refreshes"], "refresh_seconds": round(report["seconds"], 3),
        }

    # ------------------------------------------------------------------ tell
    def observe(
        self,
        action: Any,
        ordinal: Any = None,
        preference: Any = None,
        *,
        phase: Phase | None = None,
        trial_index: int | None = None,
    ) -> Trial:
        r"""Record the answers for ``action`` (the trial after the last observed one).

        Args:
            action: ``d`` values in user units (in a finite space, one of its actions).
            ordinal: Label ``0..r-1`` (an integer, or a whole float such as ``2.0``) or a
                category name; ``None`` if declined. Or the whole
                answer, an :class:`~roial_torch.vocabulary.Answer` (then no ``preference``
                beside it), taken as it is parsed (and, if it was checked for this trial by
                :func:`~roial_torch.vocabulary.check_trial_answer`, as it is checked).
            preference: ``"better"`` / ``"worse"``: ``action`` compared with the previous
                trial's action; ``None`` if declined. Always ``None`` on the first trial and
                when ``action`` repeats the previous one (the suggestion's ``ask_preference``
                is ``False`` then): a preference given there is refused.
            phase: ``"training"``/``"validation"``; default from the strategy.
            trial_index: The trial the answer is for, as Ax's ``complete_trial(index)`` takes
                it: the :attr:`Suggestion.trial_index <roial_torch.vocabulary.Suggestion.trial_index>`
                of the suggestion answered. When given, the answer is refused unless it is the
                pending trial and, if :meth:`suggest` proposed an action for it, ``action`` is
                that action. ``None`` (the default): the pending trial, any action (replays
                and answers for actions chosen outside the loop).

        Training answers update the model (warm-started), validation answers do not.

        Returns:
            The recorded :class:`~roial_torch.vocabulary.Trial`.

        Raises:
            TrialConflictError: if ``trial_index`` is not the pending trial, or ``action`` is
                not the action suggested for it. Nothing is recorded.
            ValueError: naming the invalid answer (nothing is recorded).

        Example:
            >>> s = loop.suggest()                                  # doctest: +SKIP
            >>> loop.observe(s.action, ordinal=2, trial_index=s.trial_index)  # doctest: +SKIP
        """
        history, n = self._history, self.num_trials
        if trial_index is not None:
            check_trial_index(trial_index, n)
        x, u, idx = history.locate(action)
        x_action = tuple(x.tolist())
        suggested = self._suggested
        if trial_index is not None and suggested is not None and suggested.trial_index == n:
            if not same_action(x_action, suggested.action):
                raise TrialConflictError(
                    f"the answer for trial {n} is for the action ({self.space.format(x)}), but trial {n} was "
                    f"suggested the action ({self.space.format(suggested.as_tensor())})."
                )
        answer = parse_answer(ordinal, preference, num_categories=self.num_categories,
                              category_names=self.category_names, label_name="ordinal")
        previous = self.trials[-1] if self.trials else None
        answer = check_trial_answer(answer, n, x_action, None if previous is None else previous.action)
        label, pref = answer.label, answer.preference
        phase = check_trial_phase(
            self.phase_of(n) if phase is None else phase, n, None if previous is None else previous.phase
        )
        name = None if label is None or self.category_names is None else self.category_names[label]
        if phase == "validation":
            model = self.model
            pred = None if model is None else int(predict_labels(model, u.unsqueeze(0))[0])
            return history.commit(Trial(n, phase, x, label, pref, name, predicted_label=pred))
        update = history.update_for(u, idx, label, pref)
        self._refresh_queries()  # a due refit of the queries' model uses the trials before this one
        self._model = self._setup.apply(self._model, update)
        trial = history.commit(Trial(n, phase, x, label, pref, name, datapoint=update.datapoint), update, idx)
        self._cache.clear()
        self._learner.note(self.num_training_trials, self._model, trial_index=n)
        return trial

    def refit(self) -> dict[str, Any]:
        """Refit the query model's hyperparameters now (the refit policy's choices, if there
        is one; else every learnable hyperparameter); returns its :attr:`refits` entry."""
        self._refresh_queries()
        model = self._model  # the single model (under mixture queries, the one the samples are drawn from)
        if model is None:
            raise RuntimeError("no data yet: nothing to refit.")
        policy = self.refit_policy if self.refit_policy is not None else RefitPolicy(every=1)
        entry = {"after_trial": self.num_trials - 1, "values": run_refit(model, policy)}
        self._manual_refits.append(entry)
        self._refit_model = model
        self._learner.invalidate()
        self._cache.clear()
        return entry

    # ------------------------------------------------------------------ prediction
    def _unit(self, X: Any) -> Tensor:
        return self.space.normalize(X).to(torch.float64)

    def predict(self, X: Any) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance of the utility at ``n x d`` actions (user units)."""
        U = self._unit(X)
        model = self.model
        if model is None:
            mean = torch.zeros(U.shape[:-1], dtype=U.dtype)
            return mean, torch.full_like(mean, self._setup.prior_variance)
        with torch.no_grad():
            return model.predict(U)

    def predict_labels(self, X: Any, *, method: str = "mean") -> Tensor:
        """Predicted labels (long) of ``n x d`` actions in user units
        (:func:`~roial_torch.loop.validation.predict_labels`: ``"mean"``, the default, minimises
        the expected absolute error of the noiseless label; ``"median"``, ``"predictive"``)."""
        U = self._unit(X)
        model = self.model
        flat = U.reshape(-1, self.space.dim)
        out = [
            predict_labels(model, c, method=method, likelihood=self._setup.ordinal_likelihood,
                           prior_variance=self._setup.prior_variance)
            for c in flat.split(8192)
        ]
        return torch.cat(out).reshape(U.shape[:-1])

    def roi_mask(self, X: Any | None = None) -> Tensor:
        """Whether actions (default: every action of a finite space) are in the current ROI."""
        if X is None:
            if not self.space.is_finite:
                raise TypeError("roi_mask() without X needs a finite space.")
            U = self._history.unit_candidates
        else:
            U = self._unit(X)
        model = self.model
        if model is None or self.roi_lambda is None:
            return torch.ones(U.shape[:-1], dtype=torch.bool)
        return region_of_interest(model, U, self.roi_lambda)

    # ------------------------------------------------------------------ validation
    def suggest_validation(self, num_actions: int | None = None) -> list[Suggestion]:
        """The validation plan of the current model (the strategy's validation step, else a
        :class:`~roial_torch.loop.strategy.ValidationStep` of ``validation_trials``)."""
        step = self.strategy.validation_step() or ValidationStep(self.settings.validation_trials)
        return step.plan(self._context(self.num_trials, predictions=True), num_actions)

    def validation_report(self) -> ValidationReport:
        """Confusion matrix of reported (rows) versus predicted (columns) validation labels."""
        return validation_report(self.trials, self.num_categories, self.category_names)
