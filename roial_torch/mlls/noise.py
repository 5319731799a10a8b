r"""How noisy is this participant? The label and preference noise with posterior intervals.

The ordinal noise :math:`c_o` (how far from the thresholds a label can fall, in utility units),
the preference noise :math:`c_p` (the same for a comparison of two actions) and the threshold
gaps :math:`b_{j+1} - b_j` are summarised from joint samples of the hyperparameters' posterior
(:func:`~roial_torch.mlls.hyperparameter_posterior.sample_hyperparameters`, which also
integrates over the ARD lengthscales).

**Which numbers compare across participants.** :math:`c_o`, :math:`c_p` and the gaps are in the
model's units, which a convention fixes: scaling the utility, both noises and every threshold by
one factor leaves every likelihood unchanged, so the outputscale is fixed at 1; shifting the
utility and every threshold together does too, so :math:`b_1` is fixed
(:mod:`roial_torch.mlls.fitting`'s table). A participant whose utility spans a wider range of
the model's units gets proportionally larger noises and gaps, with the same answers. The ratios
:math:`\mathrm{gap}_j / c_o` (how many label-noise widths separate two thresholds: large means
the categories are used consistently) and :math:`c_p / c_o` (preference noise relative to label
noise) are unchanged by that scale, and are the quantities to compare between participants or
with a truth stated in other units.

**How much is the data's.** Beside each quantity the report gives its prior's 90% interval
(Monte Carlo over the registered priors, :data:`PRIOR_DRAWS` draws) and the *narrowing*: the
width of the posterior's 90% interval over the prior's, both measured in log space (the
quantities are positive and their priors log-normal), so 1 means the data did not narrow it and
0.25 that they narrowed it fourfold. A quantity the data cannot inform is flagged: ``c_p``
without comparisons (and ``c_p/c_o`` then rests on ``c_p``'s prior), ``c_o`` and the gaps
without labels; one whose interval is still :data:`WEAKLY_INFORMED` of the prior's or wider is
flagged as hardly informed.

**Of a loop: the values it uses.** ``noise_report(loop)`` reports the hyperparameters the
loop's user model holds (:meth:`ROIAL.hyperparameters_in_force
<roial_torch.loop.ROIAL.hyperparameters_in_force>`: the last refresh of its policy, on the
answers that refresh used): under ``"posterior"`` the mixture's own samples (nothing is drawn
again), under ``"map"`` the values in force beside the posterior of the same answers and the
same hyperparameters (a Laplace approximation started at those values), and before anything is
learned the preset's values alone. The policy, the source and the trial the values were fitted
at head the report. A fresh posterior on every answer (and the lengthscales too) is a separate,
named request: ``noise_report(loop, refit=True)`` (``roial status --noise --refit``); its
report still says which values the user's model uses. ``roial status --noise``, the server's
``/api/status`` and its page show the same values in force.

**A number to read.** ``label_flip`` is the probability that a label differs from the
noiseless one (the category the utility lies in), at a typical action: averaged over the tried
actions, at the model's predicted (posterior mean) utility there, for each posterior sample of
``c_o`` and the gaps (with the model's ``b_1``), then summarised as the median and 90% interval
over the samples (:func:`label_flip_probability`).

Example:
    >>> report = noise_report(loop)  # the values a ROIAL loop's user model uses, with intervals
    >>> print(report)
    >>> report.quantities["c_p/c_o"]  # (median, 5%, 95%)
    >>> fresh = noise_report(loop, refit=True)  # a posterior of every answer, lengthscales included
    >>> noise_report(model)  # a model given alone: the posterior of its answers
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import torch
from torch import Tensor

from roial_torch.checks import as_integer
from roial_torch.hyperparameters import (
    NOISE_HYPERPARAMETERS,
    NOISE_SCALES,
    hyperparameter_parameters,
    hyperparameter_sites,
    prior_of,
)
from roial_torch.likelihoods.links import log_cdf_interval
from roial_torch.likelihoods.ordinal import noiseless_labels
from roial_torch.mlls.hyperparameter_posterior import (
    DEFAULT_NAMES,
    HyperparameterSamples,
    sample_hyperparameters,
)
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP

__all__ = ["NoiseReport", "label_flip_probability", "noise_quantities", "noise_report"]

#: The quantiles of a report: the 90% interval's ends and the median.
_LOWER, _UPPER = 0.05, 0.95
#: Draws from the priors for their 90% intervals (the 5% quantile to about 0.4% of its value
#: for a LogNormal(., 0.5) prior).
PRIOR_DRAWS = 100_000
#: A posterior interval at least this fraction of its prior's width (in log space) is flagged
#: as hardly informed by the data.
WEAKLY_INFORMED = 0.8
#: What each reported quantity is learned from: labels, comparisons, or both.
_LABELS, _COMPARISONS = "labels", "comparisons"


def _learned_from(name: str) -> tuple[str, ...]:
    if name == "c_p":
        return (_COMPARISONS,)
    if name == "c_p/c_o":
        return (_COMPARISONS, _LABELS)
    return (_LABELS,)  # c_o, the gaps and gap/c_o


def label_flip_probability(f: Tensor, thresholds: Tensor, noise: Tensor | float, link: Any = "logit") -> Tensor:
    r"""The probability that a label differs from the noiseless one at utilities ``f``.

    With the noiseless label :math:`y_0` of :math:`f` (:math:`b_{y_0} \le f < b_{y_0+1}`,
    :func:`~roial_torch.likelihoods.ordinal.noiseless_labels`), it is
    :math:`1 - P(y_0 \mid f) = 1 - [g((b_{y_0+1} - f)/c_o) - g((b_{y_0} - f)/c_o)]`: the chance that
    the latent noise carries the answer across a threshold.

    Args:
        f: Utilities, any shape ``...``.
        thresholds: The ``r - 1`` increasing thresholds.
        noise: The ordinal noise :math:`c_o > 0`.
        link: The link :math:`g` (``"logit"``, ``"probit"`` or a :class:`~roial_torch.likelihoods.Link`).

    Returns:
        Probabilities of ``f``'s shape.
    """
    f = torch.as_tensor(f)
    b = torch.as_tensor(thresholds).to(f).reshape(-1)
    c = torch.as_tensor(noise).to(f).reshape(())
    y0 = noiseless_labels(f, b)
    inf = torch.full((1,), float("inf"), dtype=f.dtype, device=f.device)
    edges = torch.cat([-inf, b, inf])
    upper = torch.where(y0 == b.numel(), inf, (edges[(y0 + 1).clamp_max(b.numel())] - f) / c)
    lower = torch.where(y0 == 0, -inf, (edges[y0] - f) / c)
    return (1 - log_cdf_interval(upper, lower, link).exp()).clamp_min(0.0)


def noise_quantities(values: dict[str, Tensor]) -> dict[str, Tensor]:
    r"""The reported quantities of hyperparameter values, each a ``K`` tensor.

    Args:
        values: Name -> ``K x size`` tensor, as
            :attr:`~roial_torch.mlls.hyperparameter_posterior.HyperparameterSamples.values`
            (``ordinal_noise`` and ``preference_noise`` required, ``threshold_gaps`` optional).

    Returns:
        In order: ``"c_o"``, ``"c_p"``, ``"gap_1"`` ... ``"gap_{r-2}"`` (:math:`b_{j+1} - b_j`),
        ``"gap_1/c_o"`` ... (each gap over :math:`c_o`) and ``"c_p/c_o"``.
    """
    c_o = values["ordinal_noise"][..., 0]
    c_p = values["preference_noise"][..., 0]
    gaps = values.get("threshold_gaps")
    gaps = [] if gaps is None else list(gaps.unbind(-1))
    out = {"c_o": c_o, "c_p": c_p}
    out.update({f"gap_{j + 1}": g for j, g in enumerate(gaps)})
    out.update({f"gap_{j + 1}/c_o": g / c_o for j, g in enumerate(gaps)})
    out["c_p/c_o"] = c_p / c_o
    return out


@dataclass(frozen=True)
class NoiseReport:
    r"""Posterior medians and 90% intervals of a participant's noise (module docstring).

    Attributes:
        quantities: Name -> ``(median, 5%, 95%)`` of the posterior samples (names of
            :func:`noise_quantities`). ``c_o``, ``c_p`` and ``gap_j`` are in the model's units
            (the gauge fixes ``b_1`` and the outputscale); the ratios ``gap_j/c_o`` and
            ``c_p/c_o`` are free of that convention and compare across participants.
        map_values: Name -> the value at the posterior's mode (the log-space MAP the samples
            are centred on).
        num_labels: Ordinal labels the posterior rests on.
        num_comparisons: Pairwise comparisons it rests on.
        method: The sampling method (``"laplace"``, ``"importance"`` or ``"metropolis"``).
        num_samples: Posterior samples the quantiles are taken over.
        diagnostics: The method's diagnostics (``"pareto_k"`` and ``"ess"`` for importance
            sampling: a Pareto :math:`\hat k` above 0.7 means the weights, and the intervals, are
            unreliable; ``"acceptance"`` for Metropolis; ``"evaluations"`` of the density).
        samples: The hyperparameter samples the report was built from.
        prior_intervals: Name -> ``(5%, 95%)`` of the quantity under the model's priors
            (``None`` where a prior is missing or cannot be sampled).
        narrowing: Name -> the posterior 90% interval's width over the prior's, in log space
            (1: the data did not narrow it; ``None`` without a prior interval).
        flags: Name -> why a quantity is (mostly) its prior: ``"prior only: no comparisons"``
            (``c_p`` of a labels-only study), ``"c_p from its prior only: no comparisons"``
            (``c_p/c_o``), ``"prior only: no labels"``, or ``"hardly informed: ..."``. Quantities
            the data inform are absent.
        trials: The indices (from 0) of the trials whose answers the posterior rests on (the
            training trials with a label or a preference), or ``None`` for a model given alone.
        units: One sentence on the model's units (what fixes the scale and location).
        label_flip: ``(median, 5%, 95%)`` of the probability that a label differs from the
            noiseless one at a typical tried action (module docstring), or ``None``.
        source: What the quantities are of: ``"refresh"`` (the values a loop's user model uses,
            from its policy's last refresh: a posterior mixture's samples, or the posterior of the
            same answers beside the MAP values in force), ``"refit"`` (the same for a loop's last
            :meth:`~roial_torch.loop.ROIAL.refit`), ``"preset"`` (nothing learned: the preset's
            values, no posterior, ``quantities`` empty), ``"fresh"`` (a fresh posterior of every
            answer, ``refit=True``) or ``"model"`` (a model given alone).
        policy: The loop's hyperparameter policy (``None`` for a model given alone).
        in_force: The quantities (:func:`noise_quantities`' names) of the values the loop's user
            model uses, one number each (a posterior mixture's members' medians); for a model
            given alone, its own values.
        fitted_at: The index (from 0) of the last trial whose answer the values in force rest on
            (``None``: the preset's values, or a model given alone).
        in_force_note: One line on the values in force (the loop's
            :meth:`~roial_torch.loop.learning.ValuesInForce.describe`), or ``""``.
        mixture: Whether the samples are a posterior mixture's members, the model the user sees
            (``"posterior"``), rather than draws from a posterior beside point values.
    """

    quantities: dict[str, tuple[float, float, float]]
    map_values: dict[str, float]
    num_labels: int
    num_comparisons: int
    method: str
    num_samples: int
    diagnostics: dict[str, float] = field(default_factory=dict)
    samples: HyperparameterSamples | None = field(default=None, repr=False, compare=False)
    prior_intervals: dict[str, tuple[float, float] | None] = field(default_factory=dict)
    narrowing: dict[str, float | None] = field(default_factory=dict)
    flags: dict[str, str] = field(default_factory=dict)
    trials: tuple[int, ...] | None = None
    units: str = ""
    label_flip: tuple[float, float, float] | None = None
    source: str = "model"
    policy: str | None = None
    in_force: dict[str, float] | None = None
    fitted_at: int | None = None
    in_force_note: str = ""
    mixture: bool = False

    @classmethod
    def from_samples(
        cls,
        samples: HyperparameterSamples,
        *,
        num_labels: int,
        num_comparisons: int,
        model: OrdinalPreferenceGP | None = None,
        trials: tuple[int, ...] | None = None,
    ) -> NoiseReport:
        """The report of given hyperparameter samples (at least 2, with both noises among them).

        With the ``model`` they were drawn for, the report also has the prior intervals, the
        narrowing, the flags, the units and ``label_flip``; ``trials`` are the indices of the
        trials behind the model's data, when known."""
        if samples.num_samples < 2:
            raise ValueError(f"a noise report needs at least 2 samples for its intervals, got {samples.num_samples}.")
        missing = [n for n in NOISE_SCALES if n not in samples.values]
        if missing:
            raise ValueError(f"the samples have no {missing[0]!r}: sample it to report the noise.")
        q = torch.tensor([0.5, _LOWER, _UPPER], dtype=samples.mode.dtype)
        quantities = {
            name: tuple(torch.quantile(v, q).tolist()) for name, v in noise_quantities(samples.values).items()
        }
        sizes = [v.shape[-1] for v in samples.values.values()]
        at_mode = {
            name: part.exp().unsqueeze(0) for name, part in zip(samples.names, torch.split(samples.mode, sizes))
        }
        map_values = {name: v.item() for name, v in noise_quantities(at_mode).items()}
        priors = {} if model is None else _prior_intervals(model, list(quantities))
        narrowing = {}
        for name, (_, lo, hi) in quantities.items():
            prior = priors.get(name)
            narrowing[name] = None if prior is None else _log_width(lo, hi) / _log_width(*prior)
        counts = {_LABELS: int(num_labels), _COMPARISONS: int(num_comparisons)}
        flags = {}
        for name in quantities:
            missing = [kind for kind in _learned_from(name) if counts[kind] == 0]
            if missing and len(_learned_from(name)) == 1:
                flags[name] = f"prior only: no {missing[0]}"
            elif missing:
                which = "c_p" if missing[0] == _COMPARISONS else "c_o"
                flags[name] = f"{which} from its prior only: no {missing[0]}"
            elif narrowing[name] is not None and narrowing[name] >= WEAKLY_INFORMED:
                flags[name] = f"hardly informed: its interval is {narrowing[name]:.2f} of the prior's width"
        return cls(
            quantities, map_values, int(num_labels), int(num_comparisons), samples.method, samples.num_samples,
            dict(samples.diagnostics), samples, prior_intervals=priors, narrowing=narrowing, flags=flags,
            trials=None if trials is None else tuple(int(t) for t in trials),
            units="" if model is None else _units(model),
            label_flip=None if model is None else _label_flip(model, samples),
        )

    def rows(self) -> list[dict[str, Any]]:
        """One dict per quantity: ``name``, ``median``, ``lower`` (5%), ``upper`` (95%), ``map``,
        ``in_force`` (the value the loop's user model uses, or ``None``), ``prior_lower`` and
        ``prior_upper`` (the prior's 90% interval, or ``None``), ``narrowing`` and ``flag``
        (``None`` when the data inform it)."""
        out = []
        for name, (m, lo, hi) in self.quantities.items():
            prior = self.prior_intervals.get(name)
            out.append({
                "name": name, "median": m, "lower": lo, "upper": hi, "map": self.map_values[name],
                "in_force": None if self.in_force is None else self.in_force.get(name),
                "prior_lower": None if prior is None else prior[0], "prior_upper": None if prior is None else prior[1],
                "narrowing": self.narrowing.get(name), "flag": self.flags.get(name),
            })
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers (JSON-serialisable): the rows, the counts, the method and its diagnostics,
        the trials, the units, ``label_flip``, and the source and the values in force."""
        return {"rows": self.rows(), "num_labels": self.num_labels, "num_comparisons": self.num_comparisons,
                "method": self.method, "num_samples": self.num_samples, "diagnostics": dict(self.diagnostics),
                "trials": None if self.trials is None else list(self.trials), "units": self.units,
                "label_flip": None if self.label_flip is None else list(self.label_flip),
                "source": self.source, "policy": self.policy, "in_force": self.in_force,
                "fitted_at": self.fitted_at, "in_force_note": self.in_force_note}

    def lines(self) -> list[str]:
        """The table of :meth:`__str__`, one string per line."""
        out = self._head()
        if not self.quantities:
            return out
        point = self.source in ("refresh", "refit") and not self.mixture and self.in_force is not None
        shown = "the value in force, " if point else ""
        posterior = ("posterior: the mixture's members" if self.mixture else
                     "posterior of the same answers" if point else "posterior")
        out.append(f"Noise from {self.num_labels} labels and {self.num_comparisons} comparisons "
                   f"({self.method} {posterior}, {self.num_samples} samples; {shown}median [90% interval], "
                   f"{'' if point else 'MAP, '}the prior's 90% interval and the posterior's width over the prior's)")
        if self.trials is not None:
            out.append(f"  trials used: {len(self.trials)} ({_trial_numbers(self.trials)}: the training trials with "
                       "an answer; validation trials never train the model)")
        width = max(len(name) for name in self.quantities)
        for row in self.rows():
            value = (f"  in force {row['in_force']:<9.4g}" if point else "")
            line = f"  {row['name']:<{width}}{value}  {row['median']:9.4g} [{row['lower']:9.4g}, {row['upper']:9.4g}]"
            if not point:
                line += f"  MAP {row['map']:.4g}"
            if row["prior_lower"] is not None:
                line += f"  prior [{row['prior_lower']:.4g}, {row['prior_upper']:.4g}], width {row['narrowing']:.2f}"
            if row["flag"] is not None:
                line += f"  ({row['flag']})"
            out.append(line)
        if self.label_flip is not None:
            m, lo, hi = self.label_flip
            out.append(f"  a label differs from the noiseless one at a typical tried action with probability "
                       f"{m:.3g} [{lo:.3g}, {hi:.3g}]")
        shown = {k: v for k, v in self.diagnostics.items() if k != "evaluations"}
        if shown:
            out.append("  diagnostics: " + ", ".join(f"{k} {v:.3g}" for k, v in shown.items()))
        out.append(f"  units: {self.units}" if self.units else
                   "  (c_o, c_p and gaps in the model's units; the ratios compare across participants)")
        return out

    def _head(self) -> list[str]:
        """The lines before the table: what the values in force are, and what the table is of."""
        if self.source == "model" or not self.in_force_note:
            return []
        if self.source == "fresh":
            return [f"A fresh posterior of every answer (refit=True), not the values the user's model uses: "
                    f"{self.in_force_note}"]
        ask = "noise_report(loop, refit=True), roial status --noise --refit"
        if not self.quantities:
            values = ", ".join(f"{k} {v:.3g}" for k, v in (self.in_force or {}).items())
            return [f"Noise in force: {self.in_force_note}", f"  {values}",
                    f"  (not fitted to the answers; a posterior of every answer: {ask})"]
        return [f"Noise in force: {self.in_force_note}", f"  (a fresh posterior of every answer instead: {ask})"]

    def __str__(self) -> str:
        return "\n".join(self.lines())


def _log_width(lower: float, upper: float) -> float:
    return math.log(upper) - math.log(lower)


def _prior_draws(model: OrdinalPreferenceGP, name: str, size: int) -> Tensor | None:
    """``PRIOR_DRAWS x size`` draws of a hyperparameter's registered prior, or ``None``."""
    found = prior_of(model, name)
    if found is None:
        return None
    prior, _ = found
    try:
        draws = prior.sample(torch.Size([PRIOR_DRAWS])).reshape(PRIOR_DRAWS, -1)
        if draws.shape[1] == 1 and size > 1:  # one prior for every entry
            draws = prior.sample(torch.Size([PRIOR_DRAWS, size])).reshape(PRIOR_DRAWS, size)
    except (NotImplementedError, RuntimeError):
        return None
    return draws if draws.shape[1] == size else None


def _prior_intervals(model: OrdinalPreferenceGP, names: list[str]) -> dict[str, tuple[float, float] | None]:
    """The 90% interval of each reported quantity under the priors (independent, as registered)."""
    sizes = {name: 1 for name in NOISE_SCALES}
    sizes["threshold_gaps"] = max(getattr(model.ordinal_likelihood, "num_categories", 2) - 2, 0)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        values = {n: _prior_draws(model, n, k) for n, k in sizes.items() if k > 0}
    out: dict[str, tuple[float, float] | None] = {name: None for name in names}
    if any(values.get(name) is None for name in NOISE_SCALES):
        return out
    if sizes["threshold_gaps"] > 0 and values.get("threshold_gaps") is None:
        values.pop("threshold_gaps")
    q = torch.tensor([_LOWER, _UPPER], dtype=torch.float64)
    for name, v in noise_quantities({k: v.to(torch.float64) for k, v in values.items()}).items():
        if name in out:
            lo, hi = torch.quantile(v, q).tolist()
            out[name] = (lo, hi)
    return out


def _units(model: OrdinalPreferenceGP) -> str:
    b1 = model.ordinal_likelihood.thresholds.detach().reshape(-1)[0].item()
    outputscale = getattr(model.covar_module, "outputscale", None)
    scale = ("the kernel's own scale" if outputscale is None else
             f"a prior standard deviation of {outputscale.detach().reshape(-1)[0].item() ** 0.5:.3g} for the utility")
    return (f"c_o, c_p and the gaps are in the model's utility units, a convention fixed by {scale} and the first "
            f"threshold at b_1 = {b1:.3g} (scaling or shifting the utility with the thresholds changes no "
            "answer's probability); the ratios gap/c_o and c_p/c_o are free of it.")


def _label_flip(model: OrdinalPreferenceGP, samples: HyperparameterSamples) -> tuple[float, float, float] | None:
    """``(median, 5%, 95%)`` over the samples of the tried actions' mean label-flip probability."""
    lik = model.ordinal_likelihood
    if not hasattr(lik, "thresholds") or "ordinal_noise" not in samples.values:
        return None
    with torch.no_grad():
        f = model.predict(model.datapoints)[0]
    b1 = lik.thresholds.detach().reshape(-1)[:1].to(f)
    c = samples.values["ordinal_noise"][:, 0].to(f)
    gaps = samples.values.get("threshold_gaps")
    per_sample = []
    for k in range(samples.num_samples):
        # the sample's thresholds (b_1 is the model's, fixed by the gauge); the model's own when
        # the gaps were not sampled
        b = lik.thresholds.detach().to(f) if gaps is None else torch.cat([b1, b1 + gaps[k].to(f).cumsum(0)])
        per_sample.append(label_flip_probability(f, b, c[k], getattr(lik, "link", "logit")).mean())
    q = torch.tensor([0.5, _LOWER, _UPPER], dtype=f.dtype)
    return tuple(torch.quantile(torch.stack(per_sample), q).tolist())


def _trial_numbers(trials: tuple[int, ...]) -> str:
    """Trial indices (from 0) as numbers (from 1) in runs: ``"#1-#12, #14"``; ``"none"`` when empty."""
    if not trials:
        return "none"
    runs, start, prev = [], trials[0], trials[0]
    for t in (*trials[1:], None):
        if t is not None and t == prev + 1:
            prev = t
            continue
        runs.append(f"#{start + 1}" if start == prev else f"#{start + 1}-#{prev + 1}")
        if t is not None:
            start = prev = t
    return ", ".join(runs)


def noise_report(
    model_or_loop: Any,
    *,
    refit: bool | None = None,
    num_samples: int | None = None,
    method: str | None = None,
    generator: int | torch.Generator | None = None,
) -> NoiseReport:
    r"""How noisy is this participant: :math:`c_o`, :math:`c_p`, the gaps and their ratios, with intervals.

    Of a :class:`~roial_torch.loop.ROIAL` loop, by default, the values its user model uses
    (:meth:`~roial_torch.loop.ROIAL.hyperparameters_in_force`: the policy's last refresh, fitted on
    the answers up to it): under ``"posterior"`` the mixture's own samples (nothing is drawn
    again); under ``"map"`` (or after :meth:`~roial_torch.loop.ROIAL.refit`) the values in force
    beside ``num_samples`` draws of the posterior of the same answers and the same hyperparameters
    (a Laplace approximation started at those values); before anything is learned, the preset's
    values alone (``quantities`` empty). With ``refit=True``, a fresh posterior of every answer the
    loop has (of the query model: :math:`\log c_o`, the log gaps, :math:`\log c_p` and the log
    lengthscales), which is what a model given alone always gets. Medians and 5%-95% quantiles
    (module docstring: why the ratios are the comparable quantities). Nothing is modified.

    Args:
        model_or_loop: An :class:`~roial_torch.models.OrdinalPreferenceGP`, or a
            :class:`~roial_torch.loop.ROIAL` loop with answered trials, e.g.
            :func:`~roial_torch.studies.session.loop_from_store` of a stored study.
        refit: For a loop, ``True`` for a fresh posterior of every answer instead of the values in
            force (default ``False``). A model given alone has no values in force: its report is
            the posterior of its answers (``refit=False`` is refused there).
        num_samples: Posterior samples (at least 2; default 64). Not for a loop's posterior
            mixture, whose samples are its members (the policy's ``num_samples``).
        method: The method of :func:`~roial_torch.mlls.hyperparameter_posterior.sample_hyperparameters`:
            ``"laplace"`` (the default, the cheapest), ``"importance"`` (with Pareto
            :math:`\hat k` and effective sample size as diagnostics) or ``"metropolis"``. Not for
            a loop's posterior mixture (the policy's method drew it).
        generator: Seed or ``torch.Generator`` of the draws (default 0: the report is
            deterministic given it). Not for a loop's posterior mixture.

    Returns:
        A :class:`NoiseReport` (its ``source`` says which of the above it is).

    Raises:
        ValueError: If the loop has no trials yet, the model has no labels and no comparisons,
            its likelihoods have no learnable noise, ``num_samples < 2``, or a draw's setting is
            given for a loop's posterior mixture (whose samples are its members).
        TypeError: If ``model_or_loop`` is neither a model nor a loop.
    """
    if num_samples is not None:
        count = as_integer(num_samples)
        if count is None or count < 2:
            raise ValueError(f"num_samples must be an integer >= 2 (the intervals are quantiles), got {num_samples!r}.")
        num_samples = count
    draws = {"num_samples": num_samples, "method": method, "generator": generator}
    settings = {"num_samples": 64 if num_samples is None else num_samples, "method": method or "laplace",
                "generator": 0 if generator is None else generator}
    if isinstance(model_or_loop, OrdinalPreferenceGP):
        if refit is False:
            raise ValueError("refit=False needs a loop: a model given alone has no values in force, its report is the "
                             "posterior of its answers (leave refit out).")
        return _posterior_report(model_or_loop, list(DEFAULT_NAMES), **settings)
    in_force_of = getattr(model_or_loop, "hyperparameters_in_force", None)
    if not callable(in_force_of):
        raise TypeError(f"noise_report takes an OrdinalPreferenceGP or a ROIAL loop, got {type(model_or_loop).__name__}.")
    query = model_or_loop.query_model
    if query is None:
        raise ValueError("the loop has no model yet: the noise can be reported once a trial is answered.")
    if not isinstance(query, OrdinalPreferenceGP):  # pragma: no cover - the loop's query model is one
        raise TypeError(f"noise_report needs a loop whose query model is an OrdinalPreferenceGP, got {type(query).__name__}.")
    vif = in_force_of()
    trials = [t.index for t in getattr(model_or_loop, "trials", ())
              if t.phase == "training" and (t.label is not None or t.preference is not None)]
    context = {"source": "fresh" if refit else vif.source, "policy": vif.policy, "in_force_note": vif.describe(),
               "fitted_at": vif.trial_index}
    if refit:
        report = _posterior_report(query, list(DEFAULT_NAMES), **settings, trials=tuple(trials))
        return replace(report, in_force=_point_quantities(vif.values), **context)
    used = tuple(trials) if vif.trial_index is None else tuple(t for t in trials if t <= vif.trial_index)
    if vif.samples is not None:  # the posterior mixture the user sees: its members are the samples
        given = [k for k, v in draws.items() if v is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: the values in force are the mixture of the policy's "
                             f"{vif.num_samples} posterior samples, reported as they are; for new draws from a "
                             "posterior of every answer, pass refit=True.")
        samples = _with_fixed_noises(vif.samples, vif.model)
        data = vif.model.feedback
        report = NoiseReport.from_samples(samples, num_labels=data.ordinal_indices.numel(),
                                          num_comparisons=data.comparisons.shape[0], model=vif.model, trials=used)
        medians = {name: m for name, (m, _, _) in report.quantities.items()}
        return replace(report, in_force=medians, mixture=True, **context)
    present = hyperparameter_parameters(vif.model)
    names = [n for n in DEFAULT_NAMES if n in vif.learned and n in present]
    if not names:  # the preset's values, or nothing learned that a posterior could be drawn of
        data = vif.model.feedback
        return NoiseReport({}, {}, data.ordinal_indices.numel(), data.comparisons.shape[0], settings["method"], 0,
                           trials=used, units=_units(vif.model), in_force=_point_quantities(vif.values), **context)
    report = _posterior_report(vif.model, names, **settings, trials=used)
    return replace(report, in_force=_point_quantities(vif.values), **context)


def _point_quantities(values: dict[str, Any]) -> dict[str, float]:
    """:func:`noise_quantities` of one set of plain values (``ordinal_noise``, ``preference_noise``,
    ``threshold_gaps``), each a float."""
    one = {name: torch.as_tensor(values[name], dtype=torch.float64).reshape(1, -1)
           for name in NOISE_HYPERPARAMETERS if values.get(name) is not None}
    if any(name not in one for name in NOISE_SCALES):
        return {}
    return {name: v.item() for name, v in noise_quantities(one).items()}


def _with_fixed_noises(samples: HyperparameterSamples, model: OrdinalPreferenceGP) -> HyperparameterSamples:
    """``samples`` with a noise they do not hold (a policy that does not learn it) as the model's
    fixed value in every sample, so that every quantity can be reported."""
    values = dict(samples.values)
    K = samples.num_samples
    sites = hyperparameter_sites(model)
    for name in NOISE_SCALES:
        module = sites[name].module
        if name not in values and getattr(module, "noise", None) is not None:
            values[name] = module.noise.detach().reshape(1, 1).expand(K, 1).to(samples.mode.dtype)
    return samples if len(values) == len(samples.values) else replace(samples, values=values)


def _posterior_report(
    model: OrdinalPreferenceGP,
    names: list[str],
    *,
    num_samples: int,
    method: str,
    generator: int | torch.Generator | None,
    trials: tuple[int, ...] | None = None,
) -> NoiseReport:
    """The report of ``num_samples`` draws of the posterior of ``model``'s answers over ``names``
    (started at the model's values), a noise it does not sample held at its value."""
    data = model.feedback
    num_labels, num_comparisons = data.ordinal_indices.numel(), data.comparisons.shape[0]
    if num_labels + num_comparisons == 0:
        raise ValueError("the model has no labels and no comparisons: there is nothing to learn the noise from.")
    present = hyperparameter_parameters(model)
    missing = [n for n in NOISE_SCALES if n not in present]
    if missing:
        raise ValueError(f"the model has no {missing[0]!r} hyperparameter (a custom likelihood without one).")
    names = [n for n in names if n in present]
    samples = sample_hyperparameters(model, num_samples, method=method, names=names, generator=generator)
    return NoiseReport.from_samples(_with_fixed_noises(samples, model), num_labels=num_labels,
                                    num_comparisons=num_comparisons, model=model, trials=trials)
