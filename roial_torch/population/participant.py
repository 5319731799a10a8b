r"""A new participant's prior from a fitted population: the shared landscape, then their own.

A new participant ``q`` of a population is :math:`f_q = \sqrt{s_q}\, g + \sqrt{1 - s_q}\, h_q`
(:mod:`roial_torch.population.kernels`) with :math:`h_q` independent of every earlier answer.
Given the earlier participants' answers :math:`\mathcal D`, the Laplace posterior of the shared
landscape :math:`g` is Gaussian (:meth:`~roial_torch.population.PopulationGP.shared_posterior`),
so the new participant's prior is a GP with

.. math::
    m_q(x) = \sqrt{s_q}\, \mu_g(x), \qquad
    k_q(x, x') = s_q\, \Sigma_g(x, x') + (1 - s_q)\, k_h(x, x'),

    \mu_g(x) = c(x)^\top \alpha, \qquad \Sigma_g(x, x') = k_s(x, x') - c(x)^\top M c(x'),

with :math:`c(x) = (\sqrt{s_{p_i}}\, k_s(x_i, x))_i` the cross covariances of :math:`g` with the
earlier datapoints, :math:`\alpha = K^{-1}(\hat f - m)` and :math:`M = (K + W^{-1})^{-1}` of the
population's Laplace state. Written :math:`M = F F^\top` (an eigendecomposition of the ``n x n``
:math:`M`; eigenvalues that rounding makes negative are dropped, which changes
:math:`\Sigma_g` by at most :math:`|\lambda_{\min}|\,\|c\|^2`),
:math:`\Sigma_g(x, x') = k_s(x, x') - \phi(x)^\top \phi(x')` with :math:`\phi(x) = F^\top c(x)`:
one ``n``-vector per action, so the prior costs ``O(n_{pop}\, n_{pop}')`` per pair of actions,
and the new participant's model is an ordinary
:class:`~roial_torch.models.OrdinalPreferenceGP` over their own answers only (its ``mean_module``
:class:`InformedMean`, its ``covar_module`` :class:`InformedKernel`), which every acquisition,
the loop and the evidence use unchanged.

This is the population's Laplace approximation held fixed: the earlier participants' posterior
is not revised by the new participant's answers (as it would be in one solve over everyone's
answers, :class:`~roial_torch.population.PopulationGP` with the new participant's data appended;
with no answers of the new participant the two agree exactly, tested). The new participant's
share :math:`s_q` is a hyperparameter of :class:`InformedKernel` (``"population_share"``):
learned by evidence as the answers come, a share of 0 is the individual model with the
personal kernel :math:`k_h` and no prior mean.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import torch
from gpytorch.constraints import Interval
from gpytorch.kernels import Kernel
from gpytorch.means import Mean
from torch import Tensor

from roial_torch.likelihoods._validation import hyperparameter_value
from roial_torch.population.priors import PopulationPrior

__all__ = ["InformedKernel", "InformedMean", "ParticipantPrior", "SharedLandscape"]


class _Memo:
    """The last few results of a pure function of tensors, looked up by equal inputs.

    The shared landscape and the frozen kernels never change, so their values at the same
    actions can be reused: the loop asks for the same candidates, reference actions and
    datapoints several times a trial, and a hyperparameter fit for the same datapoints at every
    step. Deep copies share it (a model copied for the next trial keeps the values) and pickling
    empties it. Inputs that require a gradient are never cached.
    """

    def __init__(self, size: int = 16) -> None:
        self.size = size
        self.entries: list[tuple[tuple, Any]] = []

    def __deepcopy__(self, memo: dict) -> _Memo:
        return self

    def __getstate__(self) -> dict:
        return {"size": self.size}

    def __setstate__(self, state: dict) -> None:
        self.size, self.entries = state["size"], []

    def get(self, key: tuple, compute) -> Any:
        tensors = [k for k in key if torch.is_tensor(k)]
        if torch.is_grad_enabled() and any(t.requires_grad for t in tensors):
            return compute()
        for k, (stored, value) in enumerate(self.entries):
            if len(stored) == len(key) and all(_same(a, b) for a, b in zip(stored, key)):
                if k:
                    self.entries.insert(0, self.entries.pop(k))
                return value
        value = compute()
        self.entries.insert(0, (tuple(t.detach().clone() if torch.is_tensor(t) else t for t in key), value))
        del self.entries[self.size:]
        return value


def _same(a: Any, b: Any) -> bool:
    if torch.is_tensor(a) != torch.is_tensor(b):
        return False
    if not torch.is_tensor(a):
        return a == b
    return a.shape == b.shape and a.dtype == b.dtype and a.device == b.device and bool(torch.equal(a, b))


class _ActionTable:
    """The shared landscape's mean and features at every action of a finite space, looked up by
    exact unit-cube coordinates (the loop's candidates are rows of the same normalised actions).
    Shared by deep copies, emptied by pickling (:meth:`SharedLandscape.tabulate` rebuilds it)."""

    def __init__(self) -> None:
        self.rows: dict[bytes, int] = {}
        self.mean: Tensor | None = None
        self.features: Tensor | None = None

    def __deepcopy__(self, memo: dict) -> _ActionTable:
        return self

    def __getstate__(self) -> dict:
        return {}

    def __setstate__(self, state: dict) -> None:
        self.__init__()

    def lookup(self, x: Tensor) -> Tensor | None:
        """The table rows of ``... x d`` actions, or ``None`` if one is not in the table."""
        if not self.rows or x.requires_grad or x.dtype != self.features.dtype:
            return None
        flat = x.detach().reshape(-1, x.shape[-1]).cpu().contiguous().numpy()
        get = self.rows.get
        index = [get(row.tobytes()) for row in flat]
        if any(i is None for i in index):
            return None
        return torch.tensor(index, dtype=torch.long)


def _frozen(module: torch.nn.Module) -> torch.nn.Module:
    out = copy.deepcopy(module)
    for p in out.parameters():
        p.requires_grad_(False)
    return out


class SharedLandscape(torch.nn.Module):
    r"""The population's posterior of the shared landscape :math:`g`, held fixed (module docstring).

    Args:
        kernel: :math:`k_s` (copied, frozen).
        datapoints: ``n x d`` earlier datapoints (unit cube).
        weights: ``n`` :math:`\sqrt{s_{p_i}}` of each datapoint's participant.
        alpha: ``n`` :math:`K^{-1}(\hat f - m)` of the population's Laplace state.
        M: ``n x n`` :math:`(K + W^{-1})^{-1}` of that state.

    Example:
        >>> prior = population.participant_prior()           # a Population's new-participant prior
        >>> landscape = prior.covar_module.landscape
        >>> mean, var = landscape.mean(U), landscape.variance(U)    # U: N x d unit-cube actions
    """

    def __init__(self, kernel: Kernel, datapoints: Tensor, weights: Tensor, alpha: Tensor, M: Tensor) -> None:
        super().__init__()
        self.kernel = _frozen(kernel)
        evals, evecs = torch.linalg.eigh(0.5 * (M + M.T))
        keep = evals > 0
        factor = (evecs[:, keep] * evals[keep].sqrt()) * weights.unsqueeze(-1)  # A F: c(x)^T M c(x') = k A M A k
        self.register_buffer("datapoints", datapoints.clone())
        self.register_buffer("mean_weights", weights * alpha)
        self.register_buffer("factor", factor)
        self._memo = _Memo()
        self._table = _ActionTable()

    def tabulate(self, actions: Tensor) -> None:
        """Compute the mean and features at ``N x d`` actions once (every action of a finite
        space): later calls at any of them are row lookups, not ``O(n^2)`` per action."""
        with torch.no_grad():
            U = actions.to(self.factor.dtype).contiguous()
            cross = self._cross(U)
            table = self._table
            table.mean, table.features = cross @ self.mean_weights, cross @ self.factor
            table.rows = {row.tobytes(): i for i, row in enumerate(U.cpu().numpy())}

    def _cross(self, x: Tensor) -> Tensor:
        flat = x.reshape(-1, x.shape[-1])
        return self.kernel(flat, self.datapoints.to(x)).to_dense()

    def mean(self, x: Tensor) -> Tensor:
        r""":math:`\mu_g` at ``... x d`` actions, shape ``...``."""
        return self._memo.get(("mean", x), lambda: self._tabulated_or(x, "mean", lambda: (
            self._cross(x) @ self.mean_weights.to(x)).reshape(x.shape[:-1])))

    def features(self, x: Tensor) -> Tensor:
        r""":math:`\phi(x)`, ``... x r`` (:math:`\Sigma_g(x, x') = k_s(x, x') - \phi(x)^\top\phi(x')`)."""
        r = self.factor.shape[-1]
        return self._memo.get(("features", x), lambda: self._tabulated_or(x, "features", lambda: (
            self._cross(x) @ self.factor.to(x)).reshape(*x.shape[:-1], r)))

    def _tabulated_or(self, x: Tensor, what: str, compute) -> Tensor:
        rows = self._table.lookup(x)
        if rows is None:
            return compute()
        values = getattr(self._table, what)[rows].to(x.device)
        return values.reshape(*x.shape[:-1], *values.shape[1:])

    def variance(self, x: Tensor) -> Tensor:
        r""":math:`\Sigma_g(x, x)` at ``... x d`` actions."""
        phi = self.features(x)
        return self.kernel(x.reshape(-1, x.shape[-1]), diag=True).reshape(x.shape[:-1]) - (phi * phi).sum(-1)


class InformedKernel(Kernel):
    r"""A new participant's prior covariance :math:`s\,\Sigma_g + (1 - s)\,k_h` (module docstring).

    Args:
        landscape: The :class:`SharedLandscape`.
        personal_kernel: :math:`k_h` (copied; its lengthscales are the population's and stay fixed).
        share: The starting :math:`s \in [0, 1)`.
        share_prior: The prior of :math:`s` (a fixed logit-normal
            :class:`~roial_torch.population.PopulationPrior` from the population).

    Attributes:
        raw_share: The raw share (``Interval(0, 1)``, shape ``1``), the hyperparameter
            ``"population_share"``.

    Example:
        >>> kernel = InformedKernel(landscape, personal_kernel, share=0.7, share_prior=prior)
        >>> model = OrdinalPreferenceGP(X, idx, labels, comps, covar_module=kernel, mean_module=InformedMean(kernel))
        >>> fit_hyperparameters(model, learn=("population_share",))   # how much this person shares
    """

    def __init__(self, landscape: SharedLandscape, personal_kernel: Kernel, share: float,
                 share_prior: PopulationPrior) -> None:
        super().__init__()
        self.landscape = landscape
        self.personal_kernel = _frozen(personal_kernel)
        dtype = landscape.factor.dtype
        self.register_parameter("raw_share", torch.nn.Parameter(torch.zeros(1, dtype=dtype)))
        self.register_constraint("raw_share", Interval(0.0, 1.0))
        self.share = share
        self.register_prior("share_prior", share_prior, hyperparameter_value("share"),
                            _set_share)
        self._memo = _Memo()

    @property
    def share(self) -> Tensor:
        """The new participant's share :math:`s` (shape ``1``)."""
        return self.raw_share_constraint.transform(self.raw_share)

    @share.setter
    def share(self, value) -> None:
        _set_share(self, value)

    @property
    def is_stationary(self) -> bool:
        return False

    def forward(self, x1: Tensor, x2: Tensor, diag: bool = False, last_dim_is_batch: bool = False, **params) -> Tensor:
        if last_dim_is_batch:
            raise NotImplementedError("InformedKernel does not support last_dim_is_batch.")
        s = self.share.to(x1).reshape(())
        shared, personal = self._memo.get(("parts", x1, x2, diag), lambda: self._parts(x1, x2, diag))
        return s * shared + (1 - s) * personal

    def _parts(self, x1: Tensor, x2: Tensor, diag: bool) -> tuple[Tensor, Tensor]:
        """``(Sigma_g(x1, x2), k_h(x1, x2))``: both fixed, the share weighs them."""
        phi1 = self.landscape.features(x1)
        phi2 = phi1 if x2 is x1 else self.landscape.features(x2)
        if diag:
            ks = self.landscape.kernel(x1, x2, diag=True)
            return ks - (phi1 * phi2).sum(-1), self.personal_kernel(x1, x2, diag=True)
        ks = self.landscape.kernel(x1, x2).to_dense()
        return ks - phi1 @ phi2.transpose(-1, -2), self.personal_kernel(x1, x2).to_dense()


def _set_share(module: InformedKernel, value) -> None:
    value = torch.as_tensor(value, dtype=module.raw_share.dtype).to(module.raw_share).reshape(1)
    if not bool(((value >= 0) & (value < 1)).all()):
        raise ValueError(f"share must lie in [0, 1), got {value.tolist()}.")
    module.initialize(raw_share=module.raw_share_constraint.inverse_transform(value))


class InformedMean(Mean):
    r"""A new participant's prior mean :math:`\sqrt{s}\,\mu_g(x)`, with :math:`s` read from their
    :class:`InformedKernel` (one hyperparameter; the kernel is referenced, not a submodule, so its
    prior is counted once in the evidence).

    Args:
        kernel: The participant's :class:`InformedKernel`.

    Example:
        >>> mean = InformedMean(kernel)
        >>> mean(U)          # sqrt(share) times the shared landscape's posterior mean, U: N x d
    """

    def __init__(self, kernel: InformedKernel) -> None:
        super().__init__()
        object.__setattr__(self, "_kernel", kernel)

    @property
    def kernel(self) -> InformedKernel:
        """The :class:`InformedKernel` whose share this mean uses."""
        return self._kernel

    def forward(self, x: Tensor) -> Tensor:
        kernel = self._kernel
        return kernel.share.to(x).reshape(()).sqrt() * kernel.landscape.mean(x)


@dataclass
class ParticipantPrior:
    r"""What a new participant's study starts from, given a population
    (:meth:`Population.participant_prior <roial_torch.population.Population.participant_prior>`):
    the modules of :class:`~roial_torch.models.setup.ModelSetup` and how the loop should begin.

    Attributes:
        ordinal_likelihood: An :class:`~roial_torch.likelihoods.OrdinalLikelihood` at the
            population's median thresholds and :math:`c_o`, with priors from the population
            (log-normal for :math:`c_o` and each gap, normal for :math:`b_1`, each the population's
            distribution of a new member).
        preference_likelihood: A :class:`~roial_torch.likelihoods.PreferenceLikelihood` likewise.
        covar_module: The :class:`InformedKernel`.
        mean_module: The :class:`InformedMean`.
        utility_noise: The nugget.
        first_trial: ``"acquisition"`` when the prior's region of interest rules out part of
            the space (the population makes choosing the first trial safe), else ``"random"``.
        excluded_fraction: The share of the reference actions outside that region.
        policy: The hyperparameter policy a loop uses unless told otherwise
            (:data:`~roial_torch.population.POPULATION_POLICY`: learn the share with the noises
            and gaps, for the queries too).
        notes: What it was built from (JSON-serialisable).
    """

    ordinal_likelihood: torch.nn.Module
    preference_likelihood: torch.nn.Module
    covar_module: InformedKernel
    mean_module: InformedMean
    utility_noise: float
    first_trial: str
    excluded_fraction: float
    policy: Any
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def share(self) -> float:
        """The starting share of the new participant."""
        return float(self.covar_module.share.detach().reshape(()))

