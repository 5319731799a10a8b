r"""Named settings: every default that differs between entry points comes from one of these.

The paper ran two kinds of experiment with different settings, and a library default needs a
third name so that nobody mistakes it for either:

=======================  ===================  =====================  =====================
setting                  ``DEFAULT``          ``PAPER_SIMULATION``   ``PAPER_EXOSKELETON``
                         (``"roial"``)        (3-D benchmark)        (the gait study)
=======================  ===================  =====================  =====================
categories ``r``         5                    5                      4 (named)
thresholds ``b``         -0.5, -0.1, 0.3, 0.7 -0.5, -0.1, 0.3, 0.7   -0.5, 0.0, 0.5
ordinal noise ``c_o``    0.1                  0.1                    0.1
preference noise ``c_p`` 0.02                 0.02                   0.015
link                     logit                logit                  logit
lengthscales             0.2 (of each range)  0.15 (of each range)   0.02, 0.08, 1.0, 1.2
                                                                     (m, s, deg, deg)
outputscale              1                    1                      1
utility noise            1e-4                 0.01                   1e-5
ROI ``lambda``           -0.45                -0.45                  +0.45
candidates ``M``         500                  500                    500
trials                   open-ended           open-ended             30 training + 10
                                                                     validation
acquisition              ``"roi-variance"``   ``"roial"``            ``"roial"``
refit                    never                never                  never
=======================  ===================  =====================  =====================

The acquisition and the refit policy (``refit``, a :class:`RefitPolicy`) are what
:class:`~roial_torch.loop.ROIAL` uses when its ``acquisition`` and ``refit`` arguments are left
out; what was measured before choosing them is in ``docs/learning.md``.

``DEFAULT`` is what :class:`~roial_torch.loop.ROIAL` uses unless told otherwise: the paper's
simulation likelihood, a somewhat longer lengthscale and a smaller nugget than the paper's
code, and ROI-integrated variance reduction
(:class:`~roial_torch.acquisition.ROIIntegratedVarianceReduction`) on 500 random candidates
per trial: on 30 held-out functions of the paper's 3-D benchmark it predicted the labels in
the ROI better than the paper's ROI information gain, without more visits to the region of
avoidance (the measurements, and what did not help, are in ``docs/learning.md``). That holds
for its ``lambda = -0.45``: with ``lambda = +0.45`` or no ROI the same rule visited the region
of avoidance far more often than the paper's, so with ``roi_lambda >= 0`` pass
``acquisition="roial"`` (as the paper presets do). ``PAPER_SIMULATION`` is the paper's 3-D simulation
exactly (``roial simulate`` uses it), ``PAPER_EXOSKELETON`` its exoskeleton study (the
defaults of a study file, :class:`~roial_torch.studies.StudyConfig`).

Lengthscales: one number is a fraction of every parameter's range (a unit-cube
lengthscale); a tuple gives one lengthscale per parameter in its own units.

"No ROI" is ``roi_lambda = None`` (the paper's :math:`\lambda = \infty`; a sweep file spells
it ``"none"`` or ``"inf"``, a results table ``inf``).

This module has no dependency on torch.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from roial_torch.checks import SettingError, check_integer, check_number, check_numbers, is_integer
from roial_torch.vocabulary import ACQUISITION_NAMES, LinkName, check_hyperparameters, check_link

__all__ = ["DEFAULT", "PAPER_EXOSKELETON", "PAPER_SIMULATION", "PRESETS", "Preset", "RefitPolicy", "get_preset"]


@dataclass(frozen=True)
class RefitPolicy:
    """When the loop refits the hyperparameters, and which: a plain value (no torch).

    The loop (:class:`~roial_torch.loop.ROIAL`) refits after every ``every``-th training
    trial from ``start_after`` on, by
    :func:`fit_hyperparameters(model, learn=learn, **fit_options)
    <roial_torch.mlls.fit_hyperparameters>`.

    Args:
        every: Refit after every ``every``-th training trial (counting from the first).
        start_after: No refit before this many training trials.
        learn: Names from :data:`~roial_torch.vocabulary.HYPERPARAMETERS` to fit; ``None``
            keeps the model's own ``requires_grad`` flags (by default ``c_o``, the threshold
            gaps, ``c_p`` and the lengthscales; see :mod:`roial_torch.mlls.fitting`).
        fit_options: Other keyword arguments of :func:`~roial_torch.mlls.fit_hyperparameters`
            (JSON-serialisable, e.g. ``{"max_attempts": 3}``).

    Raises:
        SettingError: naming the field (``every``, ``start_after``, ``learn``).

    Example:
        >>> loop = ROIAL(space, refit=RefitPolicy(every=10, learn=("ordinal_noise", "threshold_gaps")))
    """

    every: int
    start_after: int = 0
    learn: Sequence[str] | None = None
    fit_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_integer(self.every, "every", minimum=1)
        check_integer(self.start_after, "start_after", minimum=0)
        if self.learn is not None:
            if isinstance(self.learn, (str, bytes)) or not isinstance(self.learn, Sequence):
                raise SettingError("learn", f"must be a list of hyperparameter names or None, got {self.learn!r}")
            object.__setattr__(self, "learn", check_hyperparameters(self.learn, "learn"))
        if not isinstance(self.fit_options, Mapping) or "learn" in self.fit_options:
            raise SettingError("fit_options", f"must be a mapping of keyword arguments (not learn), got "
                                              f"{self.fit_options!r}")
        object.__setattr__(self, "fit_options", dict(self.fit_options))

    def __hash__(self) -> int:
        options = json.dumps(self.fit_options, sort_keys=True, default=repr)
        return hash((self.every, self.start_after, self.learn, options))

    def due(self, num_training_trials: int) -> bool:
        """Whether a refit follows the ``num_training_trials``-th training trial."""
        n = num_training_trials
        return n >= max(1, self.start_after) and n % self.every == 0

    def to_dict(self) -> dict[str, Any]:
        """The policy as a JSON-serialisable dict (:meth:`from_dict` reads it back)."""
        return {
            "every": self.every, "start_after": self.start_after,
            "learn": None if self.learn is None else list(self.learn), "fit_options": dict(self.fit_options),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RefitPolicy:
        """A policy from :meth:`to_dict` output (``fit_options`` and all but ``every`` optional).

        Raises:
            SettingError: naming an unknown key or a bad value.
        """
        if not isinstance(data, Mapping) or "every" not in data:
            raise SettingError("refit", f"must be a table with every (and optionally start_after, learn), got {data!r}")
        unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise SettingError("refit", f"has unknown key(s) {unknown}; allowed: ['every', 'start_after', 'learn']")
        return cls(**data)


@dataclass(frozen=True)
class Preset:
    """Model, region-of-interest, candidate and loop-policy settings under one name.

    The one settings record: the loop (:class:`~roial_torch.loop.ROIAL`), a study's
    configuration (:class:`~roial_torch.studies.StudyConfig`), a simulated study
    (:class:`~roial_torch.simulation.SimulatedStudy`) and a sweep's strategies each hold one,
    validated here once.

    Attributes:
        name: The preset's name (``"roial"``, ``"paper-simulation"``, ``"paper-exoskeleton"``).
        thresholds: Model thresholds ``b_1 < ... < b_{r-1}`` (``r - 1`` of them).
        ordinal_noise: ``c_o > 0``.
        preference_noise: ``c_p > 0``.
        link: ``"logit"`` or ``"probit"`` (both likelihoods).
        lengthscales: One number (a fraction of every parameter's range) or one per parameter
            in its units.
        outputscale: Kernel outputscale.
        utility_noise: White variance on the prior at the datapoints (the paper's
            ``GP_noise_var``).
        roi_lambda: ``lambda`` of the ROI ``mu + lambda sigma > b_1``; ``None``: no ROI.
        subset_size: ``"all"`` (every action of a finite space, up to the acquisition step's
            ``max_candidates``, 50,000 by default: see :mod:`roial_torch.loop.candidates`) or
            ``M`` random unsampled actions plus the sampled ones per trial.
        categories: ``(name, description)`` of each category, worst first, or ``None``.
        training_trials: Training trials of a study (``None``: open-ended).
        validation_trials: Validation trials after the training ones.
        description: What the preset reproduces.
        acquisition: The acquisition :class:`~roial_torch.loop.ROIAL` maximises unless told
            otherwise: a built-in name (:data:`~roial_torch.vocabulary.ACQUISITION_NAMES`) or
            ``"package.module:attr"``.
        refit: The loop's default refit policy (:class:`RefitPolicy`, or a mapping of its
            fields; ``None``: never refit).

    Raises:
        SettingError: a ``ValueError`` naming the setting and what it must be.
    """

    name: str
    thresholds: tuple[float, ...]
    ordinal_noise: float
    preference_noise: float
    link: LinkName
    lengthscales: float | tuple[float, ...]
    outputscale: float
    utility_noise: float
    roi_lambda: float | None
    subset_size: int | Literal["all"]
    categories: tuple[tuple[str, str], ...] | None = None
    training_trials: int | None = None
    validation_trials: int = 10
    description: str = ""
    acquisition: str = "roial"
    refit: RefitPolicy | None = None

    def __post_init__(self) -> None:
        def setf(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        b = check_numbers(self.thresholds, "thresholds", increasing=True)
        setf("thresholds", b)
        for name in ("ordinal_noise", "preference_noise", "outputscale", "utility_noise"):
            setf(name, check_number(getattr(self, name), name, positive=True))
        check_link(self.link)
        setf("lengthscales", check_numbers(self.lengthscales, "lengthscales", positive=True, scalar=True))
        setf("roi_lambda", check_number(self.roi_lambda, "roi_lambda", optional=True))
        M = self.subset_size
        if not (M == "all" or (is_integer(M) and M >= 1)):
            raise SettingError("subset_size", f"must be 'all' or a positive integer, got {M!r}")
        acq = self.acquisition
        if not isinstance(acq, str) or not (acq in ACQUISITION_NAMES or ":" in acq):
            raise SettingError(
                "acquisition", f"must be one of {list(ACQUISITION_NAMES)} or 'package.module:attr', got {acq!r}"
            )
        if isinstance(self.refit, Mapping):
            setf("refit", RefitPolicy.from_dict(self.refit))
        elif self.refit is not None and not isinstance(self.refit, RefitPolicy):
            raise SettingError("refit", f"must be a RefitPolicy, its fields as a mapping, or None, got {self.refit!r}")
        if self.categories is not None:
            cats = tuple((str(n), str(d)) for n, d in self.categories)
            if len(cats) != len(b) + 1:
                raise SettingError(
                    "categories", f"must be one more than the thresholds ({len(b)} need {len(b) + 1}), got {len(cats)}"
                )
            setf("categories", cats)
        check_integer(self.training_trials, "training_trials", minimum=1, optional=True)
        check_integer(self.validation_trials, "validation_trials", minimum=0)

    @property
    def num_categories(self) -> int:
        """``r``, one more than the number of thresholds."""
        return len(self.thresholds) + 1

    @property
    def category_names(self) -> tuple[str, ...] | None:
        """The category names, worst first (``None`` when the preset has none)."""
        return None if self.categories is None else tuple(n for n, _ in self.categories)

    def replace(self, **changes: Any) -> Preset:
        """A copy with some settings changed (validated like the original).

        Raises:
            TypeError: naming a setting that does not exist.
        """
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise TypeError(f"unknown setting(s) {unknown}; the settings are {sorted(names)}.")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-serialisable dict."""
        out = dataclasses.asdict(self)
        out["thresholds"] = list(self.thresholds)
        if isinstance(self.lengthscales, tuple):
            out["lengthscales"] = list(self.lengthscales)
        if self.categories is not None:
            out["categories"] = [list(c) for c in self.categories]
        out["refit"] = None if self.refit is None else self.refit.to_dict()
        return out


#: The paper's 3-D simulations (GP-prior utilities, lengthscale 0.15, 20^3 grid).
PAPER_SIMULATION = Preset(
    name="paper-simulation",
    thresholds=(-0.5, -0.1, 0.3, 0.7),
    ordinal_noise=0.1,
    preference_noise=0.02,
    link="logit",
    lengthscales=0.15,
    outputscale=1.0,
    utility_noise=0.01,
    roi_lambda=-0.45,
    subset_size=500,
    description="The paper's 3-D simulation study: thresholds cumsum(-0.5, 0.4, 0.4, 0.4), M = 500.",
)

#: The library's defaults (see the module docstring): the paper's simulation settings with a
#: longer lengthscale, a smaller nugget and every action of a finite space scored.
DEFAULT = PAPER_SIMULATION.replace(
    name="roial",
    lengthscales=0.2,
    utility_noise=1e-4,
    acquisition="roi-variance",
    description=(
        "roial_torch's defaults: the paper's simulation likelihood, ROI-integrated variance reduction on 500 "
        "random candidates (docs/learning.md)."
    ),
)

#: The paper's exoskeleton study (4 gait parameters, 1,750 gaits, 4 named categories).
PAPER_EXOSKELETON = Preset(
    name="paper-exoskeleton",
    thresholds=(-0.5, 0.0, 0.5),
    ordinal_noise=0.1,
    preference_noise=0.015,
    link="logit",
    lengthscales=(0.02, 0.08, 1.0, 1.2),
    outputscale=1.0,
    utility_noise=1e-5,
    roi_lambda=0.45,
    subset_size=500,
    categories=(
        ("very bad", "You feel unsafe or uncomfortable, to the point that you never want to repeat this gait."),
        ("bad", "You dislike the gait but do not feel unsafe or uncomfortable."),
        ("neutral", "You neither dislike nor like the gait and would be willing to try it again."),
        ("good", "You like the gait and would be willing to walk with it for a long time."),
    ),
    training_trials=30,
    validation_trials=10,
    description="The paper's exoskeleton gait study: lambda = +0.45, 30 training and 10 validation trials.",
)

#: Every preset by name.
PRESETS: Mapping[str, Preset] = {p.name: p for p in (DEFAULT, PAPER_SIMULATION, PAPER_EXOSKELETON)}


def get_preset(preset: str | Preset | None) -> Preset:
    """A :class:`Preset` from its name (or the preset itself; ``None``: :data:`DEFAULT`).

    Raises:
        ValueError: for an unknown name, listing the known ones.
    """
    if preset is None:
        return DEFAULT
    if isinstance(preset, Preset):
        return preset
    if isinstance(preset, str) and preset in PRESETS:
        return PRESETS[preset]
    raise ValueError(f"unknown preset {preset!r}; the presets are {sorted(PRESETS)}.")
