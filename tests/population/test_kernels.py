import pytest
import torch
from gpytorch.kernels import IndexKernel

from roial_torch.models.ordinal_preference_gp import default_covar_module
from roial_torch.population import PopulationKernel

D = torch.float64


def _inputs(n=9, d=2, P=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.cat([torch.rand(n, d, generator=g, dtype=D), torch.randint(0, P, (n, 1), generator=g).to(D)], -1)


def test_covariance_is_the_shared_plus_personal_formula():
    X = _inputs()
    shared, personal = default_covar_module(2), default_covar_module(2)
    personal.base_kernel.lengthscale = torch.tensor([[0.1, 0.7]], dtype=D)
    s = torch.tensor([0.2, 0.5, 0.9], dtype=D)
    kernel = PopulationKernel(shared, personal, num_participants=3, shares=s)
    K = kernel(X).to_dense()
    ks, kh = shared(X[:, :2]).to_dense(), personal(X[:, :2]).to_dense()
    p = X[:, -1].long()
    for i in range(9):
        for j in range(9):
            want = (s[p[i]] * s[p[j]]).sqrt() * ks[i, j] + (p[i] == p[j]) * (1 - s[p[i]]) * kh[i, j]
            assert K[i, j].item() == pytest.approx(want.item(), rel=1e-12, abs=1e-14)
    torch.testing.assert_close(kernel(X, diag=True), K.diagonal())
    assert torch.linalg.eigvalsh(K).min() > -1e-12


def test_one_kernel_is_multitask_gp_with_gpytorchs_index_kernel():
    # B = a a^T + diag(1 - a^2), a = sqrt(s): BoTorch's MultiTaskGP covariance B[p, p'] k(x, x')
    X = _inputs()
    base = default_covar_module(2)
    s = torch.tensor([0.3, 0.6, 0.8], dtype=D)
    kernel = PopulationKernel(base, num_participants=3, shares=s)
    index = IndexKernel(num_tasks=3, rank=1).to(D)
    index.covar_factor.data = s.sqrt().unsqueeze(-1)
    index.var = 1 - s
    p = X[:, -1:].long()
    want = index(p).to_dense() * base(X[:, :2]).to_dense()
    torch.testing.assert_close(kernel(X).to_dense(), want, atol=1e-12, rtol=0)
    torch.testing.assert_close(kernel(X, diag=True), base(X[:, :2], diag=True))  # unit diagonal of B


def test_a_share_of_zero_is_independent_exactly():
    X = _inputs()
    shared, personal = default_covar_module(2), default_covar_module(2)
    personal.base_kernel.lengthscale = torch.tensor([[0.3, 0.4]], dtype=D)
    kernel = PopulationKernel(shared, personal, num_participants=3, shares=torch.tensor([0.0, 0.7, 0.0], dtype=D))
    K = kernel(X).to_dense()
    p = X[:, -1].long()
    alone = (p == 0) | (p == 2)
    kh = personal(X[:, :2]).to_dense()
    same = p.unsqueeze(-1) == p.unsqueeze(-2)
    # a participant with no share: the personal kernel with itself, zero with everyone else, bit for bit
    block = kh[alone][:, alone]
    assert torch.equal(K[alone][:, alone], torch.where(same[alone][:, alone], block, torch.zeros_like(block)))
    assert torch.equal(K[alone][:, ~alone], torch.zeros_like(K[alone][:, ~alone]))


def test_gradients_reach_shares_and_both_lengthscales():
    X = _inputs()
    kernel = PopulationKernel(default_covar_module(2), default_covar_module(2), num_participants=3, shares=0.5)
    kernel(X).to_dense().sum().backward()
    assert kernel.raw_share.grad.abs().min() > 0
    assert kernel.shared_kernel.base_kernel.raw_lengthscale.grad is not None
    assert kernel.personal_kernel.base_kernel.raw_lengthscale.grad is not None


def test_bad_participant_columns_and_shares_are_named():
    kernel = PopulationKernel(default_covar_module(2), num_participants=2)
    bad = _inputs(P=3)
    with pytest.raises(ValueError, match=r"participant index in 0..1"):
        kernel(bad).to_dense()
    with pytest.raises(ValueError, match=r"participant index"):
        kernel(torch.tensor([[0.1, 0.2, 0.5]], dtype=D)).to_dense()
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        PopulationKernel(default_covar_module(2), num_participants=2, shares=1.0)
