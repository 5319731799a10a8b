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

The acquisition and the refit policy (``refit_every``, ``refit_start_after``, ``refit_learn``)
are what :class:`~roial_torch.loop.ROIAL` uses when its ``acquisition`` and ``refit``
arguments are left out; what was measured before choosing them is in ``docs/learning.md``.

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

This module has no dependency on torch.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from roial_torch.vocabulary import ACQUISITION_NAMES, LinkName, check_link, check_refit

__all__ = ["DEFAULT", "PAPER_EXOSKELETON", "PAPER_SIMULATION", "PRESETS", "Preset", "get_preset"]


@dataclass(frozen=True)
class Preset:
    """Model, region-of-interest and candidate settings under one name.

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
        refit_every: The loop's default refit policy (:meth:`refit_policy`): refit every this
            many training trials (``None``: never) ...
        refit_start_after: ... from this many on ...
        refit_learn: ... learning these hyperparameters
            (:data:`~roial_torch.vocabulary.HYPERPARAMETERS`; ``None``: the model's own flags).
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
    refit_every: int | None = None
    refit_start_after: int = 0
    refit_learn: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        b = tuple(float(v) for v in self.thresholds)
        if not b or not all(math.isfinite(v) for v in b) or any(b[j + 1] <= b[j] for j in range(len(b) - 1)):
            raise ValueError(f"thresholds must be finite and strictly increasing, got {list(self.thresholds)}.")
        object.__setattr__(self, "thresholds", b)
        for name in ("ordinal_noise", "preference_noise", "outputscale", "utility_noise"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}.")
            object.__setattr__(self, name, float(v))
        check_link(self.link)
        ls = self.lengthscales
        scalar = isinstance(ls, (int, float)) and not isinstance(ls, bool)
        values = (ls,) if scalar else tuple(ls)
        if not values or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in values
        ):
            raise ValueError(f"lengthscales must be finite numbers > 0, got {ls!r}.")
        object.__setattr__(self, "lengthscales", float(ls) if scalar else tuple(float(v) for v in values))
        lam = self.roi_lambda
        if lam is not None:
            if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not math.isfinite(lam):
                raise ValueError(f"roi_lambda must be a finite number or None, got {lam!r}.")
            object.__setattr__(self, "roi_lambda", float(lam))
        M = self.subset_size
        if not (M == "all" or (isinstance(M, int) and not isinstance(M, bool) and M >= 1)):
            raise ValueError(f"subset_size must be 'all' or a positive integer, got {M!r}.")
        acq = self.acquisition
        if not isinstance(acq, str) or not (acq in ACQUISITION_NAMES or ":" in acq):
            raise ValueError(
                f"acquisition must be one of {list(ACQUISITION_NAMES)} or 'package.module:attr', got {acq!r}."
            )
        if self.refit_every is not None:
            learn = check_refit(self.refit_every, self.refit_start_after, self.refit_learn, prefix="refit_")
            object.__setattr__(self, "refit_learn", learn)
        elif self.refit_start_after or self.refit_learn is not None:
            raise ValueError("refit_start_after and refit_learn need refit_every (how often to refit).")
        if self.categories is not None:
            cats = tuple((str(n), str(d)) for n, d in self.categories)
            if len(cats) != len(b) + 1:
                raise ValueError(f"{len(b)} thresholds need {len(b) + 1} categories, got {len(cats)}.")
            object.__setattr__(self, "categories", cats)
        t = self.training_trials
        if t is not None and (isinstance(t, bool) or not isinstance(t, int) or t < 1):
            raise ValueError(f"training_trials must be a positive integer or None, got {t!r}.")
        v = self.validation_trials
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"validation_trials must be a non-negative integer, got {v!r}.")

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

    def refit_policy(self) -> Any:
        """The :class:`~roial_torch.loop.RefitPolicy` of :attr:`refit_every`,
        :attr:`refit_start_after` and :attr:`refit_learn` (``None`` when ``refit_every`` is)."""
        if self.refit_every is None:
            return None
        from roial_torch.loop.refit import RefitPolicy

        return RefitPolicy(every=self.refit_every, start_after=self.refit_start_after, learn=self.refit_learn)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-serialisable dict."""
        out = dataclasses.asdict(self)
        out["thresholds"] = list(self.thresholds)
        if isinstance(self.lengthscales, tuple):
            out["lengthscales"] = list(self.lengthscales)
        if self.categories is not None:
            out["categories"] = [list(c) for c in self.categories]
        if self.refit_learn is not None:
            out["refit_learn"] = list(self.refit_learn)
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
