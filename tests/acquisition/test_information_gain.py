import math

import pytest
import torch
from botorch.acquisition import PosteriorMean, qNegIntegratedPosteriorVariance
from botorch.acquisition.preference import AnalyticExpectedUtilityOfBestOption
from botorch.optim import optimize_acqf, optimize_acqf_discrete

from roial_torch.acquisition import (
    RandomSelection,
    ROIInformationGain,
    ROIPenalizedAcquisitionFunction,
    ROIRestrictedAcquisitionFunction,
    ROIUncertaintySampling,
    RegionOfInterest,
    ordinal_information,
    ordinal_preference_information,
    region_of_interest,
)
from roial_torch.acquisition.baselines import hash_uniform
from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.models import OrdinalPreferenceGP

D = torch.float64
THRESHOLDS = (-0.5, -0.1, 0.3, 0.7)
GRID = torch.linspace(0, 1, 101, dtype=D).unsqueeze(-1)


def _restricted(acqf, roi, lam, **region):
    """``acqf`` under the ROI rule ``roi`` (None, "hard" or "soft") of lambda ``lam``."""
    if roi is None:
        return acqf
    if roi == "hard":
        return ROIRestrictedAcquisitionFunction(acqf, RegionOfInterest(lam, **region))
    return ROIPenalizedAcquisitionFunction(acqf, RegionOfInterest(lam, penalty="soft", **region))


def _likelihoods(dtype=D):
    return (
        OrdinalLikelihood(torch.tensor(THRESHOLDS, dtype=dtype), torch.tensor(0.1, dtype=dtype)),
        PreferenceLikelihood(torch.tensor(0.02, dtype=dtype)),
    )


def _symmetric_model():
    """High labels at both ends of [0, 1], nothing in the middle: symmetric about 0.5."""
    X = torch.tensor([[0.0], [0.05], [0.95], [1.0]], dtype=D)
    ordinal, pref = _likelihoods()
    return OrdinalPreferenceGP(X, [0, 1, 2, 3], [4, 4, 4, 4], ordinal_likelihood=ordinal, preference_likelihood=pref)


def _roi_model(dtype=D):
    """High labels near 0, low labels near 0.5 (outside any moderate ROI), prior near 1."""
    X = torch.tensor([[0.0], [0.05], [0.45], [0.5]], dtype=dtype)
    ordinal, pref = _likelihoods(dtype)
    return OrdinalPreferenceGP(
        X, [0, 1, 2, 3, 3], [4, 4, 0, 0, 0], [[0, 3]], ordinal_likelihood=ordinal, preference_likelihood=pref
    )


def _model_3d(n=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 3, generator=g, dtype=D)
    labels = torch.randint(0, 5, (n,), generator=g)
    pairs = torch.stack([torch.arange(1, n), torch.arange(0, n - 1)], -1)
    ordinal, pref = _likelihoods()
    return OrdinalPreferenceGP(X, torch.arange(n), labels, pairs, ordinal_likelihood=ordinal, preference_likelihood=pref)


def _numerics_pairwise(model, X, x_prev, feedback=("ordinal", "preference")):
    """Independent plumbing: one posterior per (x, x_prev) pair, then the numerics."""
    ordinal, pref = model.ordinal_likelihood, model.preference_likelihood
    out = []
    for x in X.reshape(-1, X.shape[-1]):
        post = model.posterior(torch.stack([x, x_prev.reshape(-1)]))
        mean, cov = post.mean.squeeze(-1), post.covariance_matrix
        out.append(
            ordinal_preference_information(
                mean, cov, ordinal.thresholds, ordinal.noise.reshape(()), pref.noise.reshape(()),
                ordinal_link=ordinal.link, preference_link=pref.link, feedback=feedback,
            )
        )
    return torch.stack(out).reshape(X.shape[:-2])


# ---------------------------------------------------------------- plumbing
@pytest.mark.parametrize("feedback", [("ordinal", "preference"), ("preference",), ("ordinal",)])
def test_forward_equals_numerics_on_the_bivariate_posterior(feedback):
    model = _model_3d()
    x_prev = torch.rand(1, 3, dtype=D)
    X = torch.rand(6, 1, 3, dtype=D)
    acqf = ROIInformationGain(model, x_prev, feedback=feedback)
    with torch.no_grad():
        values = acqf(X)
        if feedback == ("ordinal",):
            mean, var = model.predict(X[..., 0, :])
            expected = ordinal_information(
                mean, var, model.ordinal_likelihood.thresholds, model.ordinal_likelihood.noise.reshape(())
            )
        else:
            expected = _numerics_pairwise(model, X, x_prev, feedback)
    assert values.shape == (6,)
    assert torch.allclose(values, expected, rtol=1e-6, atol=1e-9)
    assert (values >= -1e-9).all()


def test_first_trial_uses_only_the_ordinal_term():
    model = _model_3d()
    X = torch.rand(5, 1, 3, dtype=D)
    acqf = ROIInformationGain(model)
    assert acqf.active_feedback == ("ordinal",)
    assert acqf.feedback == ("ordinal", "preference")
    with torch.no_grad():
        mean, var = model.predict(X[..., 0, :])
        expected = ordinal_information(
            mean, var, model.ordinal_likelihood.thresholds, model.ordinal_likelihood.noise.reshape(())
        )
        assert torch.allclose(acqf(X), expected, rtol=1e-6, atol=1e-9)
        # Adding the preference term (second trial on) adds information.
        both = ROIInformationGain(model, torch.rand(3, dtype=D))(X)
        assert (both >= acqf(X) - 1e-6).all()
    with pytest.raises(ValueError, match="needs previous_X"):
        ROIInformationGain(model, feedback=("preference",))


def test_validation():
    model = _model_3d()
    with pytest.raises(ValueError, match=r"previous_X must be 1 x d = 1 x 3"):
        ROIInformationGain(model, torch.rand(2, 3, dtype=D))
    with pytest.raises(ValueError, match="NaN or inf"):
        ROIInformationGain(model, torch.tensor([[0.1, math.nan, 0.2]], dtype=D))
    with pytest.raises(ValueError, match="feedback may contain only"):
        ROIInformationGain(model, feedback=("ordinal", "likert"))
    with pytest.raises(ValueError, match="at least one"):
        ROIInformationGain(model, feedback=())
    with pytest.raises(ValueError, match="roi_lambda must be finite"):
        RegionOfInterest(math.inf)
    assert ROIInformationGain(model, feedback="ordinal").feedback == ("ordinal",)
    assert ROIInformationGain(model, feedback=["preference", "ordinal"]).feedback == ("ordinal", "preference")
    acqf = ROIInformationGain(model)
    with pytest.raises(ValueError, match="q = 1"):
        acqf(torch.rand(4, 2, 3, dtype=D))
    with pytest.raises(ValueError, match=r"unsqueeze\(-2\)"):
        acqf(torch.rand(4, 3, dtype=D))  # N x d: the q dimension is missing
    X = torch.rand(5, 1, 3, dtype=D)
    X[3, 0, 1] = math.nan
    with pytest.raises(ValueError, match=r"NaN or inf in 1 candidate\(s\) \(flattened batch rows \[3\]"):
        acqf(X)


def test_one_posterior_pass_per_forward(monkeypatch):
    model = _model_3d()
    acqf = ROIInformationGain(model, torch.rand(1, 3, dtype=D))
    calls = []
    posterior, joint = model.posterior, model.predict_with_reference
    monkeypatch.setattr(model, "posterior", lambda X, **kw: calls.append(("posterior", tuple(X.shape))) or posterior(X, **kw))
    monkeypatch.setattr(
        model, "predict_with_reference", lambda X, r: calls.append(("joint", tuple(X.shape))) or joint(X, r)
    )
    with torch.no_grad():
        acqf(torch.rand(7, 1, 3, dtype=D))
    assert calls == [("joint", (7, 3))]
    # a model without the one-pass method gets one q = 2 posterior call
    monkeypatch.delattr(model, "predict_with_reference")
    monkeypatch.setattr(type(model), "predict_with_reference", property(lambda self: (_ for _ in ()).throw(AttributeError)))
    calls.clear()
    with torch.no_grad():
        acqf(torch.rand(7, 1, 3, dtype=D))
    assert calls == [("posterior", (7, 2, 3))]


def test_hard_roi_is_minus_inf_outside():
    model = _roi_model()
    X = GRID.unsqueeze(-2)
    x_prev = torch.tensor([[0.025]], dtype=D)
    with torch.no_grad():
        free = ROIInformationGain(model, x_prev)(X)
        for lam in (-0.45, 0.45):
            inside = region_of_interest(model, X, lam)[..., 0]
            assert inside.any() and not inside.all()
            values = _restricted(ROIInformationGain(model, x_prev), "hard", lam)(X)
            assert (values[~inside] == -math.inf).all()
            assert torch.allclose(values[inside], free[inside], rtol=1e-9, atol=1e-12)
        # Every candidate outside: all -inf (the caller falls back to all candidates).
        none = _restricted(ROIInformationGain(model, x_prev), "hard", 0.0, threshold=100.0)(X)
        assert (none == -math.inf).all()


def test_soft_roi_is_a_smooth_log_penalty():
    model = _roi_model()
    X = GRID.unsqueeze(-2)
    x_prev = torch.tensor([[0.025]], dtype=D)
    with torch.no_grad():
        free = ROIInformationGain(model, x_prev)(X)
        soft = _restricted(ROIInformationGain(model, x_prev), "soft", -0.45)(X)
        mean, var = model.predict(GRID)
    margin = mean + -0.45 * var.sqrt() - THRESHOLDS[0]
    assert torch.isfinite(soft).all()
    assert torch.allclose(soft, free + torch.nn.functional.logsigmoid(margin / 0.1), atol=1e-6)


# ---------------------------------------------------------------- t-batches and gradients
@pytest.mark.parametrize("shape", [(1, 3), (5, 1, 3), (2, 4, 1, 3)])
@pytest.mark.parametrize("roi", [None, "hard", "soft"])
def test_t_batch_shapes_match_botorch(shape, roi):
    model = _model_3d()
    X = torch.rand(*shape, dtype=D)
    with torch.no_grad():
        values = _restricted(ROIInformationGain(model, torch.rand(1, 3, dtype=D)), roi, 0.45)(X)
        reference = PosteriorMean(model)(X)
        assert values.shape == reference.shape
        # Batched evaluation equals point-by-point evaluation.
        flat = _restricted(ROIInformationGain(model, torch.zeros(1, 3, dtype=D)), roi, 0.45)
        batched = flat(X)
        single = torch.stack([flat(x.reshape(1, 1, 3)) for x in X.reshape(-1, 3)]).reshape(batched.shape)
    assert torch.allclose(batched, single, rtol=1e-6, atol=1e-9, equal_nan=False) or torch.equal(batched, single)


@pytest.mark.parametrize("roi", [None, "soft"])
@pytest.mark.parametrize("previous", [False, True])
def test_gradients_are_finite(roi, previous):
    model = _model_3d()
    x_prev = model.datapoints[:1].clone() if previous else None
    acqf = _restricted(ROIInformationGain(model, x_prev), roi, -0.45)
    # Random points plus a datapoint (posterior variance ~ 0) and the previous action itself.
    X = torch.cat([torch.rand(6, 1, 3, dtype=D), model.datapoints[:2].unsqueeze(-2)]).requires_grad_()
    values = acqf(X)
    finite = torch.isfinite(values)
    assert finite.all()
    values[finite].sum().backward()
    assert X.grad is not None and torch.isfinite(X.grad).all()
    assert X.grad[finite.nonzero().flatten()].abs().sum() > 0


def test_float32():
    model = _roi_model(dtype=torch.float32)
    acqf = _restricted(ROIInformationGain(model, torch.tensor([[0.025]])), "hard", -0.45)
    with torch.no_grad():
        v = acqf(GRID.float().unsqueeze(-2))
    assert v.dtype == torch.float32
    assert torch.isfinite(v[region_of_interest(model, GRID.float(), -0.45)]).all()


def test_candidate_equal_to_the_previous_action():
    # ROIAL's candidates include the sampled actions, hence the previous one.
    model = _roi_model()
    x_prev = GRID[:1].clone()
    X = GRID[:5].unsqueeze(-2)
    with torch.no_grad():
        values = ROIInformationGain(model, x_prev)(X)
        ordinal_only = ROIInformationGain(model, feedback="ordinal")(X)
    assert torch.isfinite(values).all()
    # No preference information between an action and itself.
    assert torch.isclose(values[0], ordinal_only[0], atol=1e-6)


# ---------------------------------------------------------------- optimisation
def test_symmetric_landscape_maximiser_is_far_from_the_data():
    model = _symmetric_model()
    acqf = _restricted(ROIInformationGain(model), "hard", 0.45)
    with torch.no_grad():
        values = acqf(GRID.unsqueeze(-2))
    # Ordinal information depends on (mean, variance) only, which are symmetric about 0.5.
    assert torch.allclose(values, values.flip(0), atol=1e-9)
    x_best, v_best = optimize_acqf_discrete(acqf, q=1, choices=GRID)
    assert torch.isclose(v_best.squeeze(), values.max())
    distance = (x_best - model.datapoints.T).abs().min()
    assert distance > 0.2
    # Continuous optimisation over the box finds the same maximal value (every action is
    # inside this ROI, so the unrestricted acquisition has the same values); the hard ROI
    # itself is refused on the box's route, naming the soft region.
    bounds = torch.tensor([[0.0], [1.0]], dtype=D)
    with pytest.raises(ValueError, match=r"penalty='soft'"):
        optimize_acqf(ROIPenalizedAcquisitionFunction(ROIInformationGain(model), RegionOfInterest(0.45)),
                      bounds=bounds, q=1, num_restarts=4, raw_samples=32)
    with pytest.raises(ValueError, match="cannot be optimised over a box"):  # every raw sample inside here
        optimize_acqf(acqf, bounds=bounds, q=1, num_restarts=4, raw_samples=32)
    x_cont, v_cont = optimize_acqf(ROIInformationGain(model), bounds=bounds, q=1, num_restarts=4, raw_samples=32)
    assert v_cont.item() >= values.max().item() - 1e-3
    assert (x_cont - model.datapoints.T).abs().min() > 0.2


def test_roi_excludes_the_unrestricted_maximiser():
    """With lambda = -1 the prior-like region near x = 1 (mean 0, sd ~1) leaves the ROI."""
    model = _roi_model()
    x_prev = torch.tensor([[0.05]], dtype=D)
    lam = -1.0
    inside = region_of_interest(model, GRID, lam)
    assert inside[:5].all() and not inside[-10:].any()
    free = ROIInformationGain(model, x_prev)
    x_free, _ = optimize_acqf_discrete(free, q=1, choices=GRID)
    assert not region_of_interest(model, x_free, lam).item()
    restricted = _restricted(ROIInformationGain(model, x_prev), "hard", lam)
    x_roi, v_roi = optimize_acqf_discrete(restricted, q=1, choices=GRID)
    assert region_of_interest(model, x_roi, lam).item()
    with torch.no_grad():
        values = free(GRID.unsqueeze(-2))
    assert torch.isclose(v_roi.squeeze(), values[inside].max())
    # optimize_acqf on the smooth penalty lands inside the ROI, at least as good as the grid.
    soft = _restricted(ROIInformationGain(model, x_prev), "soft", lam)
    bounds = torch.tensor([[0.0], [1.0]], dtype=D)
    x_cont, v_cont = optimize_acqf(soft, bounds=bounds, q=1, num_restarts=4, raw_samples=32)
    with torch.no_grad():
        soft_grid = soft(GRID.unsqueeze(-2))
    assert v_cont.item() >= soft_grid.max().item() - 1e-3
    assert region_of_interest(model, x_cont, lam).item()


# ---------------------------------------------------------------- BoTorch's own acquisitions
def test_botorch_acquisitions_run_on_the_model():
    model = _model_3d()
    X = torch.rand(5, 1, 3, dtype=D)
    with torch.no_grad():
        pm = PosteriorMean(model)(X)
        assert pm.shape == (5,) and torch.isfinite(pm).all()
        assert torch.allclose(pm, model.predict(X[..., 0, :])[0])
        eubo = AnalyticExpectedUtilityOfBestOption(pref_model=model, previous_winner=torch.rand(1, 3, dtype=D))(X)
        assert eubo.shape == (5,) and torch.isfinite(eubo).all()
        eubo2 = AnalyticExpectedUtilityOfBestOption(pref_model=model)(torch.rand(5, 2, 3, dtype=D))
        assert eubo2.shape == (5,) and torch.isfinite(eubo2).all()


def test_botorch_integrated_posterior_variance_runs_on_the_model():
    model = _model_3d()
    with torch.no_grad():
        nipv = qNegIntegratedPosteriorVariance(model, mc_points=torch.rand(16, 3, dtype=D))(torch.rand(4, 2, 3, dtype=D))
    assert nipv.shape == (4,) and torch.isfinite(nipv).all() and (nipv <= 0).all()


# ---------------------------------------------------------------- baselines
def test_uncertainty_sampling_is_variance_inside_the_roi():
    model = _roi_model()
    X = GRID.unsqueeze(-2)
    with torch.no_grad():
        mean, var = model.predict(GRID)
        assert torch.allclose(ROIUncertaintySampling(model)(X), var, atol=1e-10)
        values = _restricted(ROIUncertaintySampling(model), "hard", -0.45)(X)
    inside = region_of_interest(model, GRID, -0.45)
    assert inside.any() and not inside.all()
    assert torch.allclose(values[inside], var[inside], atol=1e-10)
    assert (values[~inside] == -math.inf).all()
    x_best, _ = optimize_acqf_discrete(_restricted(ROIUncertaintySampling(model), "hard", -0.45), q=1, choices=GRID)
    assert torch.equal(x_best[0], GRID[inside][var[inside].argmax()])


def test_random_selection_is_reproducible_and_uniform():
    model = _model_3d()
    X = torch.rand(2000, 1, 3, dtype=D)
    a, b = RandomSelection(model, seed=1), RandomSelection(model, seed=2)
    va, vb = a(X), b(X)
    assert torch.equal(va, RandomSelection(model, seed=1)(X))
    assert not torch.equal(va, vb)
    assert ((va >= 0) & (va < 1)).all() and va.unique().numel() == 2000
    # Per-candidate: independent of the other candidates, their order and the batch shape.
    perm = torch.randperm(2000)
    assert torch.equal(a(X[perm]), va[perm])
    assert torch.equal(a(X.reshape(40, 50, 1, 3)), va.reshape(40, 50))
    # Uniform-like: moments, deciles, and decorrelation between seeds.
    assert abs(va.mean().item() - 0.5) < 0.03 and abs(va.var().item() - 1 / 12) < 0.01
    counts = torch.histc(va, bins=10, min=0, max=1)
    assert ((counts - 200).abs() < 60).all()
    assert abs(torch.corrcoef(torch.stack([va, vb]))[0, 1].item()) < 0.1
    # The chosen candidate changes with the seed and covers the candidate set uniformly-ish.
    choices = torch.linspace(0, 1, 10, dtype=D).unsqueeze(-1).expand(10, 3).contiguous()
    picks = [optimize_acqf_discrete(RandomSelection(model, seed=s), q=1, choices=choices)[0][0, 0].item() for s in range(200)]
    _, counts = torch.tensor(picks).unique(return_counts=True)
    assert counts.numel() == 10 and counts.max() < 40
    with pytest.raises(TypeError, match="seed must be an int"):
        RandomSelection(model, seed=1.5)


def test_random_selection_within_the_roi():
    model = _roi_model()
    X = GRID.unsqueeze(-2)
    values = _restricted(RandomSelection(model, seed=3), "hard", -0.45)(X)
    inside = region_of_interest(model, GRID, -0.45)
    assert torch.equal(values[inside], RandomSelection(model, seed=3)(X)[inside])
    assert (values[~inside] == -math.inf).all()


def test_hash_uniform_edge_cases():
    X = torch.tensor([[0.0, 1.0], [-0.0, 1.0], [0.0, -1.0], [1.0, 0.0]], dtype=D)
    u = hash_uniform(X, seed=0)
    assert u[0] == u[1]  # -0.0 and 0.0 are the same action
    assert u[0] != u[2] and u[0] != u[3]
    assert hash_uniform(X.float(), seed=0).dtype == torch.float32
    assert torch.equal(hash_uniform(X, seed=-5), hash_uniform(X, seed=-5))
    assert not torch.equal(hash_uniform(X, seed=2**40), hash_uniform(X, seed=0))


@pytest.mark.parametrize("n, seed", [(12, 0), (30, 1), (30, 2), (60, 3)])
def test_maximize_equals_the_argmax_of_forward(n, seed):
    model = _model_3d(n, seed)
    g = torch.Generator().manual_seed(7 + seed)
    # random candidates plus the datapoints themselves (posterior sd ~ 0, x = x_prev)
    X = torch.cat([torch.rand(3000, 3, generator=g, dtype=D), model.datapoints])
    settings = [(model.datapoints[-1:], -0.45), (torch.rand(1, 3, generator=g, dtype=D), None), (None, 0.45)]
    for prev, lam in settings:
        acqf = ROIInformationGain(model, prev)
        roi = None if lam is None else RegionOfInterest(lam)
        with torch.no_grad():
            values = _restricted(acqf, None if lam is None else "hard", lam)(X.unsqueeze(-2))
        best, value, inside = acqf.discrete_argmax(X, roi=roi, chunk_size=1000)
        assert best == int(values.argmax())
        assert value == pytest.approx(float(values.max()), abs=1e-12)
        assert inside == int(torch.isfinite(values).sum())
    nothing = RegionOfInterest(0.0, threshold=100.0)
    assert ROIInformationGain(model, None).discrete_argmax(X, roi=nothing) == (None, -math.inf, 0)


@pytest.mark.parametrize("previous", [True, False])
def test_discrete_argmax_above_an_incumbent(previous):
    model = _model_3d(30, 4)
    g = torch.Generator().manual_seed(11)
    X = torch.rand(2000, 3, generator=g, dtype=D)
    acqf = ROIInformationGain(model, model.datapoints[-1:] if previous else None)
    roi = RegionOfInterest(-0.45)
    with torch.no_grad():
        values = _restricted(acqf, "hard", -0.45)(X.unsqueeze(-2))
    inside = int(torch.isfinite(values).sum())
    top = float(values.max())
    assert acqf.discrete_argmax(X, roi=roi, incumbent=top - 1e-3)[0] == int(values.argmax())
    assert acqf.discrete_argmax(X, roi=roi, incumbent=top + 1e-12) == (None, -math.inf, inside)
    assert acqf.discrete_argmax(X, incumbent=-math.inf)[:2] == acqf.discrete_argmax(X)[:2]
