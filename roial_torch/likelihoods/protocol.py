r"""What :class:`~roial_torch.models.OrdinalPreferenceGP` needs from a likelihood.

The model, its Newton solver and the Laplace evidence use a likelihood only through the
few members below, so any object that has them can replace the built-in
:class:`~roial_torch.likelihoods.OrdinalLikelihood` or
:class:`~roial_torch.likelihoods.PreferenceLikelihood` (as any
``AcquisitionFunction`` can drive the loop). Both must be ``torch.nn.Module``\ s (a GPyTorch
``Likelihood`` is one): their hyperparameters are then the model's parameters, which the
MAP cache watches and the evidence differentiates.

**Ordinal likelihood** (:class:`OrdinalLikelihoodLike`), utilities ``f`` and long labels
``y`` of one shape:

=================================  ===========================================================
member                             meaning
=================================  ===========================================================
``num_categories`` (required)      ``r >= 2``; labels are ``0..r-1``
``log_likelihood(f, y)`` (req.)    :math:`\log P(y_i \mid f_i)` elementwise, in log space
                                   (finite wherever the probability is positive)
``derivatives(f, y)`` (optional)   ``(log_p, d, w)``: :math:`\log P`, :math:`\partial_f \log P`,
                                   :math:`-\partial_f^2 \log P`, elementwise
``check_labels(y)`` (optional)     validated long labels; default: integers in ``0..r-1``
=================================  ===========================================================

**Preference likelihood** (:class:`PreferenceLikelihoodLike`), utility differences
:math:`\Delta = f(x_w) - f(x_l)` of winner minus loser:

=================================  ===========================================================
``log_likelihood(delta)`` (req.)   :math:`\log P(x_w \succ x_l \mid \Delta)` elementwise
``derivatives(delta)`` (optional)  ``(log_p, d, w)`` with respect to :math:`\Delta`
=================================  ===========================================================

Without ``derivatives`` the first two derivatives come from automatic differentiation of
``log_likelihood`` (:func:`~roial_torch.likelihoods.links.elementwise_derivatives`: two
reverse-mode passes per evaluation, exact to rounding, slower than a closed form). With
autograd enabled (the evidence) ``derivatives`` must stay differentiable in ``f`` and in the
hyperparameters; under ``torch.no_grad()`` (the Newton solver) plain tensors suffice.

The solver assumes little: ``w`` may be negative where the likelihood is not log-concave
(a heavy-tailed link far in its tail); it then damps the negative curvature in the Newton
step and requires a positive definite :math:`I + L^\top W L` only at the MAP.

Acquisitions need more (:class:`~roial_torch.acquisition.ROIInformationGain` reads
``thresholds``, ``noise`` and a built-in ``link``; the ROI reads ``thresholds``), and the
GPyTorch idiom ``likelihood(model(X))`` needs a GPyTorch ``Likelihood`` with a ``marginal``.

Example:
    >>> class ShiftedOrdinal(torch.nn.Module):  # a 3-category likelihood, no derivatives
    ...     num_categories = 3
    ...     def log_likelihood(self, f, labels):
    ...         edges = torch.tensor([-math.inf, -0.3, 0.3, math.inf], dtype=f.dtype)
    ...         return log_cdf_interval((edges[labels + 1] - f) / 0.1, (edges[labels] - f) / 0.1, "probit")
    >>> model = OrdinalPreferenceGP(X, [0, 1], [0, 2], ordinal_likelihood=ShiftedOrdinal())
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from roial_torch.checks import is_integer
from roial_torch.likelihoods._validation import check_ordinal_labels
from roial_torch.likelihoods.links import elementwise_derivatives

__all__ = [
    "OrdinalLikelihoodLike",
    "PreferenceLikelihoodLike",
    "check_ordinal_likelihood",
    "check_preference_likelihood",
    "ordinal_derivatives",
    "ordinal_labels",
    "preference_derivatives",
]


@runtime_checkable
class OrdinalLikelihoodLike(Protocol):
    """The required members of an ordinal likelihood (see the module docstring)."""

    num_categories: int

    def log_likelihood(self, f: Tensor, labels: Tensor) -> Tensor: ...


@runtime_checkable
class PreferenceLikelihoodLike(Protocol):
    """The required member of a preference likelihood (see the module docstring)."""

    def log_likelihood(self, difference: Tensor) -> Tensor: ...


def _check_module(likelihood, name: str, kind: str) -> None:
    what = f"{name} must be a {kind}Likelihood or follow {kind}LikelihoodLike (roial_torch.likelihoods.protocol)"
    if not isinstance(likelihood, torch.nn.Module):
        raise TypeError(
            f"{what}: it must be a torch.nn.Module (e.g. a gpytorch Likelihood) so that its "
            f"hyperparameters are the model's parameters; got {type(likelihood).__name__}."
        )
    if not callable(getattr(likelihood, "log_likelihood", None)):
        raise TypeError(f"{what}: {type(likelihood).__name__} has no log_likelihood method.")
    derivatives = getattr(likelihood, "derivatives", None)
    if derivatives is not None and not callable(derivatives):
        raise TypeError(f"{what}: its derivatives must be a method or absent, got {type(derivatives).__name__}.")


def check_ordinal_likelihood(likelihood) -> None:
    """Raise a ``TypeError`` naming what ``likelihood`` lacks of :class:`OrdinalLikelihoodLike`."""
    _check_module(likelihood, "ordinal_likelihood", "Ordinal")
    r = getattr(likelihood, "num_categories", None)
    if not is_integer(r) or r < 2:
        raise TypeError(
            "ordinal_likelihood must be an OrdinalLikelihood or follow OrdinalLikelihoodLike "
            f"(roial_torch.likelihoods.protocol): {type(likelihood).__name__} has no integer "
            f"num_categories >= 2 (it has {r!r})."
        )


def check_preference_likelihood(likelihood) -> None:
    """Raise a ``TypeError`` naming what ``likelihood`` lacks of :class:`PreferenceLikelihoodLike`."""
    _check_module(likelihood, "preference_likelihood", "Preference")


def ordinal_labels(likelihood, labels) -> Tensor:
    """Validated long labels: the likelihood's ``check_labels``, else integers in ``0..r-1``."""
    check = getattr(likelihood, "check_labels", None)
    return check(labels) if callable(check) else check_ordinal_labels(labels, likelihood.num_categories)


def ordinal_derivatives(likelihood, f: Tensor, labels: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    r"""``(log P(y|f), d/df log P, -d^2/df^2 log P)`` elementwise: closed form or autograd.

    Args:
        likelihood: An :class:`OrdinalLikelihoodLike`.
        f: Utilities, any shape.
        labels: Long labels of ``f``'s shape.

    Returns:
        Three tensors of ``f``'s shape.
    """
    derivatives = getattr(likelihood, "derivatives", None)
    if derivatives is not None:
        return derivatives(f, labels)
    return elementwise_derivatives(lambda t: likelihood.log_likelihood(t, labels), f)


def preference_derivatives(likelihood, difference: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    r"""``(log P, d/dDelta log P, -d^2/dDelta^2 log P)`` elementwise: closed form or autograd.

    Args:
        likelihood: A :class:`PreferenceLikelihoodLike`.
        difference: Winner-minus-loser utility differences, any shape.

    Returns:
        Three tensors of ``difference``'s shape.
    """
    derivatives = getattr(likelihood, "derivatives", None)
    if derivatives is not None:
        return derivatives(difference)
    return elementwise_derivatives(likelihood.log_likelihood, difference)
