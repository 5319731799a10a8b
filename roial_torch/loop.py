r"""The ROIAL loop (Algorithm 1 of the paper) as an ask/tell object: :class:`ROIAL`.

One trial is ``suggest()`` (which action to try next) followed by ``observe(action,
ordinal=..., preference=...)`` (what the participant said). The loop:

1. The first action is drawn at random (from a generator seeded by ``seed`` and the trial
   number); it can only receive an ordinal label.
2. Every later action maximises the information gain
   (:class:`~roial_torch.acquisition.ROIInformationGain`) about the latent utility from the
   ordinal label of the action and the preference between it and the previous action,
   over the candidates: the whole finite action space when that is affordable (at most
   ``max_candidates`` actions; the default), otherwise a random subset of ``M`` unsampled
   actions plus every sampled one (the paper's device). Only candidates inside the region
   of interest :math:`\mu + \lambda\sigma > b_1` are eligible; when none is, all
   candidates are scored and the result says so (``roi_fallback=True``).
   Continuous (box) spaces score seeded random points plus the sampled actions, then polish
   the best ones with ``botorch.optim.optimize_acqf`` and keep the result only if it is
   in the ROI and better.
3. Answers update the model warm-started (``condition_on_feedback``). A repeated action
   reuses its datapoint. A declined answer (``None``) adds nothing. A preference between
   two identical actions carries no information (its likelihood ``g(0)`` is constant) and
   is recorded but not added to the model.

**Determinism.** Every random choice of trial ``i`` uses a generator seeded from
``(seed, i)``, so :meth:`ROIAL.suggest` is a pure function of the seed and the answers so
far: the same seed and the same answers give the same suggestions, and
:meth:`ROIAL.replay` (``observe`` on each stored trial in order, hyperparameter refits
included) rebuilds exactly the model an uninterrupted run had.

**Validation phase** (the paper's exoskeleton study). With ``training_trials`` set, the
trials after the first ``training_trials`` form the validation phase: the model is frozen
(validation answers are recorded but do not update it), :meth:`suggest` returns the actions
of :meth:`suggest_validation` in turn (at least ``per_category`` actions predicted in each
category but the lowest, the rest at random among actions not predicted in the lowest;
never an action tried in training), and :meth:`validation_report` compares predicted with
reported labels. The *predicted label* of an action is the category containing its
posterior mean utility (``method="mean"``, the default of :meth:`predict_labels`);
``method="predictive"`` takes the argmax of the posterior predictive over categories.

Coordinates: the public API takes and returns actions in the space's user units; the model
lives on the unit cube (``space.normalize``). Lengthscales given in user units are divided
by each parameter's range.

Example:
    >>> from roial_torch.spaces import unit_grid
    >>> loop = ROIAL(unit_grid(2, 20), roi_lambda=-0.45, seed=0)
    >>> s = loop.suggest()
    >>> loop.observe(s.action, ordinal=2)
    >>> s = loop.suggest()
    >>> loop.observe(s.action, ordinal=3, preference="better")
"""

from __future__ import annotations

import hashlib
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from roial_torch.acquisition import ROIInformationGain, region_of_interest
from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.models import OrdinalPreferenceGP, default_covar_module
from roial_torch.spaces import ActionSpace

__all__ = ["ROIAL", "SuggestionResult", "TrialRecord", "ValidationReport"]

#: The paper's 3-D simulation likelihood (5 categories).
DEFAULT_THRESHOLDS = (-0.5, -0.1, 0.3, 0.7)
#: Largest finite space scored exhaustively when ``subset_size`` is ``None``/``"all"``.
DEFAULT_MAX_CANDIDATES = 50_000
#: Candidates per acquisition call.
SCORE_CHUNK_SIZE = 8192
PREFERENCES = ("better", "worse")
FEEDBACK_KINDS = ("ordinal", "preference")


@dataclass(frozen=True)
class SuggestionResult:
    """What :meth:`ROIAL.suggest` proposes.

    Attributes:
        action: ``d`` action in user units (float64).
        trial_index: The trial this is for (0-based).
        kind: ``"random"`` (first trial), ``"acquisition"`` or ``"validation"``.
        acquisition_value: Information gain of the action in nats (``None`` for random and
            validation suggestions).
        roi_fallback: ``True`` when no candidate was inside the region of interest and all
            candidates were scored instead.
        num_candidates: Number of candidates scored.
        num_in_roi: Number of candidates inside the ROI (``None`` when no ROI was computed).
        index: Index of the action in a finite space's ``candidates()`` (else ``None``).
        predicted_label: For validation suggestions, the predicted category.
    """

    action: Tensor
    trial_index: int
    kind: str
    acquisition_value: float | None = None
    roi_fallback: bool = False
    num_candidates: int = 0
    num_in_roi: int | None = None
    index: int | None = None
    predicted_label: int | None = None

    def to_metadata(self) -> dict[str, Any]:
        """JSON-serialisable description (stored with the trial by the CLI)."""
        return {
            "trial_index": self.trial_index,
            "kind": self.kind,
            "acquisition_value": self.acquisition_value,
            "roi_fallback": self.roi_fallback,
            "num_candidates": self.num_candidates,
            "num_in_roi": self.num_in_roi,
            "index": self.index,
            "predicted_label": self.predicted_label,
        }


@dataclass(frozen=True)
class TrialRecord:
    """One observed trial as the loop holds it.

    Attributes:
        action: ``d`` action in user units.
        label: Ordinal label, ``None`` if declined.
        preference: ``"better"``/``"worse"`` than the previous action, ``None`` if declined.
        phase: ``"training"`` or ``"validation"``.
        datapoint: Index of the action among the model's datapoints (training trials).
        predicted_label: Label predicted by the (frozen) model, for validation trials.
    """

    action: Tensor
    label: int | None
    preference: str | None
    phase: str
    datapoint: int | None = None
    predicted_label: int | None = None


@dataclass(frozen=True)
class ValidationReport:
    """Predicted versus reported labels over the labelled validation trials.

    Attributes:
        confusion: ``r x r`` long tensor; ``confusion[reported, predicted]`` counts trials
            (columns are predicted categories, as in the paper's figure).
        accuracy: Fraction of trials whose reported label equals the predicted one
            (``nan`` with no labelled validation trial).
        within_one: Fraction with ``|reported - predicted| <= 1``.
        mean_absolute_error: Mean ``|reported - predicted|``.
        num_trials: Number of labelled validation trials counted.
        category_names: The ``r`` category names (label 0 first), if known.
    """

    confusion: Tensor
    accuracy: float
    within_one: float
    mean_absolute_error: float
    num_trials: int
    category_names: tuple[str, ...] | None = None

    @property
    def roi_confusion(self) -> Tensor:
        """``2 x 2`` counts of region of avoidance (label 0) vs interest (the rest).

        ``[[reported ROA & predicted ROA, reported ROA & predicted ROI],
        [reported ROI & predicted ROA, reported ROI & predicted ROI]]`` (the block the
        paper outlines in its confusion matrices).
        """
        c = self.confusion
        return torch.stack(
            [
                torch.stack([c[0, 0], c[0, 1:].sum()]),
                torch.stack([c[1:, 0].sum(), c[1:, 1:].sum()]),
            ]
        )

    def format(self) -> str:
        """A plain-text table (rows: reported, columns: predicted)."""
        r = self.confusion.shape[0]
        names = self.category_names or tuple(str(i) for i in range(r))
        w = max(8, *(len(n) for n in names)) + 1
        lines = ["reported \\ predicted".ljust(w + 2) + "".join(n.rjust(w) for n in names)]
        for i in range(r):
            lines.append(names[i].ljust(w + 2) + "".join(str(int(v)).rjust(w) for v in self.confusion[i]))
        lines.append(
            f"accuracy {self.accuracy:.2f}, within one category {self.within_one:.2f}, "
            f"mean |error| {self.mean_absolute_error:.2f} over {self.num_trials} trials"
        )
        return "\n".join(lines)


def _derived_seed(seed: int, *parts: Any) -> int:
    text = ":".join(str(p) for p in (seed, *parts))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") & ((1 << 63) - 1)


def _generator(seed: int, *parts: Any) -> torch.Generator:
    g = torch.Generator()
    g.manual_seed(_derived_seed(seed, *parts))
    return g


class ROIAL:
    r"""Region of Interest Active Learning over an action space, ask/tell style.

    Args:
        space: The action space (:mod:`roial_torch.spaces`).
        thresholds: Model thresholds ``b_1 < ... < b_{r-1}`` (ignored when
            ``ordinal_likelihood`` is given). Default: the paper's 3-D simulation values.
        ordinal_noise: ``c_o`` (default 0.1).
        preference_noise: ``c_p`` (default 0.02).
        link: ``"logit"`` or ``"probit"``.
        ordinal_likelihood: An :class:`~roial_torch.likelihoods.OrdinalLikelihood` instead
            of the three arguments above.
        preference_likelihood: A :class:`~roial_torch.likelihoods.PreferenceLikelihood`.
        covar_module: Kernel on the unit cube; default squared exponential (ARD) with
            ``lengthscales`` and ``outputscale``.
        lengthscales: One lengthscale per parameter in user units, or one number: a
            fraction of every parameter's range, i.e. a unit-cube lengthscale (default 0.2).
        outputscale: Kernel outputscale (default 1).
        utility_noise: White variance on the prior at the datapoints (default 1e-4; must be
            positive: the model refuses anything else).
        roi_lambda: ``lambda`` of the ROI ``mu + lambda sigma > b_1``; ``None`` disables the ROI.
        subset_size: ``None`` or ``"all"``: every action of a finite space with at most
            ``max_candidates`` actions (else ``max_candidates`` random unsampled ones); an int
            ``M``: ``M`` random unsampled actions plus the sampled ones. For a box space, the
            number of random points scored (default 1024).
        seed: Seed of every random choice.
        refit_every: Refit the hyperparameters (``roial_torch.mlls.fit_hyperparameters``)
            after every ``k``-th training trial; ``None``: never.
        refit_options: Keyword arguments for ``fit_hyperparameters``.
        feedback: Feedback the acquisition expects, a subset of ``("ordinal", "preference")``.
        training_trials: Number of training trials; later trials are validation trials
            (``None``: no validation phase).
        validation_trials: Size of the validation plan (default 10).
        category_names: Optional names of the ``r`` categories (accepted by ``observe``).
        max_candidates: See ``subset_size``.
        method: ``"roial"`` (default) or ``"random"`` (uniformly random actions, the
            baseline; still one label and preference per trial).
    """

    def __init__(
        self,
        space: ActionSpace,
        *,
        thresholds: Sequence[float] | None = None,
        ordinal_noise: float = 0.1,
        preference_noise: float = 0.02,
        link: str = "logit",
        ordinal_likelihood: OrdinalLikelihood | None = None,
        preference_likelihood: PreferenceLikelihood | None = None,
        covar_module: Any = None,
        lengthscales: float | Sequence[float] | None = None,
        outputscale: float = 1.0,
        utility_noise: float = 1e-4,
        roi_lambda: float | None = -0.45,
        subset_size: int | str | None = None,
        seed: int = 0,
        refit_every: int | None = None,
        refit_options: Mapping[str, Any] | None = None,
        feedback: Sequence[str] = FEEDBACK_KINDS,
        training_trials: int | None = None,
        validation_trials: int = 10,
        category_names: Sequence[str] | None = None,
        max_candidates: int = DEFAULT_MAX_CANDIDATES,
        method: str = "roial",
    ) -> None:
        if not isinstance(space, ActionSpace):
            raise TypeError(f"space must be an ActionSpace, got {type(space).__name__}.")
        self.space = space
        self.dtype = torch.float64
        if ordinal_likelihood is None:
            b = torch.tensor(DEFAULT_THRESHOLDS if thresholds is None else list(thresholds), dtype=self.dtype)
            ordinal_likelihood = OrdinalLikelihood(b, torch.tensor(float(ordinal_noise), dtype=self.dtype), link=link)
        if preference_likelihood is None:
            preference_likelihood = PreferenceLikelihood(torch.tensor(float(preference_noise), dtype=self.dtype), link=link)
        self._ordinal_likelihood = ordinal_likelihood
        self._preference_likelihood = preference_likelihood
        self.num_categories = int(ordinal_likelihood.num_categories)
        if covar_module is None:
            covar_module = default_covar_module(space.dim, dtype=self.dtype)
            rng = (space.bounds[1] - space.bounds[0]).to(self.dtype)
            if lengthscales is None:
                ls = torch.full((space.dim,), 0.2, dtype=self.dtype)
            else:
                ls = torch.as_tensor(lengthscales, dtype=self.dtype).reshape(-1)
                if ls.numel() == 1:
                    ls = ls.expand(space.dim) * rng
                elif ls.numel() != space.dim:
                    raise ValueError(f"lengthscales needs {space.dim} values (one per parameter), got {ls.numel()}.")
                ls = ls / rng
            if not bool((ls > 0).all()):
                raise ValueError(f"lengthscales must be > 0, got {ls.tolist()}.")
            covar_module.base_kernel.lengthscale = ls.reshape(1, -1)
            covar_module.outputscale = torch.tensor(float(outputscale), dtype=self.dtype)
        self._covar_module = covar_module
        self.utility_noise = float(utility_noise)
        if not self.utility_noise > 0 or self.utility_noise == float("inf"):
            raise ValueError(f"utility_noise must be a finite positive number, got {utility_noise!r}.")
        self.roi_lambda = None if roi_lambda is None else float(roi_lambda)
        if not (subset_size is None or subset_size == "all" or (isinstance(subset_size, int) and subset_size >= 1)):
            raise ValueError(f"subset_size must be None, 'all' or a positive int, got {subset_size!r}.")
        self.subset_size = subset_size
        self.seed = int(seed)
        if refit_every is not None and (not isinstance(refit_every, int) or refit_every < 1):
            raise ValueError(f"refit_every must be a positive int or None, got {refit_every!r}.")
        self.refit_every = refit_every
        self.refit_options = dict(refit_options or {})
        feedback = tuple(feedback)
        if not feedback or any(f not in FEEDBACK_KINDS for f in feedback):
            raise ValueError(f"feedback must be a non-empty subset of {FEEDBACK_KINDS}, got {feedback!r}.")
        self.feedback = feedback
        self.training_trials = training_trials
        self.validation_trials = int(validation_trials)
        if category_names is not None:
            category_names = tuple(category_names)
            if len(category_names) != self.num_categories:
                raise ValueError(f"{self.num_categories} categories, but {len(category_names)} category names.")
        self.category_names = category_names
        self.max_candidates = int(max_candidates)
        if method not in ("roial", "random"):
            raise ValueError(f"method must be 'roial' or 'random', got {method!r}.")
        self.method = method

        self._model: OrdinalPreferenceGP | None = None
        self._datapoints: list[Tensor] = []  # unit-cube rows
        self._finite_index: dict[int, int] = {}  # space index -> datapoint index
        self.trials: list[TrialRecord] = []
        self.refits: list[dict[str, Any]] = []
        self._validation_plan: list[tuple[Tensor, int]] | None = None
        if space.is_finite:
            self._unit_candidates = space.normalize(space.candidates()).to(self.dtype)
        else:
            self._unit_candidates = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, config: Any, **overrides: Any) -> ROIAL:
        """A loop with a :class:`~roial_torch.studies.StudyConfig`'s settings.

        The config's lengthscales are in user units; ``subset_size="all"`` scores the whole
        space. ``overrides`` replace any keyword argument.
        """
        kwargs: dict[str, Any] = dict(
            thresholds=config.thresholds,
            ordinal_noise=config.ordinal_noise,
            preference_noise=config.preference_noise,
            link=config.link,
            lengthscales=config.lengthscales,
            outputscale=config.outputscale,
            utility_noise=config.utility_noise,
            roi_lambda=config.roi_lambda,
            subset_size=config.subset_size,
            seed=config.seed,
            refit_every=config.refit_every,
            training_trials=config.training_trials,
            validation_trials=config.validation_trials,
            category_names=config.category_names,
        )
        kwargs.update(overrides)
        return cls(config.space, **kwargs)

    def replay(self, trials: Iterable[Any]) -> ROIAL:
        """Observe stored trials in order (``Trial`` objects, ``TrialRecord``\\ s, mappings
        with ``action``/``label``/``preference``, or ``(action, label, preference)`` tuples).

        Returns ``self``. On a fresh loop this rebuilds exactly the model of the run that
        produced the trials (same seed and settings).
        """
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
    def model(self) -> OrdinalPreferenceGP | None:
        """The current :class:`~roial_torch.models.OrdinalPreferenceGP` (``None`` before any trial)."""
        return self._model

    @property
    def num_trials(self) -> int:
        return len(self.trials)

    @property
    def num_training_trials(self) -> int:
        return sum(t.phase == "training" for t in self.trials)

    def phase_of(self, trial_index: int) -> str:
        if self.training_trials is None or trial_index < self.training_trials:
            return "training"
        return "validation"

    @property
    def phase(self) -> str:
        """Phase of the next trial."""
        return self.phase_of(self.num_trials)

    @property
    def thresholds(self) -> Tensor:
        """The model's current thresholds (after any refit)."""
        lik = self._model.ordinal_likelihood if self._model is not None else self._ordinal_likelihood
        return lik.thresholds.detach().clone()

    def _check_action(self, action: Any) -> tuple[Tensor, Tensor, int | None]:
        x = self.space._as_tensor(action).to(self.dtype)
        if x.ndim != 1:
            raise ValueError(f"action must be a single action of {self.space.dim} values, got shape {tuple(x.shape)}.")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"action must be finite, got {x.tolist()}.")
        idx = None
        if self.space.is_finite:
            idx = int(self.space.index(x))
            x = self.space.candidates()[idx].to(self.dtype)
            u = self._unit_candidates[idx]
        else:
            if not self.space.contains(x):
                raise ValueError(f"action ({self.space.format(x)}) is outside the space.")
            u = self.space.normalize(x).to(self.dtype)
        return x, u, idx

    def _check_label(self, ordinal: Any) -> int | None:
        if ordinal is None:
            return None
        if isinstance(ordinal, str):
            if self.category_names is not None and ordinal in self.category_names:
                return self.category_names.index(ordinal)
            raise ValueError(f"label {ordinal!r} is not a category name; categories: {self.category_names}.")
        if isinstance(ordinal, bool):
            raise ValueError(f"label must be an int 0..{self.num_categories - 1}, got {ordinal!r}.")
        if torch.is_tensor(ordinal):
            ordinal = ordinal.item()
        if isinstance(ordinal, float) and ordinal.is_integer():
            ordinal = int(ordinal)
        if not isinstance(ordinal, int) or not 0 <= ordinal < self.num_categories:
            raise ValueError(f"label must be an int 0..{self.num_categories - 1} or a category name, got {ordinal!r}.")
        return ordinal

    def _datapoint_of(self, u: Tensor, idx: int | None) -> int | None:
        if idx is not None:
            return self._finite_index.get(idx)
        for j, p in enumerate(self._datapoints):
            if torch.equal(p, u):
                return j
        return None

    # ------------------------------------------------------------------ tell
    def observe(
        self,
        action: Any,
        ordinal: int | str | None = None,
        preference: str | None = None,
        *,
        phase: str | None = None,
    ) -> TrialRecord:
        r"""Record the answers for ``action`` (the trial after the last observed one).

        Args:
            action: ``d`` values in user units (in a finite space, one of its actions).
            ordinal: Label ``0..r-1`` or a category name; ``None`` if declined.
            preference: ``"better"`` / ``"worse"``: ``action`` compared with the previous
                trial's action; ``None`` if declined (always for the first trial).
            phase: ``"training"``/``"validation"``; default from ``training_trials``.

        Training answers update the model (warm-started), validation answers do not.

        Returns:
            The :class:`TrialRecord`.
        """
        x, u, idx = self._check_action(action)
        label = self._check_label(ordinal)
        if preference is not None and preference not in PREFERENCES:
            raise ValueError(f"preference must be 'better', 'worse' or None (declined), got {preference!r}.")
        if preference is not None and not self.trials:
            raise ValueError("the first trial has no previous action: its preference must be None.")
        if phase is None:
            phase = self.phase_of(self.num_trials)
        if phase not in ("training", "validation"):
            raise ValueError(f"phase must be 'training' or 'validation', got {phase!r}.")
        if phase == "training" and any(t.phase == "validation" for t in self.trials):
            raise ValueError("a training trial cannot follow a validation trial.")
        if phase == "validation":
            pred = None
            if self._model is not None:
                pred = int(self._predict_labels_unit(u.unsqueeze(0))[0])
            rec = TrialRecord(x, label, preference, phase, predicted_label=pred)
            self.trials.append(rec)
            return rec

        j = self._datapoint_of(u, idx)
        new_point = j is None
        if new_point:
            j = len(self._datapoints)
        ord_idx = [j] if label is not None else []
        ord_lab = [label] if label is not None else []
        comps: list[list[int]] = []
        if preference is not None:
            prev = self.trials[-1]
            pj = prev.datapoint
            if pj is None:  # previous trial was a validation trial (not reachable in training)
                raise ValueError("the previous trial is not a training trial; no preference can be recorded.")
            if pj != j:  # identical actions: constant likelihood, nothing to add
                comps.append([j, pj] if preference == "better" else [pj, j])
        self._update_model(u if new_point else None, ord_idx, ord_lab, comps)
        if new_point:
            self._datapoints.append(u)
            if idx is not None:
                self._finite_index[idx] = j
        rec = TrialRecord(x, label, preference, phase, datapoint=j)
        self.trials.append(rec)
        self._validation_plan = None
        if self.refit_every is not None and self.num_training_trials % self.refit_every == 0:
            self._scheduled_refit()
        return rec

    def _scheduled_refit(self) -> None:
        """A refit on the ``refit_every`` schedule: a failed fit must not stop the study.

        ``fit_hyperparameters`` restores the starting values when it fails; the failure is
        recorded in :attr:`refits` and warned about, and the loop goes on with the previous
        hyperparameters (a replay of the same trials fails, and goes on, identically).
        """
        from botorch.exceptions.errors import ModelFittingError

        try:
            self.refit()
        except (ModelFittingError, RuntimeError) as err:
            self.refits.append({"after_trial": self.num_trials - 1, "failed": str(err)})
            warnings.warn(
                f"Hyperparameter refit after trial {self.num_trials} failed; keeping the previous "
                f"hyperparameters. {err}",
                RuntimeWarning,
                stacklevel=3,
            )

    def _update_model(self, new_u: Tensor | None, ord_idx, ord_lab, comps) -> None:
        kw = dict(
            ordinal_indices=torch.tensor(ord_idx, dtype=torch.long),
            ordinal_labels=torch.tensor(ord_lab, dtype=torch.long),
            comparisons=torch.tensor(comps, dtype=torch.long).reshape(-1, 2),
        )
        if self._model is None:
            self._model = OrdinalPreferenceGP(
                new_u.unsqueeze(0),
                ordinal_likelihood=self._ordinal_likelihood,
                preference_likelihood=self._preference_likelihood,
                covar_module=self._covar_module,
                utility_noise=self.utility_noise,
                **kw,
            )
        else:
            self._model = self._model.condition_on_feedback(
                datapoints=None if new_u is None else new_u.unsqueeze(0), **kw
            )

    def refit(self) -> dict[str, Any]:
        """Refit the hyperparameters now (``roial_torch.mlls.fit_hyperparameters``)."""
        if self._model is None:
            raise RuntimeError("no data yet: nothing to refit.")
        try:
            from roial_torch.mlls import fit_hyperparameters
        except ImportError as e:  # pragma: no cover - depends on the mlls layer
            raise RuntimeError("roial_torch.mlls.fit_hyperparameters is not available") from e
        values = fit_hyperparameters(self._model, **self.refit_options)
        entry = {"after_trial": self.num_trials - 1, "values": _plain(values)}
        self.refits.append(entry)
        return entry

    # ------------------------------------------------------------------ ask
    def suggest(self) -> SuggestionResult:
        """The action for the next trial (a pure function of the seed and the answers so far)."""
        n = self.num_trials
        if self.phase_of(n) == "validation":
            return self._suggest_validation_trial(n)
        if self._model is None or self.method == "random":
            return self._random_suggestion(n)
        return self._acquisition_suggestion(n)

    def _random_suggestion(self, n: int) -> SuggestionResult:
        x = self.space.sample(1, generator=_generator(self.seed, "random", n))[0].to(self.dtype)
        idx = int(self.space.index(x)) if self.space.is_finite else None
        return SuggestionResult(x, n, "random", index=idx, num_candidates=0)

    def _candidates(self, n: int) -> tuple[Tensor, Tensor | None]:
        """Unit-cube candidates and, for finite spaces, their indices in the space."""
        g = _generator(self.seed, "candidates", n)
        data_u = torch.stack(self._datapoints) if self._datapoints else None
        if self.space.is_finite:
            N = self._unit_candidates.shape[0]
            M = self.subset_size
            if M is None or M == "all":
                if N <= self.max_candidates:
                    return self._unit_candidates, torch.arange(N)
                M = self.max_candidates
            sampled = torch.tensor(sorted(self._finite_index), dtype=torch.long)
            free = torch.ones(N, dtype=torch.bool)
            free[sampled] = False
            free_idx = free.nonzero().flatten()
            pick = free_idx[torch.randperm(free_idx.numel(), generator=g)[: min(int(M), free_idx.numel())]]
            idx = torch.cat([pick, sampled])
            return self._unit_candidates[idx], idx
        M = 1024 if self.subset_size in (None, "all") else int(self.subset_size)
        U = torch.rand(M, self.space.dim, generator=g, dtype=self.dtype)
        if data_u is not None:
            U = torch.cat([U, data_u])
        return U, None

    def _previous_unit(self) -> Tensor | None:
        if not self.trials or self.trials[-1].datapoint is None:
            return None
        return self._datapoints[self.trials[-1].datapoint]

    def _acquisition(self, roi: bool) -> ROIInformationGain:
        prev = self._previous_unit()
        return ROIInformationGain(
            self._model,
            previous_X=None if prev is None else prev.unsqueeze(0),
            roi_lambda=self.roi_lambda if roi else None,
            feedback=self.feedback,
        )

    def _score(self, acq: ROIInformationGain, U: Tensor) -> Tensor:
        """Information gain of ``U`` (``m x d``, unit cube), ``m`` nats, scored in chunks."""
        with torch.no_grad():
            return torch.cat([acq(c.unsqueeze(-2)) for c in U.split(SCORE_CHUNK_SIZE)])

    def _acquisition_suggestion(self, n: int) -> SuggestionResult:
        U, idx = self._candidates(n)
        if self.space.is_finite:
            return self._discrete_suggestion(n, U, idx)
        num_in_roi = None
        fallback = False
        eligible = torch.arange(U.shape[0])
        if self.roi_lambda is not None:
            mask = region_of_interest(self._model, U, self.roi_lambda)
            num_in_roi = int(mask.sum())
            if num_in_roi == 0:
                fallback = True
            else:
                eligible = mask.nonzero().flatten()
        values = self._score(self._acquisition(roi=False), U[eligible])
        best = int(torch.argmax(values))
        value = float(values[best])
        u = U[eligible[best]]
        u, value = self._polish(self._acquisition(roi=False), U[eligible], values, u, value, fallback)
        x = self.space.unnormalize(u)
        return SuggestionResult(x, n, "acquisition", value, fallback, int(eligible.numel()), num_in_roi)

    def _discrete_suggestion(self, n: int, U: Tensor, idx: Tensor) -> SuggestionResult:
        """Exact maximiser of the information gain over finite candidates, ROI first."""
        acq = self._acquisition(roi=self.roi_lambda is not None)
        best, value, num_in_roi = acq.maximize(U)
        fallback = best is None
        if fallback:  # no candidate inside the ROI: all candidates, reported
            best, value, _ = self._acquisition(roi=False).maximize(U)
        scored = U.shape[0] if fallback else num_in_roi
        i = int(idx[best])
        x = self.space.candidates()[i].to(self.dtype)
        roi_count = num_in_roi if self.roi_lambda is not None else None
        return SuggestionResult(x, n, "acquisition", value, fallback, scored, roi_count, index=i)

    def _polish(self, acq, U, values, u, value, fallback, num_starts: int = 4) -> tuple[Tensor, float]:
        """Local L-BFGS-B refinement of the best discrete candidates (box spaces)."""
        try:
            from botorch.optim import optimize_acqf

            if self.roi_lambda is not None and not fallback:
                acq = ROIInformationGain(
                    self._model,
                    previous_X=acq.previous_X,
                    roi_lambda=self.roi_lambda,
                    roi_penalty="soft",
                    feedback=self.feedback,
                )
            starts = U[values.topk(min(num_starts, U.shape[0])).indices].unsqueeze(-2)
            bounds = torch.stack([torch.zeros(self.space.dim), torch.ones(self.space.dim)]).to(U)
            cand, val = optimize_acqf(
                acq, bounds=bounds, q=1, num_restarts=starts.shape[0], batch_initial_conditions=starts,
                options={"maxiter": 50},
            )
            cand = cand.reshape(-1).detach()
            val = float(self._score(self._acquisition(roi=False), cand.unsqueeze(0))[0])
            inside = fallback or self.roi_lambda is None or bool(
                region_of_interest(self._model, cand.unsqueeze(0), self.roi_lambda)[0]
            )
            if inside and math.isfinite(val) and val > value:
                return cand, val
        except Exception:  # the discrete best stands if polishing fails
            pass
        return u, value

    # ------------------------------------------------------------------ prediction
    def _predict_labels_unit(self, U: Tensor, method: str = "mean") -> Tensor:
        if self._model is None:
            mean = torch.zeros(U.shape[0], dtype=self.dtype)
            var = torch.full_like(mean, float(self._covar_module.outputscale))
        else:
            with torch.no_grad():
                mean, var = self._model.predict(U)
        b = self.thresholds
        if method == "mean":
            return torch.bucketize(mean.contiguous(), b.contiguous(), right=True)
        if method == "predictive":
            from gpytorch.distributions import MultivariateNormal

            lik = self._model.ordinal_likelihood if self._model is not None else self._ordinal_likelihood
            with torch.no_grad():
                probs = lik.marginal(MultivariateNormal(mean, torch.diag_embed(var.clamp_min(1e-12)))).probs
            return probs.argmax(-1)
        raise ValueError(f"method must be 'mean' or 'predictive', got {method!r}.")

    def predict(self, X: Any) -> tuple[Tensor, Tensor]:
        """Posterior mean and variance of the utility at ``n x d`` actions (user units)."""
        U = self.space.normalize(X).to(self.dtype)
        if self._model is None:
            mean = torch.zeros(U.shape[:-1], dtype=self.dtype)
            return mean, torch.full_like(mean, float(self._covar_module.outputscale))
        with torch.no_grad():
            return self._model.predict(U)

    def predict_labels(self, X: Any, *, method: str = "mean") -> Tensor:
        """Predicted labels (long) of ``n x d`` actions in user units.

        ``method="mean"``: the category containing the posterior mean utility;
        ``"predictive"``: the argmax over categories of the posterior predictive
        :math:`P(y) = E_f P(y \\mid f)`.
        """
        U = self.space.normalize(X).to(self.dtype)
        flat = U.reshape(-1, self.space.dim)
        out = torch.cat([self._predict_labels_unit(c, method) for c in flat.split(SCORE_CHUNK_SIZE)])
        return out.reshape(U.shape[:-1])

    def roi_mask(self, X: Any | None = None) -> Tensor:
        """Whether actions (default: every action of a finite space) are in the current ROI."""
        if X is None:
            if not self.space.is_finite:
                raise TypeError("roi_mask() without X needs a finite space.")
            U = self._unit_candidates
        else:
            U = self.space.normalize(X).to(self.dtype)
        if self._model is None or self.roi_lambda is None:
            return torch.ones(U.shape[:-1], dtype=torch.bool)
        return region_of_interest(self._model, U, self.roi_lambda)

    # ------------------------------------------------------------------ validation
    def suggest_validation(self, num_actions: int | None = None, *, per_category: int = 2) -> list[SuggestionResult]:
        r"""The validation plan: actions to label with the trained model frozen.

        At least ``per_category`` actions predicted in each category except the lowest
        (fewer where the space has fewer), the rest drawn at random among the actions not
        predicted in the lowest category; never an action tried in training; in random order.
        Deterministic given the seed and the training answers. Continuous spaces draw from
        4,096 seeded random points.

        Args:
            num_actions: Plan length (default ``validation_trials``).
            per_category: Actions per non-avoided predicted category.
        """
        num = self.validation_trials if num_actions is None else int(num_actions)
        plan = self._plan(num, per_category)
        start = self.training_trials if self.training_trials is not None else self.num_training_trials
        return [
            SuggestionResult(
                self.space.unnormalize(u) if not self.space.is_finite else self.space.candidates()[i],
                start + k,
                "validation",
                index=i if self.space.is_finite else None,
                predicted_label=lab,
            )
            for k, (u, i, lab) in enumerate(plan)
        ]

    def _plan(self, num: int, per_category: int) -> list[tuple[Tensor, int, int]]:
        key = (num, per_category, self.num_training_trials)
        if self._validation_plan is not None and self._validation_plan[0] == key:
            return self._validation_plan[1]
        g = _generator(self.seed, "validation", self.num_training_trials)
        if self.space.is_finite:
            U = self._unit_candidates
            keep = torch.ones(U.shape[0], dtype=torch.bool)
            if self._finite_index:
                keep[torch.tensor(sorted(self._finite_index))] = False
            pool = keep.nonzero().flatten()
        else:
            U = torch.rand(4096, self.space.dim, generator=g, dtype=self.dtype)
            pool = torch.arange(U.shape[0])
        labels = self._predict_labels_unit(U[pool]) if pool.numel() else torch.zeros(0, dtype=torch.long)
        chosen: list[int] = []
        for c in range(1, self.num_categories):
            members = pool[labels == c]
            members = members[torch.randperm(members.numel(), generator=g)]
            chosen.extend(members[:per_category].tolist())
        rest = pool[labels > 0]
        if rest.numel() == 0:
            rest = pool
        rest = rest[torch.randperm(rest.numel(), generator=g)].tolist()
        taken = set(chosen)
        for i in rest:
            if len(chosen) >= num:
                break
            if i not in taken:
                chosen.append(i)
                taken.add(i)
        chosen = chosen[:num] if len(chosen) > num else chosen
        order = torch.randperm(len(chosen), generator=g).tolist()
        lab_of = dict(zip(pool.tolist(), labels.tolist()))
        plan = [(U[chosen[k]], chosen[k], int(lab_of[chosen[k]])) for k in order]
        self._validation_plan = (key, plan)
        return plan

    def _suggest_validation_trial(self, n: int) -> SuggestionResult:
        done = [t for t in self.trials if t.phase == "validation"]
        plan = self.suggest_validation()
        k = len(done)
        if k < len(plan):
            s = plan[k]
            return SuggestionResult(s.action, n, "validation", index=s.index, predicted_label=s.predicted_label)
        r = self._random_suggestion(n)  # plan exhausted: random untrained action
        lab = int(self.predict_labels(r.action.unsqueeze(0))[0])
        return SuggestionResult(r.action, n, "validation", index=r.index, predicted_label=lab)

    def validation_report(self) -> ValidationReport:
        """Confusion matrix of reported (rows) versus predicted (columns) validation labels."""
        r = self.num_categories
        C = torch.zeros(r, r, dtype=torch.long)
        diffs = []
        for t in self.trials:
            if t.phase != "validation" or t.label is None or t.predicted_label is None:
                continue
            C[t.label, t.predicted_label] += 1
            diffs.append(abs(t.label - t.predicted_label))
        m = len(diffs)
        nan = float("nan")
        return ValidationReport(
            confusion=C,
            accuracy=sum(d == 0 for d in diffs) / m if m else nan,
            within_one=sum(d <= 1 for d in diffs) / m if m else nan,
            mean_absolute_error=sum(diffs) / m if m else nan,
            num_trials=m,
            category_names=self.category_names,
        )


def _plain(values: Any) -> Any:
    """Tensors to floats/lists, recursively (for logs and JSON)."""
    if torch.is_tensor(values):
        v = values.detach().cpu()
        return v.item() if v.numel() == 1 else v.tolist()
    if isinstance(values, Mapping):
        return {str(k): _plain(v) for k, v in values.items()}
    if isinstance(values, (list, tuple)):
        return [_plain(v) for v in values]
    return values
