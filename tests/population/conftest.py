"""Shared fixtures of the population tests: small populations whose every number can be checked
against dense linear algebra."""

import pytest
import torch

from roial_torch.models.ordinal_preference_gp import default_covar_module
from roial_torch.population import (
    ParticipantOrdinalLikelihood,
    ParticipantPreferenceLikelihood,
    PopulationGP,
    PopulationKernel,
)

D = torch.float64
THRESHOLDS = (-0.5, -0.1, 0.3, 0.7)


def population_data(num_participants=3, n=8, d=2, seed=0, dtype=D):
    """``(X, idx, labels, comps)``: ``n`` datapoints per participant (participant column last),
    a label on each and a comparison of each with the previous one of the same participant."""
    g = torch.Generator().manual_seed(seed)
    rows, idx, labels, comps = [], [], [], []
    for p in range(num_participants):
        x = torch.rand(n, d, generator=g, dtype=dtype)
        rows.append(torch.cat([x, torch.full((n, 1), float(p), dtype=dtype)], -1))
        f = torch.sin(3 * x[:, 0]) + x[:, -1] - 0.5 + 0.3 * p
        lab = torch.bucketize(f + 0.1 * torch.randn(n, generator=g, dtype=dtype), torch.tensor(THRESHOLDS, dtype=dtype))
        base = p * n
        idx += list(range(base, base + n))
        labels += lab.tolist()
        for i in range(1, n):
            better = bool(f[i] + 0.05 * torch.randn((), generator=g, dtype=dtype) > f[i - 1])
            comps.append([base + i, base + i - 1] if better else [base + i - 1, base + i])
    return torch.cat(rows), torch.tensor(idx), torch.tensor(labels), torch.tensor(comps)


def population_model(num_participants=3, n=8, d=2, seed=0, shares=0.6, separate=True, dtype=D, **kw):
    """A :class:`PopulationGP` on :func:`population_data` with distinct per-participant values."""
    X, idx, labels, comps = population_data(num_participants, n, d, seed)  # the same numbers in any dtype
    X = X.to(dtype)
    P = num_participants
    b = torch.tensor(THRESHOLDS, dtype=dtype) + 0.1 * torch.arange(P, dtype=dtype).unsqueeze(-1)
    ordinal = ParticipantOrdinalLikelihood(P, b, 0.1 + 0.05 * torch.arange(P, dtype=dtype), **kw)
    preference = ParticipantPreferenceLikelihood(P, 0.05 + 0.02 * torch.arange(P, dtype=dtype))
    shared = default_covar_module(d, dtype=dtype)
    shared.base_kernel.lengthscale = torch.tensor([[0.3, 0.5][:d] + [0.4] * (d - 2)], dtype=dtype)
    personal = default_covar_module(d, dtype=dtype) if separate else None
    kernel = PopulationKernel(shared, personal, num_participants=P, shares=shares)
    return PopulationGP(X, idx, labels, comps, ordinal_likelihood=ordinal, preference_likelihood=preference,
                        covar_module=kernel, utility_noise=1e-2,
                        newton_tolerance=1e-12 if dtype == torch.float64 else None)


@pytest.fixture
def small_population():
    return population_model()


@pytest.fixture
def make_population():
    """``(**kw) -> PopulationGP``: :func:`population_model`."""
    return population_model


@pytest.fixture
def make_population_data():
    """``(**kw) -> (X, idx, labels, comps)``: :func:`population_data`."""
    return population_data
