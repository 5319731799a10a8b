r"""Study configuration: :class:`StudyConfig`, a study's name, space, settings and seed.

A configuration is validated when it is built, and every error is a
:class:`~roial_torch.studies.outline.StudyConfigError` naming the key of the study file at
fault (``"model.thresholds"``). The settings are a :class:`~roial_torch.presets.Preset` (the
defaults are those of :data:`~roial_torch.presets.PAPER_EXOSKELETON`), which checks what any
settings must be; this module checks what a study adds: the categories a participant reads,
one lengthscale per parameter in its units, the ranges of :data:`HYPERPARAMETER_RANGES`, a
seed, and an acquisition with its options (any that
:func:`~roial_torch.acquisition.factory.resolve_acquisition` accepts: a built-in name or
``"package.module:attr"`` naming a BoTorch acquisition class or a factory).

The configuration is built from the :class:`~roial_torch.presets.Preset`'s own fields: every
field but the preset's ``name`` and ``description`` is a setting of the study, a keyword of
:class:`StudyConfig` and a key of the study file (:data:`SETTING_KEYS` says where; a field it
does not list is a key of ``[model]`` under its own name), so a field added to the preset is a
setting of every study without a change here.

:meth:`StudyConfig.to_dict` and :meth:`StudyConfig.from_dict` use the nested layout of the
TOML study file (:mod:`roial_torch.studies.study_file`), so JSON and TOML share one
validation path. The refit policy is the table ``[model.refit]`` (``every``,
``start_after``, ``learn``, ``fit_options``); ``model.refit_every = k`` is short for
``[model.refit] every = k``.

**A population.** ``[population] studies = ["p01.roial", "p02.roial"]`` names the earlier
participants' studies whose population informs this one (:class:`StudyPopulation`; paths
relative to the study file). ``roial init`` fits the population from them
(:func:`~roial_torch.population.studies.prepare_study_config`) and stores it in the new study as
``population.fitted`` (:meth:`Population.to_record
<roial_torch.population.Population.to_record>`): the study then never reads the earlier files
again, and a resumed study rebuilds exactly the same population. A study informed by a population
learns with the population's hyperparameter policy (the participant's share and ``b_1``,
``docs/population.md``), so a study file giving ``[population]`` with ``model.hyperparameters``,
``model.refit_every`` or ``[model.refit]`` is refused by name rather than one of them ignored.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from roial_torch.checks import SettingError, check_numbers, is_integer, is_number
from roial_torch.presets import PAPER_EXOSKELETON as _EXO
from roial_torch.presets import Preset, RefitPolicy
from roial_torch.studies.outline import (
    MAX_ACTIONS,
    StudyConfigError,
    StudyOutline,
    TrialSchedule,
    space_outline,
    too_many_actions,
)
from roial_torch.vocabulary import ACQUISITION_NAMES, check_category_names

if TYPE_CHECKING:
    from roial_torch.spaces import ActionSpace

__all__ = [
    "HYPERPARAMETER_RANGES", "MAX_ACTIONS", "SETTING_KEYS", "StudyConfig", "StudyConfigError", "StudyOutline",
    "StudyPopulation",
]

#: Accepted ranges ``(low, high)`` of the model's numbers; far outside them the model's
#: arithmetic overflows or underflows (``outputscale = 1e308`` makes every posterior infinite)
#: and the study would stop at its first trial. Lengthscales are compared as a fraction of
#: their parameter's range, ``acquisition.subset_size`` is capped by :data:`MAX_ACTIONS`.
HYPERPARAMETER_RANGES: Mapping[str, tuple[float, float]] = {
    "model.lengthscales": (1e-6, 1e6),
    "model.outputscale": (1e-6, 1e6),
    "model.utility_noise": (1e-12, 1e6),
    "model.ordinal_noise": (1e-6, 1e6),
    "model.preference_noise": (1e-6, 1e6),
    "model.thresholds": (-1e6, 1e6),
    "acquisition.roi_lambda": (-1e6, 1e6),
}

def _is_import_path(v: str) -> bool:
    module, sep, attr = v.partition(":")
    return bool(sep) and all(p.isidentifier() for p in module.split(".")) and all(
        p.isidentifier() for p in attr.split(".")
    )

def _check_range(key: str, values: Sequence[float], fail) -> None:
    lo, hi = HYPERPARAMETER_RANGES[key]
    bad = [v for v in values if not lo <= v <= hi]
    if bad:
        fail(key, f"must be between {lo:g} and {hi:g}, got {bad[0]!r}")

def _categories(cats: Any, fail) -> tuple[tuple[str, str], ...]:
    """A study's categories as ``(name, description)`` pairs (tables with ``name`` and
    ``description`` are accepted too), at least 2, with names :func:`parse_label` tells apart."""
    if isinstance(cats, (str, bytes)) or not isinstance(cats, Sequence):
        fail("categories", f"must be a list of (name, description) pairs, got {cats!r}")
    out = []
    for i, c in enumerate(cats):
        if isinstance(c, Mapping):
            c = (c.get("name"), c.get("description", ""))
        if isinstance(c, (str, bytes)) or not isinstance(c, Sequence) or len(c) != 2:
            fail(f"categories[{i}]", f"must be a (name, description) pair, got {c!r}")
        n, d = c
        if not isinstance(n, str) or not n.strip():
            fail(f"categories[{i}].name", f"must be a non-empty string, got {n!r}")
        if not isinstance(d, str):
            fail(f"categories[{i}].description", f"must be a string, got {d!r}")
        out.append((n, d))
    if len(out) < 2:
        fail("categories", f"at least 2 categories are needed, got {len(out)}")
    try:
        check_category_names([n for n, _ in out])
    except ValueError as e:
        fail("categories", str(e).rstrip("."))
    return tuple(out)

#: The keys of a study file's ``[population]`` table.
_POPULATION_KEYS = ("studies", "fitted")
#: The settings a population study takes from its population's policy (refused beside ``[population]``).
_POLICY_SETTINGS = ("hyperparameters", "refit")


@dataclass(frozen=True)
class StudyPopulation:
    """The earlier studies a study's population comes from, and the population fitted from them.

    Attributes:
        studies: The earlier participants' study files as the study file names them (relative
            to ``folder`` unless absolute), in order: each one a participant of the population.
        folder: The folder relative paths are taken from (the study file's; ``None``: the
            working directory, or a stored study's, which needs them no more).
        fitted: The fitted population's record
            (:meth:`Population.to_record <roial_torch.population.Population.to_record>`), once
            ``roial init`` fitted it (:func:`~roial_torch.population.studies.prepare_study_config`);
            ``None`` before.

    Example:
        >>> StudyPopulation(("p01.roial", "p02.roial"), folder="/data/gait").paths
        ('/data/gait/p01.roial', '/data/gait/p02.roial')
    """

    studies: tuple[str, ...]
    folder: str | None = dataclasses.field(default=None, compare=False)
    fitted: Mapping[str, Any] | None = dataclasses.field(default=None, hash=False, repr=False)

    @property
    def paths(self) -> tuple[str, ...]:
        """The study files' paths (``studies`` joined to ``folder``)."""
        base = self.folder
        return tuple(s if base is None or os.path.isabs(s) else os.path.join(base, s) for s in self.studies)

    def to_dict(self) -> dict[str, Any]:
        """The ``[population]`` table as stored: ``studies`` and, once fitted, ``fitted``."""
        out: dict[str, Any] = {"studies": list(self.studies)}
        if self.fitted is not None:
            out["fitted"] = self.fitted
        return out


def _population(value: Any, folder: str | None, fail) -> StudyPopulation:
    """A :class:`StudyPopulation` from one or from a ``[population]`` table, checked."""
    if isinstance(value, StudyPopulation):
        table = value.to_dict()
        folder = value.folder if value.folder is not None else folder
    elif isinstance(value, Mapping):
        table = value
    else:
        fail("population", f"must be a table with studies = [...], got {value!r}")
    unknown = sorted(set(table) - set(_POPULATION_KEYS))
    if unknown:
        fail(f"population.{unknown[0]}", f"unknown key(s) {unknown}; allowed: {list(_POPULATION_KEYS)}")
    studies = table.get("studies")
    if isinstance(studies, (str, bytes)) or not isinstance(studies, Sequence) or not studies:
        fail("population.studies", f"must be a non-empty list of the earlier participants' study files, got "
                                   f"{studies!r}")
    for i, name in enumerate(studies):
        if not isinstance(name, str) or not name.strip():
            fail(f"population.studies[{i}]", f"must be a study file's path, got {name!r}")
    repeated = sorted({n for n in studies if list(studies).count(n) > 1})
    if repeated:
        fail("population.studies", f"names {repeated[0]!r} more than once: each study is one participant")
    fitted = table.get("fitted")
    if fitted is not None and not isinstance(fitted, Mapping):
        fail("population.fitted", f"must be a population record (a table), got {type(fitted).__name__}")
    return StudyPopulation(tuple(studies), folder, fitted)


#: Where each setting (a :class:`~roial_torch.presets.Preset` field) lives in the study file;
#: a field not listed here is the key of ``[model]`` with its own name.
SETTING_KEYS: Mapping[str, str] = {
    "categories": "categories",
    "thresholds": "model.thresholds", "ordinal_noise": "model.ordinal_noise",
    "preference_noise": "model.preference_noise", "link": "model.link", "lengthscales": "model.lengthscales",
    "outputscale": "model.outputscale", "utility_noise": "model.utility_noise", "refit": "model.refit",
    "roi_lambda": "acquisition.roi_lambda", "subset_size": "acquisition.subset_size",
    "acquisition": "acquisition.name", "training_trials": "study.training_trials",
    "validation_trials": "study.validation_trials",
}

#: The preset's fields that are not settings of a study: a study has its own name.
_NOT_SETTINGS = ("name", "description")
#: The keys of each table of the study file that are not settings.
_OWN_KEYS = {"study": {"name", "seed"}, "model": {"refit_every"}, "acquisition": {"options"}}
_REFIT_FIELDS = tuple(f.name for f in dataclasses.fields(RefitPolicy))


def _settings() -> tuple[str, ...]:
    """The settings of a study: the :class:`~roial_torch.presets.Preset` fields, in its order."""
    return tuple(f.name for f in dataclasses.fields(Preset) if f.name not in _NOT_SETTINGS)


def _key(setting: str) -> str:
    """The study file's key of a setting."""
    return SETTING_KEYS.get(setting, f"model.{setting}")


def _setting(name: str) -> property:
    """A read-only attribute of a :class:`StudyConfig` that is the setting ``name`` of its preset."""
    return property(
        lambda self: getattr(self.settings, name),
        doc=f"The study's ``{name}`` (the :class:`~roial_torch.presets.Preset` field of :attr:`settings`).",
    )


@dataclass(frozen=True, init=False)
class StudyConfig(TrialSchedule):
    r"""Everything fixed about a study before it starts: a name, an action space, the loop's
    settings (a :class:`~roial_torch.presets.Preset`) and a seed.

    The settings are those of :data:`~roial_torch.presets.PAPER_EXOSKELETON` with the
    study's own values, given as keywords named as the preset's fields; each is also an
    attribute of the configuration (``config.roi_lambda`` is ``config.settings.roi_lambda``).

    Args:
        name: Study name.
        space: The action space (:mod:`roial_torch.spaces`).
        categories: ``r >= 2`` pairs ``(name, description)`` ordered worst (label 0) to best.
        lengthscales: One lengthscale per parameter, in that parameter's units.
        seed: Seed of the study's random choices.
        acquisition_options: Keyword arguments of an acquisition class (JSON-serialisable).
        refit_every: Short for ``refit=RefitPolicy(every=refit_every)`` (not with ``refit``).
        population: The earlier studies whose population informs this one: a
            :class:`StudyPopulation` or its table (``{"studies": [...]}``, and ``"fitted"`` once
            fitted); not with ``hyperparameters``, ``refit`` or ``refit_every`` before it is
            fitted (the population's policy is the study's, module docstring).
        folder: The folder the population's relative paths are taken from (the study file's).
        **settings: Any other :class:`~roial_torch.presets.Preset` field but ``name`` and
            ``description``: ``thresholds`` (``r - 1`` of them, by default
            ``-0.5, 0.0, 0.5, ...``), ``ordinal_noise``, ``preference_noise``, ``link``,
            ``outputscale``, ``utility_noise``, ``roi_lambda`` (a number: a study always has
            a region of interest), ``subset_size``, ``training_trials``,
            ``validation_trials``, ``acquisition`` (a built-in name or
            ``"package.module:attr"``), ``refit`` (a
            :class:`~roial_torch.presets.RefitPolicy` or its fields as a mapping) and any
            field the preset has besides.

    Attributes:
        name: Study name.
        space: The action space.
        settings: The loop's settings (categories, model, ROI, candidates, schedule, refit).
        seed: Seed of the study's random choices.
        acquisition_options: Keyword arguments of an acquisition class.
        population: The :class:`StudyPopulation`, or ``None`` for a study of one participant.

    Raises:
        StudyConfigError: naming the key (TOML layout, e.g. ``"model.thresholds"``).
        TypeError: for a keyword that is not a setting.
    """

    name: str
    space: ActionSpace
    settings: Preset
    seed: int
    acquisition_options: Mapping[str, Any]
    population: StudyPopulation | None

    def __init__(
        self,
        name: str,
        space: ActionSpace,
        categories: Sequence[Any],
        lengthscales: Sequence[float],
        *,
        seed: int = 0,
        acquisition_options: Mapping[str, Any] | None = None,
        refit_every: int | None = None,
        population: StudyPopulation | Mapping[str, Any] | None = None,
        folder: str | os.PathLike | None = None,
        **settings: Any,
    ) -> None:
        def fail(key: str, problem: str) -> None:
            raise StudyConfigError(problem, key=key)

        if population is not None:
            population = _population(population, None if folder is None else os.fspath(folder), fail)
            given = [k for k in _POLICY_SETTINGS if settings.get(k) is not None] + (
                ["refit_every"] if refit_every is not None else [])
            if given and population.fitted is None:
                fail(_key(given[0]) if given[0] != "refit_every" else "model.refit_every",
                     "a study informed by a population learns with the population's hyperparameter policy (the "
                     "participant's share and first threshold, docs/population.md); remove it, or the [population] table")
        unknown = sorted(set(settings) - set(_settings()))
        if unknown:
            raise TypeError(f"StudyConfig got unknown setting(s) {unknown}; the settings are {sorted(_settings())}.")
        if refit_every is not None and settings.get("refit") is not None:
            fail("model.refit_every", "give refit_every or a refit table, not both")
        if not isinstance(name, str) or not name.strip():
            fail("study.name", f"must be a non-empty string, got {name!r}")
        from roial_torch.spaces import ActionSpace

        if not isinstance(space, ActionSpace):
            fail("space", f"must be an action space, got {space!r}")
        if space.is_finite and space.size > MAX_ACTIONS:
            fail("space", too_many_actions(space.size))
        cats = _categories(categories, fail)
        r = len(cats)
        thresholds = settings.get("thresholds")
        try:
            lengthscales = check_numbers(lengthscales, "model.lengthscales", positive=True)
            if thresholds is not None:
                thresholds = settings["thresholds"] = check_numbers(thresholds, "model.thresholds", increasing=True)
        except SettingError as err:
            fail(err.setting, err.problem)
        if len(lengthscales) != space.dim:
            fail(
                "model.lengthscales",
                f"needs one lengthscale per parameter ({space.dim}: {', '.join(space.names)}), got {len(lengthscales)}",
            )
        if thresholds is None:
            settings["thresholds"] = tuple(-0.5 + 0.5 * j for j in range(r - 1))
        elif len(thresholds) != r - 1:
            fail("model.thresholds", f"{r} categories need {r - 1} thresholds, got {len(thresholds)}")
        roi_lambda = settings.get("roi_lambda", _EXO.roi_lambda)
        if not is_number(roi_lambda, finite=True):  # a study always has an ROI
            fail("acquisition.roi_lambda", f"must be a number, got {roi_lambda!r}")
        subset_size = settings.get("subset_size", _EXO.subset_size)
        if subset_size != "all" and is_integer(subset_size) and subset_size > MAX_ACTIONS:
            fail("acquisition.subset_size", f"must be an integer 1..{MAX_ACTIONS:,} or \"all\", got {subset_size!r}")
        if not is_integer(seed) or not 0 <= seed < 2**63:
            fail("study.seed", f"must be an integer 0..2**63 - 1, got {seed!r}")
        acquisition = settings.get("acquisition", _EXO.acquisition)
        if not isinstance(acquisition, str) or not (acquisition in ACQUISITION_NAMES or _is_import_path(acquisition)):
            fail("acquisition.name", f"must be one of {list(ACQUISITION_NAMES)} or 'package.module:attr', "
                                     f"got {acquisition!r}")
        opts = {} if acquisition_options is None else acquisition_options
        if not isinstance(opts, Mapping) or not all(isinstance(k, str) for k in opts):
            fail("acquisition.options", f"must be a table of keyword arguments, got {opts!r}")
        if opts and acquisition in ACQUISITION_NAMES:
            fail("acquisition.options",
                 f"the built-in acquisition {acquisition!r} takes no options, got {sorted(opts)}")
        try:
            if refit_every is not None:
                settings["refit"] = RefitPolicy(every=refit_every)
            preset = _EXO.replace(
                name="study", description=f"The settings of study {name!r}.", categories=cats,
                lengthscales=tuple(lengthscales), **settings,
            )
        except SettingError as err:
            fail(*_setting_error(err, refit_every is not None))
        for key in ("outputscale", "utility_noise", "ordinal_noise", "preference_noise", "thresholds", "roi_lambda"):
            value = getattr(preset, key)
            _check_range(_key(key), value if isinstance(value, tuple) else (value,), fail)
        lo, hi = HYPERPARAMETER_RANGES["model.lengthscales"]
        ranges = (space.bounds[1] - space.bounds[0]).tolist()
        for param, v, width in zip(space.names, preset.lengthscales, ranges):
            if not lo <= v / width <= hi:
                fail(
                    "model.lengthscales",
                    f"the lengthscale of {param!r} ({v:g}) must be between {lo:g} and {hi:g} times its "
                    f"range ({width:g})",
                )
        for field_name, value in (
            ("name", name), ("space", space), ("settings", preset), ("seed", seed),
            ("acquisition_options", dict(opts)), ("population", population),
        ):
            object.__setattr__(self, field_name, value)

    @classmethod
    def from_settings(
        cls, name: str, space: ActionSpace, settings: Preset, *, seed: int = 0,
        acquisition_options: Mapping[str, Any] | None = None,
        population: StudyPopulation | Mapping[str, Any] | None = None,
    ) -> StudyConfig:
        """The configuration of a study with every setting of ``settings`` (which must have
        categories and one lengthscale per parameter in user units, as a study file has them);
        only the preset's ``name`` and ``description`` are the study's own. With a
        ``population``, the settings' policy is the population's (``hyperparameters`` and
        ``refit`` are not passed on)."""
        if settings.categories is None or not isinstance(settings.lengthscales, tuple):
            raise StudyConfigError("the settings of a study need categories and one lengthscale per parameter")
        skip = ("categories", "lengthscales") + (_POLICY_SETTINGS if population is not None else ())
        rest = {f: getattr(settings, f) for f in _settings() if f not in skip}
        return cls(name, space, settings.categories, settings.lengthscales, seed=seed,
                   acquisition_options=acquisition_options, population=population, **rest)

    def with_population(self, fitted: Mapping[str, Any]) -> StudyConfig:
        """This configuration with its population fitted (``fitted``: the population's record,
        :meth:`Population.to_record <roial_torch.population.Population.to_record>`).

        Raises:
            StudyConfigError: If the configuration names no population.
        """
        if self.population is None:
            raise StudyConfigError("the study names no population ([population] studies = [...])", key="population")
        data = self.to_dict()
        data["population"] = {"studies": list(self.population.studies), "fitted": fitted}
        return StudyConfig.from_dict(data, folder=self.population.folder)

    @property
    def refit_every(self) -> int | None:
        """How often the hyperparameters are refitted (``None``: never)."""
        return None if self.settings.refit is None else self.settings.refit.every

    # -- derived -----------------------------------------------------------------------
    @property
    def num_categories(self) -> int:
        """Number of ordinal categories ``r``."""
        return len(self.categories)

    @property
    def category_names(self) -> tuple[str, ...]:
        """Category names, label 0 first."""
        return tuple(n for n, _ in self.categories)

    @property
    def outline(self) -> StudyOutline:
        """The :class:`StudyOutline` of this configuration."""
        return StudyOutline.from_dict(self.to_dict())

    # -- serialisation ---------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict with the layout of the TOML file: every setting at its key
        (:data:`SETTING_KEYS`), ``refit`` a table or ``None``."""
        out: dict[str, Any] = {
            "study": {"name": self.name, "seed": self.seed},
            "space": self.space.to_dict(),
            "categories": [{"name": n, "description": d} for n, d in self.categories],
            "model": {},
            "acquisition": {"options": dict(self.acquisition_options)},
        }
        values = self.settings.to_dict()
        for setting in _settings():
            if setting != "categories":
                table, key = _key(setting).split(".", 1)
                out[table][key] = values[setting]
        if self.population is not None:  # absent for a study of one participant: its layout is unchanged
            out["population"] = self.population.to_dict()
        return out

    def loop_arguments(self) -> dict[str, Any]:
        """Keyword arguments of :class:`~roial_torch.loop.ROIAL` for this study
        (:meth:`ROIAL.from_config <roial_torch.loop.ROIAL.from_config>`): its settings as the
        preset (category names and refit policy included), its seed and acquisition options."""
        return dict(
            preset=self.settings,
            acquisition_options=self.acquisition_options or None,
            seed=self.seed,
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, path: str | os.PathLike | None = None,
                  folder: str | os.PathLike | None = None) -> StudyConfig:
        """Build and validate a configuration from the TOML layout (see the module docstring).

        Args:
            data: Nested mapping (a parsed TOML file or :meth:`to_dict` output).
            path: File name used in error messages.
            folder: The folder the population's relative paths are taken from (default: the
                folder of ``path``, when it is a file's).

        Raises:
            StudyConfigError: naming ``path``, the key and the problem.
        """
        if folder is None and path is not None and not str(path).startswith("<"):
            folder = os.path.dirname(os.path.abspath(os.fspath(path)))
        try:
            return cls._from_dict(data, None if folder is None else os.fspath(folder))
        except StudyConfigError as e:
            if path is None:
                raise
            raise StudyConfigError(e.problem, key=e.key, path=path) from None

    @classmethod
    def _from_dict(cls, data: Mapping[str, Any], folder: str | None = None) -> StudyConfig:
        def table(key: str, allowed: set[str], required: set[str] = frozenset()) -> Mapping[str, Any]:
            t = data.get(key, {})
            if not isinstance(t, Mapping):
                raise StudyConfigError(f"must be a table, got {t!r}", key=key)
            unknown = sorted(set(t) - allowed)
            if unknown:
                raise StudyConfigError(
                    f"unknown key(s) {unknown}; allowed: {sorted(allowed)}", key=f"{key}.{unknown[0]}"
                )
            for r in sorted(required - set(t)):
                raise StudyConfigError("is required", key=f"{key}.{r}")
            return t

        if not isinstance(data, Mapping):
            raise StudyConfigError(f"the configuration must be a table/dict, got {type(data).__name__}")
        top = {"study", "space", "categories", "model", "acquisition", "population"}
        unknown = sorted(set(data) - top)
        if unknown:
            raise StudyConfigError(f"unknown top-level key/table; allowed: {sorted(top)}", key=unknown[0])
        for k in ("study", "space", "categories", "model"):
            if k not in data:
                raise StudyConfigError("is required", key=k)
        keys = {t: set(own) for t, own in _OWN_KEYS.items()}
        for setting in _settings():
            if setting != "categories":
                t, k = _key(setting).split(".", 1)
                keys[t].add(k)
        tables = {
            "study": table("study", keys["study"], {"name"}),
            "model": table("model", keys["model"], {"lengthscales"}),
            "acquisition": table("acquisition", keys["acquisition"]),
        }
        space_d = data["space"]
        if not isinstance(space_d, Mapping):
            raise StudyConfigError(f"must be a table, got {space_d!r}", key="space")
        if "type" not in space_d:
            raise StudyConfigError('is required ("grid", "box" or "finite")', key="space.type")
        if space_d["type"] in ("grid", "box", "finite"):
            space_outline(space_d)
        from roial_torch.spaces import space_from_dict

        try:
            space = space_from_dict(space_d)
        except (ValueError, TypeError) as e:
            raise StudyConfigError(str(e), key="space") from None
        cats = data["categories"]
        if isinstance(cats, Sequence) and not isinstance(cats, (str, bytes)):
            for i, c in enumerate(cats):
                if isinstance(c, Mapping):
                    unknown = sorted(set(c) - {"name", "description"})
                    if unknown:
                        raise StudyConfigError(
                            f"unknown key(s) {unknown}; allowed: ['description', 'name']",
                            key=f"categories[{i}].{unknown[0]}",
                        )
                    if "name" not in c:
                        raise StudyConfigError("is required", key=f"categories[{i}].name")
        study, model = tables["study"], tables["model"]
        kwargs: dict[str, Any] = {}
        for setting in _settings():
            if setting not in ("categories", "lengthscales"):
                t, k = _key(setting).split(".", 1)
                if k in tables[t]:
                    kwargs[setting] = tables[t][k]
        for keyword, t, k in (("seed", "study", "seed"), ("refit_every", "model", "refit_every"),
                              ("acquisition_options", "acquisition", "options")):
            if k in tables[t]:
                kwargs[keyword] = tables[t][k]
        if "population" in data:
            kwargs.update(population=data["population"], folder=folder)
        return cls(name=study["name"], space=space, categories=cats, lengthscales=model["lengthscales"], **kwargs)


def _setting_error(err: SettingError, shorthand: bool) -> tuple[str, str]:
    """The study file's key and the problem of a setting's error (``shorthand``: the refit
    policy was given as ``model.refit_every``)."""
    if err.setting in _REFIT_FIELDS:
        if shorthand:
            return "model.refit_every", err.problem + (" (omit it to never refit)" if err.setting == "every" else "")
        return f"model.refit.{err.setting}", err.problem
    return _key(err.setting), err.problem


for _name in _settings():
    setattr(StudyConfig, _name, _setting(_name))
del _name
