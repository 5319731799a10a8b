import copy
import json

import pytest

from roial_torch.spaces import paper_gait_space
from roial_torch.studies import EXAMPLE_STUDY_TOML, StudyConfig, StudyConfigError, load_study_file, parse_study_toml
from roial_torch.studies.study_file import tomllib


@pytest.fixture
def example_file(tmp_path):
    p = tmp_path / "exo.toml"
    p.write_text(EXAMPLE_STUDY_TOML, encoding="utf-8")
    return p


def test_example_study_file(example_file):
    c = load_study_file(example_file)
    assert c.name == "exoskeleton gait preferences"
    assert c.space == paper_gait_space() and c.space.size == 1750
    assert c.category_names == ("very bad", "bad", "neutral", "good")
    assert c.num_categories == 4
    assert c.categories[0][1].startswith("You feel unsafe")
    assert c.lengthscales == (0.02, 0.08, 1.0, 1.2)
    assert (c.outputscale, c.utility_noise) == (1.0, 1e-5)
    assert c.thresholds == (-0.5, 0.0, 0.5)
    assert (c.ordinal_noise, c.preference_noise, c.link) == (0.1, 0.015, "logit")
    assert (c.roi_lambda, c.subset_size) == (0.45, 500)
    assert (c.training_trials, c.validation_trials, c.total_trials) == (30, 10, 40)
    assert c.refit_every == 5 and c.seed == 0
    assert c.phase_of(29) == "training" and c.phase_of(30) == "validation"


def test_dict_and_json_round_trip(example_file):
    c = load_study_file(example_file)
    d = json.loads(json.dumps(c.to_dict()))
    assert StudyConfig.from_dict(d) == c
    # the dict layout is the TOML layout
    raw = tomllib.loads(EXAMPLE_STUDY_TOML)
    assert StudyConfig.from_dict(raw) == c
    c2 = StudyConfig(
        name="x", space=paper_gait_space(), categories=[("a", ""), ("b", ""), ("c", "")],
        lengthscales=[1, 1, 1, 1], subset_size="all",
    )
    assert c2.thresholds == (-0.5, 0.0) and c2.refit_every is None
    assert StudyConfig.from_dict(json.loads(json.dumps(c2.to_dict()))) == c2


def test_minimal_file_defaults(tmp_path):
    text = """
[study]
name = "minimal"
[space]
type = "box"
[[space.parameters]]
name = "stiffness"
lower = 10
upper = 50
units = "N/m"
[[categories]]
name = "bad"
[[categories]]
name = "ok"
[[categories]]
name = "good"
[model]
lengthscales = [8.0]
"""
    c = parse_study_toml(text)
    assert not c.space.is_finite
    assert c.thresholds == (-0.5, 0.0) and c.categories[1] == ("ok", "")
    assert (c.training_trials, c.validation_trials, c.subset_size, c.refit_every) == (30, 10, 500, None)


def _mutate(path, value):
    def f(d):
        *head, last = path
        for k in head:
            d = d[k]
        if value is KeyError:
            del d[last]
        else:
            d[last] = value
    return f


CASES = [
    (("study", "nme"), "x", "study.nme"),
    (("modle",), {}, "modle"),
    (("model", "lengthscale"), [1.0], "model.lengthscale"),
    (("study", "name"), KeyError, "study.name"),
    (("study", "name"), "", "study.name"),
    (("model", "lengthscales"), [0.02, 0.08, 1.0], "model.lengthscales"),
    (("model", "lengthscales"), [0.02, 0.08, 1.0, -1.2], "model.lengthscales"),
    (("model", "lengthscales"), KeyError, "model.lengthscales"),
    (("model", "thresholds"), [-0.5, 0.5, 0.0], "model.thresholds"),
    (("model", "thresholds"), [-0.5, 0.0], "model.thresholds"),
    (("model", "ordinal_noise"), 0.0, "model.ordinal_noise"),
    (("model", "preference_noise"), "0.015", "model.preference_noise"),
    (("model", "utility_noise"), -1e-5, "model.utility_noise"),
    (("model", "utility_noise"), 0.0, "model.utility_noise"),
    (("model", "outputscale"), True, "model.outputscale"),
    (("model", "link"), "logistic", "model.link"),
    (("model", "refit_every"), 0, "model.refit_every"),
    (("acquisition", "subset_size"), "some", "acquisition.subset_size"),
    (("acquisition", "subset_size"), 0, "acquisition.subset_size"),
    (("acquisition", "roi_lambda"), "high", "acquisition.roi_lambda"),
    (("acquisition", "lambda"), 0.45, "acquisition.lambda"),
    (("study", "training_trials"), 0, "study.training_trials"),
    (("study", "validation_trials"), -1, "study.validation_trials"),
    (("study", "seed"), 1.5, "study.seed"),
    (("categories",), [{"name": "only"}], "categories"),
    (("categories", 1, "name"), "very bad", "categories"),
    (("categories", 2, "desc"), "typo", "categories[2].desc"),
    (("categories", 2, "name"), KeyError, "categories[2].name"),
    (("space", "type"), "lattice", "space"),
    (("space", "type"), KeyError, "space.type"),
    (("space", "parameters", 0, "lower"), 0.5, "space"),
    (("space", "parameters", 1, "num_value"), 7, "space"),
]


@pytest.mark.parametrize("path, value, key", CASES, ids=[".".join(map(str, c[0])) + f"={c[1]!r}" for c in CASES])
def test_validation_errors_name_file_and_key(tmp_path, path, value, key):
    data = copy.deepcopy(tomllib.loads(EXAMPLE_STUDY_TOML))
    _mutate(path, value)(data)
    with pytest.raises(StudyConfigError) as e:
        StudyConfig.from_dict(data, path=tmp_path / "bad.toml")
    msg = str(e.value)
    assert str(tmp_path / "bad.toml") in msg
    assert f"key '{key}" in msg, msg
    assert e.value.key.startswith(key)
    assert isinstance(e.value, ValueError)


def test_space_error_is_explained(tmp_path):
    data = tomllib.loads(EXAMPLE_STUDY_TOML)
    data["space"]["parameters"][0]["lower"] = 0.5
    with pytest.raises(StudyConfigError, match=r"'step length'.*lower \(0.5\) must be < upper \(0.18\)"):
        StudyConfig.from_dict(data, path="exo.toml")


def test_invalid_toml_names_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[study\nname = 'x'\n")
    with pytest.raises(StudyConfigError, match="broken.toml: not valid TOML"):
        load_study_file(p)
    with pytest.raises(FileNotFoundError):
        load_study_file(tmp_path / "missing.toml")
