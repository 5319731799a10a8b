r"""How noisy are the participants of a population, and how different: :func:`population_noise_report`.

Each participant ``p`` of a :class:`~roial_torch.population.Population` has their own ordinal
noise :math:`c_{o,p}`, threshold gaps and preference noise :math:`c_{p,p}`
(:mod:`roial_torch.population.likelihoods`). The report gives, for every participant, the
posterior median and 90% interval of :math:`c_o`, :math:`c_p`, each gap and the gauge-free
ratios :math:`\mathrm{gap}_j / c_o` and :math:`c_p / c_o` (as
:func:`~roial_torch.mlls.noise_report` does for one participant, whose quantities and ratios
these are: :func:`~roial_torch.mlls.noise.noise_quantities`), and for the population the
distribution of each (its median and the 90% range of participants,
:meth:`Population.distribution <roial_torch.population.Population.distribution>`) beside how far
apart the participants are against how sure each one's value is.

**The posterior.** The log-hyperparameters of every participant together,
:math:`\theta = (\log c_{o,p}, \log \mathrm{gaps}_p, \log c_{p,p})_p` (``P (r - 1) + P``
numbers), have the density

.. math::
    \log p(\theta \mid \mathcal D) = \log Z(\theta) + \sum_p \log \pi(c_{o,p}) + \log \pi(\mathrm{gaps}_p)
    + \log \pi(c_{p,p}) + \sum_k \theta_k + \mathrm{const},

the population's exact Laplace evidence over every answer
(:class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood`), the population's priors of each
value (:class:`~roial_torch.population.PopulationPrior`) and the Jacobian of :math:`e^\theta`;
the shares, the first thresholds and the lengthscales are held at the population's fit (a
posterior *given* them). Its mode :math:`\hat\theta` (L-BFGS-B on the exact gradient, from the
fitted values) and the Gaussian :math:`N(\hat\theta, H^{-1})` with :math:`H` the negated
Hessian by forward differences of the exact gradient (step ``1e-3``, ``D + 1`` gradients: the
``"laplace"`` method of :func:`~roial_torch.mlls.hyperparameter_posterior.sample_hyperparameters`,
which a population of one reproduces: tested) give ``num_samples`` joint draws, and every
median and interval of the report is of those draws.

**Units.** Every participant's prior variance is 1 and their first threshold is relative to the
population's, so :math:`c_o`, :math:`c_p` and the gaps are in one unit for every participant
(they compare across the population); the ratios are also free of that convention.

Example:
    >>> report = population_noise_report(population)
    >>> print(report)
    >>> report.quantities["p01.roial"]["c_p/c_o"]          # (median, 5%, 95%)
    >>> report.population["c_o"]["spread"], report.population["c_o"]["uncertainty"]
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from roial_torch.hyperparameters import NOISE_HYPERPARAMETERS, LogSpace, positive_parameter, prior_entry
from roial_torch.mlls.hyperparameter_posterior import log_density_mode, negated_hessian
from roial_torch.mlls.laplace_mll import LaplaceMarginalLogLikelihood
from roial_torch.mlls.noise import noise_quantities

__all__ = ["PopulationNoiseReport", "population_noise_report"]

#: The quantiles of the report: the median and the 90% interval's ends.
_Q = (0.5, 0.05, 0.95)


class _LogPosterior:
    """The log density of the participants' log-hyperparameters (module docstring), on a copy:
    :data:`~roial_torch.hyperparameters.NOISE_HYPERPARAMETERS` of the per-participant likelihoods,
    in the order of :math:`\\theta`."""

    def __init__(self, model: Any) -> None:
        self.model = copy.deepcopy(model)
        for p in self.model.parameters():
            p.requires_grad_(False)
        modules = {"ordinal": self.model.participant_ordinal, "preference": self.model.participant_preference}
        # no gaps with two categories
        names = [n for n in NOISE_HYPERPARAMETERS if positive_parameter(self.model, n, modules)[0].numel()]
        self.space = LogSpace.of(self.model, names, modules)
        for p in self.space.params:
            p.requires_grad_(True)
        entries = [prior_entry(self.model, name, modules) for name in names]
        self.priors = [None if entry is None else entry[1] for entry in entries]
        self.sizes = self.space.sizes
        self.shapes = [p.shape for p in self.space.params]
        self.mll = LaplaceMarginalLogLikelihood(self.model)
        self.evaluations = 0

    def current(self) -> Tensor:
        return self.space.current()

    def split(self, theta: Tensor) -> dict[str, Tensor]:
        """``... x D`` log values as name -> ``... x shape`` values."""
        return {name: value.reshape(*theta.shape[:-1], *shape)
                for (name, value), shape in zip(self.space.split(theta).items(), self.shapes)}

    def value_and_gradient(self, theta: Tensor) -> tuple[float, Tensor]:
        """The log density and its exact gradient in :math:`\\theta`."""
        self.space.set(theta)
        self.evaluations += 1
        params = self.space.params
        log_prior = sum(prior.log_prob(c.transform(p)).sum()
                        for (_, p, c), prior in zip(self.space.slots, self.priors) if prior is not None)
        value = self.mll.log_evidence() + log_prior + theta.sum()
        grads = torch.autograd.grad(value, params)
        return value.detach().item(), self.space.gradient(grads) + 1.0

    def mode(self, start: Tensor, max_iterations: int) -> Tensor:
        return log_density_mode(self.value_and_gradient, start, max_iterations=max_iterations)

    def negated_hessian(self, theta: Tensor, step: float = 1e-3) -> Tensor:
        return negated_hessian(self.value_and_gradient, theta, step=step)


def _covariance(H: Tensor) -> Tensor:
    """:math:`H^{-1}`, eigenvalues of ``H`` floored at 1e-6 of the largest (a flat direction stays wide)."""
    evals, evecs = torch.linalg.eigh(H)
    evals = evals.clamp_min(max(evals.max().item(), 1.0) * 1e-6)
    return (evecs / evals) @ evecs.T


@dataclass(frozen=True)
class PopulationNoiseReport:
    r"""Each participant's noise with intervals, and the population's distribution (module docstring).

    Attributes:
        participants: The participants' names, in the population's order.
        quantities: Participant -> quantity -> ``(median, 5%, 95%)`` of the posterior draws
            (the names of :func:`~roial_torch.mlls.noise.noise_quantities`: ``c_o``, ``c_p``,
            ``gap_j``, ``gap_j/c_o``, ``c_p/c_o``).
        map_values: Participant -> quantity -> the value at the posterior's mode.
        fitted: Participant -> quantity -> the population fit's value (what a new
            participant's priors are estimated from).
        population: Quantity -> the population's distribution: ``median`` and ``interval`` (the
            90% range of participants, :meth:`Population.distribution
            <roial_torch.population.Population.distribution>`; ``c_o``, ``c_p`` and the gaps),
            ``spread`` (the standard deviation of the participants' log medians: how far apart
            they are) and ``uncertainty`` (the participants' mean posterior standard deviation
            of the log value: how sure each one is); ``spread`` well above ``uncertainty`` means
            the participants differ beyond what their answers leave open.
        num_labels: Participant -> labels their posterior rests on.
        num_comparisons: Participant -> comparisons.
        flags: Participant -> quantity -> why it is its prior only (no labels, no comparisons).
        num_samples: Posterior draws.
        mode: The log-space mode :math:`\hat\theta` (``D``).
        covariance: The Laplace covariance :math:`H^{-1}` (``D x D``).
        evaluations: Density evaluations it cost.

    Example:
        >>> report = population_noise_report(population)
        >>> low, high = report.quantities["participant 1"]["c_o"][1:]      # its 90% interval
        >>> report.population["c_o"]["spread"] > report.population["c_o"]["uncertainty"]   # do they differ?
    """

    participants: tuple[str, ...]
    quantities: dict[str, dict[str, tuple[float, float, float]]]
    map_values: dict[str, dict[str, float]]
    fitted: dict[str, dict[str, float]]
    population: dict[str, dict[str, Any]]
    num_labels: dict[str, int]
    num_comparisons: dict[str, int]
    flags: dict[str, dict[str, str]] = field(default_factory=dict)
    num_samples: int = 0
    mode: Tensor | None = field(default=None, repr=False, compare=False)
    covariance: Tensor | None = field(default=None, repr=False, compare=False)
    evaluations: int = 0

    def rows(self) -> list[dict[str, Any]]:
        """One dict per participant and quantity: ``participant``, ``quantity``, ``median``,
        ``lower``, ``upper``, ``map``, ``fitted``, ``flag``."""
        out = []
        for p in self.participants:
            for name, (m, lo, hi) in self.quantities[p].items():
                out.append({"participant": p, "quantity": name, "median": m, "lower": lo, "upper": hi,
                            "map": self.map_values[p][name], "fitted": self.fitted[p].get(name),
                            "flag": self.flags.get(p, {}).get(name)})
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers (JSON-serialisable): the rows, the population, the counts."""
        return {"rows": self.rows(), "population": self.population, "num_labels": dict(self.num_labels),
                "num_comparisons": dict(self.num_comparisons), "num_samples": self.num_samples,
                "evaluations": self.evaluations}

    def lines(self) -> list[str]:
        """The report as text, one string per line: two tables (the noises and gaps, then the
        ratios), one row per participant, then the population."""
        names = list(next(iter(self.quantities.values())))
        width = max(len(p) for p in self.participants) + 2
        out = [f"Noise of {len(self.participants)} participants (Laplace posterior of their answers given the "
               f"population's shares, first thresholds and lengthscales; {self.num_samples} draws; median "
               "[90% interval])"]
        for group in ([n for n in names if "/" not in n], [n for n in names if "/" in n]):
            out.append(f"{'':<{width}}{'labels':>7}{'comps':>6}" + "".join(f"{n:>25}" for n in group))
            for p in self.participants:
                q = self.quantities[p]
                cells = "".join(f"{q[n][0]:.3g} [{q[n][1]:.3g}, {q[n][2]:.3g}]".rjust(25) for n in group)
                out.append(f"{p:<{width}}{self.num_labels[p]:>7}{self.num_comparisons[p]:>6}{cells}")
        for p, flags in self.flags.items():
            out.extend(f"  {p}, {name}: {flag}" for name, flag in flags.items())
        out.append("The population (how different the participants are; spread and uncertainty on the log scale):")
        for name, d in self.population.items():
            where = "" if d.get("median") is None else \
                f"median {d['median']:.3g}, 90% of participants in [{d['interval'][0]:.3g}, {d['interval'][1]:.3g}]; "
            out.append(f"  {name}: {where}spread {d['spread']:.3g} between participants, uncertainty "
                       f"{d['uncertainty']:.3g} within each")
        out.append("  (c_o, c_p and the gaps in the population's units: every participant's prior variance 1; the "
                   "ratios are free of that convention)")
        return out

    def __str__(self) -> str:
        return "\n".join(self.lines())


def population_noise_report(
    population: Any,
    *,
    num_samples: int = 256,
    seed: int = 0,
    max_iterations: int = 100,
) -> PopulationNoiseReport:
    r"""How noisy each participant of a population is, and how different they are (module docstring).

    Args:
        population: A fitted :class:`~roial_torch.population.Population` (not modified).
        num_samples: Joint posterior draws (at least 2; the draws cost nothing beyond the
            Hessian, which costs ``D + 1`` evidence gradients for ``D = P (r - 1) + P``).
        seed: Seed of the draws.
        max_iterations: L-BFGS-B iterations of the mode search.

    Returns:
        A :class:`PopulationNoiseReport`.

    Raises:
        ValueError: For ``num_samples < 2``.
        TypeError: For anything but a population.

    Example:
        >>> report = population_noise_report(population, num_samples=256)
        >>> report.rows()[0]      # {'participant': ..., 'quantity': 'c_o', 'median': ..., 'lower': ..., ...}
    """
    if not all(hasattr(population, a) for a in ("model", "names", "distribution")):
        raise TypeError(f"population_noise_report takes a Population, got {type(population).__name__}.")
    if int(num_samples) < 2:
        raise ValueError(f"num_samples must be at least 2 (the intervals are quantiles), got {num_samples!r}.")
    post = _LogPosterior(population.model)
    start = post.current()
    mode = post.mode(start, max_iterations)
    cov = _covariance(post.negated_hessian(mode))
    g = torch.Generator().manual_seed(int(seed))
    z = torch.randn(int(num_samples), mode.numel(), generator=g, dtype=torch.float64).to(mode.dtype)
    theta = mode + z @ torch.linalg.cholesky(cov).T
    draws, at_mode, at_fit = post.split(theta), post.split(mode.unsqueeze(0)), post.split(start.unsqueeze(0))
    names = list(population.names)
    model = population.model
    participants = model.participants
    labelled = participants[model.ordinal_indices]
    compared = participants[model.comparisons[:, 0]] if model.comparisons.numel() else participants[:0]
    q = torch.tensor(_Q, dtype=theta.dtype)
    quantities, map_values, fitted, flags, counts_o, counts_p = {}, {}, {}, {}, {}, {}
    log_sd: dict[str, list[float]] = {}
    log_median: dict[str, list[float]] = {}
    for k, name in enumerate(names):
        def one(values: dict[str, Tensor]) -> dict[str, Tensor]:
            return noise_quantities({n: v[:, k].reshape(v.shape[0], -1) for n, v in values.items()})

        mine = one(draws)
        quantities[name] = {n: tuple(torch.quantile(v, q).tolist()) for n, v in mine.items()}
        map_values[name] = {n: v.item() for n, v in one(at_mode).items()}
        fitted[name] = {n: v.item() for n, v in one(at_fit).items()}
        counts_o[name] = int((labelled == k).sum())
        counts_p[name] = int((compared == k).sum())
        mine_flags = {}
        if counts_p[name] == 0:
            mine_flags.update({"c_p": "prior only: no comparisons", "c_p/c_o": "c_p from its prior only: no comparisons"})
        if counts_o[name] == 0:
            mine_flags.update({n: "prior only: no labels" for n in mine if n != "c_p"})
        if mine_flags:
            flags[name] = mine_flags
        for n, v in mine.items():
            log_sd.setdefault(n, []).append(float(v.log().std()))
            log_median.setdefault(n, []).append(math.log(quantities[name][n][0]))
    summary: dict[str, dict[str, Any]] = {}
    dists = {"c_o": ("ordinal_noise", None), "c_p": ("preference_noise", None)}
    dists.update({f"gap_{j + 1}": ("threshold_gaps", j) for j in range(sum("gap_" in n and "/" not in n
                                                                          for n in log_sd))})
    for n in log_sd:
        entry: dict[str, Any] = {"median": None, "interval": None,
                                 "spread": float(np.std(log_median[n], ddof=1)) if len(names) > 1 else float("nan"),
                                 "uncertainty": float(np.mean(log_sd[n]))}
        if n in dists:
            dist = population.distribution(dists[n][0])
            med = dist.median().reshape(-1)
            qs = dist.quantiles(torch.tensor([0.05, 0.95], dtype=dist.loc.dtype)).reshape(2, -1)
            j = dists[n][1] or 0
            entry.update(median=float(med[j]), interval=[float(qs[0, j]), float(qs[1, j])])
        summary[n] = entry
    return PopulationNoiseReport(
        tuple(names), quantities, map_values, fitted, summary, counts_o, counts_p, flags, int(num_samples),
        mode.detach(), cov.detach(), post.evaluations)
