r"""How well a model knows a simulated user's landscape: the metrics of the paper's simulations.

Each metric is a plain function of tensors, so it applies to any model, loop and user; the
simulation runner (:mod:`roial_torch.simulation.runner`) calls :func:`evaluate_predictions`
with truths it computed once per function, and :func:`evaluate` does everything from a
loop (or model) and a :class:`~roial_torch.simulation.SimulatedUser`.

=============================  ==========================================================
metric                         definition (``y``: true label, ``\hat y``: predicted label)
=============================  ==========================================================
:func:`label_error`            :math:`\frac1N \sum_k |\hat y_k - y_k|`, the paper's
                               :math:`\overline{\mathrm{Error}}(N)`, over the evaluation
                               actions or those in the true ROI (``y > 0``)
:func:`preference_error`       fraction of pairs whose predicted order
                               :math:`\mathrm{sign}(\hat\mu_i - \hat\mu_j)` is not the true
                               order; a predicted tie counts 1/2 (a coin flip), truly tied
                               pairs are left out
:func:`paper_error`            the paper's :math:`\mathrm{Error}(N) = u^\top |f - \hat f_N|`
                               (sum over the true ROI), with ``f`` in the model's units
                               (:func:`to_model_scale`)
:func:`confusion_matrix`       ``C[y, \hat y]`` counts; its ROI block is
                               :func:`roial_torch.loop.validation.roi_block`
:func:`roi_accuracy`           fraction of actions whose ROA/ROI membership is predicted right
:func:`cumulative_roa_visits`  visits to the true region of avoidance (``y = 0``) after each trial
=============================  ==========================================================

**Predicted labels** are those of the posterior mean (:func:`~roial_torch.loop.validation.predict_labels`'s
``"mean"`` method): :math:`\hat y = \#\{j : b_j \le \hat\mu(x)\}` with the model's thresholds.
**True labels** are the user's noiseless ones.

**Why a scale map for Error(N).** The model's utility is in units fixed by its own
thresholds (the paper's ``cumsum(-0.5, 0.4, 0.4, 0.4)``) while the user's utility is a GP draw
with thresholds at fractions of its range: the two differ by an unknown monotone map, and
``|f - \hat f|`` is meaningless without one. :func:`to_model_scale` uses the map under which
the labels agree: piecewise linear through the points :math:`(\tilde b_j, b_j)`, continued
beyond the outer thresholds with the slope of the neighbouring segment.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from roial_torch.checks import is_integer
from roial_torch.likelihoods.ordinal import noiseless_labels
from roial_torch.loop.validation import roi_block

__all__ = [
    "confusion_matrix",
    "cumulative_roa_visits",
    "evaluate",
    "evaluate_predictions",
    "label_error",
    "paper_error",
    "posterior_mean",
    "preference_error",
    "random_pairs",
    "roi_accuracy",
    "to_model_scale",
]


def label_error(predicted: Tensor, true: Tensor, mask: Tensor | None = None) -> float:
    r"""Mean absolute ordinal label error :math:`\frac1N\sum_k |\hat y_k - y_k|`.

    Args:
        predicted: ``N`` predicted labels.
        true: ``N`` true labels.
        mask: Optional ``N`` bool: average over these actions only (e.g. the true ROI).

    Returns:
        The mean, ``nan`` when no action is selected.

    Example:
        >>> label_error(torch.tensor([0, 2, 4]), torch.tensor([1, 2, 2]))
        1.0
    """
    diff = (torch.as_tensor(predicted).long() - torch.as_tensor(true).long()).abs().double()
    if mask is not None:
        diff = diff[torch.as_tensor(mask, dtype=torch.bool)]
    return float(diff.mean()) if diff.numel() else float("nan")


def random_pairs(indices: Tensor | int, num_pairs: int, generator: torch.Generator) -> Tensor:
    """``num_pairs x 2`` random pairs of distinct entries of ``indices`` (drawn with replacement).

    Args:
        indices: The indices to pair (long ``N``), or ``N`` for ``0 .. N-1``.
        num_pairs: Number of pairs.
        generator: Source of the draws.

    Returns:
        A long tensor; empty (``0 x 2``) when fewer than two indices are given.
    """
    idx = torch.arange(indices) if is_integer(indices) else torch.as_tensor(indices, dtype=torch.long).reshape(-1)
    n = idx.numel()
    if n < 2 or num_pairs < 1:
        return torch.zeros(0, 2, dtype=torch.long)
    first = torch.randint(n, (num_pairs,), generator=generator)
    # a uniform second entry among the other n - 1: shift past the first
    second = torch.randint(n - 1, (num_pairs,), generator=generator)
    second = second + (second >= first).long()
    return torch.stack([idx[first], idx[second]], dim=-1)


def preference_error(mean: Tensor, utility: Tensor, pairs: Tensor) -> float:
    r"""Fraction of pairs ``(i, j)`` whose predicted order differs from the true order.

    The prediction for a pair is :math:`\mathrm{sign}(\hat\mu_i - \hat\mu_j)`; a predicted tie
    (e.g. the prior, before any data) counts 1/2. Pairs with :math:`f_i = f_j` have no right
    answer and are left out.

    Args:
        mean: ``N`` predicted utilities (posterior means).
        utility: ``N`` true utilities.
        pairs: ``P x 2`` long indices into both.

    Returns:
        The error in ``[0, 1]``; ``nan`` without any usable pair.

    Example:
        >>> preference_error(torch.tensor([0.0, 1.0, 1.0]), torch.tensor([0.0, 2.0, 1.0]),
        ...                  torch.tensor([[0, 1], [1, 2], [2, 0]]))
        0.1666...
    """
    pairs = torch.as_tensor(pairs, dtype=torch.long).reshape(-1, 2)
    true = torch.sign(utility[pairs[:, 0]] - utility[pairs[:, 1]])
    pred = torch.sign(mean[pairs[:, 0]] - mean[pairs[:, 1]])
    keep = true != 0
    if not bool(keep.any()):
        return float("nan")
    wrong = torch.where(pred == 0, 0.5, (pred != true).double())
    return float(wrong[keep].double().mean())


def confusion_matrix(true: Tensor, predicted: Tensor, num_categories: int) -> Tensor:
    """``r x r`` long counts ``C[true label, predicted label]``.

    Rows are true labels and columns predicted ones (the paper normalises the columns).

    Example:
        >>> confusion_matrix(torch.tensor([0, 0, 1]), torch.tensor([0, 1, 1]), 2)
        tensor([[1, 1],
                [0, 1]])
    """
    r = int(num_categories)
    t = torch.as_tensor(true, dtype=torch.long).reshape(-1)
    p = torch.as_tensor(predicted, dtype=torch.long).reshape(-1)
    if t.numel() and (int(t.min()) < 0 or int(t.max()) >= r or int(p.min()) < 0 or int(p.max()) >= r):
        raise ValueError(f"labels must be in 0..{r - 1}.")
    return torch.bincount(t * r + p, minlength=r * r).reshape(r, r)


def roi_accuracy(confusion: Tensor) -> float:
    """Fraction of actions whose region (avoidance: label 0, interest: the rest) is predicted right.

    ``(B[0, 0] + B[1, 1]) / B.sum()`` of the ROI block ``B`` of the confusion matrix
    (``nan`` for an empty matrix).
    """
    B = roi_block(confusion).tolist()
    n = sum(map(sum, B))
    return (B[0][0] + B[1][1]) / n if n else float("nan")  # a float64 quotient of the counts


def to_model_scale(utility: Tensor, true_thresholds: Tensor, model_thresholds: Tensor) -> Tensor:
    r"""The true utility mapped to the model's units (see the module docstring).

    Piecewise linear through :math:`(\tilde b_j, b_j)`, ``j = 1 .. r-1``, continued beyond
    :math:`\tilde b_1` and :math:`\tilde b_{r-1}` with the slopes of the first and last
    segments (with a single threshold: a shift, slope 1). A true utility in category ``y``
    maps into the model's category ``y``.

    Args:
        utility: True utilities (any shape).
        true_thresholds: The user's ``r - 1`` increasing thresholds :math:`\tilde b`.
        model_thresholds: The model's ``r - 1`` increasing thresholds :math:`b`.

    Example:
        >>> to_model_scale(torch.tensor([0.0, 1.5, 3.0, 4.0]), torch.tensor([1.0, 2.0, 3.0]),
        ...                torch.tensor([-0.5, -0.1, 0.3]))
        tensor([-0.9000, -0.3000,  0.3000,  0.7000])
    """
    f = torch.as_tensor(utility, dtype=torch.float64)
    tb = torch.as_tensor(true_thresholds, dtype=torch.float64).reshape(-1)
    mb = torch.as_tensor(model_thresholds, dtype=torch.float64).reshape(-1)
    if tb.numel() != mb.numel() or tb.numel() < 1:
        raise ValueError(f"need as many true as model thresholds, got {tb.numel()} and {mb.numel()}.")
    if tb.numel() == 1:
        return f - tb[0] + mb[0]
    slopes = torch.diff(mb) / torch.diff(tb)
    seg = (torch.bucketize(f, tb, right=True) - 1).clamp(0, tb.numel() - 2)  # segment of each value
    return mb[seg] + slopes[seg] * (f - tb[seg])


def paper_error(utility: Tensor, mean: Tensor, roi: Tensor) -> float:
    r"""The paper's :math:`\mathrm{Error}(N) = u^\top |f - \hat f_N|`: the sum over the actions
    of the true ROI (``roi``, the vector ``u``) of the absolute utility error.

    Args:
        utility: ``N`` true utilities in the model's units (:func:`to_model_scale`).
        mean: ``N`` the model's utilities (posterior mean, the MAP's extension).
        roi: ``N`` bool, the true region of interest.

    Example:
        >>> paper_error(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.5, 2.5, 0.0]),
        ...             torch.tensor([True, True, False]))
        1.0
    """
    roi = torch.as_tensor(roi, dtype=torch.bool)
    return float((utility - mean).abs()[roi].double().sum())


def cumulative_roa_visits(true_labels: Tensor | list[int]) -> Tensor:
    """Visits to the true region of avoidance after each trial: ``cumsum(y_i == 0)``.

    Args:
        true_labels: The true (noiseless) labels of the actions tried, in trial order.

    Example:
        >>> cumulative_roa_visits([0, 2, 0, 1])
        tensor([1, 1, 2, 2])
    """
    return torch.cumsum((torch.as_tensor(true_labels, dtype=torch.long) == 0).long(), 0)


def posterior_mean(model: Any, U: Tensor) -> Tensor:
    r"""Posterior mean utility of ``model`` at ``m x d`` inputs ``U`` (its input space), no variance.

    For an :class:`~roial_torch.models.OrdinalPreferenceGP` this is
    :math:`k(X^*, X)\,\alpha` from its cached Laplace state (``O(n m)``; ``predict`` also
    computes variances, ``O(n^2 m)``, about 3x the time at 240 datapoints and 8,000 actions);
    any other BoTorch model goes through ``posterior(U).mean``.
    """
    with torch.no_grad():
        if getattr(model, "_is_fully_bayesian", False) and hasattr(model, "predict"):
            return torch.cat([model.predict(chunk)[0] for chunk in U.split(8192)])
        if hasattr(model, "laplace_state") and hasattr(model, "transformed_datapoints"):
            state = model.laplace_state()
            X = model.transform_inputs(U.unsqueeze(0))[0]
            out = []
            for chunk in X.split(8192):
                mean = model.covar_module(model.transformed_datapoints, chunk).to_dense().T @ state.alpha
                prior = model.prior_mean(chunk) if hasattr(model, "prior_mean") else None
                out.append(mean if prior is None else mean + prior)
            return torch.cat(out)
        return model.posterior(U.unsqueeze(-2)).mean.reshape(-1)


def evaluate_predictions(
    mean: Tensor,
    thresholds: Tensor,
    utility: Tensor,
    true_labels: Tensor,
    *,
    pairs: Tensor,
    roi_pairs: Tensor,
    model_utility: Tensor | None = None,
    predicted_labels: Tensor | None = None,
) -> dict[str, Any]:
    """Every checkpoint metric from predictions and truths at the same ``N`` actions.

    Args:
        mean: ``N`` predicted utilities (posterior means).
        thresholds: The model's ``r - 1`` thresholds (they give the predicted labels).
        utility: ``N`` true utilities (user units).
        true_labels: ``N`` true labels.
        pairs: Pairs for the preference error over all actions (:func:`random_pairs`).
        roi_pairs: Pairs among the actions of the true ROI.
        model_utility: ``utility`` in the model's units for :func:`paper_error`
            (default: :func:`to_model_scale` needs the user's thresholds, so without it the
            two utility errors are ``nan``).
        predicted_labels: ``N`` predicted labels when they are not the categories of ``mean``
            under ``thresholds`` (a posterior mixture's,
            :func:`~roial_torch.loop.validation.predict_labels`).

    Returns:
        ``label_error``, ``label_error_roi``, ``preference_error``, ``preference_error_roi``,
        ``paper_error``, ``utility_error_roi`` (``paper_error`` divided by the ROI's size),
        ``roi_accuracy`` and ``confusion`` (``r x r`` long tensor).
    """
    b = torch.as_tensor(thresholds, dtype=mean.dtype).reshape(-1)
    predicted = noiseless_labels(mean, b) if predicted_labels is None else predicted_labels.reshape(-1)
    roi = true_labels > 0
    C = confusion_matrix(true_labels, predicted, b.numel() + 1)
    if model_utility is None:
        err = float("nan")
    else:
        err = paper_error(model_utility, mean, roi)
    n_roi = int(roi.sum())
    return {
        "label_error": label_error(predicted, true_labels),
        "label_error_roi": label_error(predicted, true_labels, roi),
        "preference_error": preference_error(mean, utility, pairs),
        "preference_error_roi": preference_error(mean, utility, roi_pairs),
        "paper_error": err,
        "utility_error_roi": err / n_roi if n_roi else float("nan"),
        "roi_accuracy": roi_accuracy(C),
        "confusion": C,
    }


def evaluate(
    source: Any, user: Any, X: Tensor, *, num_pairs: int = 1000, generator: torch.Generator | None = None
) -> dict[str, Any]:
    """Every checkpoint metric of a loop or model against a simulated user at ``N`` actions ``X``.

    Args:
        source: A :class:`~roial_torch.loop.ROIAL` loop (``X`` in its space's user units; before
            any trial its prior, mean 0) or a model with the model's ``ordinal_likelihood``
            (``X`` in the model's input space).
        user: A :class:`~roial_torch.simulation.SimulatedUser` taking ``X`` as given.
        X: ``N x d`` evaluation actions (e.g. every action of a grid).
        num_pairs: Random pairs for each preference error.
        generator: Source of the pairs (default: seeded with 0).

    Returns:
        What :func:`evaluate_predictions` returns.

    Example:
        >>> metrics = evaluate(loop, user, loop.space.candidates())
        >>> metrics["label_error"], metrics["confusion"]
    """
    X = torch.as_tensor(X, dtype=torch.float64)
    if hasattr(source, "space") and hasattr(source, "trials"):  # a loop: user units
        thresholds = source.thresholds
        model = source.model
        U = source.space.normalize(X).to(torch.float64)
        mean = torch.zeros(X.shape[0], dtype=torch.float64) if model is None else posterior_mean(model, U)
    else:
        thresholds = source.ordinal_likelihood.thresholds.detach()
        mean = posterior_mean(source, X)
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    utility = user.f(X).to(torch.float64)
    true = user.true_label(X)
    return evaluate_predictions(
        mean, thresholds, utility, true,
        pairs=random_pairs(X.shape[0], num_pairs, g),
        roi_pairs=random_pairs((true > 0).nonzero().flatten(), num_pairs, g),
        model_utility=to_model_scale(utility, user.thresholds, thresholds),
    )
