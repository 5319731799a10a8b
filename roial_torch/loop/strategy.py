r"""Generation strategies: the explicit order "random first, then the model, then validation".

A :class:`GenerationStrategy` is a sequence of steps, each responsible for a number of
consecutive trials (as Ax's generation strategies are); the last step also takes every trial
after its count. A step is any object with ``num_trials``, ``phase`` and
``generate(context) -> Suggestion`` (:class:`GenerationStep`): it gets what it needs in a
:class:`GenerationContext` and never calls back into the loop. Built-in steps:

- :class:`RandomStep`: a uniformly random action (the paper's first trial);
- :class:`AcquisitionStep`: the maximiser of an acquisition over the candidates of the trial,
  restricted to the region of interest (any acquisition, see
  :mod:`roial_torch.acquisition.factory`), with the fallback to all candidates reported when
  no candidate is inside it; on a box the best random candidate is refined by L-BFGS-B;
- :class:`ValidationStep`: the validation plan of the frozen model
  (:mod:`roial_torch.loop.validation`).

:func:`roial_strategy` builds the paper's order: one random trial, the acquisition for the
rest of the training trials, then validation when ``training_trials`` is given.

Example:
    >>> strategy = GenerationStrategy([RandomStep(3), AcquisitionStep("roi-uncertainty", num_trials=10),
    ...                                AcquisitionStep("roial")])
    >>> loop = ROIAL(space, strategy=strategy)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import torch
from torch import Tensor

from roial_torch.acquisition.factory import AcquisitionContext, AcquisitionSpec, resolve_acquisition
from roial_torch.acquisition.region_of_interest import RegionOfInterest
from roial_torch.checks import as_integer, check_integer
from roial_torch.loop.candidates import (
    DEFAULT_BLOCK_SIZE,
    DEFAULT_MAX_CANDIDATES,
    box_candidates,
    finite_candidate_indices,
    reference_indices,
    reference_points,
)
from roial_torch.loop.history import TrialHistory
from roial_torch.loop.seeds import derived_seed, generator
from roial_torch.loop.validation import predict_labels, validation_plan
from roial_torch.optim import BoxChoice, DiscreteChoice, maximize_discrete, maximize_discrete_blocks, maximize_on_box
from roial_torch.presets import Preset
from roial_torch.spaces import ActionSpace
from roial_torch.vocabulary import FeedbackKind, Phase, Suggestion

__all__ = [
    "AcquisitionStep",
    "GenerationContext",
    "GenerationStep",
    "GenerationStrategy",
    "RandomStep",
    "ValidationStep",
    "roial_strategy",
]


@dataclass(frozen=True)
class GenerationContext:
    """What a generation step may use to propose trial ``trial_index`` (read-only).

    Attributes:
        space: The action space (suggestions are in its user units).
        model: The current model on the unit cube, or ``None`` before any training trial.
        history: The answered trials and the model's datapoints.
        settings: The loop's settings (ROI, subset size, ...).
        feedback: The feedback the trials ask for.
        seed: The loop's seed (derive per-purpose seeds with
            :func:`roial_torch.loop.seeds.generator`).
        trial_index: The trial to propose (from 0).
        first_trial: The first trial of the step being asked.
        training_trials: The strategy's number of training trials (``None``: open-ended).
        ordinal_likelihood: The likelihood the model has or will have (its thresholds
            predict labels before the first datapoint).
        prior_variance: The prior variance of the utility (predictions without a model).
        cache: A dict the loop clears whenever its model changes, for a step's expensive
            model-dependent results (the validation plan).
        prediction_model: The model the user sees (the loop's
            :class:`~roial_torch.presets.HyperparameterPolicy`: learned hyperparameters, possibly a
            :class:`~roial_torch.models.FullyBayesianOrdinalPreferenceGP`); ``None``: ``model``.
            The validation plan's predicted labels come from it.
    """

    space: ActionSpace
    model: Any
    history: TrialHistory
    settings: Preset
    feedback: tuple[FeedbackKind, ...]
    seed: int
    trial_index: int
    first_trial: int = 0
    training_trials: int | None = None
    ordinal_likelihood: Any = None
    prior_variance: float = 1.0
    cache: dict = field(default_factory=dict)
    prediction_model: Any = None

    def predict_labels(self, U: Tensor) -> Tensor:
        """Predicted labels (``"mean"`` method) of unit-cube actions under the model the user sees."""
        model = self.model if self.prediction_model is None else self.prediction_model
        return predict_labels(model, U, likelihood=self.ordinal_likelihood, prior_variance=self.prior_variance)


class GenerationStep(Protocol):
    """One step of a :class:`GenerationStrategy`.

    Attributes:
        num_trials: Trials this step proposes (``None``: all remaining; only the last step).
        phase: ``"training"`` or ``"validation"``: the phase of its trials.
    """

    num_trials: int | None
    phase: Phase

    def generate(self, context: GenerationContext) -> Suggestion:
        """The suggestion for ``context.trial_index``."""
        ...


def _positive_int(value: Any) -> int | None:
    """``value`` as an ``int`` if it is a positive integer (a NumPy or torch one too), else ``None``."""
    count = as_integer(value)
    return count if count is not None and count >= 1 else None


def random_suggestion(context: GenerationContext, *, phase: Phase = "training") -> Suggestion:
    """A uniformly random action of the space (seeded by the seed and the trial)."""
    n = context.trial_index
    space = context.space
    x = space.sample(1, generator=generator(context.seed, "random", n))[0].to(torch.float64)
    idx = int(space.index(x)) if space.is_finite else None
    return Suggestion(trial_index=n, action=x, phase=phase, kind="random", index=idx, num_candidates=0)


def _check_count(num_trials: Any, name: str, *, allow_none: bool) -> int | None:
    return check_integer(num_trials, name, minimum=0, optional=allow_none)


class RandomStep:
    """Uniformly random actions (the paper's first trial).

    Args:
        num_trials: How many trials.
    """

    phase: Phase = "training"

    def __init__(self, num_trials: int | None = 1) -> None:
        self.num_trials = _check_count(num_trials, "num_trials", allow_none=True)

    def generate(self, context: GenerationContext) -> Suggestion:
        return random_suggestion(context)

    def __repr__(self) -> str:
        return f"RandomStep({self.num_trials})"


class AcquisitionStep:
    r"""The maximiser of an acquisition over the trial's candidates, within the ROI.

    The step only chooses the candidates and the optimiser; the optimiser
    (:mod:`roial_torch.optim`) applies the region of interest, reports the fallback and polishes
    on a box. Candidates (:mod:`roial_torch.loop.candidates`): the whole finite space, or ``M``
    random unsampled actions plus the sampled ones, maximised by
    :func:`~roial_torch.optim.maximize_discrete`; on a box, ``M`` random points plus the
    sampled ones, maximised by :func:`~roial_torch.optim.maximize_on_box` (the best
    ``polish_starts`` of them refined by L-BFGS-B on the soft relaxation of the ROI). Without
    a model (no training answer yet) the step proposes a random action.

    **Huge finite spaces.** More than ``block_size`` finite candidates are scored block by
    block (:func:`~roial_torch.optim.maximize_discrete_blocks`): each block's actions are
    computed from their indices, their posteriors and values are held for that block only,
    and the best is kept across blocks (the information gain prunes a block by the best value
    before it). ``max_candidates=None`` with ``subset_size="all"`` scores every action of any
    finite space this way, e.g. all 10^6 of ``unit_grid(6, 10)`` in memory bounded by the
    block size. Up to ``block_size`` candidates are scored in one pass.

    The region of interest :math:`\mu + \lambda\sigma > b_1` (a
    :class:`~roial_torch.acquisition.RegionOfInterest` with ``lambda`` from the loop's
    settings) restricts the candidates of every acquisition whose spec uses it, and is passed
    to an acquisition whose value depends on it; when no candidate is inside, all candidates
    are scored with the acquisition built without the ROI, and the suggestion says so
    (``roi_fallback=True``).

    Args:
        acquisition: Anything :func:`~roial_torch.acquisition.factory.resolve_acquisition`
            accepts (default ``"roial"``, the paper's ROI information gain).
        num_trials: How many trials (``None``: the rest).
        options: Keyword arguments for an acquisition class.
        subset_size: ``"all"`` or ``M`` (default: the loop's setting).
        max_candidates: Largest finite space scored whole under ``"all"`` (a larger one gets
            ``max_candidates`` random actions plus the tried ones); ``None``: every action
            of any finite space (scored by blocks).
        block_size: Most candidates scored in one pass (a positive integer); more are
            scored block by block, which bounds the memory of a trial.
        polish_starts: Starting points of the continuous refinement on a box (0: none).
        polish_maxiter: L-BFGS-B iterations per start.

    Raises:
        ValueError: for a ``subset_size``, ``max_candidates`` or ``block_size`` out of range.
    """

    phase: Phase = "training"

    def __init__(
        self,
        acquisition: Any = "roial",
        *,
        num_trials: int | None = None,
        options: Mapping[str, Any] | None = None,
        subset_size: int | str | None = None,
        max_candidates: int | None = DEFAULT_MAX_CANDIDATES,
        block_size: int = DEFAULT_BLOCK_SIZE,
        polish_starts: int = 4,
        polish_maxiter: int = 50,
    ) -> None:
        self.spec: AcquisitionSpec = resolve_acquisition(acquisition, options=options)
        self.num_trials = _check_count(num_trials, "num_trials", allow_none=True)
        if not (subset_size is None or (isinstance(subset_size, str) and subset_size == "all")):
            if _positive_int(subset_size) is None:
                raise ValueError(f"subset_size must be None, 'all' or a positive integer, got {subset_size!r}.")
            subset_size = _positive_int(subset_size)
        self.subset_size = subset_size
        if max_candidates is not None:
            if _positive_int(max_candidates) is None:
                raise ValueError(f"max_candidates must be a positive integer or None, got {max_candidates!r}.")
            max_candidates = _positive_int(max_candidates)
        if _positive_int(block_size) is None:
            raise ValueError(f"block_size must be a positive integer, got {block_size!r}.")
        self.max_candidates = max_candidates
        self.block_size = _positive_int(block_size)
        self.polish_starts = int(polish_starts)
        self.polish_maxiter = int(polish_maxiter)

    def __repr__(self) -> str:
        return f"AcquisitionStep({self.spec.name!r}, num_trials={self.num_trials})"

    def generate(self, context: GenerationContext) -> Suggestion:
        if context.model is None:
            return random_suggestion(context)
        n = context.trial_index
        history = context.history
        subset = self.subset_size if self.subset_size is not None else context.settings.subset_size
        prev = history.previous_unit()
        actx = AcquisitionContext(
            trial_index=n,
            previous_X=None if prev is None else prev.unsqueeze(0),
            roi=self._roi(context),
            feedback=context.feedback,
            seed=derived_seed(context.seed, "acquisition", n),
            num_trials=history.num_trials,
        )
        g = generator(context.seed, "candidates", n)
        if context.space.is_finite:
            size = context.space.size
            idx = finite_candidate_indices(
                size, history.sampled_indices(), subset, g, max_candidates=self.max_candidates
            )
            reference = history.unit_candidates_at(reference_indices(size, generator(context.seed, "reference", n)))
            return self._discrete(context, actx.replace(reference_points=reference), idx)
        U = box_candidates(context.space.dim, subset, g, history.datapoint_tensor(), dtype=history.dtype)
        reference = reference_points(U, generator(context.seed, "reference", n))
        return self._box(context, actx.replace(reference_points=reference), U)

    def _roi(self, context: GenerationContext) -> RegionOfInterest | None:
        lam = context.settings.roi_lambda
        return RegionOfInterest(lam) if self.spec.uses_roi and lam is not None else None

    def _discrete(self, context: GenerationContext, actx: AcquisitionContext, idx: Tensor | None) -> Suggestion:
        """The best of the finite candidates ``idx`` (indices into the space; ``None``: all)."""
        model, roi, history = context.model, actx.roi, context.history
        num = context.space.size if idx is None else idx.numel()
        acquisition = self.spec.build(model, actx)
        kw = dict(roi=roi, model=model, fallback_acquisition=lambda: self.spec.build(model, actx.replace(roi=None)))
        if num <= self.block_size:  # one pass over the materialised candidates
            U = history.unit_candidates if idx is None else history.unit_candidates_at(idx)
            choice = maximize_discrete(acquisition, U, **kw)
        else:  # block by block: a block's actions from their indices

            def points(rows: Tensor) -> Tensor:
                return history.unit_candidates_at(rows if idx is None else idx[rows])

            choice = maximize_discrete_blocks(acquisition, points, num, block_size=self.block_size, **kw)
        if choice.index is None:
            raise RuntimeError(
                f"acquisition {self.spec.name!r} is -inf at every one of {choice.num_scored} candidates."
            )
        i = choice.index if idx is None else int(idx[choice.index])
        return self._suggestion(context, choice, context.space.candidates_at([i])[0], index=i)

    def _box(self, context: GenerationContext, actx: AcquisitionContext, U: Tensor) -> Suggestion:
        model = context.model
        choice = maximize_on_box(
            self.spec.build(model, actx.replace(roi=None)),
            U,
            bounds=torch.stack([torch.zeros(U.shape[-1]), torch.ones(U.shape[-1])]).to(U),
            roi=actx.roi,
            model=model,
            polish_acquisition=lambda: self.spec.build(model, actx),
            num_polish_starts=self.polish_starts if self.spec.differentiable else 0,
            maxiter=self.polish_maxiter,
        )
        notes = {} if choice.polish_error is None else {"polish_error": choice.polish_error}
        return self._suggestion(context, choice, context.space.unnormalize(choice.x), notes=notes)

    def _suggestion(self, context: GenerationContext, choice: DiscreteChoice | BoxChoice, action: Any,
                    **extra: Any) -> Suggestion:
        """The suggestion of the optimiser's ``choice`` (its value, ROI counts and fallback)."""
        return Suggestion(
            trial_index=context.trial_index,
            action=action,
            kind="acquisition",
            acquisition=self.spec.name,
            acquisition_value=choice.value,
            roi_fallback=choice.roi_fallback,
            num_candidates=choice.num_scored,
            num_in_roi=choice.num_in_roi,
            **extra,
        )


class ValidationStep:
    """The validation phase: the frozen model's validation plan, then random actions.

    Args:
        num_trials: Size of the validation plan (the step continues with random actions, and
            their predicted labels, if the study goes on after it).
        per_category: Actions per non-avoided predicted category in the plan.
        pool_size: Random points the plan draws from on a box.
    """

    phase: Phase = "validation"

    def __init__(self, num_trials: int = 10, *, per_category: int = 2, pool_size: int = 4096) -> None:
        self.num_trials = _check_count(num_trials, "num_trials", allow_none=False)
        self.per_category = _check_count(per_category, "per_category", allow_none=False)
        self.pool_size = int(pool_size)

    def __repr__(self) -> str:
        return f"ValidationStep({self.num_trials})"

    def plan(self, context: GenerationContext, num: int | None = None) -> list[Suggestion]:
        """The validation plan (deterministic given the seed and the training answers)."""
        num = self.num_trials if num is None else int(num)
        history = context.history
        key = ("validation-plan", num, self.per_category, history.num_training_trials)
        if key in context.cache:
            return context.cache[key]
        g = generator(context.seed, "validation", history.num_training_trials)
        space = context.space
        if space.is_finite:
            keep = torch.ones(space.size, dtype=torch.bool)
            keep[history.sampled_indices()] = False
            pool = keep.nonzero().flatten()
            # a block of actions at a time (a huge space is never listed whole)
            blocks = [pool] if pool.numel() <= DEFAULT_BLOCK_SIZE else pool.split(DEFAULT_BLOCK_SIZE)
            labels = torch.cat([context.predict_labels(history.unit_candidates_at(b)) for b in blocks]) \
                if pool.numel() else torch.zeros(0, dtype=torch.long)
        else:
            U = torch.rand(self.pool_size, space.dim, generator=g, dtype=history.dtype)
            pool = torch.arange(U.shape[0])
            labels = context.predict_labels(U[pool]) if pool.numel() else torch.zeros(0, dtype=torch.long)
        r = int(context.ordinal_likelihood.num_categories)
        start = context.training_trials if context.training_trials is not None else history.num_training_trials
        plan = [
            Suggestion(
                trial_index=start + k,
                action=space.candidates_at([i])[0] if space.is_finite else space.unnormalize(U[i]),
                phase="validation",
                kind="validation",
                index=i if space.is_finite else None,
                predicted_label=label,
            )
            for k, (i, label) in enumerate(validation_plan(labels, pool, num, self.per_category, r, g))
        ]
        context.cache[key] = plan
        return plan

    def generate(self, context: GenerationContext) -> Suggestion:
        done = sum(t.phase == "validation" for t in context.history.trials)
        plan = self.plan(context)
        n = context.trial_index
        if done < len(plan):
            s = plan[done]
            return Suggestion(
                trial_index=n, action=s.action, phase="validation", kind="validation", index=s.index,
                predicted_label=s.predicted_label,
            )
        r = random_suggestion(context, phase="validation")  # plan exhausted: a random action
        u = context.space.normalize(r.as_tensor().unsqueeze(0)).to(context.history.dtype)
        label = int(context.predict_labels(u)[0])
        return Suggestion(
            trial_index=n, action=r.action, phase="validation", kind="validation", index=r.index,
            predicted_label=label,
        )


class GenerationStrategy:
    """Steps in order, each for ``num_trials`` consecutive trials; the last one goes on after its count.

    Args:
        steps: The steps; every step but the last needs a ``num_trials``; validation steps
            come after every training step.

    Attributes:
        training_trials: The number of training trials before the first validation step
            (``None`` when the strategy has no validation step: open-ended training).
    """

    def __init__(self, steps: Sequence[GenerationStep]) -> None:
        steps = list(steps)
        if not steps:
            raise ValueError("a generation strategy needs at least one step.")
        for k, step in enumerate(steps):
            for attr in ("num_trials", "phase", "generate"):
                if not hasattr(step, attr):
                    raise TypeError(f"step {k} ({step!r}) has no {attr!r}: it is not a generation step.")
            if step.phase not in ("training", "validation"):
                raise ValueError(f"step {k} has phase {step.phase!r}; must be 'training' or 'validation'.")
            if step.num_trials is None and k < len(steps) - 1:
                raise ValueError(f"step {k} ({step!r}) has num_trials=None but is not the last step.")
        phases = [s.phase for s in steps]
        if "validation" in phases and "training" in phases[phases.index("validation"):]:
            raise ValueError(f"training steps cannot follow a validation step: {phases}.")
        self.steps = steps
        self.training_trials = (
            sum(s.num_trials for s in steps[: phases.index("validation")]) if "validation" in phases else None
        )

    def __repr__(self) -> str:
        return f"GenerationStrategy({self.steps!r})"

    def step_at(self, trial_index: int) -> tuple[GenerationStep, int]:
        """``(step, first trial of that step)`` for a trial."""
        start = 0
        for step in self.steps[:-1]:
            if trial_index < start + step.num_trials:
                return step, start
            start += step.num_trials
        return self.steps[-1], start

    def phase_of(self, trial_index: int) -> Phase:
        """The phase of a trial."""
        return self.step_at(trial_index)[0].phase

    def validation_step(self) -> GenerationStep | None:
        """The first validation step with a ``plan(context, num)`` method, if any."""
        return next((s for s in self.steps if s.phase == "validation" and hasattr(s, "plan")), None)


def roial_strategy(
    acquisition: Any = "roial",
    *,
    options: Mapping[str, Any] | None = None,
    initial_random: int = 1,
    training_trials: int | None = None,
    validation_trials: int = 10,
    subset_size: int | str | None = None,
    max_candidates: int | None = DEFAULT_MAX_CANDIDATES,
    block_size: int = DEFAULT_BLOCK_SIZE,
) -> GenerationStrategy:
    """The paper's order: ``initial_random`` random trials, the acquisition for the rest of the
    ``training_trials`` (all remaining when ``None``), then ``validation_trials`` validation trials.

    ``subset_size``, ``max_candidates`` and ``block_size`` are those of the
    :class:`AcquisitionStep`: ``roial_strategy(max_candidates=None)`` scores every action of
    a finite space of any size (by blocks of ``block_size``).

    Example:
        >>> loop = ROIAL(unit_grid(6, 10), strategy=roial_strategy(max_candidates=None))  # all 10^6

    Raises:
        ValueError: for ``training_trials < 1``, fewer training trials than random ones, or
            candidate settings out of range.
    """
    initial_random = _check_count(initial_random, "initial_random", allow_none=False)
    step = AcquisitionStep(
        acquisition, options=options, subset_size=subset_size, max_candidates=max_candidates, block_size=block_size
    )
    if training_trials is None:
        return GenerationStrategy([RandomStep(initial_random), step])
    training_trials = check_integer(training_trials, "training_trials", minimum=1, optional=True)
    if training_trials < initial_random:
        raise ValueError(f"training_trials ({training_trials}) is smaller than initial_random ({initial_random}).")
    step.num_trials = training_trials - initial_random
    return GenerationStrategy([RandomStep(initial_random), step, ValidationStep(validation_trials)])
