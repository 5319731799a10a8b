r"""The one home of the hyperparameters: their names, where they live, their priors and units.

Every hyperparameter of an :class:`~roial_torch.models.OrdinalPreferenceGP` has one record in
:data:`TABLE` (a :class:`Hyperparameter`): its name (the same in ``learn=``, a study or sweep
file, a fit's values and a posterior's samples), the module that owns it, its raw parameter and
the name of its prior on that module, whether it is positive (a ``Positive`` constraint, sampled
in log space), whether it lives in the kernel (sampling it batches the kernel), whether the gauge
fixes it, its meaning and its units. The name sets the package uses are derived from it:
:data:`HYPERPARAMETERS`, :data:`POSITIVE_HYPERPARAMETERS`, :data:`KERNEL_HYPERPARAMETERS`,
:data:`DEFAULT_LEARNED`, :data:`MODEL_LEARNABLE`, :data:`SAMPLED_BY_DEFAULT`,
:data:`GAUGE_HYPERPARAMETERS`, :data:`NOISE_HYPERPARAMETERS`, :data:`NOISE_SCALES`, and a
population's :data:`POPULATION_HYPERPARAMETERS`, :data:`POPULATION_LEARNED` and
:data:`PARTICIPANT_LEARNED`.

The functions below are the one reader and writer of a model's hyperparameters, for a single
model and a fully Bayesian one (``K`` members: every value ``K x size``) alike:

- where each lives: :func:`hyperparameter_sites`, :func:`hyperparameter_parameters`,
  :func:`positive_parameter`;
- raw values: :func:`raw_values`, :func:`set_raw_values`, :func:`with_raw_values`;
- positive values: :func:`positive_values`, :func:`set_positive_values`;
- log space, the sampler's coordinates: :class:`LogSpace`;
- plain units (floats and lists): :func:`hyperparameter_values`, :func:`plain_values`;
- priors and what is learned: :func:`prior_entry`, :func:`prior_of`, :func:`learned_hyperparameters`.

They only read attributes of a model (``model.ordinal_likelihood``, ``model.covar_module``, ...)
and import torch when called, so that this module, like :mod:`roial_torch.vocabulary`, loads
without torch (the command line's ``--help``, ``status`` and ``export``).

Example:
    >>> from roial_torch.hyperparameters import LogSpace, set_positive_values
    >>> set_positive_values(model, {"ordinal_noise": 0.2})
    >>> space = LogSpace.of(model, ("ordinal_noise", "lengthscales"))
    >>> theta = space.current()          # D = 1 + d log values
    >>> space.split(theta)["lengthscales"].shape   # d
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "DEFAULT_LEARNED",
    "GAUGE_HYPERPARAMETERS",
    "HYPERPARAMETERS",
    "KERNEL_HYPERPARAMETERS",
    "MODEL_LEARNABLE",
    "NOISE_HYPERPARAMETERS",
    "NOISE_SCALES",
    "OWNERS",
    "PARTICIPANT_LEARNED",
    "POPULATION_HYPERPARAMETERS",
    "POPULATION_LEARNED",
    "POSITIVE_HYPERPARAMETERS",
    "SAMPLED_BY_DEFAULT",
    "TABLE",
    "Hyperparameter",
    "HyperparameterSite",
    "LogSpace",
    "check_hyperparameters",
    "hyperparameter",
    "hyperparameter_parameters",
    "hyperparameter_sites",
    "hyperparameter_values",
    "learned_hyperparameters",
    "owner_modules",
    "plain_values",
    "positive_parameter",
    "positive_values",
    "prior_entry",
    "prior_of",
    "raw_values",
    "set_positive_values",
    "set_raw_values",
    "with_raw_values",
]

#: The modules that own hyperparameters, by the name a :class:`Hyperparameter` gives them:
#: ``model.ordinal_likelihood``, ``model.preference_likelihood``, ``model.covar_module``, its
#: ``base_kernel`` (the kernel itself when it has none) and the model.
OWNERS: tuple[str, ...] = ("ordinal", "preference", "kernel", "base_kernel", "model")


@dataclass(frozen=True)
class Hyperparameter:
    """One hyperparameter: where it lives, how it is constrained, what it means.

    Attributes:
        name: Its one name (:data:`HYPERPARAMETERS`).
        owner: The module holding it, one of :data:`OWNERS`.
        raw: The raw parameter's attribute (``module.<raw>``, constrained by
            ``module.<raw>_constraint``).
        prior: The name its prior is registered under (``module._priors[<prior>]``).
        positive: Whether its value is positive under a ``Positive`` constraint (sampled in log
            space unless the gauge fixes it).
        kernel: Whether it lives in the kernel (members with their own values batch the kernel).
        gauge: Whether it is fixed by a convention (``b_1`` the location, the outputscale the
            scale: changing it with the others leaves every likelihood unchanged).
        learned_by_default: In :data:`DEFAULT_LEARNED`, what a learned policy fits when not told.
        model_learnable: In :data:`MODEL_LEARNABLE`, ``requires_grad`` when a model is built.
        sampled_by_default: In :data:`SAMPLED_BY_DEFAULT`, what the posterior samples when not told.
        noise: In :data:`NOISE_HYPERPARAMETERS`, what the noise report is about.
        meaning: One line on what it is.
        units: The units of its value.
    """

    name: str
    owner: str
    raw: str
    prior: str
    positive: bool
    kernel: bool
    gauge: bool
    learned_by_default: bool
    model_learnable: bool
    sampled_by_default: bool
    noise: bool
    meaning: str
    units: str


_UTILITY = "the utility's units (fixed by b_1 and the outputscale)"

#: Every hyperparameter, in the order of :data:`HYPERPARAMETERS`.
TABLE: tuple[Hyperparameter, ...] = (
    Hyperparameter("ordinal_noise", "ordinal", "raw_noise", "noise_prior", positive=True, kernel=False,
                   gauge=False, learned_by_default=True, model_learnable=True, sampled_by_default=True, noise=True,
                   meaning="c_o, the spread of the utility a label is read from", units=_UTILITY),
    Hyperparameter("threshold_gaps", "ordinal", "raw_threshold_gaps", "threshold_gaps_prior", positive=True,
                   kernel=False, gauge=False, learned_by_default=True, model_learnable=True, sampled_by_default=True,
                   noise=True, meaning="the r - 2 gaps between consecutive thresholds b_2 - b_1, ...", units=_UTILITY),
    Hyperparameter("first_threshold", "ordinal", "raw_first_threshold", "first_threshold_prior", positive=False,
                   kernel=False, gauge=True, learned_by_default=False, model_learnable=False, sampled_by_default=False,
                   noise=False, meaning="b_1, the lowest threshold: it anchors the utility's location",
                   units=_UTILITY),
    Hyperparameter("preference_noise", "preference", "raw_noise", "noise_prior", positive=True, kernel=False,
                   gauge=False, learned_by_default=True, model_learnable=True, sampled_by_default=True, noise=True,
                   meaning="c_p, the spread of the utility difference a preference is read from", units=_UTILITY),
    Hyperparameter("lengthscales", "base_kernel", "raw_lengthscale", "lengthscale_prior", positive=True, kernel=True,
                   gauge=False, learned_by_default=False, model_learnable=True, sampled_by_default=True, noise=False,
                   meaning="the d ARD lengthscales of the kernel", units="the unit cube of the actions"),
    Hyperparameter("outputscale", "kernel", "raw_outputscale", "outputscale_prior", positive=True, kernel=True,
                   gauge=True, learned_by_default=False, model_learnable=False, sampled_by_default=False, noise=False,
                   meaning="the prior variance of the utility: it anchors the utility's scale",
                   units="squared utility units"),
    Hyperparameter("utility_noise", "model", "raw_utility_noise", "utility_noise_prior", positive=True, kernel=False,
                   gauge=False, learned_by_default=False, model_learnable=False, sampled_by_default=False,
                   noise=False, meaning="the nugget added to the prior covariance's diagonal",
                   units="squared utility units"),
    Hyperparameter("population_share", "kernel", "raw_share", "share_prior", positive=False, kernel=True,
                   gauge=False, learned_by_default=False, model_learnable=False, sampled_by_default=False,
                   noise=False, meaning="a participant's share of a population's landscape (a population's kernel)",
                   units="a fraction in [0, 1)"),
)

#: Hyperparameters a refit can learn (:class:`~roial_torch.presets.RefitPolicy` ``learn``,
#: :func:`~roial_torch.mlls.fit_hyperparameters` ``learn``, and the keys of its values).
#: ``population_share`` exists only in a model informed by a population (its share of the
#: population's landscape, :mod:`roial_torch.population`).
HYPERPARAMETERS: tuple[str, ...] = tuple(h.name for h in TABLE)
#: The positive hyperparameters the gauge leaves free: those sampled in log space (the first
#: threshold and the outputscale are fixed by the gauge; the share lies in ``[0, 1)``).
POSITIVE_HYPERPARAMETERS: tuple[str, ...] = tuple(h.name for h in TABLE if h.positive and not h.gauge)
#: The hyperparameters that live in the kernel: sampling one batches the kernel.
KERNEL_HYPERPARAMETERS: tuple[str, ...] = tuple(h.name for h in TABLE if h.kernel)
#: What a learned policy fits when ``learn`` is not given: the noises and the threshold gaps
#: (the gauge fixes ``b_1`` and the outputscale; the lengthscales stay at the preset's values).
DEFAULT_LEARNED: tuple[str, ...] = tuple(h.name for h in TABLE if h.learned_by_default)
#: The hyperparameters a model marks learnable (``requires_grad``) when it is built
#: (:mod:`roial_torch.mlls.fitting`).
MODEL_LEARNABLE: tuple[str, ...] = tuple(h.name for h in TABLE if h.model_learnable)
#: The hyperparameters the posterior samples by default
#: (:func:`~roial_torch.mlls.sample_hyperparameters`; the gauge fixes ``first_threshold`` and
#: ``outputscale``).
SAMPLED_BY_DEFAULT: tuple[str, ...] = tuple(h.name for h in TABLE if h.sampled_by_default)
#: What the noise report is about (:func:`~roial_torch.mlls.noise_report`): c_o, the gaps, c_p.
NOISE_HYPERPARAMETERS: tuple[str, ...] = tuple(h.name for h in TABLE if h.noise)
#: The two directions of the gauge, ``b_1`` and the outputscale: learning both leaves the scale
#: to the priors (:func:`~roial_torch.mlls.diagnostics.check_identifiable`).
GAUGE_HYPERPARAMETERS: tuple[str, ...] = tuple(h.name for h in TABLE if h.gauge)
#: The two noises every noise report needs, c_o and c_p (the gaps are optional there).
NOISE_SCALES: tuple[str, ...] = tuple(h.name for h in TABLE if h.noise and h.raw == "raw_noise")
#: The hyperparameters a population gives a distribution of, in the order it reports them
#: (:meth:`~roial_torch.population.Population.distribution`).
POPULATION_HYPERPARAMETERS: tuple[str, ...] = (
    "population_share", "ordinal_noise", "first_threshold", "preference_noise", "threshold_gaps",
)
#: What :meth:`~roial_torch.population.Population.fit` learns unless told otherwise (and all it
#: can learn): every participant's values of :data:`POPULATION_HYPERPARAMETERS` and the kernels'
#: lengthscales.
POPULATION_LEARNED: tuple[str, ...] = (
    "population_share", "ordinal_noise", "threshold_gaps", "first_threshold", "preference_noise", "lengthscales",
)
#: What a participant informed by a population learns by default: their own share and first
#: threshold (:data:`~roial_torch.population.POPULATION_POLICY`).
PARTICIPANT_LEARNED: tuple[str, ...] = ("population_share", "first_threshold")

_BY_NAME: dict[str, Hyperparameter] = {h.name: h for h in TABLE}


def check_hyperparameters(names: str | Sequence[str], what: str = "learn") -> tuple[str, ...]:
    """Hyperparameter names (one string or several) as a tuple.

    Args:
        names: One name or several, from :data:`HYPERPARAMETERS`.
        what: What they were given as (named in the error).

    Raises:
        ValueError: naming the unknown ones and listing :data:`HYPERPARAMETERS`.
    """
    names = (names,) if isinstance(names, str) else tuple(names)
    unknown = sorted(set(names) - set(HYPERPARAMETERS))
    if unknown:
        raise ValueError(f"unknown hyperparameter(s) {unknown} in {what}; choose from {list(HYPERPARAMETERS)}.")
    return names


def hyperparameter(name: str) -> Hyperparameter:
    """The record of ``name``.

    Raises:
        ValueError: naming it, for a name not in :data:`HYPERPARAMETERS`.
    """
    found = _BY_NAME.get(name)
    if found is None:
        raise ValueError(f"unknown hyperparameter {name!r}; choose from {list(HYPERPARAMETERS)}.")
    return found


# ---------------------------------------------------------------------------- where they live
@dataclass(frozen=True)
class HyperparameterSite:
    """Where a hyperparameter lives in a model: its module, raw parameter and prior.

    Attributes:
        module: The module holding it (a likelihood, the kernel, its base kernel or the model).
        raw: The name of the raw parameter (``module.<raw>``, constrained by
            ``module.<raw>_constraint``).
        prior: The name under which its prior is registered (``module._priors[<prior>]``).
    """

    module: Any
    raw: str
    prior: str


def owner_modules(model: Any, modules: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The module of each owner (:data:`OWNERS`) in ``model``.

    Args:
        model: An :class:`~roial_torch.models.OrdinalPreferenceGP` (or anything with its
            ``ordinal_likelihood``, ``preference_likelihood`` and ``covar_module``).
        modules: Owners' modules that replace the model's (a population model's per-participant
            likelihoods, whose views the model's solver calls).
    """
    kernel = model.covar_module
    out = {
        "ordinal": model.ordinal_likelihood,
        "preference": model.preference_likelihood,
        "kernel": kernel,
        "base_kernel": getattr(kernel, "base_kernel", kernel),
        "model": model,
    }
    out.update(modules or {})
    return out


def hyperparameter_sites(model: Any, modules: Mapping[str, Any] | None = None) -> dict[str, HyperparameterSite]:
    """The one map from each hyperparameter's name (:data:`HYPERPARAMETERS`) to where it lives in
    ``model``, in that order. A site's module may lack the parameter (a custom likelihood or
    kernel): the callers check.

    Args:
        model: The model.
        modules: Owners' modules that replace the model's (:func:`owner_modules`).
    """
    owners = owner_modules(model, modules)
    return {h.name: HyperparameterSite(owners[h.owner], h.raw, h.prior) for h in TABLE}


def _parameter(site: HyperparameterSite) -> Any:
    import torch

    param = getattr(site.module, site.raw, None)
    return param if isinstance(param, torch.nn.Parameter) else None


def hyperparameter_parameters(model: Any, modules: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The raw parameter (a ``torch.nn.Parameter``) of each hyperparameter the model has, by its
    name in :data:`HYPERPARAMETERS` (a custom likelihood or kernel without one is left out).

    Of a fully Bayesian model, the members' (batch shape ``K``).
    """
    out = {}
    for name, site in hyperparameter_sites(model, modules).items():
        param = _parameter(site)
        if param is not None:
            out[name] = param
    return out


def positive_parameter(model: Any, name: str, modules: Mapping[str, Any] | None = None) -> tuple[Any, Any]:
    """``(raw parameter, constraint)`` of a positive hyperparameter (:data:`POSITIVE_HYPERPARAMETERS`):
    ``ordinal_noise``, ``threshold_gaps``, ``preference_noise``, ``lengthscales``,
    ``utility_noise``. Of a fully Bayesian model, the members' (batch shape ``K``).

    Raises:
        ValueError: naming it, for another name, or a model whose module lacks that hyperparameter.
    """
    if name not in POSITIVE_HYPERPARAMETERS:
        raise ValueError(
            f"{name!r} is not a positive hyperparameter of the model; choose from {list(POSITIVE_HYPERPARAMETERS)} "
            "(the first threshold and the outputscale are fixed by the gauge)."
        )
    site = hyperparameter_sites(model, modules)[name]
    param = _parameter(site)
    constraint = getattr(site.module, f"{site.raw}_constraint", None)
    if param is None or constraint is None:
        raise ValueError(f"the model has no {name!r} hyperparameter ({type(site.module).__name__} lacks {site.raw}).")
    return param, constraint


# ---------------------------------------------------------------------------- raw values
def _present(model: Any, names: Iterable[str]) -> dict[str, Any]:
    """The raw parameters of ``names``: a ``ValueError`` naming an unknown one or one the model lacks."""
    params = hyperparameter_parameters(model)
    out = {}
    for name in names:
        if name not in params:
            hyperparameter(name)  # an unknown name
            raise ValueError(f"the model has no {name!r} hyperparameter (its module lacks {_BY_NAME[name].raw}).")
        out[name] = params[name]
    return out


def raw_values(model: Any, names: Iterable[str]) -> dict[str, Any]:
    """Copies of the raw parameters of those of ``names`` the model has (name -> tensor of the
    parameter's shape; a fully Bayesian model's with its batch dimension)."""
    params = hyperparameter_parameters(model)
    return {n: params[n].detach().clone() for n in names if n in params}


def set_raw_values(model: Any, raw: Mapping[str, Any]) -> None:
    """Write raw values (name -> tensor of the parameter's shape) into ``model`` in place.

    Raises:
        ValueError: naming the hyperparameter, for an unknown name, one the model lacks, or a
            value of another shape.
    """
    import torch

    params = _present(model, raw)
    with torch.no_grad():
        for name, value in raw.items():
            param = params[name]
            value = torch.as_tensor(value)
            if value.shape != param.shape:
                raise ValueError(f"{name} needs a raw value of shape {tuple(param.shape)}, got {tuple(value.shape)}.")
            param.copy_(value)


def with_raw_values(model: Any, raw: Mapping[str, Any]) -> Any:
    """A copy of ``model`` (``model._copy()``, in eval mode) holding the raw values ``raw``
    (:func:`set_raw_values`); ``model`` is unchanged."""
    copy = model._copy()
    set_raw_values(copy, raw)
    return copy.eval()


# ---------------------------------------------------------------------------- positive values
def positive_values(model: Any, names: Iterable[str]) -> dict[str, Any]:
    """The values (through the constraints, detached) of positive hyperparameters: name -> ``size``
    tensor of a single model, ``K x size`` of a fully Bayesian one (a shared module's values in
    every row).

    Raises:
        ValueError: as :func:`positive_parameter`.
    """
    batch = model.batch_shape
    out = {}
    for name in names:
        param, constraint = positive_parameter(model, name)
        value = constraint.transform(param.detach())
        if not batch:
            out[name] = value.reshape(-1)
        elif value.shape[:1] == batch:
            out[name] = value.reshape(batch.numel(), -1)
        else:  # a module the members share
            out[name] = value.reshape(1, -1).expand(batch.numel(), -1)
    return out


def set_positive_values(model: Any, values: Mapping[str, Any]) -> None:
    """Set positive hyperparameters (name -> value in the model's units, any shape with the right size).

    The one setter of raw values from positive ones, for a single model (``size`` values) and a
    fully Bayesian one alike (``K x size``: one row per member).

    Raises:
        ValueError: naming the hyperparameter, for a name that is not positive
            (:func:`positive_parameter`), a wrong size or a value that is not positive.
    """
    import torch

    with torch.no_grad():
        for name, value in values.items():
            param, constraint = positive_parameter(model, name)
            value = torch.as_tensor(value).to(param)
            if value.numel() != param.numel() or not bool((value > 0).all()):
                raise ValueError(f"{name} needs {param.numel()} positive value(s), got {value.tolist()}.")
            param.copy_(constraint.inverse_transform(value).reshape(param.shape))


# ---------------------------------------------------------------------------- log space
class LogSpace:
    r"""Positive hyperparameters as one log-space vector :math:`\theta` (``D``), the sampler's coordinates.

    :math:`\theta` stacks :math:`\log` of each named hyperparameter's values (flattened, in the
    order of ``names``).

    Args:
        slots: ``(name, raw parameter, constraint)`` of each hyperparameter, in order
            (:meth:`of` builds them from a model).

    Attributes:
        names: The hyperparameters, in order.
        params: Their raw parameters.
        sizes: Their sizes (``D`` in all).
    """

    def __init__(self, slots: Sequence[tuple[str, Any, Any]]) -> None:
        self.slots = list(slots)
        self.names = tuple(name for name, _, _ in self.slots)
        self.params = [p for _, p, _ in self.slots]
        self.sizes = [p.numel() for p in self.params]

    @classmethod
    def of(cls, model: Any, names: Sequence[str], modules: Mapping[str, Any] | None = None) -> LogSpace:
        """The log space of ``names`` (positive hyperparameters, :func:`positive_parameter`) in ``model``.

        Raises:
            ValueError: as :func:`positive_parameter`.
        """
        return cls([(name, *positive_parameter(model, name, modules)) for name in names])

    @property
    def dim(self) -> int:
        """``D``."""
        return sum(self.sizes)

    def current(self) -> Any:
        r"""The model's :math:`\theta` (``D``), detached."""
        import torch

        with torch.no_grad():
            return torch.cat([c.transform(p).log().reshape(-1) for _, p, c in self.slots])

    def split(self, theta: Any) -> dict[str, Any]:
        r""":math:`\theta` (``... x D``) as name -> ``... x size`` values in the model's units."""
        import torch

        parts = torch.split(theta, self.sizes, dim=-1)
        return {name: part.exp() for name, part in zip(self.names, parts)}

    def set(self, theta: Any) -> None:
        r"""Write :math:`\theta` (``D``) into the raw parameters (through the constraints)."""
        import torch

        with torch.no_grad():
            for (_, p, c), part in zip(self.slots, torch.split(theta, self.sizes)):
                p.copy_(c.inverse_transform(part.exp()).reshape(p.shape))

    def gradient(self, grads: Sequence[Any]) -> Any:
        r"""The gradient in :math:`\theta` (``D``) of a function whose gradients in the raw
        parameters are ``grads`` (one per parameter, of its shape): the chain rule through the
        elementwise constraints, :math:`\partial/\partial\theta = \partial/\partial r \cdot v / v'(r)`."""
        import torch

        out = []
        for (_, p, c), g in zip(self.slots, grads):
            raw = p.detach().clone().requires_grad_(True)
            v = c.transform(raw)
            (dv,) = torch.autograd.grad(v.sum(), raw)  # elementwise transform: its derivative
            out.append((g * v.detach() / dv).reshape(-1))
        return torch.cat(out)


# ---------------------------------------------------------------------------- plain units
def hyperparameter_values(model: Any) -> dict[str, Any]:
    """The model's hyperparameters in plain units (floats and lists of floats).

    ``ordinal_noise``, ``thresholds``, ``preference_noise``, ``utility_noise``, and
    ``lengthscales`` (unit cube), ``outputscale`` and ``population_share`` when the kernel has
    them. Of a fully Bayesian model of ``K`` members each value is the list of the members'
    (``K`` floats, or ``K`` lists: ``thresholds`` ``K x (r - 1)``, ``lengthscales`` ``K x d``; a
    shared kernel's values once).
    """
    import torch

    batch = model.batch_shape
    K = batch.numel() if batch else None
    kernel = model.covar_module
    base = getattr(kernel, "base_kernel", kernel)

    def scalar(t):  # one value (per member)
        return t.detach().item() if K is None else t.detach().reshape(K, -1)[:, 0].tolist()

    def row(t):  # one list (per member)
        return t.detach().tolist() if K is None else t.detach().reshape(K, -1).tolist()

    values: dict[str, Any] = {
        "ordinal_noise": scalar(model.ordinal_likelihood.noise),
        "thresholds": row(model.ordinal_likelihood.thresholds),
        "preference_noise": scalar(model.preference_likelihood.noise),
        "utility_noise": scalar(model.utility_noise),
    }
    if getattr(base, "lengthscale", None) is not None:
        ls = base.lengthscale.detach()
        values["lengthscales"] = ls.reshape(K, -1).tolist() if K is not None and ls.dim() == 3 else \
            ls.reshape(-1).tolist()
    if hasattr(kernel, "outputscale"):
        scales = kernel.outputscale.detach().reshape(-1).tolist()
        values["outputscale"] = scales[0] if K is None else scales
    share = getattr(kernel, "share", None)  # a participant informed by a population
    if torch.is_tensor(share) and (K is not None or share.numel() == 1):
        values["population_share"] = share.detach().reshape(-1).tolist() if share.numel() > 1 else share.item()
    return values


def plain_values(model: Any, *, fallback: Any = None) -> dict[str, Any]:
    """A model's hyperparameters in plain units, with the threshold gaps.

    ``ordinal_noise``, ``thresholds``, ``threshold_gaps``, ``preference_noise``, and those of
    :func:`hyperparameter_values` the model has (a custom likelihood: those of the three it has).

    Args:
        model: The model, or ``None`` (no trial yet).
        fallback: Without a model, what holds the likelihoods (a
            :class:`~roial_torch.models.ModelSetup`).
    """
    if model is not None:
        ordinal, preference = model.ordinal_likelihood, model.preference_likelihood
        standard = all(hasattr(m, a) for m, a in ((ordinal, "noise"), (ordinal, "thresholds"), (preference, "noise")))
        values = hyperparameter_values(model) if standard else {}  # a custom likelihood: what it has, below
    else:
        ordinal, preference = fallback.ordinal_likelihood, fallback.preference_likelihood
        values = {}
    for name, module, attr in (("ordinal_noise", ordinal, "noise"), ("preference_noise", preference, "noise"),
                               ("thresholds", ordinal, "thresholds")):
        value = getattr(module, attr, None)
        if name not in values and value is not None:
            value = value.detach().reshape(-1).tolist()
            values[name] = value if name == "thresholds" else value[0]
    b = values.get("thresholds")
    if b is not None:
        values["threshold_gaps"] = [hi - lo for lo, hi in zip(b[:-1], b[1:])]
    return values


# ---------------------------------------------------------------------------- priors, learned
def prior_entry(model: Any, name: str, modules: Mapping[str, Any] | None = None) -> tuple[Any, Any, Any] | None:
    """``(module, prior, closure)`` of the prior registered on a hyperparameter
    (``closure(module)`` is the value the prior is on, differentiable), or ``None`` when the
    module has no such prior.

    Raises:
        ValueError: naming it, for a name not in :data:`HYPERPARAMETERS`.
    """
    hyperparameter(name)
    site = hyperparameter_sites(model, modules)[name]
    entry = getattr(site.module, "_priors", {}).get(site.prior)
    return None if entry is None else (site.module, entry[0], entry[1])


def prior_of(model: Any, name: str) -> tuple[Any, Any] | None:
    """``(prior, value)`` of a hyperparameter (the value detached, in the prior's units: the
    positive noise, the gaps, ``b_1``, the lengthscales, ...), or ``None`` without a prior.

    Raises:
        ValueError: naming it, for a name not in :data:`HYPERPARAMETERS`.
    """
    entry = prior_entry(model, name)
    if entry is None:
        return None
    module, prior, closure = entry
    return prior, closure(module).detach()


def learned_hyperparameters(model: Any) -> list[str]:
    """The names (:data:`HYPERPARAMETERS`) of the hyperparameters ``model`` learns: those whose
    raw parameter has ``requires_grad``."""
    return [name for name, p in hyperparameter_parameters(model).items() if p.requires_grad]
