import json

import pytest
import torch

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.loop import ROIAL
from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.population import Population
from roial_torch.population.noise import population_noise_report
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.simulation.runner import run_trials
from roial_torch.spaces import unit_grid

SPACE = unit_grid(2, 8)


def _loops(count, trials=12, noises=None):
    loops = []
    for k in range(count):
        c_o = 0.1 if noises is None else noises[k]
        user = SimulatedUser(GPPriorLandscape(2, lengthscale=0.3, seed=k), space=SPACE, seed=k, ordinal_noise=c_o,
                             reference_points=SPACE.candidates())
        loop = ROIAL(SPACE, seed=k, hyperparameters="fixed")
        for _ in run_trials(loop, user, trials):
            pass
        loops.append(loop)
    return loops


def test_a_population_of_one_has_the_single_models_laplace_posterior_of_its_noise():
    # one participant, one kernel (k_s = k_h: any share gives the single model's prior): the
    # population's posterior of (log c_o, log gaps, log c_p) is the single model's, computed by
    # roial_torch.mlls.hyperparameter_posterior on an OrdinalPreferenceGP with the same values and priors
    population = Population.fit(_loops(1), separate_kernels=False, progress=False, max_iterations=30)
    pm = population.model
    start = Population.build(population.participants, separate_kernels=False).model  # the priors' centres
    ordinal = OrdinalLikelihood(start.participant_ordinal.thresholds[0].detach(),
                                start.participant_ordinal.noise[0].detach())
    ordinal.thresholds = pm.participant_ordinal.thresholds[0].detach()
    ordinal.noise = pm.participant_ordinal.noise[0].detach()
    preference = PreferenceLikelihood(start.participant_preference.noise[0].detach())
    preference.noise = pm.participant_preference.noise[0].detach()
    single = OrdinalPreferenceGP(pm.datapoints[:, :-1], pm.ordinal_indices, pm.ordinal_labels, pm.comparisons,
                                 ordinal_likelihood=ordinal, preference_likelihood=preference,
                                 covar_module=pm.covar_module.shared_kernel, utility_noise=pm.utility_noise.item())
    samples = sample_hyperparameters(single, 8, names=("ordinal_noise", "threshold_gaps", "preference_noise"))
    report = population_noise_report(population, num_samples=2000)
    torch.testing.assert_close(report.mode, samples.mode, atol=2e-4, rtol=0)
    torch.testing.assert_close(report.covariance, samples.covariance, atol=2e-3, rtol=2e-2)
    # the reported medians and intervals are quantiles of the draws: lognormal quantiles of the Gaussian
    name = population.names[0]
    sd = report.covariance[0, 0].sqrt().item()
    m, lo, hi = report.quantities[name]["c_o"]
    assert m == pytest.approx(report.mode[0].exp().item(), rel=0.02)
    assert lo == pytest.approx((report.mode[0] - 1.6449 * sd).exp().item(), rel=0.05)
    assert hi == pytest.approx((report.mode[0] + 1.6449 * sd).exp().item(), rel=0.05)


def test_the_report_says_how_noisy_each_participant_is_and_how_different_they_are():
    loops = _loops(3, trials=10)
    population = Population.fit(loops, names=["a", "b", "c"], progress=False, max_iterations=25)
    report = population_noise_report(population, num_samples=64)
    assert report.participants == ("a", "b", "c")
    for p in report.participants:
        for name, (m, lo, hi) in report.quantities[p].items():
            assert lo <= m <= hi, (p, name)
    assert set(report.quantities["a"]) == {"c_o", "c_p", "gap_1", "gap_2", "gap_3", "gap_1/c_o", "gap_2/c_o",
                                           "gap_3/c_o", "c_p/c_o"}
    c_o = population.distribution("ordinal_noise")
    assert report.population["c_o"]["median"] == pytest.approx(c_o.median().item())
    assert report.population["c_o"]["uncertainty"] > 0 and report.population["c_o"]["spread"] >= 0
    assert report.num_labels == {"a": 10, "b": 10, "c": 10} and report.num_comparisons["a"] == 9
    json.dumps(report.to_dict())
    text = str(report)
    assert "Noise of 3 participants" in text and "how different" in text
    # the population is not modified
    assert torch.equal(population.model.participant_ordinal.noise, Population.fit(
        loops, names=["a", "b", "c"], progress=False, max_iterations=25).model.participant_ordinal.noise)
    with pytest.raises(ValueError, match="at least 2"):
        population_noise_report(population, num_samples=1)
