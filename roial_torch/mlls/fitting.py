r"""Hyperparameter fitting by evidence maximisation, for users who do not touch the MLL.

What is learnable by default (``requires_grad``) and why:

============================  ==========  ================================================
hyperparameter                learnable   how to change
============================  ==========  ================================================
ordinal noise ``c_o``         yes         ``lik.raw_noise.requires_grad_(False)`` to fix
threshold gaps                yes         ``lik.raw_threshold_gaps.requires_grad_(False)``
first threshold ``b_1``       **no**      ``lik.raw_first_threshold.requires_grad_(True)``
preference noise ``c_p``      yes         ``pref.raw_noise.requires_grad_(False)``
kernel lengthscales           yes         ``kernel.base_kernel.raw_lengthscale...``
kernel outputscale            **no**      ``kernel.raw_outputscale.requires_grad_(True)``
utility noise (nugget)        **no**      ``learn_utility_noise=True`` or ``requires_grad_``
============================  ==========  ================================================

Scale is not identifiable when the outputscale, both noises and the thresholds are all free
(multiplying them all by one factor leaves every likelihood unchanged), so the outputscale
is fixed at 1 and the noises and gaps carry log-normal priors around their initial values
(the paper's, by default). Location is not identifiable either (shifting ``f`` and every
threshold together changes only the prior), so ``b_1`` is fixed: it anchors the utility
scale, as AEPsych fixes its first cutpoint. Measured on the paper's 3-D benchmark (issue
notes): learning gaps and ``c_o`` with ``b_1`` fixed lowered held-out label error, while
freeing ``b_1`` let the thresholds drift against the zero prior mean.

**Names.** Each learnable hyperparameter has one name
(:data:`~roial_torch.vocabulary.HYPERPARAMETERS`), the same in ``learn=`` (of
:func:`fit_hyperparameters` and of a :class:`~roial_torch.presets.RefitPolicy`), in a study
or sweep file and as a key of the fitted values (which report the thresholds, not the gaps and
``b_1``); :func:`hyperparameter_parameters` maps each to the model's raw parameter.

**Warnings.** A fit that learns the outputscale and ``b_1`` together, or ends with a learned
value outside its prior's 0.5 %-99.5 % quantiles, warns with a
:class:`~roial_torch.mlls.diagnostics.HyperparameterWarning` naming the hyperparameter and
the value (:mod:`roial_torch.mlls.diagnostics`).

**Failures.** A fit that fails raises BoTorch's ``ModelFittingError``, and only that: every
attempt failed, a linear-algebra failure (a Cholesky factor that does not exist), or a fitted
model that is unusable (a Laplace MAP that did not converge, a value that is not finite). The
model keeps its starting values. Any other exception is a bug and propagates as it is.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import torch
from botorch.exceptions.errors import ModelFittingError
from botorch.fit import fit_gpytorch_mll
from linear_operator.utils.errors import NotPSDError

from roial_torch.hyperparameters import (
    check_hyperparameters,
    hyperparameter_parameters,
    hyperparameter_values,
    learned_hyperparameters,
)
from roial_torch.mlls.diagnostics import check_within_priors
from roial_torch.mlls.laplace_mll import LaplaceMarginalLogLikelihood
from roial_torch.models.laplace import LaplaceConvergenceWarning
from roial_torch.models.ordinal_preference_gp import OrdinalPreferenceGP

__all__ = ["fit_hyperparameters", "hyperparameter_parameters", "hyperparameter_values"]

#: Errors of a fit's linear algebra that mean "this fit failed", not "the code is wrong".
_LINEAR_ALGEBRA_ERRORS = (torch.linalg.LinAlgError, NotPSDError)


def fit_hyperparameters(
    model: OrdinalPreferenceGP,
    *,
    learn: str | Sequence[str] | None = None,
    max_attempts: int = 5,
    optimizer_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    r"""Maximise the Laplace evidence plus log priors over the learnable hyperparameters.

    Runs BoTorch's ``fit_gpytorch_mll`` on a
    :class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood` (L-BFGS-B through scipy, with
    restarts from prior samples when a fit fails or warns, e.g. because the Laplace MAP
    did not converge). The model's modules are updated in place.

    Args:
        model: The model to fit.
        learn: The hyperparameters to fit (names from
            :data:`~roial_torch.vocabulary.HYPERPARAMETERS`), the others held fixed: their
            ``requires_grad`` flags are set for the fit and restored after it. ``None``: the
            model's own flags (see the module docstring).
        max_attempts: Fit attempts before giving up (BoTorch's retry-from-prior).
        optimizer_kwargs: Passed to BoTorch's scipy fitting routine (e.g.
            ``{"options": {"maxiter": 200}}``).

    Returns:
        The fitted values in plain units (see :func:`hyperparameter_values`), plus
        ``"log_evidence_before"`` / ``"log_evidence_after"`` (Laplace log evidence without
        the priors), ``"objective_before"`` / ``"objective_after"`` (with them) and
        ``"laplace_probe_failures"``: how many of the optimiser's trial points had a Laplace MAP
        that did not converge (their ``LaplaceConvergenceWarning`` is held back: the fitted
        model's own MAP is checked, and the fit fails if it did not converge).

    Raises:
        ModelFittingError: If the fit failed (every attempt failed, a linear-algebra failure,
            or the fitted model's MAP did not converge or a value is not finite); the model
            keeps its starting values.
        ValueError: If ``learn`` names an unknown hyperparameter or one the model lacks.

    Example:
        >>> values = fit_hyperparameters(model)
        >>> values["ordinal_noise"], values["thresholds"]
    """
    if getattr(model, "_is_fully_bayesian", False):
        raise TypeError(
            f"fit_hyperparameters fits one model's hyperparameters by their MAP; a {type(model).__name__} holds "
            "samples of their posterior (one member each). Fit the single model (fit_hyperparameters(model)), or "
            "draw new samples from it (sample_hyperparameters(model, K)) and load them (load_hyperparameter_samples)."
        )
    if learn is None:
        return _fit(model, max_attempts, optimizer_kwargs)
    names = check_hyperparameters(learn)
    params = hyperparameter_parameters(model)
    missing = [n for n in names if n not in params]
    if missing:
        raise ValueError(f"the model has no {missing[0]!r} hyperparameter to fit.")
    flags = {name: p.requires_grad for name, p in params.items()}
    try:
        for name, p in params.items():
            p.requires_grad_(name in names)
        return _fit(model, max_attempts, optimizer_kwargs)
    finally:
        for name, p in params.items():
            p.requires_grad_(flags[name])


def _fit(model: OrdinalPreferenceGP, max_attempts: int, optimizer_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    learned = learned_hyperparameters(model)
    mll = LaplaceMarginalLogLikelihood(model)  # fit_gpytorch_mll's mll.train() checks the gauge
    start = {k: v.detach().clone() for k, v in model.state_dict().items()}
    with torch.no_grad():
        evidence_before = mll.log_evidence().item()
        objective_before = evidence_before + mll.log_prior().item()
    kwargs: dict[str, Any] = {"max_attempts": max_attempts}
    if optimizer_kwargs is not None:
        kwargs["optimizer_kwargs"] = optimizer_kwargs
    try:
        probes = _fit_quietly(mll, kwargs)
        state = model.laplace_state()
    except ModelFittingError as err:
        model.load_state_dict(start)
        raise ModelFittingError(
            f"Hyperparameter fit failed after {max_attempts} attempts; the model keeps its starting "
            f"values. Cause: {err}"
        ) from err
    except _LINEAR_ALGEBRA_ERRORS as err:
        model.load_state_dict(start)
        raise ModelFittingError(
            f"Hyperparameter fit failed ({type(err).__name__}: {err}); the model keeps its starting values."
        ) from err
    values = hyperparameter_values(model)
    flat = [values["ordinal_noise"], values["preference_noise"], values["utility_noise"], *values["thresholds"]]
    if not all(torch.isfinite(torch.tensor(flat))) or not state.result.converged:
        model.load_state_dict(start)
        raise ModelFittingError(
            f"Hyperparameter fit produced an unusable model (values {values}, MAP converged: "
            f"{state.result.converged}; {probes} of the optimiser's trial points had no converged MAP); "
            "the model keeps its starting values."
        )
    check_within_priors(model, learned)
    with torch.no_grad():
        evidence_after = mll.log_evidence().item()
        objective_after = evidence_after + mll.log_prior().item()
    values.update(
        laplace_probe_failures=probes,
        log_evidence_before=evidence_before,
        log_evidence_after=evidence_after,
        objective_before=objective_before,
        objective_after=objective_after,
    )
    return values


def _fit_quietly(mll: LaplaceMarginalLogLikelihood, kwargs: dict[str, Any]) -> int:
    """``fit_gpytorch_mll(mll, **kwargs)``; returns how many of the optimiser's trial points had a
    Laplace MAP that did not converge, whose warnings it holds back.

    L-BFGS-B probes points far from the answer (its first step is the raw gradient), some so
    extreme that no finite MAP exists there (a noise near 0 on labels it separates): the solver
    warns, the optimiser backs off, and the fit ends elsewhere. Those warnings describe the
    optimiser's probes, not the fitted model: the caller checks the fitted model's own MAP (and
    fails the fit if it did not converge), and reports the count (``laplace_probe_failures``).
    Every other warning is re-issued as it was raised, and all of them when the fit raises.
    """
    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fit_gpytorch_mll(mll, **kwargs)
    except BaseException:
        _reissue(caught)
        raise
    probes = [w for w in caught if issubclass(w.category, LaplaceConvergenceWarning)]
    _reissue([w for w in caught if not issubclass(w.category, LaplaceConvergenceWarning)])
    return len(probes)


def _reissue(caught: list[warnings.WarningMessage]) -> None:
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
