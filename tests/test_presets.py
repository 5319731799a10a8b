"""Named presets: the defaults of every entry point come from them."""

from __future__ import annotations

import pytest

from roial_torch.loop import ROIAL
from roial_torch.models.ordinal_preference_gp import DEFAULT_ORDINAL_NOISE, DEFAULT_THRESHOLDS
from roial_torch.presets import DEFAULT, PAPER_EXOSKELETON, PAPER_SIMULATION, PRESETS, get_preset
from roial_torch.spaces import paper_gait_space, unit_grid
from roial_torch.studies import StudyConfig


def test_the_papers_numbers():
    # method.md: 3-D simulation and exoskeleton settings
    assert PAPER_SIMULATION.thresholds == pytest.approx((-0.5, -0.1, 0.3, 0.7))
    assert (PAPER_SIMULATION.lengthscales, PAPER_SIMULATION.utility_noise, PAPER_SIMULATION.roi_lambda,
            PAPER_SIMULATION.subset_size, PAPER_SIMULATION.preference_noise) == (0.15, 0.01, -0.45, 500, 0.02)
    assert PAPER_EXOSKELETON.thresholds == (-0.5, 0.0, 0.5) and PAPER_EXOSKELETON.roi_lambda == 0.45
    assert PAPER_EXOSKELETON.lengthscales == (0.02, 0.08, 1.0, 1.2) and PAPER_EXOSKELETON.utility_noise == 1e-5
    assert PAPER_EXOSKELETON.category_names == ("very bad", "bad", "neutral", "good")
    assert (PAPER_EXOSKELETON.training_trials, PAPER_EXOSKELETON.validation_trials) == (30, 10)
    assert set(PRESETS) == {"roial", "paper-simulation", "paper-exoskeleton"}
    assert get_preset(None) is DEFAULT and get_preset("paper-simulation") is PAPER_SIMULATION


def test_entry_points_take_their_defaults_from_presets():
    loop = ROIAL(unit_grid(2, 5))
    assert loop.settings == DEFAULT and loop.roi_lambda == DEFAULT.roi_lambda
    assert DEFAULT_THRESHOLDS == DEFAULT.thresholds and DEFAULT_ORDINAL_NOISE == DEFAULT.ordinal_noise
    config = StudyConfig(name="s", space=unit_grid(1, 5), categories=[("a", ""), ("b", "")], lengthscales=(0.2,))
    for key in ("utility_noise", "ordinal_noise", "preference_noise", "roi_lambda", "subset_size", "link",
                "training_trials", "validation_trials"):
        assert getattr(config, key) == getattr(PAPER_EXOSKELETON, key), key
    exo = ROIAL(paper_gait_space(), preset="paper-exoskeleton")
    assert exo.category_names == PAPER_EXOSKELETON.category_names and exo.training_trials == 30
    lengthscale = exo._setup.covar_module.base_kernel.lengthscale.detach().reshape(-1).tolist()
    assert lengthscale == pytest.approx([0.02 / 0.09, 0.08 / 0.3, 1.0 / 4.0, 1.2 / 4.0])


def test_settings_are_validated_by_name():
    with pytest.raises(TypeError, match="unknown setting.*roi_lamda"):
        ROIAL(unit_grid(1, 5), roi_lamda=0.1)
    with pytest.raises(TypeError, match="refit=RefitPolicy"):
        ROIAL(unit_grid(1, 5), refit_every=3)
    with pytest.raises(TypeError, match=r"unknown setting.*'method'"):
        ROIAL(unit_grid(1, 5), method="random")
    for bad, message in (
        (dict(lengthscales=float("inf")), "lengthscales must be finite"), (dict(utility_noise=0.0), "utility_noise"),
        (dict(thresholds=(0.5, 0.1)), "strictly increasing"), (dict(subset_size=0), "subset_size"),
        (dict(validation_trials=-1), "validation_trials"), (dict(training_trials=0), "training_trials"),
        (dict(link="cauchit"), "link must be one of"), (dict(roi_lambda=float("nan")), "roi_lambda"),
    ):
        with pytest.raises(ValueError, match=message):
            ROIAL(unit_grid(1, 5), **bad)
    with pytest.raises(TypeError, match="seed must be an integer"):
        ROIAL(unit_grid(1, 5), seed=1.5)
    with pytest.raises(ValueError, match="unknown preset"):
        ROIAL(unit_grid(1, 5), preset="paper")
    with pytest.raises(ValueError, match="lengthscales needs 2 values"):
        ROIAL(unit_grid(2, 5), lengthscales=(0.1, 0.2, 0.3))
    assert ROIAL(unit_grid(1, 5), feedback="ordinal").feedback == ("ordinal",)


def test_a_preset_carries_the_loops_acquisition_and_refit_policy():
    from roial_torch.loop import RefitPolicy

    policy = RefitPolicy(every=5, start_after=30, learn=("ordinal_noise", "threshold_gaps"))
    learning = PAPER_SIMULATION.replace(name="learning", acquisition="roi-variance", refit=policy)
    assert learning.refit == policy and learning.refit.learn == ("ordinal_noise", "threshold_gaps")
    assert learning.to_dict()["refit"] == {
        "every": 5, "start_after": 30, "learn": ["ordinal_noise", "threshold_gaps"], "fit_options": {},
    }
    # the fields as a mapping (a sweep or study file's table) give the same policy
    as_table = PAPER_SIMULATION.replace(
        name="learning", acquisition="roi-variance",
        refit={"every": 5, "start_after": 30, "learn": ["ordinal_noise", "threshold_gaps"]},
    )
    assert as_table == learning and hash(as_table) == hash(learning)
    loop = ROIAL(unit_grid(2, 5), preset=learning)
    assert loop.refit_policy == policy
    assert [s.spec.name for s in loop.strategy.steps[1:]] == ["roi-variance"]
    # explicit arguments win: refit=None is never, an explicit policy or acquisition replaces the preset's
    assert ROIAL(unit_grid(2, 5), preset=learning, refit=None).refit_policy is None
    other = RefitPolicy(every=2)
    assert ROIAL(unit_grid(2, 5), preset=learning, refit=other).refit_policy is other
    assert ROIAL(unit_grid(2, 5), preset=learning, acquisition="random").strategy.steps[1].spec.name == "random"
    for preset in (PAPER_SIMULATION, PAPER_EXOSKELETON):  # the paper's method, exactly
        assert preset.acquisition == "roial" and preset.refit is None
    for bad, message in (
        (dict(acquisition="ucb"), "acquisition must be one of"), (dict(refit={"every": 0}), "every must be"),
        (dict(refit={"every": 5, "start_after": -1}), "start_after must be"),
        (dict(refit={"every": 5, "learn": ("colour",)}), r"unknown hyperparameter\(s\) \['colour'\]"),
        (dict(refit={"start_after": 5}), "must be a table with every"),
        (dict(refit=5), "refit must be a RefitPolicy"),
    ):
        with pytest.raises(ValueError, match=message):
            PAPER_SIMULATION.replace(**bad)
    with pytest.raises(TypeError, match="refit=RefitPolicy"):
        ROIAL(unit_grid(1, 5), refit_learn=("ordinal_noise",))
    with pytest.raises(TypeError, match="'preset'"):
        ROIAL(unit_grid(1, 5), refit="never")


def test_setting_errors_name_the_setting():
    from roial_torch.checks import SettingError

    for bad, setting in (
        (dict(ordinal_noise=True), "ordinal_noise"), (dict(outputscale=float("inf")), "outputscale"),
        (dict(subset_size=2.0), "subset_size"), (dict(training_trials=True), "training_trials"),
        (dict(thresholds="ab"), "thresholds"), (dict(roi_lambda="none"), "roi_lambda"),
    ):
        with pytest.raises(SettingError) as err:
            PAPER_SIMULATION.replace(**bad)
        assert err.value.setting == setting and str(err.value).startswith(f"{setting} must be")
    assert PAPER_SIMULATION.replace(roi_lambda=None).roi_lambda is None  # "no ROI" is None


def test_settings_of_several_numbers_take_lists_tuples_arrays_and_tensors():
    import numpy as np
    import torch

    space = unit_grid(2, 5)
    thresholds = np.cumsum([-0.5, 0.4, 0.4, 0.4])
    reference = ROIAL(space, thresholds=tuple(thresholds.tolist()), lengthscales=(0.2, 0.3))
    X = torch.rand(4, 2, dtype=torch.float64)
    for b, ls in (
        (thresholds, np.array([0.2, 0.3])), (torch.tensor(thresholds), torch.tensor([0.2, 0.3], dtype=torch.float64)),
        (list(thresholds), [np.float64(0.2), np.float64(0.3)]),
    ):
        loop = ROIAL(space, thresholds=b, lengthscales=ls)
        assert loop.settings == reference.settings
        assert loop.settings.thresholds == tuple(thresholds.tolist())  # the numbers given, as floats
        torch.testing.assert_close(loop._setup.ordinal_likelihood.thresholds, reference._setup.ordinal_likelihood.thresholds)
        torch.testing.assert_close(
            loop._setup.covar_module.base_kernel.lengthscale, reference._setup.covar_module.base_kernel.lengthscale
        )
    preset = PAPER_SIMULATION.replace(thresholds=np.array([-0.5, 0.0, 0.5]), lengthscales=np.float32(0.25))
    assert preset.thresholds == (-0.5, 0.0, 0.5) and preset.lengthscales == 0.25
    assert preset.replace(ordinal_noise=torch.tensor(0.2)).ordinal_noise == pytest.approx(0.2)
    config = StudyConfig(
        name="s", space=space, categories=[("a", ""), ("b", ""), ("c", "")],
        lengthscales=np.array([0.2, 0.3]), thresholds=torch.tensor([-0.5, 0.5]),
    )
    assert config.settings.lengthscales == (0.2, 0.3) and config.settings.thresholds == (-0.5, 0.5)


def test_several_numbers_that_are_not_numbers_are_refused_by_name():
    import numpy as np

    from roial_torch.checks import SettingError
    from roial_torch.studies import StudyConfigError

    with pytest.raises(SettingError, match=r"^thresholds must be one flat list of finite numbers \(a list, tuple, array or "
                                           r"tensor of 1 dimension\), got 2 dimensions, shape \(2, 2\): array\(\[\[") as err:
        ROIAL(unit_grid(2, 5), thresholds=np.zeros((2, 2)))
    assert err.value.setting == "thresholds"
    with pytest.raises(SettingError, match="^lengthscales must be finite numbers > 0"):
        ROIAL(unit_grid(2, 5), lengthscales=np.array([0.2, -0.3]))
    with pytest.raises(StudyConfigError, match="model.lengthscales"):
        StudyConfig(name="s", space=unit_grid(2, 5), categories=[("a", ""), ("b", "")], lengthscales="ab")
    with pytest.raises(StudyConfigError, match="model.thresholds.*strictly increasing"):
        StudyConfig(name="s", space=unit_grid(2, 5), categories=[("a", ""), ("b", ""), ("c", "")],
                    lengthscales=[0.2, 0.2], thresholds=np.array([0.5, -0.5]))
