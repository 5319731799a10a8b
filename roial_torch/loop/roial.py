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
- **when to refit** the hyperparameters is a :class:`~roial_torch.presets.RefitPolicy` (run by :mod:`roial_torch.loop.refit`);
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

import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Any, Literal

import torch
from torch import Tensor

from roial_torch.acquisition.region_of_interest import region_of_interest
from roial_torch.checks import is_integer
from roial_torch.loop.history import ModelSetup, TrialHistory
from roial_torch.loop.refit import RefitPolicy
from roial_torch.loop.refit import refit as run_refit
from roial_torch.loop.strategy import GenerationContext, GenerationStrategy, ValidationStep, roial_strategy
from roial_torch.loop.validation import ValidationReport, predict_labels, validation_report
from roial_torch.presets import Preset, get_preset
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
        refit: When and which hyperparameters to refit: a
            :class:`~roial_torch.loop.RefitPolicy`, ``None`` (never) or ``"preset"`` (the
            default: the preset's :attr:`~roial_torch.presets.Preset.refit`).
        preset: Settings by name or :class:`~roial_torch.presets.Preset` (default
            ``"roial"``, :data:`~roial_torch.presets.DEFAULT`).
        seed: Seed of every random choice (an integer).
        feedback: Feedback the acquisition expects, ``("ordinal", "preference")`` or one of them.
        category_names: Names of the ``r`` categories (``observe`` accepts them as labels).
        ordinal_likelihood: An ordinal likelihood instead of the preset's thresholds, noise
            and link.
        preference_likelihood: A preference likelihood instead of the preset's.
        covar_module: A kernel on the unit cube instead of the preset's squared exponential.
        **settings: Any :class:`~roial_torch.presets.Preset` field: ``thresholds``,
            ``ordinal_noise``, ``preference_noise``, ``link``, ``lengthscales`` (one number: a
            fraction of every range; one per parameter: user units), ``outputscale``,
            ``utility_noise``, ``roi_lambda`` (``None``: no ROI), ``subset_size`` (``"all"``
            or ``M``), ``training_trials``, ``validation_trials``.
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
        self.settings: Preset = get_preset(preset).replace(**settings)
        if not is_integer(seed):
            raise TypeError(f"seed must be an integer, got {seed!r}.")
        if isinstance(refit, str) and refit == "preset":
            refit = self.settings.refit
        elif refit is not None and not isinstance(refit, RefitPolicy):
            raise TypeError(f"refit must be a RefitPolicy, None (never) or 'preset', got {refit!r}.")
        self.space, self.seed, self.refit_policy = space, seed, refit
        self.feedback = check_feedback(feedback)
        self._setup = ModelSetup.from_settings(
            self.settings, space, ordinal=ordinal_likelihood, preference=preference_likelihood, kernel=covar_module
        )
        self.num_categories = int(self._setup.ordinal_likelihood.num_categories)
        names = self.settings.category_names
        if names is not None and len(names) != self.num_categories:
            raise ValueError(f"{self.num_categories} categories, but {len(names)} category names.")
        self.category_names = None if names is None else check_category_names(names)
        if strategy is None:
            strategy = roial_strategy(
                self.settings.acquisition if acquisition is None else acquisition,
                options=acquisition_options,
                training_trials=self.settings.training_trials,
                validation_trials=self.settings.validation_trials,
            )
        elif acquisition is not None or acquisition_options is not None:
            raise TypeError("give either acquisition= or strategy= (whose steps name their acquisitions), not both.")
        self.strategy = strategy if isinstance(strategy, GenerationStrategy) else GenerationStrategy(strategy)
        self._model = None
        self._history = TrialHistory(space)
        self._cache: dict = {}
        self._suggested: Suggestion | None = None
        self.refits: list[dict[str, Any]] = []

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
        """The current :class:`~roial_torch.models.OrdinalPreferenceGP` (``None`` before any trial)."""
        return self._model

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
        """The model's current thresholds (after any refit)."""
        lik = self._model.ordinal_likelihood if self._model is not None else self._setup.ordinal_likelihood
        return lik.thresholds.detach().clone()

    @property
    def sampled_actions(self) -> Tensor:
        """``n x d`` actions of the training trials, in user units (``0 x d`` before any)."""
        rows = [t.as_tensor() for t in self.trials if t.phase == "training"]
        return torch.stack(rows) if rows else torch.zeros(0, self.space.dim, dtype=torch.float64)

    def _context(self, trial_index: int) -> GenerationContext:
        _, first = self.strategy.step_at(trial_index)
        return GenerationContext(
            space=self.space, model=self._model, history=self._history, settings=self.settings,
            feedback=self.feedback, seed=self.seed, trial_index=trial_index, first_trial=first,
            training_trials=self.strategy.training_trials, ordinal_likelihood=self._setup.ordinal_likelihood
            if self._model is None else self._model.ordinal_likelihood,
            prior_variance=self._setup.prior_variance, cache=self._cache,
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
        s = step.generate(self._context(n))
        prev = self.trials[-1].action if self.trials else None
        ask = prev is not None and not same_action(prev, s.action)
        self._suggested = replace(s, trial_index=n, phase=step.phase, ask_preference=ask)
        return self._suggested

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
            ordinal: Label ``0..r-1`` or a category name; ``None`` if declined. Or the whole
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
                              category_names=self.category_names)
        previous = self.trials[-1] if self.trials else None
        answer = check_trial_answer(answer, n, x_action, None if previous is None else previous.action)
        label, pref = answer.label, answer.preference
        phase = check_trial_phase(
            self.phase_of(n) if phase is None else phase, n, None if previous is None else previous.phase
        )
        name = None if label is None or self.category_names is None else self.category_names[label]
        if phase == "validation":
            pred = None if self._model is None else int(predict_labels(self._model, u.unsqueeze(0))[0])
            return history.commit(Trial(n, phase, x, label, pref, name, predicted_label=pred))
        update = history.update_for(u, idx, label, pref)
        self._model = self._setup.apply(self._model, update)
        trial = history.commit(Trial(n, phase, x, label, pref, name, datapoint=update.datapoint), update, idx)
        self._cache.clear()
        if self.refit_policy is not None and self.refit_policy.due(self.num_training_trials):
            self._scheduled_refit()
        return trial

    def refit(self) -> dict[str, Any]:
        """Refit the hyperparameters now (with the refit policy's choices, if there is one)."""
        if self._model is None:
            raise RuntimeError("no data yet: nothing to refit.")
        policy = self.refit_policy if self.refit_policy is not None else RefitPolicy(every=1)
        entry = {"after_trial": self.num_trials - 1, "values": run_refit(self._model, policy)}
        self.refits.append(entry)
        self._cache.clear()
        return entry

    def _scheduled_refit(self) -> None:
        """A scheduled refit must not stop a study: a failure is recorded in :attr:`refits`,
        warned about, and the loop goes on with the previous hyperparameters (a replay of the
        same trials fails, and goes on, identically). Only a fitting failure
        (``ModelFittingError``, see :mod:`roial_torch.mlls.fitting`) is caught: any other
        exception is a bug and propagates."""
        from botorch.exceptions.errors import ModelFittingError

        try:
            self.refit()
        except ModelFittingError as err:
            self.refits.append({"after_trial": self.num_trials - 1, "failed": str(err)})
            warnings.warn(
                f"Hyperparameter refit after trial {self.num_trials} failed; keeping the previous "
                f"hyperparameters. {err}",
                RuntimeWarning,
                stacklevel=3,
            )

    # ------------------------------------------------------------------ prediction
    def _unit(self, X: Any) -> Tensor:
        return self.space.normalize(X).to(torch.float64)

    def predict(self, X: Any) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance of the utility at ``n x d`` actions (user units)."""
        U = self._unit(X)
        if self._model is None:
            mean = torch.zeros(U.shape[:-1], dtype=U.dtype)
            return mean, torch.full_like(mean, self._setup.prior_variance)
        with torch.no_grad():
            return self._model.predict(U)

    def predict_labels(self, X: Any, *, method: str = "mean") -> Tensor:
        """Predicted labels (long) of ``n x d`` actions in user units
        (:func:`~roial_torch.loop.validation.predict_labels`: ``"mean"``, the default, minimises
        the expected absolute error of the noiseless label; ``"median"``, ``"predictive"``)."""
        U = self._unit(X)
        ctx = self._context(self.num_trials)
        flat = U.reshape(-1, self.space.dim)
        out = [
            predict_labels(self._model, c, method=method, likelihood=ctx.ordinal_likelihood,
                           prior_variance=ctx.prior_variance)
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
        if self._model is None or self.roi_lambda is None:
            return torch.ones(U.shape[:-1], dtype=torch.bool)
        return region_of_interest(self._model, U, self.roi_lambda)

    # ------------------------------------------------------------------ validation
    def suggest_validation(self, num_actions: int | None = None) -> list[Suggestion]:
        """The validation plan of the current model (the strategy's validation step, else a
        :class:`~roial_torch.loop.strategy.ValidationStep` of ``validation_trials``)."""
        step = self.strategy.validation_step() or ValidationStep(self.settings.validation_trials)
        return step.plan(self._context(self.num_trials), num_actions)

    def validation_report(self) -> ValidationReport:
        """Confusion matrix of reported (rows) versus predicted (columns) validation labels."""
        return validation_report(self.trials, self.num_categories, self.category_names)
