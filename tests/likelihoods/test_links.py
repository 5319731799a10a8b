import math

import mpmath
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from roial_torch.likelihoods.links import (
    PROBIT_MIXTURE_SCALES,
    PROBIT_MIXTURE_WEIGHTS,
    cdf_interval_derivatives,
    expected_cdf,
    Link,
    as_link,
    log_cdf_interval,
    validate_link,
)

mpmath.mp.dps = 60


def _mp_cdf(z, link):
    z = mpmath.mpf(z)
    return 1 / (1 + mpmath.exp(-z)) if link == "logit" else mpmath.ncdf(z)


def _mp_log_interval(a, c, link):
    if a + c > 0:  # reflect into the lower tail, where mpmath keeps every digit
        a, c = -c, -a
    upper = mpmath.mpf(1) if a == math.inf else _mp_cdf(a, link)
    lower = mpmath.mpf(0) if c == -math.inf else _mp_cdf(c, link)
    return float(mpmath.log(upper - lower))


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_log_cdf_interval_matches_high_precision(link):
    cases = [
        (0.5, -0.5),
        (1e-3, -1e-3),
        (35.0, 34.0),
        (-34.0, -35.0),
        (-200.0, -201.0),
        (300.0, -300.0),
        (math.inf, 3.0),
        (math.inf, -40.0),
        (-40.0, -math.inf),
        (40.0, -math.inf),
        (math.inf, 1e4),
        (-1e4, -math.inf),
    ]
    a = torch.tensor([c[0] for c in cases], dtype=torch.float64)
    c = torch.tensor([c[1] for c in cases], dtype=torch.float64)
    got = log_cdf_interval(a, c, link)
    want = torch.tensor([_mp_log_interval(*case, link) for case in cases], dtype=torch.float64)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_interval_derivatives_match_autograd(link):
    g = torch.Generator().manual_seed(1)
    lower = torch.randn(200, generator=g, dtype=torch.float64) * 8
    upper = lower + torch.rand(200, generator=g, dtype=torch.float64) * 5 + 1e-3
    upper[:20] = math.inf
    lower[20:40] = -math.inf
    t = torch.zeros(200, dtype=torch.float64, requires_grad=True)
    ell = log_cdf_interval(upper - t, lower - t, link)
    (d_auto,) = torch.autograd.grad(ell.sum(), t, create_graph=True)
    (dd_auto,) = torch.autograd.grad(d_auto.sum(), t)
    log_p, d, w = cdf_interval_derivatives(upper, lower, link)
    torch.testing.assert_close(log_p, ell.detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(d, d_auto.detach(), rtol=1e-7, atol=1e-9)
    torch.testing.assert_close(w, -dd_auto, rtol=1e-6, atol=1e-8)


def test_probit_curvature_far_in_the_tails_matches_high_precision():
    # w = 1 - Var of a standard normal truncated to (-inf, a] = lam (a + lam), with the
    # inverse Mills ratio lam = phi(a) / Phi(a), evaluated with 60 digits.
    for a in [-39.0, -45.0, -300.0, -1e4, -1e6]:
        A = mpmath.mpf(a)
        lam = mpmath.npdf(A) / mpmath.ncdf(A)
        want = float(lam * (A + lam))
        _, _, w = cdf_interval_derivatives(
            torch.tensor([a], dtype=torch.float64), torch.tensor([-math.inf], dtype=torch.float64), "probit"
        )
        assert w.item() == pytest.approx(want, rel=1e-9)
        # the reflected one-sided case gives the same curvature
        _, _, w2 = cdf_interval_derivatives(
            torch.tensor([math.inf], dtype=torch.float64), torch.tensor([-a], dtype=torch.float64), "probit"
        )
        assert w2.item() == pytest.approx(want, rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    a=st.floats(-1e6, 1e6),
    width=st.floats(1e-6, 1e3),
    link=st.sampled_from(["logit", "probit"]),
)
def test_interval_log_prob_and_derivatives_finite_and_bounded(a, width, link):
    upper = torch.tensor([a], dtype=torch.float64)
    lower = upper - width
    lp, d, w = cdf_interval_derivatives(upper, lower, link)
    assert torch.isfinite(lp).all() and (lp <= 0).all()
    assert torch.isfinite(d).all()
    assert ((w >= 0) & (w <= 1 if link == "probit" else w <= 0.5)).all()


def test_probit_mixture_approximates_logistic():
    z = torch.linspace(-30, 30, 20001, dtype=torch.float64)
    w = torch.tensor(PROBIT_MIXTURE_WEIGHTS, dtype=torch.float64)
    s = torch.tensor(PROBIT_MIXTURE_SCALES, dtype=torch.float64)
    approx = (w * torch.special.ndtr(s * z.unsqueeze(-1))).sum(-1)
    assert (approx - torch.sigmoid(z)).abs().max() < 1e-5


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_expected_cdf_matches_monte_carlo(link):
    g = torch.Generator().manual_seed(3)
    means = torch.tensor([-2.0, 0.0, 0.7, 4.0], dtype=torch.float64)
    variances = torch.tensor([0.01, 1.0, 9.0, 2.0], dtype=torch.float64)
    z = means + variances.sqrt() * torch.randn(400_000, 4, generator=g, dtype=torch.float64)
    mc = (torch.sigmoid(z) if link == "logit" else torch.special.ndtr(z)).mean(0)
    torch.testing.assert_close(expected_cdf(means, variances, link), mc, atol=3e-3, rtol=0)


def test_validate_link():
    assert validate_link("probit") == "probit"
    with pytest.raises(ValueError, match="link must be one of"):
        validate_link("cauchit")


# ---------------------------------------------------------------------------- Link objects
class _ProbitFromLogCdf(Link):
    """The probit link given by its log CDF and log survival function: the rest is Link's default."""

    def log_cdf(self, z):
        return torch.special.log_ndtr(z)

    def log_sf(self, z):
        return torch.special.log_ndtr(-z)


class _LogitFromLogCdf(Link):
    """The logistic link given by its log CDF only."""

    def log_cdf(self, z):
        return torch.nn.functional.logsigmoid(z)


def _mp_cauchy_cdf(z):
    return mpmath.mpf(1) / 2 + mpmath.atan(mpmath.mpf(z)) / mpmath.pi


def test_link_defaults_equal_the_built_in_closed_forms():
    g = torch.Generator().manual_seed(2)
    lower = torch.randn(300, generator=g, dtype=torch.float64) * 10
    upper = lower + torch.rand(300, generator=g, dtype=torch.float64) * 6 + 1e-3
    upper[:30] = math.inf
    lower[30:60] = -math.inf
    # With log_sf given, the defaults are as accurate as the closed forms in both tails. With
    # log_cdf alone, the curvature of intervals far in the upper tail is computed from
    # log(1 - e^{log g}) and carries an absolute error of about eps / (1 - g).
    for name, link, scale, atol in (("probit", _ProbitFromLogCdf(), 1.0, 1e-11), ("logit", _LogitFromLogCdf(), 0.5, 1e-9)):
        a, c = upper * scale, lower * scale
        torch.testing.assert_close(log_cdf_interval(a, c, link), log_cdf_interval(a, c, name), rtol=1e-12, atol=1e-13)
        got = cdf_interval_derivatives(a, c, link)  # autograd default
        want = cdf_interval_derivatives(a, c, name)  # closed form
        for x, y in zip(got, want):
            torch.testing.assert_close(x, y, rtol=1e-9, atol=atol)
    # the trapezoid default of E[g(Z)] against the exact probit formula Phi(m / sqrt(1 + v))
    means = torch.tensor([-30.0, -2.0, 0.0, 0.7, 4.0, math.inf, -math.inf], dtype=torch.float64)
    variances = torch.tensor([4.0, 0.0, 1.0, 100.0, 2.5e3, 1.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(
        expected_cdf(means, variances, _ProbitFromLogCdf()), expected_cdf(means, variances, "probit"), atol=1e-12, rtol=0
    )


def test_cauchy_link_interval_and_derivatives_match_high_precision(make_link):
    link = make_link("cauchy")
    cases = [(0.5, -0.5), (40.0, 39.0), (-39.0, -40.0), (1e6, 1e5), (-1e5, -1e6), (3.0, -1e4),
             (math.inf, 2.0), (math.inf, 1e5), (-1e5, -math.inf), (7.0, -math.inf)]
    a = torch.tensor([c[0] for c in cases], dtype=torch.float64)
    c = torch.tensor([c[1] for c in cases], dtype=torch.float64)
    log_p, d, w = cdf_interval_derivatives(a, c, link)

    def mp_interval(t, ai, ci):  # log(g(a - t) - g(c - t)) with 60 digits
        up = mpmath.mpf(1) if ai == math.inf else _mp_cauchy_cdf(mpmath.mpf(ai) - t)
        lo = mpmath.mpf(0) if ci == -math.inf else _mp_cauchy_cdf(mpmath.mpf(ci) - t)
        return mpmath.log(up - lo)

    for i, (ai, ci) in enumerate(cases):
        assert log_p[i].item() == pytest.approx(float(mp_interval(0, ai, ci)), rel=1e-12, abs=1e-300)
        assert d[i].item() == pytest.approx(float(mpmath.diff(lambda t: mp_interval(t, ai, ci), 0)), rel=1e-8, abs=1e-300)
        assert w[i].item() == pytest.approx(-float(mpmath.diff(lambda t: mp_interval(t, ai, ci), 0, 2)), rel=1e-7, abs=1e-300)
    assert (w < 0).any()  # not log-concave in the tails: the solver must cope


def test_cauchy_link_values_and_gradients_finite_at_extreme_inputs(make_link):
    link = make_link("cauchy")
    a = torch.tensor([-1e6, -1e3, -1.0, 0.0, 1e-8, 1.0, 1e3, 1e6], dtype=torch.float64)
    width = torch.tensor([1e-6, 1e-2, 1.0, 1e3], dtype=torch.float64)
    upper = a.repeat_interleave(4).clone().requires_grad_(True)
    lower = upper.detach() - width.repeat(8)
    log_p, d, w = cdf_interval_derivatives(upper, lower, link)
    assert torch.isfinite(log_p).all() and (log_p <= 0).all()
    assert torch.isfinite(d).all() and torch.isfinite(w).all()
    (g,) = torch.autograd.grad((log_p + d + w).sum(), upper)  # the evidence differentiates d and w
    assert torch.isfinite(g).all()
    z = torch.tensor([-1e300, -1e6, 0.0, 1e6, 1e300], dtype=torch.float64)
    assert torch.isfinite(link.log_cdf(z)).all() and (link.log_cdf(z)[-2:] < 0).all()  # no rounding to 0


def test_cauchy_expected_cdf_matches_monte_carlo(make_link):
    g = torch.Generator().manual_seed(3)
    means = torch.tensor([-2.0, 0.0, 0.7, 4.0, -25.0], dtype=torch.float64)
    variances = torch.tensor([0.01, 1.0, 9.0, 400.0, 0.0], dtype=torch.float64)
    z = means + variances.sqrt() * torch.randn(400_000, 5, generator=g, dtype=torch.float64)
    mc = (0.5 + torch.atan(z) / math.pi).mean(0)
    torch.testing.assert_close(expected_cdf(means, variances, make_link("cauchy")), mc, atol=3e-3, rtol=0)


def test_as_link_accepts_names_and_links_and_names_anything_else(make_link):
    cauchy = make_link("cauchy")
    assert as_link("logit") == "logit" and as_link(cauchy) is cauchy
    with pytest.raises(ValueError, match="link must be one of"):
        as_link("cauchit")
    with pytest.raises(ValueError, match="or a roial_torch.likelihoods.Link"):
        as_link(3)
    with pytest.raises(ValueError, match="link must be one of"):
        validate_link(cauchy)  # code that knows only the built-in links refuses a Link
    with pytest.raises(NotImplementedError, match="log_cdf"):
        Link().log_cdf(torch.zeros(1))
