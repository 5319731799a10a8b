"""Tests for ``roial_torch.acquisition.information`` against brute-force Monte Carlo."""

from __future__ import annotations

import math
import zlib

import pytest
import torch

from roial_torch.acquisition.information import (
    _Terms,
    argmax_ordinal_preference_information,
    ordinal_information,
    ordinal_preference_information,
)

DT = torch.float64
B5 = torch.cumsum(torch.tensor([-0.5, 0.4, 0.4, 0.4], dtype=DT), 0)  # r = 5, 3-D simulation
B4 = torch.tensor([-0.5, 0.0, 0.5], dtype=DT)  # r = 4, exoskeleton study
CASES = {  # thresholds, c_o, c_p
    "sim": (B5, 0.1, 0.02),
    "exo": (B4, 0.1, 0.015),
}


def _entropy(p):
    return -(p * torch.log(p.clamp_min(1e-300))).sum(-1)


def monte_carlo(mean, cov, b, co, cp, link_o, link_p, n=2**20, seed=0, chunk=2**15):
    """Brute-force estimate of I(f; s, y), I(f; y), I(f; s) (each of shape ``B``).

    Samples of the bivariate posterior from scrambled Sobol points (randomised quasi Monte
    Carlo, fixed seed; its error here is ~1e-5 nats at 2^20 samples against ~1e-3 for
    pseudo-random samples). P(y | f) and P(s | f) are exact per sample.
    """
    e, vec = torch.linalg.eigh(cov)
    factor = vec * e.clamp_min(0).sqrt().unsqueeze(-2)
    g_o = torch.sigmoid if link_o == "logit" else torch.special.ndtr
    g_p = torch.sigmoid if link_p == "logit" else torch.special.ndtr
    engine = torch.quasirandom.SobolEngine(2, scramble=True, seed=seed)
    r = b.numel() + 1
    acc = {k: torch.zeros(mean.shape[0], d, dtype=DT) for k, d in (("j", 2 * r), ("y", r), ("s", 2))}
    acc_h = {k: torch.zeros(mean.shape[0], dtype=DT) for k in ("j", "y", "s")}
    for _ in range(n // chunk):
        u = engine.draw(chunk, dtype=DT)
        z = math.sqrt(2) * torch.erfinv(2 * u - 1)
        f = mean.unsqueeze(1) + z @ factor.transpose(-1, -2)
        tail = g_o((f[..., :1] - b) / co)
        full = torch.cat([torch.ones_like(tail[..., :1]), tail, torch.zeros_like(tail[..., :1])], -1)
        py = full[..., :-1] - full[..., 1:]
        ps = g_p((f[..., :1] - f[..., 1:]) / cp)
        pss = torch.cat([ps, 1 - ps], -1)
        pj = torch.cat([py * ps, py * (1 - ps)], -1)
        for key, p in (("j", pj), ("y", py), ("s", pss)):
            acc[key] += p.sum(1)
            acc_h[key] += _entropy(p).sum(1)
    return tuple(_entropy(acc[k] / n) - acc_h[k] / n for k in ("j", "y", "s"))


def _posteriors(n, seed, sd_range=(1e-3, 3.0)):
    """Random bivariate posteriors incl. tiny / large sd, |rho| near 1, x close to x_prev."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = math.log(sd_range[0]), math.log(sd_range[1])
    sd = torch.exp(lo + (hi - lo) * torch.rand(n, 2, generator=g, dtype=DT))
    rho = 2 * torch.rand(n, generator=g, dtype=DT) - 1
    rho[: n // 3] = torch.tensor([0.999, -0.999, 0.9999, -0.99, 0.995, -0.995], dtype=DT).repeat(n)[: n // 3]
    mean = -1.5 + 3.3 * torch.rand(n, 2, generator=g, dtype=DT)
    near = slice(n // 3, 2 * n // 3)
    mean[near, 1] = mean[near, 0] + 0.05 * torch.randn(mean[near, 0].shape, generator=g, dtype=DT)
    off = rho * sd[:, 0] * sd[:, 1]
    cov = torch.stack([torch.stack([sd[:, 0] ** 2, off], -1), torch.stack([off, sd[:, 1] ** 2], -1)], -2)
    return mean, cov


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("link", ["logit", "probit"])
def test_matches_monte_carlo(case, link):
    b, co, cp = CASES[case]
    # a fixed seed per case (Python's hash() of strings changes from process to process)
    mean, cov = _posteriors(9, seed=zlib.crc32(f"{case}-{link}".encode()) % 1000)
    # explicit extremes: nearly deterministic, very uncertain, perfectly correlated.
    mean = torch.cat([mean, torch.tensor([[0.31, 0.3], [0.0, 0.5], [-0.2, -0.2]], dtype=DT)])
    extra = torch.tensor(
        [[[1e-6, 0.0], [0.0, 1e-6]], [[9.0, 2.0], [2.0, 4.0]], [[1.0, 0.999], [0.999, 1.0]]], dtype=DT
    )
    cov = torch.cat([cov, extra])
    ref_j, ref_y, ref_s = monte_carlo(mean, cov, b, co, cp, link, link)
    kw = dict(ordinal_link=link, preference_link=link)
    args = (b, torch.tensor(co, dtype=DT), torch.tensor(cp, dtype=DT))
    got_j = ordinal_preference_information(mean, cov, *args, **kw)
    got_y = ordinal_preference_information(mean, cov, *args, feedback=("ordinal",), **kw)
    got_s = ordinal_preference_information(mean, cov, *args, feedback=("preference",), **kw)
    assert (got_j - ref_j).abs().max() < 2e-3
    # single feedback: up to 5.1e-4 nats measured (the probit ordinal term, wide posteriors)
    # over a sweep of 25 seeds x 4 cases of these posteriors; the acceptance bar is 2e-3
    assert (got_y - ref_y).abs().max() < 1e-3
    assert (got_s - ref_s).abs().max() < 1e-3
    single = ordinal_information(mean[:, 0], cov[:, 0, 0], b, torch.tensor(co, dtype=DT), link=link)
    torch.testing.assert_close(single, got_y)


def _args(case="sim"):
    b, co, cp = CASES[case]
    return b, torch.tensor(co, dtype=DT), torch.tensor(cp, dtype=DT)


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_properties(link):
    mean, cov = _posteriors(300, seed=5, sd_range=(1e-4, 5.0))
    kw = dict(ordinal_link=link, preference_link=link)
    joint = ordinal_preference_information(mean, cov, *_args(), **kw)
    iy = ordinal_preference_information(mean, cov, *_args(), feedback=("ordinal",), **kw)
    is_ = ordinal_preference_information(mean, cov, *_args(), feedback=["preference"], **kw)
    for v in (joint, iy, is_):
        assert torch.isfinite(v).all() and (v >= 0).all()
    assert (joint >= torch.maximum(iy, is_)).all()
    assert (joint <= iy + is_ + 1e-12).all()
    # the information vanishes with the posterior variance
    # (the information scales like variance / c_p^2; sd up to 5 here, c_p = 0.02)
    # logit: a floor below 5e-5 nats remains, the 4-component mixture's error in H[P(y)].
    floor = 1e-4 if link == "logit" else 1e-9
    for scale, bound in ((1e-10, 2e-4), (1e-14, floor), (0.0, floor)):
        tiny = ordinal_preference_information(mean, cov * scale, *_args(), **kw)
        assert torch.isfinite(tiny).all() and tiny.max() < bound


def test_gradients_finite_at_extremes():
    mean = torch.tensor([[0.1, 0.1], [0.0, 0.3], [2.0, -3.0], [-0.1, 0.2], [0.5, 0.49]], dtype=DT)
    cov = torch.tensor(
        [
            [[0.0, 0.0], [0.0, 0.0]],  # no uncertainty at all, x = x_prev
            [[1.0, 1.0], [1.0, 1.0]],  # correlation exactly 1
            [[100.0, 0.0], [0.0, 100.0]],  # huge variance
            [[0.04, -0.04], [-0.04, 0.04]],  # correlation exactly -1
            [[1e-6, 0.999e-6], [0.999e-6, 1e-6]],
        ],
        dtype=DT,
    )
    for link in ("logit", "probit"):
        m = mean.clone().requires_grad_(True)
        c = cov.clone().requires_grad_(True)
        val = ordinal_preference_information(m, c, *_args(), ordinal_link=link, preference_link=link)
        val.sum().backward()
        assert torch.isfinite(val).all() and (val >= 0).all()
        assert torch.isfinite(m.grad).all() and torch.isfinite(c.grad).all()


def test_gradient_matches_finite_differences():
    mean = torch.tensor([[0.1, -0.05], [-0.4, 0.3]], dtype=DT, requires_grad=True)
    cov = torch.tensor([[[0.09, 0.02], [0.02, 0.04]], [[0.5, -0.1], [-0.1, 0.3]]], dtype=DT)
    for fb in (("ordinal",), ("preference",), ("ordinal", "preference")):
        fn = lambda m: ordinal_preference_information(m, cov, *_args(), feedback=fb)  # noqa: E731
        assert torch.autograd.gradcheck(fn, (mean,), eps=1e-6, atol=1e-5, rtol=1e-3)
    var = torch.tensor([0.02, 0.3], dtype=DT, requires_grad=True)
    m1 = torch.tensor([-0.2, 0.4], dtype=DT)
    fn = lambda v: ordinal_information(m1, v, *_args()[:2])  # noqa: E731
    assert torch.autograd.gradcheck(fn, (var,), eps=1e-7, atol=1e-5, rtol=1e-3)


def test_float32_close_to_float64():
    mean, cov = _posteriors(200, seed=11)
    ref = ordinal_preference_information(mean, cov, *_args())
    args32 = [a.float() for a in _args()]
    m32 = mean.float().requires_grad_(True)
    got = ordinal_preference_information(m32, cov.float(), *args32)
    assert got.dtype == torch.float32
    assert torch.isfinite(got).all() and (got >= 0).all()
    assert (got.double() - ref).abs().max() < 1e-3
    got.sum().backward()
    assert torch.isfinite(m32.grad).all()


def test_shapes_and_batching():
    mean, cov = _posteriors(12, seed=3)
    flat = ordinal_preference_information(mean, cov, *_args())
    assert flat.shape == (12,)
    batched = ordinal_preference_information(mean.view(3, 4, 2), cov.view(3, 4, 2, 2), *_args())
    assert batched.shape == (3, 4)
    torch.testing.assert_close(batched.reshape(-1), flat)
    # broadcasting a shared covariance; noises as shape-1 tensors
    out = ordinal_preference_information(
        mean.view(3, 4, 2), cov[0], B5, torch.tensor([0.1], dtype=DT), torch.tensor([0.02], dtype=DT)
    )
    assert out.shape == (3, 4)
    one = ordinal_information(torch.zeros(2, 3, dtype=DT), torch.ones(2, 3, dtype=DT), B4, torch.tensor(0.1))
    assert one.shape == (2, 3) and one.dtype == DT
    assert ordinal_information(torch.tensor(0.0, dtype=DT), torch.tensor(0.1, dtype=DT), *_args()[:2]).shape == ()


@pytest.mark.parametrize("feedback", [(), ("ordinal", "pref"), ("label",), "both"])
def test_bad_feedback(feedback):
    mean, cov = _posteriors(2, seed=0)
    with pytest.raises(ValueError, match="feedback"):
        ordinal_preference_information(mean, cov, *_args(), feedback=feedback)


def test_bad_link_and_shapes():
    mean, cov = _posteriors(2, seed=0)
    with pytest.raises(ValueError, match="link"):
        ordinal_preference_information(mean, cov, *_args(), ordinal_link="tanh")
    with pytest.raises(ValueError, match="link"):
        ordinal_information(mean[:, 0], cov[:, 0, 0], *_args()[:2], link="cloglog")
    with pytest.raises(ValueError):
        ordinal_preference_information(mean[:, :1], cov, *_args())


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_exact_argmax(link):
    mean, cov = _posteriors(600, seed=21, sd_range=(1e-4, 3.0))
    args = (*_args(), link, link)
    terms = _Terms(mean, cov, *args)
    info_y, info_s = terms.ordinal(), terms.preference()
    joint = terms.joint(info_y, info_s)
    torch.testing.assert_close(joint, ordinal_preference_information(mean, cov, *_args(), ordinal_link=link, preference_link=link))
    assert (joint <= info_y + info_s + 1e-12).all()  # the pruning bound
    for n in (1, 7, 600):
        index, value = argmax_ordinal_preference_information(
            mean[:n], cov[:n], *_args(), ordinal_link=link, preference_link=link
        )
        assert index == int(joint[:n].argmax()) and float(value) == pytest.approx(float(joint[:n].max()), abs=1e-12)


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_exact_argmax_above_an_incumbent(link):
    """With an incumbent: the best candidate whose value exceeds it, or None."""
    mean, cov = _posteriors(600, seed=22, sd_range=(1e-4, 3.0))
    kw = dict(ordinal_link=link, preference_link=link)
    joint = ordinal_preference_information(mean, cov, *_args(), **kw)
    top = float(joint.max())
    for incumbent in (float(joint.min()) - 1.0, float(joint.median()), float(joint.topk(3).values[-1])):
        index, value = argmax_ordinal_preference_information(mean, cov, *_args(), incumbent=incumbent, **kw)
        assert index == int(joint.argmax()) and float(value) == pytest.approx(top, abs=1e-12)
    for incumbent in (top + 1e-12, top + 1e-9, 10.0):  # (values of other batches differ by rounding)
        index, value = argmax_ordinal_preference_information(mean, cov, *_args(), incumbent=incumbent, **kw)
        assert index is None and float(value) == -math.inf
    # split in two blocks, the second given the first's best: the argmax of the whole
    first_i, first_v = argmax_ordinal_preference_information(mean[:250], cov[:250], *_args(), **kw)
    second_i, second_v = argmax_ordinal_preference_information(
        mean[250:], cov[250:], *_args(), incumbent=float(first_v), **kw
    )
    best = first_i if second_i is None else 250 + second_i
    assert best == int(joint.argmax())
