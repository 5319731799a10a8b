"""Argument checks shared by the likelihoods: each names what is wrong."""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch
from torch import Tensor


def _as_float_tensor(value, dtype: torch.dtype | None) -> Tensor:
    """``value`` as a float tensor: of ``dtype`` when given (a Python or NumPy number is read at that
    precision, never rounded through the default dtype first), else its own float dtype or the default."""
    if dtype is not None:
        return value.to(dtype) if torch.is_tensor(value) else torch.as_tensor(value, dtype=dtype)
    t = torch.as_tensor(value)
    return t if t.is_floating_point() else t.to(torch.get_default_dtype())


def as_positive_scalar(value, name: str, *, dtype: torch.dtype | None = None) -> Tensor:
    """Return ``value`` as a 0-d float tensor after checking it is finite and positive.

    Args:
        value: A number or a one-element tensor.
        name: What it is, for the error.
        dtype: The float dtype to read it at (a setter passes its parameter's, so that
            ``likelihood.noise = 0.3`` on a float64 likelihood is 0.3 to float64 precision);
            default: the tensor's own float dtype, or the default dtype.
    """
    t = _as_float_tensor(value, dtype)
    if t.numel() != 1:
        raise ValueError(f"{name} must be a single number, got shape {tuple(t.shape)}.")
    t = t.reshape(())
    if not torch.isfinite(t) or t <= 0:
        raise ValueError(f"{name} must be a finite positive number, got {t.item()}.")
    return t


def as_increasing_vector(value, name: str, *, dtype: torch.dtype | None = None) -> Tensor:
    """Return ``value`` as a 1-d float tensor after checking it is finite and increasing
    (``dtype`` as :func:`as_positive_scalar`'s)."""
    t = _as_float_tensor(value, dtype)
    if t.dim() != 1 or t.numel() < 1:
        raise ValueError(f"{name} must be a non-empty 1-d sequence, got shape {tuple(t.shape)}.")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} must be finite, got {t.tolist()}.")
    if t.numel() > 1 and not (t[1:] > t[:-1]).all():
        raise ValueError(f"{name} must be strictly increasing, got {t.tolist()}.")
    return t


def check_ordinal_labels(labels, num_categories: int) -> Tensor:
    """``labels`` as a long tensor after checking they are integers in ``0..num_categories-1``."""
    labels = torch.as_tensor(labels)
    if labels.is_floating_point():
        if not torch.isfinite(labels).all() or not (labels == labels.round()).all():
            raise ValueError(f"ordinal labels must be integers, got {labels.tolist()}.")
    elif labels.dtype == torch.bool or labels.is_complex():
        raise ValueError(f"ordinal labels must be integers, got dtype {labels.dtype}.")
    labels = labels.long()
    bad = (labels < 0) | (labels >= num_categories)
    if bad.any():
        raise ValueError(
            f"ordinal labels must lie in 0..{num_categories - 1} for {num_categories} "
            f"categories, got {labels[bad].unique().tolist()}."
        )
    return labels


def hyperparameter_value(name: str) -> Callable[[torch.nn.Module], Tensor]:
    """A prior's closure that reads ``module.<name>`` (a module-level callable, so it pickles).

    ``register_prior`` stores its closures on the module; a lambda or a local function there
    would make the module (and any model holding it) fail under ``pickle`` and ``torch.save``.
    """
    return functools.partial(_read_attribute, name)


def _read_attribute(name: str, module: torch.nn.Module) -> Tensor:
    return getattr(module, name)


def _set_if_learnable(raw_name: str, setter: str, module: torch.nn.Module, value) -> None:
    if getattr(module, raw_name).requires_grad:
        getattr(module, setter)(value)


def if_learnable(raw_name: str, setter: str) -> Callable[[torch.nn.Module, Tensor], None]:
    """A prior's setting closure that leaves a fixed hyperparameter alone.

    BoTorch's ``sample_all_priors`` (used by ``fit_gpytorch_mll`` to restart a failed fit)
    calls every prior's setting closure; a hyperparameter fixed with
    ``requires_grad_(False)`` must keep its value. The closure calls ``module.<setter>(value)``
    when ``module.<raw_name>.requires_grad``; it is a ``functools.partial`` of a module-level
    function, so the module holding it pickles.
    """
    return functools.partial(_set_if_learnable, raw_name, setter)


class NoiseMixin:
    """The ``noise`` hyperparameter of a likelihood: ``raw_noise`` through its constraint."""

    @property
    def noise(self) -> Tensor:
        """The noise :math:`c > 0` (shape ``1``)."""
        return self.raw_noise_constraint.transform(self.raw_noise)

    @noise.setter
    def noise(self, value) -> None:
        self._set_noise(value)

    def _set_noise(self, value) -> None:
        if not torch.is_tensor(value) or not value.requires_grad:
            t = _as_float_tensor(value, self.raw_noise.dtype)
            if t.numel() > 1 and t.numel() == self.raw_noise.numel():  # members' noises (a batch shape)
                if not bool((torch.isfinite(t) & (t > 0)).all()):
                    raise ValueError(f"noise must be finite positive numbers, got {t.tolist()}.")
                value = t.to(self.raw_noise).reshape(self.raw_noise.shape)
            else:
                value = as_positive_scalar(t, "noise").to(self.raw_noise).reshape(1)
        self.initialize(raw_noise=self.raw_noise_constraint.inverse_transform(value))
