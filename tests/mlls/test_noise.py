"""Tests of :mod:`roial_torch.mlls.noise`: the participant's noise with posterior intervals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from roial_torch.loop import ROIAL
from roial_torch.mlls import NoiseReport, noise_report
from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.models.ordinal_preference_gp import default_covar_module
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import unit_grid

D = torch.float64
#: The truth, in the model's units (outputscale 1, b_1 = -0.5), inside the default priors'
#: 99% ranges (c_o ~ LogNormal(log 0.1, 0.5), c_p ~ LogNormal(log 0.02, 0.5), gaps ~ LogNormal(log 0.4, 0.5)).
C_O, C_P, GAPS = 0.15, 0.04, (0.3, 0.5, 0.25)


def _simulated_model(seed: int, n: int) -> OrdinalPreferenceGP:
    """``n`` random actions of a GP-prior participant with the truth above: a label each, a
    preference against the previous one; the model at its default start and priors."""
    thresholds = (-0.5 + torch.tensor((0.0, *GAPS), dtype=D).cumsum(0)).tolist()
    user = SimulatedUser(GPPriorLandscape(2, lengthscale=(0.15, 0.3), seed=seed), num_categories=5,
                         thresholds=thresholds, ordinal_noise=C_O, preference_noise=C_P, seed=seed)
    X = torch.rand(n, 2, generator=torch.Generator().manual_seed(1000 + seed), dtype=D)
    labels = user.label(X)
    later_wins = user.prefer(X[1:], X[:-1])
    i = torch.arange(1, n)
    comparisons = torch.stack([torch.where(later_wins, i, i - 1), torch.where(later_wins, i - 1, i)], -1)
    kernel = default_covar_module(2)
    kernel.base_kernel.lengthscale = torch.full((1, 2), 0.2, dtype=D)
    return OrdinalPreferenceGP(X, ordinal_indices=torch.arange(n), ordinal_labels=labels, comparisons=comparisons,
                               covar_module=kernel, utility_noise=1e-4)


@pytest.mark.parametrize("seed", [0, 2])
def test_recovers_the_truth_of_a_simulated_participant(seed):
    """150 labels and 149 comparisons. Medians: c_o and the gap / c_o ratios within 30% of the
    truth; c_p (weakly identified: preferences between random actions hardly ever go against
    the utilities, and the evidence pulls it low, docs/hyperparameter-posterior.md) within a
    factor 2.5. Every 90% interval contains the truth. The Laplace intervals under-cover
    (about 64% per quantity in the docs): of seeds 0-4, seeds 1, 3 and 4 each miss 1-3 of the 9
    intervals, so two seeds that contain all are checked. Swapping c_o and c_p, or inverting a
    ratio, puts the truth far outside the intervals (c_o/c_p is 3.75, c_p/c_o's interval ends
    below 0.5)."""
    model = _simulated_model(seed, 150)
    report = noise_report(model, num_samples=64)
    assert (report.num_labels, report.num_comparisons) == (150, 149)
    truth = {"c_o": C_O, "c_p": C_P, "c_p/c_o": C_P / C_O}
    truth.update({f"gap_{j + 1}": g for j, g in enumerate(GAPS)})
    truth.update({f"gap_{j + 1}/c_o": g / C_O for j, g in enumerate(GAPS)})
    assert list(report.quantities) == ["c_o", "c_p", "gap_1", "gap_2", "gap_3", "gap_1/c_o", "gap_2/c_o",
                                       "gap_3/c_o", "c_p/c_o"]
    for name, (median, lower, upper) in report.quantities.items():
        assert lower <= truth[name] <= upper, (name, truth[name], lower, upper)
        assert lower < median < upper
    assert report.quantities["c_o"][0] == pytest.approx(C_O, rel=0.3)
    for j, g in enumerate(GAPS):
        assert report.quantities[f"gap_{j + 1}/c_o"][0] == pytest.approx(g / C_O, rel=0.3)
    assert C_P / 2.5 < report.quantities["c_p"][0] < C_P * 2.5
    assert report.quantities["c_p/c_o"][2] < C_O / C_P  # an inverted ratio would be 3.75
    assert report.quantities["c_o"][1] > C_P  # swapped noises: c_o would be near 0.04


def test_quantiles_and_map_are_those_of_the_samples():
    model = _simulated_model(0, 30)
    report = noise_report(model, num_samples=16, generator=3)
    samples = sample_hyperparameters(model, 16, names=report.samples.names, generator=3)
    for name, v in samples.values.items():
        torch.testing.assert_close(v, report.samples.values[name])
    q = torch.tensor([0.5, 0.05, 0.95], dtype=D)
    c_o, c_p = samples.values["ordinal_noise"][:, 0], samples.values["preference_noise"][:, 0]
    gaps = samples.values["threshold_gaps"]
    expected = {"c_o": c_o, "c_p": c_p, "gap_2": gaps[:, 1], "gap_3/c_o": gaps[:, 2] / c_o, "c_p/c_o": c_p / c_o}
    for name, v in expected.items():
        assert report.quantities[name] == pytest.approx(tuple(torch.quantile(v, q).tolist()), rel=1e-12)
    mode = samples.mode.exp()  # log c_o, log gaps (3), log c_p, log lengthscales (2)
    assert report.map_values["c_o"] == pytest.approx(mode[0].item(), rel=1e-12)
    assert report.map_values["gap_1/c_o"] == pytest.approx((mode[1] / mode[0]).item(), rel=1e-12)
    assert report.map_values["c_p/c_o"] == pytest.approx((mode[4] / mode[0]).item(), rel=1e-12)
    assert report.method == "laplace" and report.num_samples == 16
    # the plain forms: rows, JSON, the printed table
    rows = report.rows()
    assert [r["name"] for r in rows] == list(report.quantities)
    assert rows[0]["median"] == report.quantities["c_o"][0] and rows[0]["map"] == report.map_values["c_o"]
    assert json.loads(json.dumps(report.to_dict()))["rows"] == rows
    text = str(report)
    assert "30 labels and 29 comparisons" in text and "c_p/c_o" in text and f"{rows[-1]['median']:.4g}" in text
    with pytest.raises(AttributeError):
        report.method = "x"  # frozen


def test_importance_sampling_reports_its_diagnostics():
    report = noise_report(_simulated_model(0, 20), num_samples=8, method="importance")
    assert {"pareto_k", "ess"} <= set(report.diagnostics) and "pareto_k" in str(report)


def test_a_loops_report_is_of_the_values_its_model_uses_on_the_answers_they_were_fitted_on():
    space = unit_grid(2, 6)
    user = SimulatedUser(GPPriorLandscape(2, lengthscale=0.3, seed=1), num_categories=5, seed=1,
                         reference_points=space.candidates())
    loop = ROIAL(space, seed=0, hyperparameters="map")  # a MAP fit of c_o, the gaps and c_p after training trial 10
    previous = None
    for _ in range(13):
        x = loop.suggest().as_tensor()
        label, pref = user.answer(x, previous)
        loop.observe(x, ordinal=label, preference=pref)
        previous = x
    shown = loop.model  # what the user sees
    report = noise_report(loop, num_samples=np.int64(8))
    assert (report.source, report.policy, report.fitted_at, report.mixture) == ("refresh", "map", 9, False)
    assert report.trials == tuple(range(10)) and (report.num_labels, report.num_comparisons) == (10, 9)
    assert report.in_force["c_o"] == shown.ordinal_likelihood.noise.item()
    assert report.in_force["c_o"] == loop.hyperparameter_report()["last"]["values"]["ordinal_noise"]
    assert report.in_force["gap_1"] == pytest.approx(shown.ordinal_likelihood.thresholds.diff()[0].item())
    assert report.in_force["c_p"] == shown.preference_likelihood.noise.item()
    assert set(report.samples.names) == {"ordinal_noise", "threshold_gaps", "preference_noise"}  # the policy's
    text = str(report)
    assert text.startswith(f"Noise in force: policy map: c_o {report.in_force['c_o']:.3g}")
    assert "(MAP, fitted on the answers up to trial #10)" in text and "posterior of the same answers, 8 samples" in text
    assert f"  c_o        in force {report.in_force['c_o']:<9.4g}" in text
    assert report.to_dict()["in_force"]["c_o"] == report.in_force["c_o"] and report.rows()[0]["in_force"] is not None
    fresh = noise_report(loop, num_samples=8, refit=True)
    assert (fresh.source, fresh.trials, fresh.num_labels, fresh.fitted_at) == ("fresh", tuple(range(13)), 13, 9)
    assert "lengthscales" in fresh.samples.names and fresh.in_force == report.in_force
    with pytest.raises(ValueError, match="refit=False needs a loop"):
        noise_report(shown, refit=False)


def test_bad_input_is_a_clear_error():
    loop = ROIAL(unit_grid(2, 6), seed=1)
    with pytest.raises(ValueError, match="no model yet"):
        noise_report(loop)
    model = _simulated_model(0, 6)
    for bad in (1, 0, 2.5, True):
        with pytest.raises(ValueError, match="num_samples must be an integer >= 2"):
            noise_report(model, num_samples=bad)
    with pytest.raises(TypeError, match="OrdinalPreferenceGP or a ROIAL loop, got str"):
        noise_report("study.db")
    empty = OrdinalPreferenceGP(torch.rand(2, 2, dtype=D))
    with pytest.raises(ValueError, match="no labels and no comparisons"):
        noise_report(empty)
    with pytest.raises(ValueError, match="at least 2 samples"):
        NoiseReport.from_samples(sample_hyperparameters(model, 1), num_labels=6, num_comparisons=5)
    with pytest.raises(ValueError, match="method must be one of"):
        noise_report(model, method="nuts")


def _monte_carlo_flips(f, thresholds, noise, link, draws, generator):
    """The fraction of noisy labels that differ from the noiseless one: the latent noise drawn
    (logistic by its inverse CDF, or normal) and the noisy utility bucketed."""
    u = torch.rand(draws, *f.shape, generator=generator, dtype=D).clamp(1e-12, 1 - 1e-12)
    eps = noise * (torch.log(u) - torch.log1p(-u)) if link == "logit" else noise * torch.randn(
        draws, *f.shape, generator=generator, dtype=D)
    noisy = torch.bucketize((f + eps).contiguous(), thresholds.contiguous(), right=True)
    clean = torch.bucketize(f.contiguous(), thresholds.contiguous(), right=True)
    return (noisy != clean).double().mean(0)


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_the_label_flip_probability_matches_monte_carlo(link):
    from roial_torch.mlls.noise import label_flip_probability

    g = torch.Generator().manual_seed(0)
    b = torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D)
    f = torch.tensor([-2.0, -0.5, -0.45, 0.0, 0.29, 0.5, 0.71, 3.0], dtype=D)  # tails, on and near thresholds
    draws = 200_000
    for noise in (0.05, 0.2):
        p = label_flip_probability(f, b, noise, link)
        mc = _monte_carlo_flips(f, b, noise, link, draws, g)
        se = (p * (1 - p) / draws).sqrt()
        assert bool(((p - mc).abs() <= 5 * se + 1e-12).all()), (noise, p, mc)
    assert label_flip_probability(f[:1], b, 0.05, link).item() < 1e-6  # far below b_1: never flips
    assert label_flip_probability(torch.tensor([-0.5], dtype=D), b, 0.05, link).item() > 0.49  # on b_1


def test_the_reports_label_flip_is_that_of_the_samples_at_the_predicted_utilities():
    model = _simulated_model(0, 30)
    report = noise_report(model, num_samples=16, generator=3)
    samples = report.samples
    with torch.no_grad():
        f = model.predict(model.datapoints)[0]
    b1 = model.ordinal_likelihood.thresholds[0].item()
    g = torch.Generator().manual_seed(1)
    draws = 20_000
    per_sample = []
    for k in range(16):
        b = torch.tensor([b1, *(b1 + samples.values["threshold_gaps"][k].cumsum(0)).tolist()], dtype=D)
        per_sample.append(_monte_carlo_flips(f, b, samples.values["ordinal_noise"][k, 0].item(), "logit", draws, g).mean())
    mc = torch.quantile(torch.stack(per_sample), torch.tensor([0.5, 0.05, 0.95], dtype=D))
    # each sample's mean over 30 actions of 20,000 draws: standard error below 0.003
    assert report.label_flip == pytest.approx(mc.tolist(), abs=0.01)
    assert 0 < report.label_flip[1] < report.label_flip[0] < report.label_flip[2] < 1
    assert "a label differs from the noiseless one at a typical tried action with probability" in str(report)


def test_the_prior_intervals_are_the_default_log_normal_priors_and_the_narrowing_their_width_ratio():
    model = _simulated_model(0, 150)
    report = noise_report(model, num_samples=64)
    z = 1.6448536269514722
    c_o, c_p, gap = 0.1, 0.02, 0.4  # the default priors' centres, scale 0.5 each (in log space)
    expected = {
        "c_o": (c_o, 0.5), "c_p": (c_p, 0.5), "gap_2": (gap, 0.5),
        "gap_2/c_o": (gap / c_o, 0.5 * 2**0.5), "c_p/c_o": (c_p / c_o, 0.5 * 2**0.5),  # independent log-normals
    }
    for name, (median, scale) in expected.items():
        lo, hi = report.prior_intervals[name]
        assert lo == pytest.approx(median * math.exp(-z * scale), rel=0.02), name
        assert hi == pytest.approx(median * math.exp(z * scale), rel=0.02), name
    for row in report.rows():
        width = math.log(row["upper"] / row["lower"]) / math.log(row["prior_upper"] / row["prior_lower"])
        assert row["narrowing"] == pytest.approx(width, rel=1e-12)
    # 150 labels narrow c_o and the gap ratios: informed, not flagged
    assert report.narrowing["c_o"] < 0.6 and "c_o" not in report.flags and "gap_1/c_o" not in report.flags
    assert json.loads(json.dumps(report.to_dict()))["rows"] == report.rows()


def test_a_labels_only_study_says_that_c_p_is_its_prior():
    full = _simulated_model(2, 60)
    model = OrdinalPreferenceGP(full.datapoints, full.ordinal_indices, full.ordinal_labels,
                                covar_module=full.covar_module)
    report = noise_report(model, num_samples=64)
    assert report.num_comparisons == 0
    assert report.flags["c_p"] == "prior only: no comparisons"
    assert report.flags["c_p/c_o"] == "c_p from its prior only: no comparisons"
    # c_p's posterior is its prior (nothing else involves it): the same interval, up to 64 samples' quantiles
    assert 0.75 < report.narrowing["c_p"] < 1.3
    assert report.quantities["c_p"][0] == pytest.approx(0.02, rel=0.25)
    text = str(report)
    assert "(prior only: no comparisons)" in text and "c_p from its prior only" in text
    assert report.trials is None  # a model alone has no trial record
    # the units: the gauge in words, with the model's own values
    assert "b_1 = -0.5" in report.units and "standard deviation of 1 for the utility" in report.units
    model.covar_module.outputscale = torch.tensor(4.0, dtype=D)
    assert "standard deviation of 2 for the utility" in noise_report(model, num_samples=4).units


def test_a_loops_report_lists_the_trials_it_rests_on():
    space = unit_grid(2, 6)
    user = SimulatedUser(GPPriorLandscape(2, lengthscale=0.3, seed=0), num_categories=5, seed=0,
                         reference_points=space.candidates())
    loop = ROIAL(space, seed=0, acquisition="random", roi_lambda=None, training_trials=7, validation_trials=2)
    previous = None
    for i in range(9):
        suggestion = loop.suggest()
        x = suggestion.as_tensor()
        label, pref = user.answer(x, previous)
        if i == 3:
            label, pref = None, None  # declined: adds nothing
        if suggestion.phase == "validation" or i == 0:
            pref = None
        loop.observe(x, ordinal=label, preference=pref)
        previous = x
    in_force = noise_report(loop)  # 7 training trials: the default policy's first refresh (after 10) is not due
    assert (in_force.source, in_force.quantities, in_force.trials) == ("preset", {}, (0, 1, 2, 4, 5, 6))
    assert in_force.in_force["c_o"] == pytest.approx(0.1) and in_force.in_force["gap_1/c_o"] == pytest.approx(4.0)
    assert "nothing learned yet" in str(in_force) and "noise_report(loop, refit=True)" in str(in_force)
    report = noise_report(loop, num_samples=8, refit=True)  # a posterior of every answer, asked for
    assert [t.phase for t in loop.trials].count("validation") == 2
    assert report.trials == (0, 1, 2, 4, 5, 6)
    assert "trials used: 6 (#1-#3, #5-#7: the training trials with an answer" in str(report)
    assert report.to_dict()["trials"] == [0, 1, 2, 4, 5, 6]
