r"""Predicted labels, the validation plan and the validation report (the paper's exoskeleton study).

After the training trials the model is frozen and the participant labels actions chosen to
test it: :func:`validation_plan` picks at least ``per_category`` actions predicted in each
category except the lowest (fewer where the space has fewer), the rest at random among the
actions not predicted in the lowest category, never an action tried in training, in random
order. :func:`validation_report` compares the reported with the predicted labels.

The *predicted label* of an action (:func:`predict_labels`), and the loss each minimises:

- ``method="mean"`` (default): the category containing the posterior mean utility,
  :math:`\hat y = \#\{j : b_j \le \mu(x)\}`. It is the median of the posterior of the
  *noiseless* label :math:`\#\{j : b_j \le f(x)\}` (since
  :math:`P(f \le b_j) = \Phi((b_j - \mu)/\sigma) \ge 1/2` exactly when :math:`b_j \ge \mu`), so it
  minimises the expected absolute error :math:`E|\hat y - y|` of the noiseless label, the
  label error this library reports (:mod:`roial_torch.simulation` metrics, the paper's).
- ``method="median"``: the median of the posterior predictive of a *reported* (noisy) label,
  :math:`\min\{k : \sum_{y \le k} P(y) \ge 1/2\}` with :math:`P(y) = E_f P(y \mid f)`: it
  minimises the expected absolute error against a reported label. For a symmetric link (both
  built-in links) :math:`P(y \le k) = E_f\, g((b_{k+1} - f)/c_o) \ge 1/2` exactly when
  :math:`b_{k+1} \ge \mu`, so it equals ``"mean"`` (up to ties); it differs for asymmetric links.
- ``method="predictive"``: the most probable category under the posterior predictive
  (the mode), which minimises the expected 0-1 loss. In sparsely sampled regions the
  predictive is wide and its mode is often an extreme category (measured on the paper's
  benchmark with labels only: ROI label error 1.16 against 0.55 for ``"mean"``), so it is
  a poor choice for the absolute error.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from roial_torch.likelihoods.ordinal import noiseless_labels
from roial_torch.models.fully_bayesian import members

__all__ = [
    "LABEL_METHODS", "ValidationReport", "predict_labels", "roi_block", "validation_plan", "validation_report",
]

LABEL_METHODS = ("mean", "median", "predictive")


def predict_labels(model, U: Tensor, *, method: str = "mean", likelihood=None, prior_variance: float = 1.0) -> Tensor:
    """Predicted labels (long) of ``m x d`` unit-cube actions; see the module docstring.

    Args:
        model: The model, or ``None`` before any data (the prior: mean 0, ``prior_variance``).
        U: ``m x d`` actions in the model's input space.
        method: ``"mean"``, ``"median"`` or ``"predictive"`` (module docstring).
        likelihood: The ordinal likelihood when ``model`` is ``None``.
        prior_variance: The prior variance when ``model`` is ``None``.
    """
    if method not in LABEL_METHODS:
        raise ValueError(f"method must be one of {LABEL_METHODS}, got {method!r}.")
    if model is None:
        mean = torch.zeros(U.shape[0], dtype=U.dtype)
        var = torch.full_like(mean, float(prior_variance))
        if method == "mean":
            return noiseless_labels(mean, likelihood.thresholds.detach())
        from gpytorch.distributions import MultivariateNormal

        with torch.no_grad():
            probs = likelihood.marginal(MultivariateNormal(mean, torch.diag_embed(var.clamp_min(1e-12)))).probs
        return _labels_of(probs, method)
    view = members(model)
    with torch.no_grad():
        if method == "mean" and view.num == 1:  # one member: the category of its mean
            return noiseless_labels(view.predict_mean(U)[0], view.thresholds[0])
        if method == "mean":  # the median of the mixture's posterior of the noiseless label
            return _labels_of(view.noiseless_label_probabilities(U), "median")
        return _labels_of(view.label_probabilities(U).mean(0), method)  # the mixture's predictive


def _labels_of(probs: Tensor, method: str) -> Tensor:
    """The mode (``"predictive"``) or the median (otherwise) of ``... x r`` label probabilities."""
    if method == "predictive":
        return probs.argmax(-1)
    below_half = probs.cumsum(-1) < 0.5
    return below_half.sum(-1).clamp_max(probs.shape[-1] - 1)


def validation_plan(
    labels: Tensor, pool: Tensor, num: int, per_category: int, num_categories: int, generator: torch.Generator
) -> list[tuple[int, int]]:
    """The validation plan as ``(pool row, predicted label)`` pairs (module docstring).

    Args:
        labels: Predicted labels of the ``pool`` actions.
        pool: Indices (into the candidate set) of the eligible actions.
        num: Plan length.
        per_category: Actions per non-avoided predicted category.
        num_categories: ``r``.
        generator: Source of the random choices.
    """
    chosen: list[int] = []
    for c in range(1, num_categories):
        members = pool[labels == c]
        members = members[torch.randperm(members.numel(), generator=generator)]
        chosen.extend(members[:per_category].tolist())
    rest = pool[labels > 0]
    if rest.numel() == 0:
        rest = pool
    rest = rest[torch.randperm(rest.numel(), generator=generator)].tolist()
    taken = set(chosen)
    for i in rest:
        if len(chosen) >= num:
            break
        if i not in taken:
            chosen.append(i)
            taken.add(i)
    chosen = chosen[:num]
    order = torch.randperm(len(chosen), generator=generator).tolist()
    lab_of = dict(zip(pool.tolist(), labels.tolist()))
    return [(chosen[k], int(lab_of[chosen[k]])) for k in order]


def roi_block(confusion: Tensor | Any) -> Tensor:
    r"""The 2 x 2 region-of-avoidance block of an ``r x r`` confusion matrix.

    Rows and columns: the lowest category (label 0, the region of avoidance) versus the rest
    (the region of interest), the block the paper outlines in its confusion matrices:
    ``[[ROA & predicted ROA, ROA & predicted ROI], [ROI & predicted ROA, ROI & predicted ROI]]``
    with rows the reported (or true) labels; ``block[0, 1]`` counts actions reported in the
    lowest category but predicted above it.

    Args:
        confusion: ``r x r`` counts (``r >= 2``), a tensor or an array.

    Returns:
        A ``2 x 2`` tensor.

    Raises:
        ValueError: for a matrix that is not square with ``r >= 2``.

    Example:
        >>> roi_block(torch.tensor([[3, 1, 0], [1, 2, 1], [0, 1, 4]]))
        tensor([[3, 1],
                [1, 8]])
    """
    C = torch.as_tensor(confusion)
    if C.dim() != 2 or C.shape[0] != C.shape[1] or C.shape[0] < 2:
        raise ValueError(f"the confusion matrix must be r x r with r >= 2, got shape {tuple(C.shape)}.")
    return torch.stack([
        torch.stack([C[:1, :1].sum(), C[:1, 1:].sum()]),
        torch.stack([C[1:, :1].sum(), C[1:, 1:].sum()]),
    ])


@dataclass(frozen=True)
class ValidationReport:
    """Predicted versus reported labels over the labelled validation trials.

    Attributes:
        confusion: ``r x r`` long tensor; ``confusion[reported, predicted]`` counts trials
            (columns are predicted categories, as in the paper's figure).
        accuracy: Fraction of trials whose reported label equals the predicted one
            (``nan`` with no labelled validation trial).
        within_one: Fraction with ``|reported - predicted| <= 1``.
        mean_absolute_error: Mean ``|reported - predicted|``.
        num_trials: Number of labelled validation trials counted.
        category_names: The ``r`` category names (label 0 first), if known.
    """

    confusion: Tensor
    accuracy: float
    within_one: float
    mean_absolute_error: float
    num_trials: int
    category_names: tuple[str, ...] | None = None

    @property
    def roi_confusion(self) -> Tensor:
        """``2 x 2`` counts of region of avoidance (label 0) vs interest (the rest): :func:`roi_block`
        of ``confusion``."""
        return roi_block(self.confusion)

    def format(self) -> str:
        """A plain-text table (rows: reported, columns: predicted)."""
        r = self.confusion.shape[0]
        names = self.category_names or tuple(str(i) for i in range(r))
        w = max(8, *(len(n) for n in names)) + 1
        lines = ["reported \\ predicted".ljust(w + 2) + "".join(n.rjust(w) for n in names)]
        for i in range(r):
            lines.append(names[i].ljust(w + 2) + "".join(str(int(v)).rjust(w) for v in self.confusion[i]))
        lines.append(
            f"accuracy {self.accuracy:.2f}, within one category {self.within_one:.2f}, "
            f"mean |error| {self.mean_absolute_error:.2f} over {self.num_trials} trials"
        )
        return "\n".join(lines)


def validation_report(trials: Sequence, num_categories: int, category_names=None) -> ValidationReport:
    """The :class:`ValidationReport` of the validation trials that have a label and a prediction."""
    r = num_categories
    C = torch.zeros(r, r, dtype=torch.long)
    diffs = []
    for t in trials:
        if t.phase != "validation" or t.label is None or t.predicted_label is None:
            continue
        C[t.label, t.predicted_label] += 1
        diffs.append(abs(t.label - t.predicted_label))
    m = len(diffs)
    nan = float("nan")
    return ValidationReport(
        confusion=C,
        accuracy=sum(d == 0 for d in diffs) / m if m else nan,
        within_one=sum(d <= 1 for d in diffs) / m if m else nan,
        mean_absolute_error=sum(diffs) / m if m else nan,
        num_trials=m,
        category_names=None if category_names is None else tuple(category_names),
    )
