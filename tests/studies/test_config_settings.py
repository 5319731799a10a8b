"""A study's configuration holds every setting of its Preset, and a study file keeps them all."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from roial_torch.presets import PAPER_EXOSKELETON, HyperparameterPolicy, Preset, RefitPolicy
from roial_torch.spaces import GridSpace, Parameter
from roial_torch.studies import EXAMPLE_STUDY_TOML, StudyConfig, StudyConfigError, StudyStore, parse_study_toml

SPACE = GridSpace([Parameter("stiffness", 10.0, 50.0, num_values=5, units="N/m"), Parameter("delay", 0.0, 1.0, num_values=3)])

#: A value other than PAPER_EXOSKELETON's for every setting (every Preset field but its name and
#: description). A field added to Preset needs a value here: the test then checks that a study
#: keeps it.
CHANGED = {
    "thresholds": (-0.3, 0.4),
    "ordinal_noise": 0.2,
    "preference_noise": 0.03,
    "link": "probit",
    "lengthscales": (12.0, 0.7),
    "outputscale": 2.0,
    "utility_noise": 1e-3,
    "roi_lambda": -0.2,
    "subset_size": 7,
    "categories": (("low", "too soft"), ("mid", "fine"), ("high", "too stiff")),
    "training_trials": 12,
    "validation_trials": 3,
    "acquisition": "roi-uncertainty",
    "refit": RefitPolicy(every=3, start_after=6, learn=("ordinal_noise", "threshold_gaps"),
                         fit_options={"max_attempts": 2}),
    # a refit policy excludes a learning hyperparameter policy: a custom non-learning one here,
    # a learning one in test_a_learning_hyperparameter_policy_round_trips
    "hyperparameters": HyperparameterPolicy(mode="fixed", every=7, num_samples=3),
}
SETTINGS = [f.name for f in dataclasses.fields(Preset) if f.name not in ("name", "description")]


def toml(data: dict) -> str:
    """The TOML text of a study configuration's dict (top-level tables as inline tables; ``None``
    is left out, as TOML has no null)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (int, float)):
            assert math.isfinite(v)
            return repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items() if x is not None) + "}"
        raise TypeError(v)

    return "\n".join(f"{k} = {value(v)}" for k, v in data.items() if v is not None) + "\n"


def test_every_setting_has_a_changed_value():
    assert sorted(CHANGED) == sorted(SETTINGS), "give CHANGED a value for every setting of a study"
    for name, v in CHANGED.items():
        assert getattr(PAPER_EXOSKELETON, name) != v, name


def test_every_preset_field_round_trips_through_a_study_file_and_a_study_store(tmp_path):
    preset = PAPER_EXOSKELETON.replace(**CHANGED)
    config = StudyConfig.from_settings("round trip", SPACE, preset, seed=9)
    for name in SETTINGS:
        assert getattr(config.settings, name) == getattr(preset, name), name
        assert getattr(config, name) == getattr(preset, name), name
    assert config.seed == 9 and config.name == "round trip"
    again = StudyConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert again == config
    from_file = parse_study_toml(toml(config.to_dict()))
    assert from_file == config
    assert from_file.settings.refit == CHANGED["refit"]
    with StudyStore.create(tmp_path / "s.db", config) as store:
        pass
    with StudyStore.open(tmp_path / "s.db", writable=False) as store:
        assert store.config == config


def test_the_keywords_are_the_presets_fields():
    config = StudyConfig("k", SPACE, CHANGED["categories"], (12.0, 0.7), **{
        k: v for k, v in CHANGED.items() if k not in ("categories", "lengthscales")
    })
    assert config.settings == PAPER_EXOSKELETON.replace(
        **CHANGED, name="study", description="The settings of study 'k'."
    )
    with pytest.raises(TypeError, match=r"unknown setting\(s\) \['description', 'roi'\]"):
        StudyConfig("k", SPACE, CHANGED["categories"], (12.0, 0.7), roi=0.1, description="x")


REFIT_TOML = EXAMPLE_STUDY_TOML.replace(
    "refit_every = 5                          # refit hyperparameters every k trials; omit for never\n", ""
) + "\n[model.refit]\nevery = 4\nstart_after = 8\nlearn = [\"ordinal_noise\"]\n[model.refit.fit_options]\nmax_attempts = 3\n"


def test_a_study_file_takes_the_whole_refit_policy_as_a_table():
    assert "\nrefit_every" not in REFIT_TOML
    c = parse_study_toml(REFIT_TOML)
    assert c.settings.refit == RefitPolicy(every=4, start_after=8, learn=("ordinal_noise",),
                                           fit_options={"max_attempts": 3})
    assert c.refit_every == 4
    assert parse_study_toml(EXAMPLE_STUDY_TOML).settings.refit == RefitPolicy(every=5)  # the short form


@pytest.mark.parametrize(
    "text, key, problem",
    [
        (REFIT_TOML.replace("every = 4", "every = 0"), "model.refit.every", "must be a positive integer"),
        (REFIT_TOML.replace("start_after = 8", "start_after = -1"), "model.refit.start_after", "non-negative"),
        (REFIT_TOML.replace("start_after = 8", "start_after = 8\nstart = 1"), "model.refit", "unknown key(s) ['start']"),
        (REFIT_TOML.replace('learn = ["ordinal_noise"]', 'learn = ["noise"]'), "model.refit.learn", "unknown"),
        (REFIT_TOML.replace("[model]\n", "[model]\nrefit_every = 2\n"), "model.refit_every", "not both"),
    ],
)
def test_refit_errors_name_their_key(text, key, problem):
    with pytest.raises(StudyConfigError) as err:
        parse_study_toml(text)
    assert err.value.key == key and problem in err.value.problem, str(err.value)


@pytest.mark.parametrize("policy", ["posterior", HyperparameterPolicy(mode="map", every=4, learn=("ordinal_noise",))])
def test_a_learning_hyperparameter_policy_round_trips(tmp_path, policy):
    preset = PAPER_EXOSKELETON.replace(hyperparameters=policy, lengthscales=(12.0, 0.7))
    config = StudyConfig.from_settings("learning", SPACE, preset, seed=2)
    assert config.settings.policy == preset.policy and preset.policy.learns
    assert parse_study_toml(toml(config.to_dict())) == config
    assert StudyConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    with StudyStore.create(tmp_path / "s.db", config) as store:
        pass
    with StudyStore.open(tmp_path / "s.db", writable=False) as store:
        assert store.config.settings.policy == preset.policy
