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

Example:
    >>> report = noise_report(loop)  # a ROIAL loop with answered trials, or its model
    >>> print(report)
    >>> report.quantities["c_p/c_o"]  # (median, 5%, 95%)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from roial_torch.checks import is_integer
from roial_torch.mlls.fitting import hyperparameter_parameters
from roial_torch.mlls.hyperparameter_posterior import (
    DEFAULT_NAMES,
    HyperparameterSamples,
    sample_hyperparameters,
)
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP

__all__ = ["NoiseReport", "noise_quantities", "noise_report"]

#: The quantiles of a report: the 90% interval's ends and the median.
_LOWER, _UPPER = 0.05, 0.95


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
    """

    quantities: dict[str, tuple[float, float, float]]
    map_values: dict[str, float]
    num_labels: int
    num_comparisons: int
    method: str
    num_samples: int
    diagnostics: dict[str, float] = field(default_factory=dict)
    samples: HyperparameterSamples | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_samples(cls, samples: HyperparameterSamples, *, num_labels: int, num_comparisons: int) -> NoiseReport:
        """The report of given hyperparameter samples (at least 2, with both noises among them)."""
        if samples.num_samples < 2:
            raise ValueError(f"a noise report needs at least 2 samples for its intervals, got {samples.num_samples}.")
        missing = [n for n in ("ordinal_noise", "preference_noise") if n not in samples.values]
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
        return cls(quantities, map_values, int(num_labels), int(num_comparisons), samples.method,
                   samples.num_samples, dict(samples.diagnostics), samples)

    def rows(self) -> list[dict[str, Any]]:
        """One dict per quantity: ``name``, ``median``, ``lower`` (5%), ``upper`` (95%), ``map``."""
        return [
            {"name": name, "median": m, "lower": lo, "upper": hi, "map": self.map_values[name]}
            for name, (m, lo, hi) in self.quantities.items()
        ]

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers (JSON-serialisable): the rows, the counts, the method and its diagnostics."""
        return {"rows": self.rows(), "num_labels": self.num_labels, "num_comparisons": self.num_comparisons,
                "method": self.method, "num_samples": self.num_samples, "diagnostics": dict(self.diagnostics)}

    def lines(self) -> list[str]:
        """The table of :meth:`__str__`, one string per line."""
        head = (f"Noise from {self.num_labels} labels and {self.num_comparisons} comparisons "
                f"({self.method} posterior, {self.num_samples} samples; median [90% interval], MAP)")
        out = [head]
        width = max(len(name) for name in self.quantities)
        for row in self.rows():
            out.append(f"  {row['name']:<{width}}  {row['median']:9.4g} [{row['lower']:9.4g}, {row['upper']:9.4g}]"
                       f"  MAP {row['map']:.4g}")
        shown = {k: v for k, v in self.diagnostics.items() if k != "evaluations"}
        if shown:
            out.append("  diagnostics: " + ", ".join(f"{k} {v:.3g}" for k, v in shown.items()))
        out.append("  (c_o, c_p and gaps in the model's units; the ratios compare across participants)")
        return out

    def __str__(self) -> str:
        return "\n".join(self.lines())


def noise_report(
    model_or_loop: Any,
    *,
    num_samples: int = 64,
    method: str = "laplace",
    generator: int | torch.Generator | None = 0,
) -> NoiseReport:
    r"""How noisy is this participant: :math:`c_o`, :math:`c_p`, the gaps and their ratios, with intervals.

    Draws ``num_samples`` joint samples of the posterior over :math:`\log c_o`, the log gaps,
    :math:`\log c_p` and the log lengthscales (whichever the model has), and reports their
    medians and 5%-95% quantiles (module docstring: why the ratios are the comparable
    quantities). The model is not modified.

    Args:
        model_or_loop: An :class:`~roial_torch.models.OrdinalPreferenceGP`, or a
            :class:`~roial_torch.loop.ROIAL` loop with answered trials (its ``model``), e.g.
            :func:`~roial_torch.studies.session.loop_from_store` of a stored study.
        num_samples: Posterior samples (at least 2).
        method: The method of :func:`~roial_torch.mlls.hyperparameter_posterior.sample_hyperparameters`;
            ``"laplace"`` (the default there, the cheapest), ``"importance"`` (with Pareto
            :math:`\hat k` and effective sample size as diagnostics) or ``"metropolis"``.
        generator: Seed or ``torch.Generator`` of the draws (the report is deterministic given it).

    Returns:
        A :class:`NoiseReport`.

    Raises:
        ValueError: If the loop has no trials yet, the model has no labels and no comparisons,
            its likelihoods have no learnable noise, or ``num_samples < 2``.
        TypeError: If ``model_or_loop`` is neither a model nor a loop.
    """
    if not is_integer(num_samples) or num_samples < 2:
        raise ValueError(f"num_samples must be an integer >= 2 (the intervals are quantiles), got {num_samples!r}.")
    model = model_or_loop if isinstance(model_or_loop, OrdinalPreferenceGP) else getattr(model_or_loop, "model", ...)
    if model is None:
        raise ValueError("the loop has no model yet: the noise can be reported once a trial is answered.")
    if not isinstance(model, OrdinalPreferenceGP):
        raise TypeError(f"noise_report takes an OrdinalPreferenceGP or a ROIAL loop, got {type(model_or_loop).__name__}.")
    data = model.feedback
    num_labels, num_comparisons = data.ordinal_indices.numel(), data.comparisons.shape[0]
    if num_labels + num_comparisons == 0:
        raise ValueError("the model has no labels and no comparisons: there is nothing to learn the noise from.")
    present = hyperparameter_parameters(model)
    missing = [n for n in ("ordinal_noise", "preference_noise") if n not in present]
    if missing:
        raise ValueError(f"the model has no {missing[0]!r} hyperparameter (a custom likelihood without one).")
    names = [n for n in DEFAULT_NAMES if n in present]
    samples = sample_hyperparameters(model, num_samples, method=method, names=names, generator=generator)
    return NoiseReport.from_samples(samples, num_labels=num_labels, num_comparisons=num_comparisons)
