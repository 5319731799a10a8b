r"""The covariance over (action, participant): a shared landscape plus each participant's own.

Participant ``p``'s utility is a share of a landscape :math:`g` common to everyone plus a
deviation :math:`h_p` of their own,

.. math::
    f_p(x) = \sqrt{s_p}\, g(x) + \sqrt{1 - s_p}\, h_p(x), \qquad
    g \sim GP(0, k_s), \quad h_p \sim GP(0, k_h) \text{ independent},

so that, with unit outputscales, :math:`s_p \in [0, 1]` is the share of participant ``p``'s
prior variance that is shared, and

.. math::
    k\big((x, p), (x', p')\big) = \sqrt{s_p s_{p'}}\, k_s(x, x') + \delta_{pp'} (1 - s_p)\, k_h(x, x').

This is a linear model of coregionalisation with two components: with :math:`k_s = k_h = k` it
is BoTorch's ``MultiTaskGP`` covariance :math:`B_{pp'} k(x, x')` with the index kernel
:math:`B = a a^\top + \mathrm{diag}(1 - a^2)`, :math:`a_p = \sqrt{s_p}` (unit diagonal: each
participant's prior is the single model's). Separate :math:`k_s` and :math:`k_h` let what
everyone shares and what is personal depend on different parameters (their own ARD
lengthscales). A participant with :math:`s_p = 0` is independent of every other and has the
prior :math:`k_h`: with :math:`k_h` the single model's kernel, the single model exactly.

Inputs carry the participant as their last column, as BoTorch's task feature (``n x (d + 1)``,
the index stored as a float).
"""

from __future__ import annotations

import torch
from gpytorch.constraints import Interval
from gpytorch.kernels import Kernel
from torch import Tensor

from roial_torch.likelihoods._validation import hyperparameter_value
from roial_torch.population.priors import PopulationPrior

__all__ = ["PopulationKernel", "split_participant_column"]


def split_participant_column(x: Tensor, num_participants: int) -> tuple[Tensor, Tensor]:
    """``(actions, participants)`` of ``... x (d + 1)`` inputs whose last column is the participant.

    Raises:
        ValueError: If the column holds anything but integers in ``0..P-1``.
    """
    actions, column = x[..., :-1], x[..., -1]
    p = column.round().long()
    out_of_range = p.numel() and (int(p.min()) < 0 or int(p.max()) >= num_participants)
    if not bool((column == p.to(column)).all()) or out_of_range:
        raise ValueError(
            f"the last input column must be a participant index in 0..{num_participants - 1}, got "
            f"{sorted(set(column.reshape(-1).tolist()))[:10]}."
        )
    return actions, p


class PopulationKernel(Kernel):
    r"""Shared plus personal covariance over ``(action, participant)`` inputs (module docstring).

    Args:
        shared_kernel: :math:`k_s` on actions (``d`` columns); its outputscale should be 1.
        personal_kernel: :math:`k_h` on actions; default the same module as ``shared_kernel``
            (one kernel: the ``MultiTaskGP`` form).
        num_participants: ``P``.
        shares: Initial :math:`s_p` (one for all, or ``P``), in ``[0, 1)``.
        share_prior_median: Initial median of the shares' logit-normal
            :class:`~roial_torch.population.PopulationPrior` (its hyperprior's centre), in ``(0, 1)``.
        share_scale: Initial spread of that prior (logit scale).

    Attributes:
        raw_share: ``P`` raw shares (``Interval(0, 1)``, a sigmoid); ``share = 0`` is exact
            (a raw value of ``-inf``) and makes the participant independent.

    Example:
        >>> k = PopulationKernel(RBFKernel(ard_num_dims=3), num_participants=6, shares=0.7)
        >>> K = k(torch.cat([X, participants.unsqueeze(-1).double()], -1)).to_dense()
    """

    def __init__(
        self,
        shared_kernel: Kernel,
        personal_kernel: Kernel | None = None,
        *,
        num_participants: int,
        shares: float | Tensor = 0.5,
        share_prior_median: float = 0.5,
        share_scale: float = 1.0,
    ) -> None:
        super().__init__()
        P = int(num_participants)
        if P < 1:
            raise ValueError(f"num_participants must be at least 1, got {num_participants!r}.")
        self.num_participants = P
        self.shared_kernel = shared_kernel
        self.personal_kernel = shared_kernel if personal_kernel is None else personal_kernel
        dtype = next((p.dtype for p in shared_kernel.parameters()), torch.float64)
        s = torch.as_tensor(shares, dtype=dtype).expand(P).clone()
        if not bool(((s >= 0) & (s < 1)).all()):
            raise ValueError(f"shares must lie in [0, 1), got {s.tolist()}.")
        self.register_parameter("raw_share", torch.nn.Parameter(torch.zeros(P, dtype=dtype)))
        self.register_constraint("raw_share", Interval(0.0, 1.0))
        self.share = s
        self.register_prior(
            "share_prior",
            PopulationPrior(torch.logit(torch.tensor(share_prior_median, dtype=dtype)),
                            torch.tensor(share_scale, dtype=dtype), transform="logit"),
            hyperparameter_value("share"),
        )

    @property
    def share(self) -> Tensor:
        r"""``P`` shares :math:`s_p`: the fraction of each participant's prior variance that is shared."""
        return self.raw_share_constraint.transform(self.raw_share)

    @share.setter
    def share(self, value) -> None:
        value = torch.as_tensor(value, dtype=self.raw_share.dtype).to(self.raw_share).expand_as(self.raw_share)
        if not bool(((value >= 0) & (value < 1)).all()):
            raise ValueError(f"shares must lie in [0, 1), got {value.tolist()}.")
        self.initialize(raw_share=self.raw_share_constraint.inverse_transform(value))

    @property
    def is_stationary(self) -> bool:
        return False

    def forward(self, x1: Tensor, x2: Tensor, diag: bool = False, last_dim_is_batch: bool = False, **params) -> Tensor:
        if last_dim_is_batch:
            raise NotImplementedError("PopulationKernel does not support last_dim_is_batch.")
        a1, p1 = split_participant_column(x1, self.num_participants)
        a2, p2 = split_participant_column(x2, self.num_participants)
        s = self.share.to(x1)
        root = s.sqrt()
        if diag:
            ks = self.shared_kernel(a1, a2, diag=True)
            kh = self.personal_kernel(a1, a2, diag=True)
            same = (p1 == p2).to(x1)
            return root[p1] * root[p2] * ks + same * (1 - s[p1]) * kh
        ks = self.shared_kernel(a1, a2).to_dense()
        kh = ks if self.personal_kernel is self.shared_kernel else self.personal_kernel(a1, a2).to_dense()
        same = (p1.unsqueeze(-1) == p2.unsqueeze(-2)).to(x1)
        return (root[p1].unsqueeze(-1) * root[p2].unsqueeze(-2)) * ks + same * (1 - s[p1]).unsqueeze(-1) * kh

    def shared_cross_covariance(self, actions: Tensor, x: Tensor) -> Tensor:
        r"""``N x n`` :math:`\mathrm{Cov}(g(x_*), f_{p_i}(x_i)) = \sqrt{s_{p_i}}\, k_s(x_*, x_i)` of the
        shared landscape at ``N x d`` actions with ``n x (d + 1)`` inputs."""
        a, p = split_participant_column(x, self.num_participants)
        return self.shared_kernel(actions, a).to_dense() * self.share.to(x).sqrt()[p]

    def personal_cross_covariance(self, actions: Tensor, participant: int, x: Tensor) -> Tensor:
        r"""``N x n`` :math:`\mathrm{Cov}(h_q(x_*), f_{p_i}(x_i)) = \delta_{q p_i} \sqrt{1 - s_q}\, k_h(x_*, x_i)`
        of participant ``q``'s deviation at ``N x d`` actions with ``n x (d + 1)`` inputs."""
        a, p = split_participant_column(x, self.num_participants)
        same = (p == int(participant)).to(x)
        return self.personal_kernel(actions, a).to_dense() * (same * (1 - self.share.to(x)[int(participant)]).sqrt())
