"""Candidate indices of a trial: a prefix of a random permutation of the untried actions up to
50,000 actions, uniform distinct draws without a permutation of a huge space above."""

from __future__ import annotations

import pytest
import torch

from roial_torch.loop.candidates import (
    DEFAULT_BLOCK_SIZE,
    DEFAULT_MAX_CANDIDATES,
    finite_candidate_indices,
    random_indices,
    reference_indices,
    reference_points,
)


def _g(seed):
    return torch.Generator().manual_seed(seed)


def _permutation_subset(N, sampled, M, g):
    """The subset draw by hand: a random permutation of the untried indices, then the tried ones."""
    free = torch.ones(N, dtype=torch.bool)
    free[sampled] = False
    free_idx = free.nonzero().flatten()
    pick = free_idx[torch.randperm(free_idx.numel(), generator=g)[: min(M, free_idx.numel())]]
    return torch.cat([pick, sampled])


def test_the_default_block_holds_every_candidate_set_of_the_default_policy():
    assert DEFAULT_BLOCK_SIZE > DEFAULT_MAX_CANDIDATES + 1000


@pytest.mark.parametrize("N", [30, 8000, DEFAULT_MAX_CANDIDATES])
def test_draws_up_to_the_cap_are_a_permutation_of_the_untried_actions(N):
    sampled = torch.tensor([0, 3, 17, 29])
    for M in (1, 10, 500, N):
        new = finite_candidate_indices(N, sampled, M, _g(5))
        assert torch.equal(new, _permutation_subset(N, sampled, M, _g(5)))
    assert finite_candidate_indices(N, sampled, "all", _g(5)) is None  # every action
    U = torch.rand(N, 2, generator=_g(1), dtype=torch.float64)
    ref = reference_points(U, _g(9))
    assert torch.equal(U[reference_indices(N, _g(9))], ref)


def test_all_is_capped_unless_max_candidates_is_none():
    N, sampled = 120_000, torch.tensor([5, 70_000])
    idx = finite_candidate_indices(N, sampled, "all", _g(0))
    assert idx.numel() == DEFAULT_MAX_CANDIDATES + 2 and torch.equal(idx[-2:], sampled)
    assert finite_candidate_indices(N, sampled, "all", _g(0), max_candidates=None) is None
    assert finite_candidate_indices(N, sampled, "all", _g(0), max_candidates=N) is None
    assert finite_candidate_indices(N, sampled, "all", _g(0), max_candidates=10).numel() == 12


@pytest.mark.parametrize("num", [1, 500, 50_000])
def test_random_indices_of_a_huge_space_are_distinct_untried_and_reproducible(num):
    N = 10**6
    exclude = torch.tensor(sorted({7, 999_999, *range(1000, 1200)}))
    a = random_indices(N, num, _g(2), exclude=exclude)
    assert a.numel() == num and a.unique().numel() == num
    assert ((a >= 0) & (a < N)).all() and not torch.isin(a, exclude).any()
    assert torch.equal(a, random_indices(N, num, _g(2), exclude=exclude))
    assert not torch.equal(a, random_indices(N, num, _g(3), exclude=exclude)) or num == 1


def test_random_indices_are_uniform():
    """Above the cap: every untried index equally likely (chi-square over 20 bins of the range)."""
    N, num, draws = 200_000, 2000, 40
    exclude = torch.arange(0, N, 10)  # a tenth of the space tried
    counts = torch.zeros(20)
    for k in range(draws):
        idx = random_indices(N, num, _g(100 + k), exclude=exclude)
        assert idx.unique().numel() == num and not torch.isin(idx, exclude).any()
        counts += torch.bincount(idx * 20 // N, minlength=20)
    expected = num * draws / 20
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 45.3  # the 0.999 quantile of chi-square with 19 degrees of freedom


def test_random_indices_when_few_are_left():
    N = 100_000
    exclude = torch.arange(10, N)  # 10 left
    idx = random_indices(N, 50, _g(0), exclude=exclude)
    assert sorted(idx.tolist()) == list(range(10))
    assert reference_indices(5, _g(0)).tolist() == [0, 1, 2, 3, 4]
    ref = reference_indices(N, _g(0), num=100)
    assert ref.numel() == 100 and ref.unique().numel() == 100
