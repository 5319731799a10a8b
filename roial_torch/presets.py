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
hyperparameters          ``"learn-all"``      ``"fixed"``            ``"fixed"``
refit                    never                never                  never
=======================  ===================  =====================  =====================

The acquisition and the hyperparameter policy (``hyperparameters``, a
:class:`HyperparameterPolicy`; ``refit``, a :class:`RefitPolicy`, is read as one) are what
:class:`~roial_torch.loop.ROIAL` uses when its ``acquisition`` and ``hyperparameters`` arguments
are left out; the measurements that support them are in ``docs/learning.md``.

``DEFAULT`` is what :class:`~roial_torch.loop.ROIAL` uses unless told otherwise: the paper's
simulation likelihood, a somewhat longer lengthscale and a smaller nugget than the paper's
code, and ROI-integrated variance reduction
(:class:`~roial_torch.acquisition.ROIIntegratedVarianceReduction`) on 500 random candidates
per trial: on 30 held-out functions of the paper's 3-D benchmark it predicted the labels in
the ROI better than the paper's ROI information gain, without more visits to the region of
avoidance (the measurements, and what did not help, are in ``docs/learning.md``). That holds
for its ``lambda = -0.45``: with ``lambda = +0.45`` or no ROI the same rule visited the region
of avoidance far more often than the paper's, so with ``roi_lambda >= 0`` pass
``acquisition="roial"`` (as the paper presets do). Its hyperparameter policy is ``"learn-all"``:
the actions are chosen with the fixed values above, and what the user sees (``loop.model``,
predicted labels, the region shown, validation, analyses, plots) uses a posterior of ``c_o``, the
threshold gaps, ``c_p`` and the lengthscales on the answers (8 members), in which the lengthscales
above (a guess) are kept or replaced as the answers say, refreshed every 10 training trials from
trial 10. On 30 held-out functions per kind of simulated user it predicted the labels in the true
ROI better than the MAP of the noises alone (the previous default) wherever the guessed lengthscale
was wrong (-0.03 to -0.11: half or twice the truth, ``DEFAULT``'s own 0.2 against 0.15, an
irrelevant parameter), a little worse where it was right (+0.007), better than the fixed values in
every kind, with the same visits to the region of avoidance (``docs/learning.md``, *The lengthscales
learned*); ``hyperparameters="map"`` is the cheaper choice when the lengthscales are known. ``PAPER_SIMULATION`` is the paper's 3-D simulation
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

from roial_torch.checks import SettingError, as_integer, check_integer, check_number, check_numbers
from roial_torch.hyperparameters import DEFAULT_LEARNED, MODEL_LEARNABLE, SAMPLED_BY_DEFAULT
from roial_torch.vocabulary import ACQUISITION_NAMES, LinkName, check_hyperparameters, check_link

__all__ = [
    "DEFAULT",
    "HYPERPARAMETER_MODES",
    "HYPERPARAMETER_POLICIES",
    "HyperparameterPolicy",
    "PAPER_EXOSKELETON",
    "PAPER_SIMULATION",
    "PRESETS",
    "Preset",
    "QUERY_MODES",
    "RefitPolicy",
    "describe_values_in_force",
    "get_hyperparameter_policy",
    "get_preset",
]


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
        object.__setattr__(self, "every", check_integer(self.every, "every", minimum=1))
        object.__setattr__(self, "start_after", check_integer(self.start_after, "start_after", minimum=0))
        if self.learn is not None:
            if isinstance(self.learn, (str, bytes)) or not isinstance(self.learn, Sequence):
                raise SettingError("learn", f"must be a list of hyperparameter names or None, got {self.learn!r}")
            try:
                learn = check_hyperparameters(self.learn, "learn")
            except ValueError as err:
                raise SettingError("learn", f"must name hyperparameters: {str(err).rstrip('.')}") from None
            object.__setattr__(self, "learn", learn)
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
        names = [f.name for f in dataclasses.fields(cls)]
        if not isinstance(data, Mapping) or "every" not in data:
            raise SettingError("refit", f"must be a table with every (and optionally {', '.join(names[1:])}), "
                                        f"got {data!r}")
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise SettingError("refit", f"has unknown key(s) {unknown}; allowed: {names}")
        return cls(**data)


#: How a :class:`HyperparameterPolicy` sets the hyperparameters of what the user sees.
HYPERPARAMETER_MODES: tuple[str, ...] = ("fixed", "map", "posterior")
#: Which model chooses the actions: the fixed one (the preset's values) or the learned one.
QUERY_MODES: tuple[str, ...] = ("fixed", "learned")
_POSTERIOR_METHODS = ("laplace", "importance", "metropolis")


@dataclass(frozen=True)
class HyperparameterPolicy:
    r"""Which hyperparameters the loop learns, how, how often, and for what: a plain value (no torch).

    The loop (:class:`~roial_torch.loop.ROIAL`) keeps two models on the same answers:

    - the **query model**, which chooses the actions: the preset's fixed hyperparameters
      (``queries="fixed"``) or the learned ones (``queries="learned"``: with ``mode="map"`` the
      query model refitted in place, with ``mode="posterior"`` the prediction model itself, so
      that the acquisitions choose the queries on the mixture);
    - the **prediction model**, which is what the user sees (``loop.model``, predicted labels
      and their probabilities, the region of interest shown, validation, analyses, plots,
      exports): the fixed model (``mode="fixed"``), the fixed model with a MAP fit of the
      ``learn`` hyperparameters (``mode="map"``), or the equal-weight mixture of ``num_samples``
      models, one per posterior sample of them (``mode="posterior"``, a
      :class:`~roial_torch.models.FullyBayesianOrdinalPreferenceGP`).

    A learned value is refreshed after every ``every``-th training trial from ``start_after`` on,
    from the data of the trials up to that point, started from the preset's values (so it is a
    function of those trials alone, and a replay or a resumed study reproduces it). Between
    refreshes the prediction model takes new answers with the values of the last refresh. A
    refresh never runs in the :meth:`~roial_torch.loop.ROIAL.observe` of the answer that made it
    due: it runs when the learned model is next needed (a suggestion that uses it, a
    prediction), so an answer is recorded and acknowledged first.

    Args:
        mode: ``"fixed"``, ``"map"`` or ``"posterior"`` (:data:`HYPERPARAMETER_MODES`).
        queries: ``"fixed"`` (default) or ``"learned"`` (:data:`QUERY_MODES`); ``"learned"``
            needs a learning ``mode`` (``"map"`` or ``"posterior"``).
        learn: Names from :data:`~roial_torch.vocabulary.HYPERPARAMETERS` to learn (for
            ``"posterior"``, to sample); default :data:`DEFAULT_LEARNED`.
        every: Refresh after every ``every``-th training trial.
        start_after: No refresh before this many training trials (the fixed values until then).
        num_samples: ``K``, posterior samples (``mode="posterior"``).
        fixed_or_learned: With ``mode="posterior"``, names from ``learn`` that are either the
            preset's values or learned: the posterior is the Bayesian average of the two models,
            weighted by their evidence (:func:`~roial_torch.mlls.sample_model_average`), so a
            guess the answers agree with is kept and one they contradict is replaced; default
            none (every name in ``learn`` is learned).
        method: The posterior's inference, ``"laplace"``, ``"importance"`` or ``"metropolis"``
            (:func:`~roial_torch.mlls.sample_hyperparameters`).
        fit_options: Other keyword arguments of the MAP fit
            (:func:`~roial_torch.mlls.fit_hyperparameters`, e.g. ``{"max_attempts": 3}``).

    Raises:
        SettingError: naming the field.

    Example:
        >>> ROIAL(space, hyperparameters="posterior")
        >>> ROIAL(space, hyperparameters=HyperparameterPolicy(mode="map", every=10, learn=("ordinal_noise",)))
    """

    mode: str = "fixed"
    queries: str = "fixed"
    learn: Sequence[str] | None = None
    every: int = 10
    start_after: int = 10
    num_samples: int = 8
    method: str = "laplace"
    fit_options: Mapping[str, Any] = field(default_factory=dict)
    fixed_or_learned: Sequence[str] = ()

    def __post_init__(self) -> None:
        if self.mode not in HYPERPARAMETER_MODES:
            raise SettingError("hyperparameters mode", f"must be one of {list(HYPERPARAMETER_MODES)}, got {self.mode!r}")
        if self.queries not in QUERY_MODES:
            raise SettingError("hyperparameters queries", f"must be one of {list(QUERY_MODES)}, got {self.queries!r}")
        if self.queries == "learned" and self.mode == "fixed":
            raise SettingError(
                "hyperparameters queries",
                "'learned' queries need a learning mode ('map' or 'posterior'): mode 'fixed' learns nothing",
            )
        for name, least in (("every", 1), ("start_after", 0), ("num_samples", 1)):
            object.__setattr__(self, name, check_integer(getattr(self, name), f"hyperparameters {name}", minimum=least))
        if self.method not in _POSTERIOR_METHODS:
            raise SettingError("hyperparameters method", f"must be one of {list(_POSTERIOR_METHODS)}, got {self.method!r}")
        if self.learn is not None:
            if isinstance(self.learn, (str, bytes)) or not isinstance(self.learn, Sequence):
                raise SettingError("hyperparameters learn", f"must be a list of hyperparameter names, got {self.learn!r}")
            object.__setattr__(self, "learn", check_hyperparameters(self.learn, "hyperparameters learn"))
        if isinstance(self.fixed_or_learned, (str, bytes)) or not isinstance(self.fixed_or_learned, Sequence):
            raise SettingError("hyperparameters fixed_or_learned",
                               f"must be a list of hyperparameter names, got {self.fixed_or_learned!r}")
        averaged = check_hyperparameters(self.fixed_or_learned, "hyperparameters fixed_or_learned")
        object.__setattr__(self, "fixed_or_learned", averaged)
        if averaged and self.mode != "posterior":
            raise SettingError("hyperparameters fixed_or_learned",
                               f"averages two posteriors, so it needs mode 'posterior', got mode {self.mode!r}")
        if not set(averaged) <= set(self.names):
            raise SettingError("hyperparameters fixed_or_learned",
                               f"must be some of the learned names {list(self.names)}, got {list(averaged)}")
        if not isinstance(self.fit_options, Mapping) or "learn" in self.fit_options:
            raise SettingError("hyperparameters fit_options",
                               f"must be a mapping of keyword arguments (not learn), got {self.fit_options!r}")
        object.__setattr__(self, "fit_options", dict(self.fit_options))

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True, default=repr))

    @property
    def learns(self) -> bool:
        """Whether any hyperparameter is learned (``mode`` is not ``"fixed"``)."""
        return self.mode != "fixed"

    @property
    def names(self) -> tuple[str, ...]:
        """The hyperparameters learned (``learn``, or :data:`DEFAULT_LEARNED`)."""
        return tuple(self.learn) if self.learn is not None else DEFAULT_LEARNED

    def due(self, num_training_trials: int) -> bool:
        """Whether a refresh follows the ``num_training_trials``-th training trial."""
        n = num_training_trials
        return self.learns and n >= max(1, self.start_after) and n % self.every == 0

    def last_due(self, num_training_trials: int) -> int | None:
        """The training-trial count of the last refresh at or before ``num_training_trials``
        (``None``: none yet, the fixed values hold)."""
        if not self.learns:
            return None
        n = num_training_trials - num_training_trials % self.every
        return n if n >= max(1, self.start_after) else None

    @property
    def name(self) -> str:
        """The policy's name when it is one of :data:`HYPERPARAMETER_POLICIES`, else ``"custom"``."""
        for key, value in HYPERPARAMETER_POLICIES.items():
            if value == self:
                return key
        return "custom"

    def to_dict(self) -> dict[str, Any]:
        """The policy as a JSON-serialisable dict (:meth:`from_dict` reads it back)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["learn"] = None if self.learn is None else list(self.learn)
        out["fit_options"] = dict(self.fit_options)
        if self.fixed_or_learned:  # written only when used, so older policies keep their records (and cell keys)
            out["fixed_or_learned"] = list(self.fixed_or_learned)
        else:
            del out["fixed_or_learned"]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> HyperparameterPolicy:
        """A policy from :meth:`to_dict` output (every key optional).

        Raises:
            SettingError: naming an unknown key or a bad value.
        """
        if not isinstance(data, Mapping):
            raise SettingError("hyperparameters", f"must be a policy name or a table of its fields, got {data!r}")
        allowed = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            raise SettingError("hyperparameters", f"has unknown key(s) {unknown}; allowed: {allowed}")
        return cls(**data)

    @classmethod
    def from_refit(cls, refit: RefitPolicy) -> HyperparameterPolicy:
        """The policy that runs a :class:`RefitPolicy`: MAP fits that the queries use.

        A refit policy's ``learn=None`` (the model's own ``requires_grad`` flags) becomes the
        model's default learnable set, :data:`MODEL_LEARNABLE`.
        """
        return cls(mode="map", queries="learned", every=refit.every, start_after=refit.start_after,
                   learn=MODEL_LEARNABLE if refit.learn is None else refit.learn, fit_options=refit.fit_options)


#: The named policies (``ROIAL(space, hyperparameters=NAME)``): the fixed values; fixed queries
#: with MAP-fitted predictions; fixed queries with posterior-mixture predictions; MAP-fitted
#: queries; and ``"learn-all"``, fixed queries with predictions from a posterior of c_o, the gaps,
#: c_p and the lengthscales in which the preset's lengthscales are kept or replaced by the evidence
#: (a Bayesian model average, :func:`~roial_torch.mlls.sample_model_average`). The measurements
#: behind them are in ``docs/learning.md``.
HYPERPARAMETER_POLICIES: Mapping[str, HyperparameterPolicy] = {
    "fixed": HyperparameterPolicy(mode="fixed"),
    "map": HyperparameterPolicy(mode="map"),
    "posterior": HyperparameterPolicy(mode="posterior"),
    "map-queries": HyperparameterPolicy(mode="map", queries="learned"),
    "learn-all": HyperparameterPolicy(
        mode="posterior", learn=SAMPLED_BY_DEFAULT,
        fixed_or_learned=("lengthscales",),
    ),
}


def get_hyperparameter_policy(value: Any) -> HyperparameterPolicy:
    """A :class:`HyperparameterPolicy` from a name (:data:`HYPERPARAMETER_POLICIES`), a
    mapping of its fields, a :class:`RefitPolicy` (:meth:`HyperparameterPolicy.from_refit`) or
    a policy; ``None`` is ``"fixed"``.

    Raises:
        SettingError: for an unknown name or a bad value, listing the names.
    """
    if value is None:
        return HYPERPARAMETER_POLICIES["fixed"]
    if isinstance(value, HyperparameterPolicy):
        return value
    if isinstance(value, RefitPolicy):
        return HyperparameterPolicy.from_refit(value)
    if isinstance(value, str):
        if value not in HYPERPARAMETER_POLICIES:
            raise SettingError(
                "hyperparameters", f"must be one of {list(HYPERPARAMETER_POLICIES)} or a table of a policy's fields, "
                                   f"got {value!r}"
            )
        return HYPERPARAMETER_POLICIES[value]
    if isinstance(value, Mapping):
        if "name" in value:
            base = get_hyperparameter_policy(value["name"])
            rest = {k: v for k, v in value.items() if k != "name"}
            return HyperparameterPolicy.from_dict({**base.to_dict(), **rest})
        return HyperparameterPolicy.from_dict(value)
    raise SettingError(
        "hyperparameters", f"must be a policy name ({list(HYPERPARAMETER_POLICIES)}), a table of a policy's fields "
                           f"or a HyperparameterPolicy, got {value!r}"
    )


def describe_values_in_force(record: Mapping[str, Any]) -> str:
    """One line on the hyperparameters a loop's user model uses, from the record of
    :meth:`ValuesInForce.to_dict <roial_torch.loop.learning.ValuesInForce.to_dict>` (what ``roial
    status`` and ``/api/status`` read, without torch): ``"policy map: c_o 0.0915, c_p 0.012, gaps
    1.04 / 0.281 / 0.343 (MAP, fitted on the answers up to trial #20)"`` (trials from 1).
    """
    v = record.get("values") or {}
    gaps = " / ".join(f"{g:.3g}" for g in v.get("threshold_gaps") or [])
    shown = ", ".join(f"{label} {v[name]:.3g}" for label, name in (("c_o", "ordinal_noise"), ("c_p", "preference_noise"))
                      if v.get(name) is not None) + (f", gaps {gaps}" if gaps else "")
    lengthscales = v.get("lengthscales")
    if "lengthscales" in (record.get("learned") or ()) and lengthscales is not None:
        shown += ", lengthscales " + " / ".join(f"{x:.3g}" for x in lengthscales)
        if record.get("fixed_probability") is not None:
            shown += f", the preset's kept with probability {record['fixed_probability']:.2f}"
    head = f"policy {record.get('policy')}: {shown}"
    source = record.get("source")
    if source not in ("refresh", "refit"):
        upcoming = record.get("next_refresh")
        why = ("the policy learns nothing" if upcoming is None else
               f"nothing learned yet: the first refresh comes after training trial {upcoming}")
        return f"{head} (the preset's values; {why})"
    if source == "refit":
        what = "refitted by loop.refit()"
    elif record.get("mode") == "posterior":
        what = f"the medians of the mixture's {record.get('num_samples')} posterior samples"
    else:
        what = "MAP"
    return f"{head} ({what}, fitted on the answers up to trial #{record['trial_index'] + 1})"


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
        refit: A :class:`RefitPolicy` (or a mapping of its fields; ``None``: none), read as
            :meth:`HyperparameterPolicy.from_refit`; kept so that older study and sweep files
            keep their meaning. Not together with a learning ``hyperparameters``.
        hyperparameters: The loop's :class:`HyperparameterPolicy`: a name from
            :data:`HYPERPARAMETER_POLICIES` (``"fixed"``, ``"map"``, ``"posterior"``), a mapping of
            its fields, or a policy (:func:`get_hyperparameter_policy`).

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
    hyperparameters: HyperparameterPolicy | str = "fixed"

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
        size = M if isinstance(M, str) and M == "all" else as_integer(M)
        if size is None or (size != "all" and size < 1):
            raise SettingError("subset_size", f"must be 'all' or a positive integer, got {M!r}")
        setf("subset_size", size)
        acq = self.acquisition
        if not isinstance(acq, str) or not (acq in ACQUISITION_NAMES or ":" in acq):
            raise SettingError(
                "acquisition", f"must be one of {list(ACQUISITION_NAMES)} or 'package.module:attr', got {acq!r}"
            )
        if isinstance(self.refit, Mapping):
            setf("refit", RefitPolicy.from_dict(self.refit))
        elif self.refit is not None and not isinstance(self.refit, RefitPolicy):
            raise SettingError("refit", f"must be a RefitPolicy, its fields as a mapping, or None, got {self.refit!r}")
        if isinstance(self.hyperparameters, RefitPolicy):
            raise SettingError("hyperparameters", "takes a HyperparameterPolicy; a RefitPolicy goes to refit=")
        setf("hyperparameters", get_hyperparameter_policy(self.hyperparameters))
        if self.refit is not None and self.hyperparameters.learns:
            raise SettingError(
                "hyperparameters", f"give a refit policy or a learning hyperparameter policy, not both "
                                   f"(refit={self.refit!r}, hyperparameters={self.hyperparameters.name!r})"
            )
        if self.categories is not None:
            cats = tuple((str(n), str(d)) for n, d in self.categories)
            if len(cats) != len(b) + 1:
                raise SettingError(
                    "categories", f"must be one more than the thresholds ({len(b)} need {len(b) + 1}), got {len(cats)}"
                )
            setf("categories", cats)
        setf("training_trials", check_integer(self.training_trials, "training_trials", minimum=1, optional=True))
        setf("validation_trials", check_integer(self.validation_trials, "validation_trials", minimum=0))

    @property
    def policy(self) -> HyperparameterPolicy:
        """The hyperparameter policy in force: ``hyperparameters``, or the ``refit`` policy's
        (:meth:`HyperparameterPolicy.from_refit`)."""
        return HyperparameterPolicy.from_refit(self.refit) if self.refit is not None else self.hyperparameters

    @property
    def num_categories(self) -> int:
        """``r``, one more than the number of thresholds."""
        return len(self.thresholds) + 1

    @property
    def category_names(self) -> tuple[str, ...] | None:
        """The category names, worst first (``None`` when the preset has none)."""
        return None if self.categories is None else tuple(n for n, _ in self.categories)

    def replace(self, **changes: Any) -> Preset:
        """A copy with some settings changed (validated like the original). A ``refit`` policy
        given replaces the preset's ``hyperparameters`` policy, and the other way round (giving
        a learning one of each is an error).

        Raises:
            TypeError: naming a setting that does not exist.
        """
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise TypeError(f"unknown setting(s) {unknown}; the settings are {sorted(names)}.")
        # one policy is in force: a refit policy given replaces the preset's hyperparameter
        # policy, and a hyperparameter policy given replaces the preset's refit policy
        if changes.get("refit") is not None and "hyperparameters" not in changes:
            changes["hyperparameters"] = "fixed"
        elif "hyperparameters" in changes and "refit" not in changes:
            changes["refit"] = None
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
        name = self.hyperparameters.name
        out["hyperparameters"] = name if name != "custom" else self.hyperparameters.to_dict()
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
#: longer lengthscale, a smaller nugget and ROI-integrated variance reduction, scoring 500
#: random unsampled candidates per trial (``subset_size``) as the paper's presets do, with predictions
#: from a posterior of the noises, gaps and lengthscales (``hyperparameters="learn-all"``: the queries
#: keep the fixed values).
DEFAULT = PAPER_SIMULATION.replace(
    name="roial",
    lengthscales=0.2,
    utility_noise=1e-4,
    acquisition="roi-variance",
    hyperparameters="learn-all",
    description=(
        "roial_torch's defaults: the paper's simulation likelihood, ROI-integrated variance reduction on 500 "
        "random candidates, predictions from a posterior of c_o, the gaps, c_p and the lengthscales, the guessed "
        "lengthscales kept or replaced by the answers (docs/learning.md)."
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
