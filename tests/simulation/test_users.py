import math

import pytest
import torch

from roial_torch.simulation import (
    GaussianBumpLandscape,
    GPPriorLandscape,
    SimulatedUser,
    default_threshold_fractions,
)
from roial_torch.spaces import paper_gait_space, unit_grid


def test_default_threshold_fractions():
    assert default_threshold_fractions(5) == (0.33, 0.53, 0.68, 0.81)
    assert default_threshold_fractions(2) == (0.33,)
    assert default_threshold_fractions(3) == (0.33, 0.81)
    assert default_threshold_fractions(4) == pytest.approx((0.33, 0.605, 0.81))
    for r in range(2, 12):
        q = default_threshold_fractions(r)
        assert len(q) == r - 1 and q[0] == 0.33
        assert all(b > a for a, b in zip(q, q[1:]))
    with pytest.raises(ValueError):
        default_threshold_fractions(1)


def test_default_thresholds_at_fractions_of_range():
    grid = unit_grid(3, 20).candidates()
    f = GPPriorLandscape(3, seed=4)
    user = SimulatedUser(f, reference_points=grid)
    y = f(grid)
    lo, hi = y.min().item(), y.max().item()
    expected = [lo + q * (hi - lo) for q in (0.33, 0.53, 0.68, 0.81)]
    assert user.thresholds.tolist() == pytest.approx(expected)
    gaps = torch.diff(user.thresholds) / (hi - lo)
    assert gaps.tolist() == pytest.approx([0.20, 0.15, 0.13])
    # the region of avoidance is exactly where f < b_1
    torch.testing.assert_close(user.in_region_of_avoidance(grid), y < expected[0])
    # noiseless labels: b_y <= f < b_{y+1}
    lab = user.true_label(grid)
    b = torch.tensor([-math.inf, *expected, math.inf], dtype=torch.float64)
    assert bool(((b[lab] <= y) & (y < b[lab + 1])).all())
    assert set(lab.unique().tolist()) == {0, 1, 2, 3, 4}


def _chi2(counts, probs):
    n = counts.sum()
    expected = n * probs
    keep = expected > 5
    return (((counts - expected) ** 2 / expected)[keep]).sum().item(), int(keep.sum()) - 1


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_label_frequencies_match_likelihood(link):
    f = GaussianBumpLandscape((0.5,), width=0.3)
    user = SimulatedUser(f, thresholds=[0.2, 0.4, 0.6, 0.8], ordinal_noise=0.15, link=link, seed=1)
    x = torch.tensor([[0.5 + 0.3 * math.sqrt(2 * math.log(1 / 0.45))]], dtype=torch.float64)  # f = 0.45
    assert user.f(x).item() == pytest.approx(0.45)
    g = torch.sigmoid if link == "logit" else (lambda z: torch.distributions.Normal(0.0, 1.0).cdf(z))
    b = torch.tensor([-math.inf, 0.2, 0.4, 0.6, 0.8, math.inf], dtype=torch.float64)
    expected = g((b[1:] - 0.45) / 0.15) - g((b[:-1] - 0.45) / 0.15)
    P = user.label_probabilities(x)[0]
    torch.testing.assert_close(P, expected)
    assert P.sum().item() == pytest.approx(1.0)
    n = 6000
    labels = user.label(x.expand(n, 1))
    assert labels.dtype == torch.long and labels.shape == (n,)
    counts = torch.bincount(labels, minlength=5).double()
    stat, df = _chi2(counts, expected)
    assert df >= 3
    assert stat < 20.0  # chi-square(3..4) 0.999 quantile is 16.3 / 18.5
    single = user.label(x[0])
    assert isinstance(single, int) and 0 <= single < 5


def test_preference_frequencies_match_likelihood():
    f = GaussianBumpLandscape((0.5,), width=0.3)
    user = SimulatedUser(f, thresholds=[0.3, 0.6], num_categories=3, preference_noise=0.02, seed=2)
    x = torch.tensor([0.5], dtype=torch.float64)
    fx = 1.0
    # previous action with f = 1 - 0.02 -> P(prefer x) = sigmoid(1) = 0.731
    prev = torch.tensor([0.5 + 0.3 * math.sqrt(2 * math.log(1 / 0.98))], dtype=torch.float64)
    assert user.f(prev).item() == pytest.approx(fx - 0.02)
    p = user.preference_probability(x, prev).item()
    assert p == pytest.approx(1 / (1 + math.exp(-1.0)))
    n = 8000
    wins = user.prefer(x.expand(n, 1), prev.expand(n, 1))
    assert wins.dtype == torch.bool
    freq = wins.double().mean().item()
    assert abs(freq - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert isinstance(user.prefer(x, prev), bool)
    # a much better action is (almost) always preferred, and antisymmetry of probabilities
    far = torch.tensor([0.0], dtype=torch.float64)
    assert user.prefer(x, far) is True
    assert user.preference_probability(far, x).item() == pytest.approx(1 - user.preference_probability(x, far).item())


def test_answers_are_reproducible():
    f = GPPriorLandscape(3, seed=0)
    X = unit_grid(3, 5).candidates()
    a = SimulatedUser(f, seed=11, reference_points=X)
    b = SimulatedUser(f, seed=11, reference_points=X)
    c = SimulatedUser(f, seed=12, reference_points=X)
    la = [a.label(x) for x in X[:50]]
    assert la == [b.label(x) for x in X[:50]]
    assert torch.equal(a.prefer(X[:50], X[50:100]), b.prefer(X[:50], X[50:100]))
    assert la != [c.label(x) for x in X[:50]]


def test_user_on_a_space_in_user_units():
    space = paper_gait_space()
    f = GPPriorLandscape(4, lengthscale=0.3, seed=5)
    user = SimulatedUser(f, space=space, num_categories=4)
    X = space.candidates()
    torch.testing.assert_close(user.f(X), f(space.normalize(X)))
    y = f(space.normalize(X))
    lo, hi = y.min().item(), y.max().item()
    assert user.thresholds.tolist() == pytest.approx([lo + q * (hi - lo) for q in (0.33, 0.605, 0.81)])
    assert user.label(X[17]) in range(4)


def test_user_validation():
    f = GaussianBumpLandscape((0.5,))
    with pytest.raises(ValueError, match="need 4 thresholds"):
        SimulatedUser(f, thresholds=[0.1, 0.2])
    with pytest.raises(ValueError, match="increasing"):
        SimulatedUser(f, thresholds=[0.1, 0.3, 0.2, 0.4])
    with pytest.raises(ValueError, match="link"):
        SimulatedUser(f, link="cauchit")
    with pytest.raises(ValueError, match="ordinal_noise"):
        SimulatedUser(f, ordinal_noise=-0.1)
    with pytest.raises(ValueError, match="preference_noise"):
        SimulatedUser(f, preference_noise=float("inf"))
    with pytest.raises(ValueError, match="reference_points"):
        SimulatedUser(lambda X: X.sum(-1))


def test_answer_gives_observe_ready_answers_reproducibly():
    from roial_torch.simulation import GaussianBumpLandscape

    def make():
        return SimulatedUser(GaussianBumpLandscape([0.5]), num_categories=3, seed=4,
                             reference_points=torch.linspace(0, 1, 101, dtype=torch.float64).unsqueeze(-1))

    user, twin = make(), make()
    x, prev = torch.tensor([0.5], dtype=torch.float64), torch.tensor([0.0], dtype=torch.float64)
    label, pref = user.answer(x)
    assert pref is None and label in (0, 1, 2)
    answers = [user.answer(x, prev) for _ in range(200)]
    assert {p for _, p in answers} <= {"better", "worse"}
    # the peak is far better than x = 0: "better" almost always (P = g(range / c_p))
    assert sum(p == "better" for _, p in answers) > 190
    twin.answer(x)
    assert [twin.answer(x, prev) for _ in range(200)] == answers


def test_zero_noise_is_the_noiseless_limit():
    f = GaussianBumpLandscape((0.5,), width=0.3)
    user = SimulatedUser(f, thresholds=[0.2, 0.4, 0.6, 0.8], ordinal_noise=0.0, preference_noise=0.0, seed=3)
    X = torch.linspace(0, 1, 41, dtype=torch.float64).unsqueeze(-1)
    P = user.label_probabilities(X)
    torch.testing.assert_close(P, torch.nn.functional.one_hot(user.true_label(X), 5).double())
    assert torch.equal(user.label(X), user.true_label(X))  # every draw is the true label
    better, worse = torch.tensor([0.5], dtype=torch.float64), torch.tensor([0.9], dtype=torch.float64)
    assert user.preference_probability(better, worse).item() == 1.0
    assert user.preference_probability(worse, better).item() == 0.0
    assert user.preference_probability(better, better).item() == 0.5  # a tie: a coin flip
    assert all(user.answer(better, worse)[1] == "better" for _ in range(20))


def test_thresholds_of_a_big_grid_are_measured_a_block_at_a_time(monkeypatch):
    """The utility's range over a finite space is the range over every action, computed by
    blocks of the index range: the same thresholds as listing the space, and it is never listed."""
    import roial_torch.simulation.users as users
    from roial_torch.spaces import GridSpace, unit_grid

    space = unit_grid(3, 20)
    utility = GPPriorLandscape(3, lengthscale=0.15, seed=8)
    listed = SimulatedUser(utility, reference_points=space.candidates(), space=space)
    f = utility(space.normalize(space.candidates()))
    lo, hi = float(f.min()), float(f.max())
    assert listed.range == (lo, hi)
    monkeypatch.setattr(users, "_RANGE_BLOCK", 1000)  # 8 blocks of 1,000 actions
    sizes = []
    at = GridSpace.candidates_at
    monkeypatch.setattr(GridSpace, "candidates", lambda self: pytest.fail("the grid was listed"))
    monkeypatch.setattr(GridSpace, "candidates_at", lambda self, index: sizes.append(len(index)) or at(self, index))
    blocked = SimulatedUser(utility, space=space)
    assert sizes == [1000] * 8
    assert blocked.range == (lo, hi)
    torch.testing.assert_close(blocked.thresholds, listed.thresholds, rtol=0, atol=0)


def test_no_preference_between_an_action_and_itself_and_the_same_later_answers():
    from roial_torch.simulation import GaussianBumpLandscape

    def make():
        return SimulatedUser(GaussianBumpLandscape([0.5]), num_categories=3, seed=4)

    user, twin = make(), make()
    x, y = torch.tensor([0.5], dtype=torch.float64), torch.tensor([0.0], dtype=torch.float64)
    assert user.answer(x, x.clone())[1] is None  # the loop refuses a preference there
    assert twin.answer(x, y)[1] in ("better", "worse")
    assert [user.answer(y, x) for _ in range(20)] == [twin.answer(y, x) for _ in range(20)]
