import pytest
import torch

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.likelihoods.links import elementwise_derivatives
from roial_torch.population import ParticipantOrdinalLikelihood, ParticipantPreferenceLikelihood

D = torch.float64
B = torch.tensor([[-0.5, -0.1, 0.3, 0.7], [-0.3, 0.2, 0.5, 1.2], [-0.9, -0.2, 0.0, 0.4]], dtype=D)
C_O = torch.tensor([0.1, 0.3, 0.05], dtype=D)
C_P = torch.tensor([0.02, 0.1, 0.04], dtype=D)


def _answers(n=60, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (2 * torch.randn(n, generator=g, dtype=D), torch.randint(0, 5, (n,), generator=g),
            torch.randint(0, 3, (n,), generator=g))


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_each_answer_is_judged_by_its_participants_single_likelihood(link):
    f, y, p = _answers()
    lik = ParticipantOrdinalLikelihood(3, B, C_O, link=link)
    pref = ParticipantPreferenceLikelihood(3, C_P, link=link)
    got, got_p = lik.log_likelihood(f, y, p), pref.log_likelihood(f, p)
    for q in range(3):
        single = OrdinalLikelihood(B[q], C_O[q], link=link)
        torch.testing.assert_close(got[p == q], single.log_likelihood(f[p == q], y[p == q]))
        torch.testing.assert_close(got_p[p == q], PreferenceLikelihood(C_P[q], link=link).log_likelihood(f[p == q]))
        # participant(q) is the same single likelihood
        torch.testing.assert_close(lik.participant(q).thresholds, B[q])


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_derivatives_equal_autograd(link):
    f, y, p = _answers(seed=1)
    lik = ParticipantOrdinalLikelihood(3, B, C_O, link=link)
    pref = ParticipantPreferenceLikelihood(3, C_P, link=link)
    for closed, fn in (
        (lik.derivatives(f, y, p), lambda t: lik.log_likelihood(t, y, p)),
        (pref.derivatives(f, p), lambda t: pref.log_likelihood(t, p)),
    ):
        auto = elementwise_derivatives(fn, f)
        for a, b in zip(closed, auto):
            torch.testing.assert_close(a, b, atol=1e-8, rtol=1e-7)


def test_hyperparameter_gradients_reach_each_participants_values():
    f, y, p = _answers(seed=2)
    lik = ParticipantOrdinalLikelihood(3, B, C_O)
    lik.log_likelihood(f, y, p).sum().backward()
    for name in ("raw_noise", "raw_threshold_gaps", "raw_first_threshold"):
        grad = getattr(lik, name).grad
        assert grad is not None and bool((grad.reshape(3, -1).abs().sum(-1) > 0).all()), name


def test_bound_views_follow_the_protocol_and_refuse_other_answers():
    from roial_torch.likelihoods.protocol import check_ordinal_likelihood, ordinal_derivatives

    f, y, p = _answers(n=10)
    lik = ParticipantOrdinalLikelihood(3, B, C_O)
    view = lik.bind(p)
    check_ordinal_likelihood(view)
    assert view.num_categories == 5
    torch.testing.assert_close(view.log_likelihood(f, y), lik.log_likelihood(f, y, p))
    torch.testing.assert_close(ordinal_derivatives(view, f, y)[1], lik.derivatives(f, y, p)[1])
    with pytest.raises(ValueError, match="bound to 10 answers"):
        view.log_likelihood(f[:4], y[:4])
    pview = ParticipantPreferenceLikelihood(3, C_P).bind(p)
    torch.testing.assert_close(pview.derivatives(f)[2], ParticipantPreferenceLikelihood(3, C_P).derivatives(f, p)[2])


def test_errors_are_named():
    with pytest.raises(ValueError, match="shape"):
        ParticipantOrdinalLikelihood(2, B, 0.1)
    with pytest.raises(ValueError, match="increasing"):
        ParticipantOrdinalLikelihood(1, [0.3, 0.1], 0.1)
    with pytest.raises(ValueError, match="positive"):
        ParticipantPreferenceLikelihood(2, [0.1, -0.1])
    lik = ParticipantOrdinalLikelihood(3, B, C_O)
    with pytest.raises(ValueError, match=r"participants must lie in 0..2"):
        lik.log_likelihood(torch.zeros(2, dtype=D), torch.zeros(2, dtype=torch.long), torch.tensor([0, 3]))
    with pytest.raises(ValueError, match="labels must lie"):
        lik.check_labels(torch.tensor([5]))
