r"""Acquisitions as a parameter: names, ``"module:attr"`` strings, classes and factories.

Everything that chooses the next action (:class:`~roial_torch.loop.ROIAL`, a study file's
``[acquisition] name``, :class:`~roial_torch.studies.session.StudySession` through its study,
``roial simulate --acquisition``) takes an acquisition in one of these forms, and
:func:`resolve_acquisition` turns each into an :class:`AcquisitionSpec`:

- a **built-in name**: ``"roial"`` (:class:`~roial_torch.acquisition.ROIInformationGain`
  restricted to the ROI: the paper's method), ``"information-gain"`` (the same without the
  ROI), ``"roi-uncertainty"``
  (:class:`~roial_torch.acquisition.ROIUncertaintySampling`), ``"random"`` (uniformly
  random actions, :class:`~roial_torch.acquisition.RandomSelection`, no ROI), ``"roi-variance"``
  (:class:`~roial_torch.acquisition.ROIIntegratedVarianceReduction` over the trial's reference
  actions) and ``"roi-label-error"``
  (:class:`~roial_torch.acquisition.ROIExpectedLabelErrorReduction`, 128 reference actions);
- a **class**, any BoTorch ``AcquisitionFunction`` subclass with ``q = 1`` (e.g.
  ``botorch.acquisition.UpperConfidenceBound``), constructed anew every trial as
  ``cls(model, **options, **context_kwargs)`` where ``context_kwargs`` holds ``previous_X``,
  ``roi``, ``feedback`` and ``reference_points`` for those of them its ``__init__`` accepts;
- a ``functools.partial`` of such a class (its keywords are the options);
- a **factory**, any other callable ``(model, context) -> AcquisitionFunction``, with the
  :class:`AcquisitionContext` of the trial;
- a string ``"package.module:attr"`` naming a class or a factory (what study files and the
  command line use).

**The region of interest.** The loop restricts every acquisition to the ROI
:math:`\mu + \lambda\sigma > b_1` unless the spec says otherwise (``"information-gain"`` and
``"random"`` do): the optimisers filter the candidates by the context's
:class:`~roial_torch.acquisition.RegionOfInterest` (:func:`roial_torch.optim.maximize_discrete`).
An acquisition never applies it; one whose value depends on the region takes ``roi``.

Example:
    >>> from botorch.acquisition import UpperConfidenceBound
    >>> spec = resolve_acquisition(UpperConfidenceBound, options={"beta": 4.0})
    >>> acq = spec.build(model, AcquisitionContext(trial_index=3))
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from botorch.acquisition import AcquisitionFunction
from botorch.models.model import Model
from torch import Tensor

from roial_torch.acquisition.baselines import RandomSelection, ROIUncertaintySampling
from roial_torch.acquisition.information_gain import ROIInformationGain
from roial_torch.acquisition.region_of_interest import RegionOfInterest
from roial_torch.acquisition.variance import ROIExpectedLabelErrorReduction, ROIIntegratedVarianceReduction
from roial_torch.vocabulary import ACQUISITION_NAMES, FEEDBACK_KINDS, FeedbackKind

__all__ = [
    "CONTEXT_KEYWORDS", "AcquisitionContext", "AcquisitionFactory", "AcquisitionSpec", "ClassFactory",
    "LookAheadFactory", "resolve_acquisition",
]


@dataclass(frozen=True)
class AcquisitionContext:
    """What an acquisition factory may need besides the model, for one trial.

    Attributes:
        trial_index: The trial the acquisition chooses for (from 0).
        previous_X: ``1 x d`` previous trial's action in the model's input space (the unit
            cube in the loop), or ``None`` (first trial).
        roi: The region of interest the trial's candidates are restricted to, or ``None``
            (no ROI); an acquisition whose value depends on the region gets it.
        feedback: The feedback the trial asks for.
        seed: A seed derived from the loop's seed and the trial (for randomised rules).
        num_trials: Trials answered so far (training and validation).
        reference_points: ``m x d`` actions (model input space) standing for the whole space,
            for acquisitions that integrate over it (at most
            :data:`~roial_torch.loop.candidates.REFERENCE_POINTS` of the candidates, seeded).
    """

    trial_index: int = 0
    previous_X: Tensor | None = None
    roi: RegionOfInterest | None = None
    feedback: tuple[FeedbackKind, ...] = FEEDBACK_KINDS
    seed: int = 0
    num_trials: int = 0
    reference_points: Tensor | None = None

    def replace(self, **changes: Any) -> AcquisitionContext:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


AcquisitionFactory = Callable[[Model, AcquisitionContext], AcquisitionFunction]


@dataclass(frozen=True)
class AcquisitionSpec:
    """A resolved acquisition: how to build it each trial, and whether the ROI applies.

    Attributes:
        name: A printable name (the built-in name, ``"module:attr"`` or the class name).
        factory: ``(model, context) -> AcquisitionFunction``.
        uses_roi: Whether the loop restricts this acquisition to the region of interest.
        differentiable: Whether it has gradients in ``X`` (a box's candidates are then
            refined by L-BFGS-B).
        options: The options given for a class (for the record).
    """

    name: str
    factory: AcquisitionFactory
    uses_roi: bool = True
    differentiable: bool = True
    options: Mapping[str, Any] = field(default_factory=dict)

    def build(self, model: Model, context: AcquisitionContext) -> AcquisitionFunction:
        """The acquisition for one trial (``context.roi`` cleared when the ROI does not apply)."""
        if not self.uses_roi:
            context = context.replace(roi=None)
        acq = self.factory(model, context)
        if not isinstance(acq, AcquisitionFunction):
            raise TypeError(
                f"acquisition {self.name!r} returned {type(acq).__name__}, not a BoTorch AcquisitionFunction."
            )
        return acq


def _information_gain(model: Model, ctx: AcquisitionContext) -> ROIInformationGain:
    return ROIInformationGain(model, previous_X=ctx.previous_X, feedback=ctx.feedback)


def _roi_uncertainty(model: Model, ctx: AcquisitionContext) -> ROIUncertaintySampling:
    return ROIUncertaintySampling(model)


def _random(model: Model, ctx: AcquisitionContext) -> RandomSelection:
    return RandomSelection(model, seed=ctx.seed)


@dataclass(frozen=True)
class LookAheadFactory:
    """The factory of a look-ahead acquisition (``"roi-variance"``, ``"roi-label-error"``):
    ``cls(model, reference points, previous_X, feedback=..., roi=..., **options)`` each trial.

    A module-level class, not a closure, so that a loop holding it pickles and survives ``torch.save``.

    Attributes:
        cls: The acquisition class (its ``__init__`` takes the model, the reference points and
            the previous action).
        options: Fixed keyword arguments (e.g. ``num_reference``).
    """

    cls: type
    options: Mapping[str, Any] = field(default_factory=dict)

    def __call__(self, model: Model, ctx: AcquisitionContext) -> AcquisitionFunction:
        reference = ctx.reference_points if ctx.reference_points is not None else model.datapoints
        return self.cls(model, reference, ctx.previous_X, feedback=ctx.feedback, roi=ctx.roi, **self.options)


def builtin_registry(
    names: Sequence[str], entries: Mapping[str, tuple[AcquisitionFactory, bool, bool]]
) -> dict[str, tuple[AcquisitionFactory, bool, bool]]:
    """The built-in acquisitions: ``entries`` in the order of ``names``, which must name the
    same acquisitions (the names are declared once, in
    :data:`~roial_torch.vocabulary.ACQUISITION_NAMES`; this module only builds them).

    Raises:
        ValueError: naming the names without an entry and the entries without a name.
    """
    missing, extra = [n for n in names if n not in entries], [n for n in entries if n not in names]
    if missing or extra:
        raise ValueError(
            f"the built-in acquisitions must be those of roial_torch.vocabulary.ACQUISITION_NAMES: "
            f"{missing} have no factory, {extra} are not in ACQUISITION_NAMES."
        )
    return {n: entries[n] for n in names}


#: The built-in acquisitions, in the order of :data:`~roial_torch.vocabulary.ACQUISITION_NAMES`:
#: name -> (factory, whether the ROI applies, differentiable).
BUILTIN: Mapping[str, tuple[AcquisitionFactory, bool, bool]] = builtin_registry(
    ACQUISITION_NAMES,
    {
        "roial": (_information_gain, True, True),
        "information-gain": (_information_gain, False, True),
        "roi-uncertainty": (_roi_uncertainty, True, True),
        "random": (_random, False, False),
        "roi-variance": (LookAheadFactory(ROIIntegratedVarianceReduction), True, True),
        "roi-label-error": (LookAheadFactory(ROIExpectedLabelErrorReduction, {"num_reference": 128}), True, True),
    },
)


def _accepted(cls: type, names: Sequence[str]) -> set[str]:
    """Which of ``names`` ``cls(...)`` accepts as keywords.

    An ``__init__`` with ``**kwargs`` is assumed to pass them on to the next ``__init__`` in
    the method resolution order (``super().__init__(model, **kwargs)``), whose keywords count.
    """
    found: set[str] = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        try:
            params = inspect.signature(init).parameters
        except (TypeError, ValueError):  # pragma: no cover - builtins without a signature
            break
        found |= {n for n in names if n in params}
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            break
    return found


#: What the loop passes, each trial, to a class whose ``__init__`` accepts it.
CONTEXT_KEYWORDS: tuple[str, ...] = ("previous_X", "roi", "feedback", "reference_points")


@dataclass(frozen=True)
class ClassFactory:
    """The factory of an acquisition class: ``cls(model, **options, **context keywords)`` each
    trial, where the context keywords are those of :data:`CONTEXT_KEYWORDS` that ``cls``
    accepts (``previous_X`` and ``reference_points`` only when the trial has them).

    A module-level class, not a closure, so that a loop holding it pickles and
    survives ``torch.save`` whenever the class and its options do (a class defined at a module's top
    level pickles by reference; a class defined inside a function does not).

    Attributes:
        cls: A BoTorch ``AcquisitionFunction`` subclass.
        options: The user's keyword arguments.
        accepted: Which of :data:`CONTEXT_KEYWORDS` ``cls(...)`` accepts.

    Raises:
        ValueError: if an option is one the loop sets every trial.
    """

    cls: type
    options: Mapping[str, Any] = field(default_factory=dict)
    accepted: frozenset[str] = frozenset()

    @classmethod
    def of(cls, acquisition: type, options: Mapping[str, Any]) -> ClassFactory:
        """The factory of ``acquisition`` with ``options`` (the context keywords it accepts read
        from its signature)."""
        accepted = _accepted(acquisition, CONTEXT_KEYWORDS)
        clash = sorted(set(options) & accepted)
        if clash:
            raise ValueError(
                f"acquisition option(s) {clash} of {acquisition.__name__} are set by the loop every trial; remove "
                "them from the options (set roi_lambda and feedback on the loop instead)."
            )
        return cls(acquisition, dict(options), frozenset(accepted))

    def __call__(self, model: Model, ctx: AcquisitionContext) -> AcquisitionFunction:
        kwargs = dict(self.options)
        if "previous_X" in self.accepted and ctx.previous_X is not None:
            kwargs["previous_X"] = ctx.previous_X
        if "roi" in self.accepted:
            kwargs["roi"] = ctx.roi
        if "feedback" in self.accepted:
            kwargs["feedback"] = ctx.feedback
        if "reference_points" in self.accepted and ctx.reference_points is not None:
            kwargs["reference_points"] = ctx.reference_points
        return self.cls(model, **kwargs)


def _import(path: str) -> Any:
    module, sep, attr = path.partition(":")
    if not sep or not module or not attr:
        raise ValueError(
            f"acquisition {path!r} is neither a built-in name {list(ACQUISITION_NAMES)} nor 'module:attr'."
        )
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as err:
        raise ValueError(f"acquisition {path!r}: cannot import module {module!r} ({err}).") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(f"acquisition {path!r}: module {module!r} has no attribute {attr!r}.") from None
    return obj


def resolve_acquisition(spec: Any, *, options: Mapping[str, Any] | None = None) -> AcquisitionSpec:
    """An :class:`AcquisitionSpec` from any accepted form (see the module docstring).

    Args:
        spec: A built-in name, ``"module:attr"``, an ``AcquisitionFunction`` subclass, a
            ``functools.partial`` of one, a factory ``(model, context) -> acquisition``, or an
            :class:`AcquisitionSpec`.
        options: Keyword arguments for a class (not allowed with names and factories).

    Raises:
        ValueError: for an unknown name, an unimportable path, or options that cannot apply.
        TypeError: for an acquisition *instance* (the model changes every trial: give its
            class or a factory) or anything not callable.
    """
    options = dict(options or {})
    if isinstance(spec, AcquisitionSpec):
        if options:
            raise ValueError("options cannot be combined with an AcquisitionSpec.")
        return spec
    name = None
    if isinstance(spec, str):
        if spec in BUILTIN:
            if options:
                raise ValueError(f"the built-in acquisition {spec!r} takes no options, got {sorted(options)}.")
            factory, uses_roi, differentiable = BUILTIN[spec]
            return AcquisitionSpec(spec, factory, uses_roi, differentiable)
        name = spec
        spec = _import(spec)
    if isinstance(spec, AcquisitionFunction):
        raise TypeError(
            f"acquisition must be a class or a factory, not an instance of {type(spec).__name__}: the model "
            "changes every trial, so the loop builds the acquisition anew (pass the class, with options)."
        )
    if isinstance(spec, functools.partial) and isinstance(spec.func, type) and issubclass(
        spec.func, AcquisitionFunction
    ):
        if spec.args:
            raise ValueError("a partial of an acquisition class may fix keyword arguments only.")
        merged = {**spec.keywords, **options}
        return AcquisitionSpec(name or spec.func.__name__, ClassFactory.of(spec.func, merged), options=merged)
    if isinstance(spec, type):
        if not issubclass(spec, AcquisitionFunction):
            raise TypeError(f"acquisition class {spec.__name__} is not a BoTorch AcquisitionFunction.")
        return AcquisitionSpec(name or spec.__name__, ClassFactory.of(spec, options), options=options)
    if callable(spec):
        if options:
            raise ValueError("options apply to an acquisition class; a factory takes (model, context) only.")
        return AcquisitionSpec(name or getattr(spec, "__name__", repr(spec)), spec)
    raise TypeError(f"acquisition must be a name, 'module:attr', a class or a factory, got {spec!r}.")
