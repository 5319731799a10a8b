"""A research user's acquisition drives everything: BoTorch's optimisers, the loop, a stored study and the CLI.

The acquisition (``tests/extension_acquisitions.py``) is an upper confidence bound written by
subclassing the public base in a dozen lines; the region of interest is applied by the
optimisers (the loop, or the wrappers for BoTorch's optimisers). Every choice is checked against an
independent computation: the UCB and the ROI from ``model.predict`` by hand.
"""

from __future__ import annotations

import functools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from botorch.acquisition import PosteriorMean, UpperConfidenceBound
from botorch.optim import optimize_acqf, optimize_acqf_discrete

from roial_torch.acquisition import (
    AcquisitionContext,
    ROIInformationGain,
    ROIIntegratedVarianceReduction,
    ROIPenalizedAcquisitionFunction,
    ROIRestrictedAcquisitionFunction,
    RegionOfInterest,
    region_of_interest,
    resolve_acquisition,
)
from roial_torch.cli import main
from roial_torch.loop import ROIAL, AcquisitionStep, GenerationStrategy, RandomStep
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import BoxSpace, Parameter, unit_grid
from roial_torch.studies import StudyStore, parse_study_toml
from roial_torch.studies.session import StudySession

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # so that "tests.extension_acquisitions" imports as a study file names it
from tests.extension_acquisitions import ROIUpperConfidenceBound  # noqa: E402

D = torch.float64
LAMBDA = -0.45
PATH = "tests.extension_acquisitions:ROIUpperConfidenceBound"


def _model() -> OrdinalPreferenceGP:
    g = torch.Generator().manual_seed(0)
    X = torch.rand(8, 2, generator=g, dtype=D)
    return OrdinalPreferenceGP(
        X, ordinal_indices=list(range(8)), ordinal_labels=[0, 1, 4, 2, 0, 3, 1, 0], comparisons=[[2, 0], [5, 4]]
    )


def _ucb_by_hand(model, U, beta=4.0, lam=LAMBDA):
    """Independent: the UCB and the ROI of N x d inputs, from predict and the ROI rule."""
    with torch.no_grad():
        mean, var = model.predict(U)
    b1 = float(model.ordinal_likelihood.thresholds.detach()[0])
    inside = mean + lam * var.sqrt() > b1
    return mean + math.sqrt(beta) * var.sqrt(), inside


def test_botorch_optimisers_discrete_and_box():
    model = _model()
    grid = unit_grid(2, 25).candidates()
    ucb, inside = _ucb_by_hand(model, grid)
    assert inside.any() and not inside.all()
    roi = RegionOfInterest(LAMBDA)
    acq = ROIRestrictedAcquisitionFunction(ROIUpperConfidenceBound(model), roi)
    x, value = optimize_acqf_discrete(acq, q=1, choices=grid)
    best = int(torch.where(inside, ucb, torch.full_like(ucb, -math.inf)).argmax())
    torch.testing.assert_close(x[0], grid[best])
    assert float(value) == pytest.approx(float(ucb[best]), abs=1e-12)
    # A box: the hard rule is refused by name, the soft one is optimised inside the ROI.
    bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=D)
    with pytest.raises(ValueError, match=r"ROIPenalizedAcquisitionFunction\(acqf, roi.soft\(\)\)"):
        ROIPenalizedAcquisitionFunction(ROIUpperConfidenceBound(model), roi)
    with pytest.raises(ValueError, match="cannot be optimised over a box"):  # the discrete wrapper has no gradient
        acq(grid[:3].unsqueeze(-2).requires_grad_(True))
    soft = ROIPenalizedAcquisitionFunction(ROIUpperConfidenceBound(model), roi.soft())
    x_box, _ = optimize_acqf(soft, bounds=bounds, q=1, num_restarts=4, raw_samples=128)
    ucb_box, inside_box = _ucb_by_hand(model, x_box)
    assert bool(inside_box[0])
    assert float(ucb_box[0]) >= float(ucb[best]) - 0.05  # at least about the best grid point inside
    with pytest.raises(Exception, match="q = 1"):
        optimize_acqf(soft, bounds=bounds, q=2, num_restarts=2, raw_samples=16, sequential=True)


def _drive(loop: ROIAL, user: SimulatedUser, trials: int):
    previous, out = None, []
    for _ in range(trials):
        s = loop.suggest()
        x = s.as_tensor()
        label, pref = user.answer(x, previous)
        out.append((s, loop.model))
        loop.observe(x, ordinal=label, preference=pref)
        previous = x
    return out


@pytest.mark.parametrize("form", ["class", "partial", "path", "factory", "step"])
def test_the_loop_maximises_the_custom_acquisition_over_the_roi(form):
    space = unit_grid(2, 12)
    user = SimulatedUser(GPPriorLandscape(2, lengthscale=0.2, seed=3), space=space, seed=3)
    kw = dict(roi_lambda=LAMBDA, seed=3)
    if form == "class":
        loop = ROIAL(space, acquisition=ROIUpperConfidenceBound, acquisition_options={"beta": 4.0}, **kw)
    elif form == "partial":
        loop = ROIAL(space, acquisition=functools.partial(ROIUpperConfidenceBound, beta=4.0), **kw)
    elif form == "path":
        loop = ROIAL(space, acquisition=PATH, acquisition_options={"beta": 4.0}, **kw)
    elif form == "factory":
        loop = ROIAL(space, acquisition=lambda m, ctx: ROIUpperConfidenceBound(m), **kw)
    else:
        steps = [RandomStep(1), AcquisitionStep(ROIUpperConfidenceBound, options={"beta": 4.0})]
        loop = ROIAL(space, strategy=GenerationStrategy(steps), **kw)
    U = space.normalize(space.candidates())
    for k, (s, model) in enumerate(_drive(loop, user, 8)):
        if k == 0:
            assert s.kind == "random"
            continue
        ucb, inside = _ucb_by_hand(model, U)
        best = int(torch.where(inside, ucb, torch.full_like(ucb, -math.inf)).argmax())
        assert s.index == best and s.num_in_roi == int(inside.sum()) and not s.roi_fallback
        assert s.acquisition_value == pytest.approx(float(ucb[best]), abs=1e-12)


def test_a_plain_botorch_acquisition_drives_the_loop_and_the_loop_applies_the_roi():
    space = unit_grid(2, 12)
    user = SimulatedUser(GPPriorLandscape(2, lengthscale=0.2, seed=4), space=space, seed=4)
    loop = ROIAL(space, acquisition=UpperConfidenceBound, acquisition_options={"beta": 4.0}, roi_lambda=LAMBDA, seed=4)
    U = space.normalize(space.candidates())
    for k, (s, model) in enumerate(_drive(loop, user, 7)):
        if k == 0:
            continue
        ucb, inside = _ucb_by_hand(model, U)
        best = int(torch.where(inside, ucb, torch.full_like(ucb, -math.inf)).argmax())
        assert s.acquisition == "UpperConfidenceBound" and s.index == best and s.num_in_roi == int(inside.sum())
    # PosteriorMean takes no options and no ROI keywords: built with the model alone.
    pm = ROIAL(space, acquisition=PosteriorMean, seed=4)
    _drive(pm, user, 3)


def test_box_spaces_polish_the_custom_acquisition_inside_the_roi():
    space = BoxSpace([Parameter("a", 0.0, 2.0, units="m"), Parameter("b", -1.0, 1.0)])
    user = SimulatedUser(GPPriorLandscape(2, lengthscale=0.3, seed=5), space=space, seed=5)
    for acquisition in (ROIUpperConfidenceBound, UpperConfidenceBound):
        loop = ROIAL(space, acquisition=acquisition, acquisition_options={"beta": 4.0}, roi_lambda=LAMBDA,
                     subset_size=64, lengthscales=(0.6, 0.6), seed=5)
        for k, (s, model) in enumerate(_drive(loop, user, 5)):
            assert space.contains(s.as_tensor())
            if k == 0:
                continue
            assert not s.notes.get("polish_error")
            u = space.normalize(s.as_tensor()).unsqueeze(0)
            ucb, inside = _ucb_by_hand(model, u)
            assert bool(inside[0]) or s.roi_fallback
            assert s.acquisition_value == pytest.approx(float(ucb[0]), rel=1e-9)


STUDY = f"""
[study]
name = "custom acquisition"
seed = 2
training_trials = 5
validation_trials = 1

[space]
type = "grid"

[[space.parameters]]
name = "speed"
lower = 0.5
upper = 1.5
num_values = 11
units = "m/s"

[[space.parameters]]
name = "cadence"
lower = 90
upper = 120
num_values = 7
units = "1/min"

[[categories]]
name = "bad"

[[categories]]
name = "ok"

[[categories]]
name = "good"

[model]
lengthscales = [0.3, 10.0]
thresholds = [-0.5, 0.5]

[acquisition]
name = "{PATH}"
roi_lambda = -0.45
subset_size = "all"

[acquisition.options]
beta = 2.0
"""


def test_a_stored_study_runs_the_custom_acquisition_and_resumes(tmp_path):
    db = tmp_path / "s.db"
    config = parse_study_toml(STUDY)
    assert config.acquisition == PATH and config.acquisition_options == {"beta": 2.0}
    StudyStore.create(db, config).close()
    with StudyStore.open(db) as store:
        session = StudySession(store)
        for label in (1, 2, 0):
            trial = session.next_trial()
            session.answer(label, "better" if trial.ask_preference else None)
        pending = session.next_trial()
        loop = session.loop
    assert pending.acquisition == PATH and pending.kind == "acquisition"
    ucb, inside = _ucb_by_hand(loop.model, loop.space.normalize(loop.space.candidates()), beta=2.0)
    best = int(torch.where(inside, ucb, torch.full_like(ucb, -math.inf)).argmax())
    assert pending.index == best
    with StudyStore.open(db) as store:
        again = StudySession(store).next_trial()
        assert again.resumed and again.action == pending.action
        assert not store.events("suggestion_mismatch")
        assert store.trials()[1].suggestion["acquisition"] == PATH


def test_roial_simulate_takes_a_module_path(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--trials", "5", "--grid", "8", "--acquisition", PATH, "--quiet", "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["acquisition"] == PATH
    # and as the installed command, with the tests on the import path
    env = dict(os.environ, PYTHONPATH=str(ROOT), ROIAL_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "roial_torch.cli", "simulate", "--trials", "3", "--grid", "6", "--acquisition", PATH,
         "--quiet", "--out", str(tmp_path / "sub")],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Acquisition: " + PATH in proc.stdout


def test_resolve_acquisition_refuses_what_cannot_work():
    model = _model()
    with pytest.raises(TypeError, match="not an instance"):
        resolve_acquisition(ROIUpperConfidenceBound(model))
    with pytest.raises(ValueError, match="set by the loop"):
        resolve_acquisition(ROIIntegratedVarianceReduction, options={"roi": RegionOfInterest(0.0)})
    with pytest.raises(ValueError, match="neither a built-in name"):
        resolve_acquisition("ucb")
    with pytest.raises(ValueError, match="cannot import module"):
        resolve_acquisition("no_such_module:Thing")
    with pytest.raises(ValueError, match="has no attribute"):
        resolve_acquisition("tests.extension_acquisitions:Nothing")
    with pytest.raises(ValueError, match="takes no options"):
        resolve_acquisition("roial", options={"beta": 1.0})
    with pytest.raises(TypeError, match="not a BoTorch AcquisitionFunction"):
        resolve_acquisition(dict)
    spec = resolve_acquisition(lambda m, ctx: "not an acquisition")
    with pytest.raises(TypeError, match="not a BoTorch AcquisitionFunction"):
        spec.build(model, AcquisitionContext())
    # the built-ins by name build the library's classes; the context's ROI reaches the one whose value needs it
    ctx = AcquisitionContext(previous_X=model.datapoints[:1], roi=RegionOfInterest(LAMBDA),
                             reference_points=model.datapoints)
    assert isinstance(resolve_acquisition("roial").build(model, ctx), ROIInformationGain)
    assert resolve_acquisition("roi-variance").build(model, ctx).roi == RegionOfInterest(LAMBDA)
    assert resolve_acquisition("roial").uses_roi and not resolve_acquisition("information-gain").uses_roi
    assert not resolve_acquisition("random").uses_roi and not resolve_acquisition("random").differentiable
    assert region_of_interest(model, model.datapoints, LAMBDA).dtype == torch.bool
