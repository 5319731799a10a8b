"""Recovery of what a simulated population shares, from its participants' answers.

The population is simulated from the model itself (:mod:`roial_torch.population.kernels`): the
utility of participant ``p`` is ``sqrt(s) g + sqrt(1 - s) h_p`` with GP-prior draws of
lengthscale 0.25, the model's thresholds ``(-0.5, -0.1, 0.3, 0.7)``, ``c_o`` drawn log-normally
around 0.1 (sd 0.3 on the log scale), ``c_p = 0.02``; each answers 40 random actions of a
10^3 grid (a label each, a preference against the previous one). Tolerances, measured on these
seeds (docs/population.md says more): the mean share within 0.15; the gaps' and ``c_p``'s
population medians within 30 % and a factor 2; ``c_o``'s median is biased low (the Laplace
evidence of near-noiseless labels prefers a smaller noise; measured 0.05 against 0.1), so it is
checked within a factor 3 only; the shared lengthscales within a factor 1.5. A population that
shares nothing gets a mean share well below the sharing one's (measured 0.32 against 0.64: the
shares' logit-normal prior, median 0.5, and 40 answers each leave it above 0).
"""

import math

import pytest
import torch

from roial_torch.population import ParticipantData, Population
from roial_torch.presets import DEFAULT
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.simulation.population import MixedLandscape
from roial_torch.spaces import unit_grid
from roial_torch.vocabulary import Trial

SPACE = unit_grid(3, 10)


def simulated_population(share, num_participants=8, trials=40, seed=0):
    g = torch.Generator().manual_seed(seed)
    shared = GPPriorLandscape(3, lengthscale=0.25, seed=seed + 1)
    data = []
    for p in range(num_participants):
        c_o = math.exp(math.log(0.1) + 0.3 * torch.randn((), generator=g).item())
        utility = MixedLandscape(shared, GPPriorLandscape(3, lengthscale=0.25, seed=seed + 100 + p), share)
        user = SimulatedUser(utility, thresholds=[-0.5, -0.1, 0.3, 0.7], ordinal_noise=c_o, preference_noise=0.02,
                             space=SPACE, seed=p)
        X = SPACE.candidates_at(torch.randperm(SPACE.size, generator=g)[:trials])
        answers, previous = [], None
        for i in range(trials):
            label, preference = user.answer(X[i], previous)
            answers.append(Trial(i, "training", X[i].tolist(), label, preference))
            previous = X[i]
        data.append(ParticipantData(f"p{p}", SPACE, DEFAULT, tuple(answers)))
    return data


@pytest.mark.slow
def test_a_shared_landscape_and_the_hyperparameters_population_are_recovered():
    population = Population.fit(simulated_population(0.7), progress=False)
    assert population.share == pytest.approx(0.7, abs=0.15)
    dist = population.distributions()
    for got in dist["threshold_gaps"]["median"]:
        assert got == pytest.approx(0.4, rel=0.3)
    assert 0.01 < dist["preference_noise"]["median"] < 0.04
    assert 0.1 / 3 < dist["ordinal_noise"]["median"] < 0.3
    for ls in population.lengthscales()["shared"]:
        assert 0.25 / 1.5 < ls < 0.25 * 1.5


@pytest.mark.slow
def test_a_population_that_shares_nothing_gets_a_smaller_share():
    nothing = Population.fit(simulated_population(0.0), progress=False)
    shared = Population.fit(simulated_population(0.7), progress=False)
    assert nothing.share < 0.4 and shared.share - nothing.share > 0.2
