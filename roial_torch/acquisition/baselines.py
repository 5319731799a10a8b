r"""Baseline acquisitions for ROIAL: uncertainty sampling and random selection."""

from __future__ import annotations


import torch
from botorch.models.model import Model
from torch import Tensor

from roial_torch.acquisition.region_of_interest import ROIAcquisitionFunction, roi_batch_mode
from roial_torch.checks import is_integer
from roial_torch.models.fully_bayesian import predictive_moments

_M32 = 0xFFFFFFFF


class ROIUncertaintySampling(ROIAcquisitionFunction):
    r"""Posterior variance of the utility, :math:`a(x) = \sigma^2(x)`.

    Uncertainty sampling; the loop and :func:`~roial_torch.optim.maximize_discrete` restrict
    it to the region of interest (:class:`~roial_torch.acquisition.RegionOfInterest`), as they
    do every acquisition.

    Args:
        model: An :class:`~roial_torch.models.OrdinalPreferenceGP`.

    Example:
        >>> acqf = ROIRestrictedAcquisitionFunction(ROIUncertaintySampling(model), RegionOfInterest(-0.45))
        >>> x_next, _ = optimize_acqf_discrete(acqf, q=1, choices=grid)
    """

    @roi_batch_mode
    def forward(self, X: Tensor) -> Tensor:
        r"""Posterior variance at ``batch_shape x 1 x d`` candidates, shape ``batch_shape`` (of a
        fully Bayesian model: the mixture's, by the law of total variance)."""
        return predictive_moments(self.model, X)[1][..., 0]


def _mul32(h: Tensor, c: int) -> Tensor:
    # (h * c) mod 2**32 without int64 overflow: split c into 16-bit halves.
    return (h * (c & 0xFFFF) + (((h * (c >> 16)) & 0xFFFF) << 16)) & _M32


def _fmix32(h: Tensor) -> Tensor:
    # MurmurHash3's 32-bit finaliser (a bijection on 32-bit words with full avalanche).
    h = h ^ (h >> 16)
    h = _mul32(h, 0x85EBCA6B)
    h = h ^ (h >> 13)
    h = _mul32(h, 0xC2B2AE35)
    return h ^ (h >> 16)


def _fmix32_int(h: int) -> int:
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & _M32
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & _M32
    return h ^ (h >> 16)


def hash_uniform(X: Tensor, seed: int) -> Tensor:
    r"""Deterministic pseudo-uniform numbers in ``[0, 1)``, one per row of ``X``.

    Each row's float64 bit pattern (``-0.0`` mapped to ``0.0``) is hashed with two seeded
    chains of MurmurHash3's finaliser, whose 53 leading bits give the number. The value
    depends only on the row and the seed, not on the other rows or their order; over
    distinct rows the numbers behave like i.i.d. uniforms.

    Args:
        X: ``... x d`` floating-point tensor.
        seed: Any Python integer.

    Returns:
        ``...`` values in ``X.dtype``.
    """
    words = (X.detach().to(torch.float64) + 0.0).contiguous().view(torch.int64)
    words = torch.stack([words & _M32, (words >> 32) & _M32], dim=-1).flatten(-2)  # ... x 2d
    lanes = []
    for lane in range(2):
        h0 = _fmix32_int(_fmix32_int((seed & _M32) ^ (0x9E3779B9 * (lane + 1) & _M32)) ^ ((seed >> 32) & _M32))
        h = torch.full(words.shape[:-1], h0, dtype=torch.int64, device=X.device)
        for j in range(words.shape[-1]):
            h = _fmix32((h ^ words[..., j]) + 0x7F4A7C15 & _M32)
        lanes.append(h)
    bits = (lanes[0] << 21) | (lanes[1] >> 11)  # 53 bits
    return (bits.to(torch.float64) / 2.0**53).to(X.dtype)


class RandomSelection(ROIAcquisitionFunction):
    r"""Uniformly random choice among candidates, reproducible for a seed.

    The value at a candidate :math:`x` is :func:`hash_uniform` of its coordinates: the same
    candidate always gets the same value for a given ``seed`` (whatever the candidate set,
    its order or its batch shape), different seeds give independent values, and over a set
    of distinct candidates the values behave like i.i.d. uniforms, so the maximiser picked by
    ``optimize_acqf_discrete`` is a uniform random candidate (of those inside the region of
    interest, once it is restricted to one). The values carry no gradient; use a discrete
    optimiser.

    Args:
        model: Any single-output BoTorch model (only needed for BoTorch's API and a region).
        seed: The integer seed.

    Example:
        >>> acqf = RandomSelection(model, seed=7)
        >>> x_next, _ = optimize_acqf_discrete(acqf, q=1, choices=grid)
    """

    def __init__(self, model: Model, *, seed: int) -> None:
        super().__init__(model)
        if not is_integer(seed):
            raise TypeError(f"seed must be an int, got {type(seed).__name__}.")
        self.seed = seed

    @roi_batch_mode
    def forward(self, X: Tensor) -> Tensor:
        r"""Pseudo-uniform values in ``[0, 1)`` at ``batch_shape x 1 x d`` candidates."""
        return hash_uniform(X[..., 0, :], self.seed)
