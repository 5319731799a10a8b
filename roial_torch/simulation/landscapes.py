r"""Synthetic utility landscapes ("ground truth" preference functions) on ``[0, 1]^d``.

Every landscape is a callable taking unit-cube coordinates ``... x d`` (map user units with
:meth:`roial_torch.spaces.ActionSpace.normalize` first) and returning utilities of shape
``...``, with the input's dtype.

- :class:`GPPriorLandscape`: a draw from a zero-mean GP prior with a squared-exponential
  kernel of outputscale 1, defined everywhere on (and beyond) ``[0, 1]^d``;
- :class:`Hartmann3Utility`: the negated, rescaled Hartmann3 benchmark used by the paper;
- :class:`GaussianBumpLandscape`: a smooth analytic bump for tutorials (any ``d``).

**How GP-prior landscapes are sampled.** Random Fourier features (Rahimi & Recht, 2007):

.. math::
    f(x) = \sqrt{1/D}\ \sum_{j=1}^{D} a_j \cos(\omega_j^\top x) + b_j \sin(\omega_j^\top x),
    \quad \omega_j \sim \mathcal{N}(0, \mathrm{diag}(\ell)^{-2}),\ a_j, b_j \sim \mathcal{N}(0, 1).

Over the draw of ``(omega, a, b)``, ``E[f(x) f(x')] = E_omega cos(omega^T (x - x'))
= exp(-||(x - x') / l||^2 / 2)``: the squared-exponential kernel *exactly*, for any number
of features ``D``. Given the frequencies, ``f`` is exactly Gaussian; its covariance deviates
from the kernel by ``O(1/sqrt(D))`` (default ``D = 2048``, i.e. about 2%). Unlike a sample on a
grid, the function is cheap to evaluate anywhere, so it is usable on any grid or continuous space.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = [
    "GPPriorLandscape",
    "GaussianBumpLandscape",
    "Hartmann3Utility",
    "Landscape",
    "squared_exponential",
]


def _generator(seed: int | torch.Generator | None) -> torch.Generator:
    if isinstance(seed, torch.Generator):
        return seed
    g = torch.Generator()
    g.manual_seed(0 if seed is None else int(seed))
    return g


def squared_exponential(X1: Tensor, X2: Tensor, lengthscale: float | Sequence[float] | Tensor) -> Tensor:
    r"""The squared-exponential kernel :math:`\exp(-\|(x - x')/\ell\|^2 / 2)`, ``n x m``."""
    ls = torch.as_tensor(lengthscale, dtype=X1.dtype, device=X1.device)
    return torch.exp(-0.5 * torch.cdist(X1 / ls, X2 / ls).pow(2))


class Landscape:
    """Base class: a utility function on ``[0, 1]^dim``.

    Subclasses implement :meth:`forward` on ``... x d`` tensors.
    """

    dim: int

    def __call__(self, X: Tensor) -> Tensor:
        X = torch.as_tensor(X)
        if not X.is_floating_point():
            X = X.to(torch.float64)
        if X.ndim == 0 or X.shape[-1] != self.dim:
            raise ValueError(f"{type(self).__name__} expects ... x {self.dim} inputs, got shape {tuple(X.shape)}.")
        return self.forward(X)

    def forward(self, X: Tensor) -> Tensor:
        raise NotImplementedError


class GPPriorLandscape(Landscape):
    r"""A function drawn from ``GP(0, k_SE)`` with outputscale 1, by random Fourier features.

    Args:
        dim: Input dimension ``d``.
        lengthscale: One lengthscale, or ``d`` of them (ARD), in unit-cube coordinates
            (the paper's 3-D simulations use 0.15).
        num_features: Number of frequency pairs ``D``.
        seed: An int seed or a ``torch.Generator``; the same seed gives the same function.

    Example:
        >>> f = GPPriorLandscape(3, lengthscale=0.15, seed=1)
        >>> f(torch.rand(5, 3, dtype=torch.float64)).shape
        torch.Size([5])
    """

    def __init__(
        self,
        dim: int,
        *,
        lengthscale: float | Sequence[float] = 0.15,
        num_features: int = 2048,
        seed: int | torch.Generator | None = 0,
    ) -> None:
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}.")
        ls = torch.as_tensor(lengthscale, dtype=torch.float64).reshape(-1)
        if ls.numel() == 1:
            ls = ls.expand(dim).clone()
        if ls.numel() != dim or not bool((ls > 0).all()):
            raise ValueError(f"lengthscale must be one positive number or {dim} of them, got {lengthscale!r}.")
        if num_features < 1:
            raise ValueError(f"num_features must be >= 1, got {num_features}.")
        self.dim = dim
        self.lengthscale = ls
        self.num_features = num_features
        g = _generator(seed)
        self.frequencies = torch.randn(num_features, dim, generator=g, dtype=torch.float64) / ls
        self.weights = torch.randn(2, num_features, generator=g, dtype=torch.float64)

    def forward(self, X: Tensor) -> Tensor:
        W = self.frequencies.to(X)
        proj = X @ W.T
        a, b = self.weights.to(X)
        return (torch.cos(proj) @ a + torch.sin(proj) @ b) / math.sqrt(self.num_features)


class Hartmann3Utility(Landscape):
    r"""Negated Hartmann3, rescaled to ``[0, 1]``: :math:`u(x) = -H_3(x) / 3.86278`.

    The maximum ``u = 1`` is at ``x* = (0.114614, 0.555649, 0.852547)``; ``u`` is close to 0
    over most of the corners. Uses :class:`botorch.test_functions.Hartmann`.
    """

    #: Global maximiser on ``[0, 1]^3``.
    optimizer = (0.114614, 0.555649, 0.852547)
    #: Minimum of the standard Hartmann3 function.
    hartmann_minimum = -3.86278

    def __init__(self) -> None:
        from botorch.test_functions import Hartmann

        self.dim = 3
        self._h = Hartmann(dim=3)

    def forward(self, X: Tensor) -> Tensor:
        return self._h.evaluate_true(X) / self.hartmann_minimum


class GaussianBumpLandscape(Landscape):
    r"""A Gaussian bump :math:`h \exp(-\|x - c\|^2 / (2 w^2))`, for tutorials in 1-D/2-D.

    Args:
        center: ``d`` coordinates of the maximum in ``[0, 1]^d`` (``d`` is its length).
        width: Width ``w``.
        height: Height ``h`` of the maximum (the minimum tends to 0 far away).
    """

    def __init__(self, center: Sequence[float] = (0.6,), *, width: float = 0.2, height: float = 1.0) -> None:
        c = torch.as_tensor(center, dtype=torch.float64).reshape(-1)
        if width <= 0:
            raise ValueError(f"width must be > 0, got {width}.")
        self.center = c
        self.dim = c.numel()
        self.width = float(width)
        self.height = float(height)

    def forward(self, X: Tensor) -> Tensor:
        d2 = (X - self.center.to(X)).pow(2).sum(-1)
        return self.height * torch.exp(-0.5 * d2 / self.width**2)
