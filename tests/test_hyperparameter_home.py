"""The one home of the hyperparameters (roial_torch/hyperparameters.py): the table, its names, and
the reader and writer every other module calls."""

import math

import pytest
import torch

from roial_torch import hyperparameters as hp
from roial_torch.models import OrdinalPreferenceGP, load_hyperparameter_samples

D = torch.float64


def _model(**kw):
    g = torch.Generator().manual_seed(0)
    X = torch.rand(8, 2, generator=g, dtype=D)
    return OrdinalPreferenceGP(X, torch.arange(6), torch.tensor([0, 1, 2, 3, 4, 2]),
                               torch.tensor([[1, 0], [2, 1], [4, 3]]), **kw)


def _batched(model, K=3, with_kernel=True):
    g = torch.Generator().manual_seed(1)
    samples = {"ordinal_noise": 0.05 + torch.rand(K, 1, generator=g, dtype=D),
               "threshold_gaps": 0.2 + torch.rand(K, 3, generator=g, dtype=D),
               "preference_noise": 0.01 + torch.rand(K, 1, generator=g, dtype=D)}
    if with_kernel:
        samples["lengthscales"] = 0.1 + torch.rand(K, 2, generator=g, dtype=D)
    return load_hyperparameter_samples(model, samples), samples


# ---------------------------------------------------------------------------- the table
def test_the_table_and_the_derived_names():
    assert hp.HYPERPARAMETERS == tuple(h.name for h in hp.TABLE)
    assert len(set(hp.HYPERPARAMETERS)) == len(hp.HYPERPARAMETERS)
    assert all(h.owner in hp.OWNERS for h in hp.TABLE)
    assert hp.POSITIVE_HYPERPARAMETERS == ("ordinal_noise", "threshold_gaps", "preference_noise", "lengthscales",
                                           "utility_noise")
    assert hp.DEFAULT_LEARNED == ("ordinal_noise", "threshold_gaps", "preference_noise")
    assert hp.MODEL_LEARNABLE == hp.SAMPLED_BY_DEFAULT == hp.DEFAULT_LEARNED + ("lengthscales",)
    assert {"first_threshold", "outputscale"} == {h.name for h in hp.TABLE if h.gauge}
    assert set(hp.NOISE_SCALES) == {"ordinal_noise", "preference_noise"}
    assert set(hp.POPULATION_HYPERPARAMETERS) <= set(hp.HYPERPARAMETERS)


def test_the_old_names_are_the_homes():
    from roial_torch import presets, vocabulary
    from roial_torch.mlls import diagnostics, fitting, hyperparameter_posterior
    from roial_torch.models import fully_bayesian, hyperparameter_sites
    from roial_torch.loop import learning

    assert vocabulary.HYPERPARAMETERS is hp.HYPERPARAMETERS
    assert vocabulary.check_hyperparameters is hp.check_hyperparameters
    assert presets.DEFAULT_LEARNED is hp.DEFAULT_LEARNED and presets.MODEL_LEARNABLE is hp.MODEL_LEARNABLE
    assert hyperparameter_sites is hp.hyperparameter_sites
    assert fully_bayesian.POSITIVE_HYPERPARAMETERS is hp.POSITIVE_HYPERPARAMETERS
    assert fully_bayesian.positive_hyperparameter is hp.positive_parameter
    assert fully_bayesian.set_hyperparameters is hp.set_positive_values
    assert fitting.hyperparameter_parameters is hp.hyperparameter_parameters
    assert fitting.hyperparameter_values is hp.hyperparameter_values
    assert diagnostics.prior_entry is hp.prior_entry and diagnostics.prior_of is hp.prior_of
    assert diagnostics.learned_hyperparameters is hp.learned_hyperparameters
    assert hyperparameter_posterior.DEFAULT_NAMES is hp.SAMPLED_BY_DEFAULT
    assert learning.plain_values is hp.plain_values


def test_the_sites_of_a_default_model_are_the_tables():
    model = _model()
    sites = hp.hyperparameter_sites(model)
    assert tuple(sites) == hp.HYPERPARAMETERS
    present = hp.hyperparameter_parameters(model)
    assert tuple(present) == tuple(n for n in hp.HYPERPARAMETERS if n != "population_share")
    for h in hp.TABLE:
        site = sites[h.name]
        assert site.raw == h.raw and site.prior == h.prior
        if h.name in present:
            assert present[h.name] is getattr(site.module, h.raw)
            assert h.prior in site.module._priors, h.name
    assert present["lengthscales"] is model.covar_module.base_kernel.raw_lengthscale
    assert present["preference_noise"] is model.preference_likelihood.raw_noise
    assert present["utility_noise"] is model.raw_utility_noise
    assert hp.learned_hyperparameters(model) == list(hp.MODEL_LEARNABLE)


# ---------------------------------------------------------------------------- positive <-> raw
@pytest.mark.parametrize("name", hp.POSITIVE_HYPERPARAMETERS)
def test_positive_raw_positive_round_trip_against_the_constraint(name):
    model = _model()
    param, constraint = hp.positive_parameter(model, name)
    value = torch.linspace(0.3, 0.9, param.numel(), dtype=D)
    hp.set_positive_values(model, {name: value})
    torch.testing.assert_close(param.detach(), constraint.inverse_transform(value).reshape(param.shape))
    torch.testing.assert_close(constraint.transform(param.detach()).reshape(-1), value)
    torch.testing.assert_close(hp.positive_values(model, [name])[name], value)
    raw = hp.raw_values(model, [name])
    copy = hp.with_raw_values(_model(), raw)
    torch.testing.assert_close(hp.positive_values(copy, [name])[name], value)


@pytest.mark.parametrize("name", hp.POSITIVE_HYPERPARAMETERS)
def test_positive_raw_positive_round_trip_of_a_batched_model(name):
    fb, _ = _batched(_model())
    param, constraint = hp.positive_parameter(fb, name)
    K = fb.batch_shape.numel()
    value = torch.linspace(0.2, 1.1, param.numel(), dtype=D).reshape(K, -1)
    hp.set_positive_values(fb, {name: value})
    torch.testing.assert_close(constraint.transform(param.detach()).reshape(K, -1), value)
    torch.testing.assert_close(hp.positive_values(fb, [name])[name], value)


def test_a_batched_models_samples_come_back():
    fb, samples = _batched(_model())
    back = hp.positive_values(fb, samples)
    for name, value in samples.items():
        torch.testing.assert_close(back[name], value)
    shared, samples = _batched(_model(), with_kernel=False)  # the members share the kernel
    ls = hp.positive_values(shared, ["lengthscales"])["lengthscales"]
    assert ls.shape == (3, 2) and bool((ls == ls[:1]).all())


def test_log_space_round_trip_and_gradient():
    model = _model()
    names = ("ordinal_noise", "threshold_gaps", "lengthscales")
    space = hp.LogSpace.of(model, names)
    assert space.dim == 1 + 3 + 2 and space.names == names
    theta = torch.tensor([-2.0, -1.0, -0.5, 0.1, -1.2, 0.4], dtype=D)
    space.set(theta)
    torch.testing.assert_close(space.current(), theta)
    values = space.split(theta)
    torch.testing.assert_close(model.ordinal_likelihood.noise.detach().reshape(-1), values["ordinal_noise"])
    torch.testing.assert_close(model.covar_module.base_kernel.lengthscale.detach().reshape(-1),
                               values["lengthscales"])
    assert space.split(theta.expand(4, -1))["threshold_gaps"].shape == (4, 3)
    # the chain rule: d/dtheta of sum(exp(theta)) through the constraints is exp(theta)
    params = space.params
    total = sum(c.transform(p).sum() for _, p, c in space.slots)
    grads = torch.autograd.grad(total, params)
    torch.testing.assert_close(space.gradient(grads), theta.exp())


# ---------------------------------------------------------------------------- plain units
def test_plain_values_are_the_modules_own_attributes():
    model = _model()
    values = hp.hyperparameter_values(model)
    assert values["ordinal_noise"] == model.ordinal_likelihood.noise.item()
    assert values["thresholds"] == model.ordinal_likelihood.thresholds.detach().tolist()
    assert values["preference_noise"] == model.preference_likelihood.noise.item()
    assert values["utility_noise"] == model.utility_noise.item()
    assert values["lengthscales"] == model.covar_module.base_kernel.lengthscale.detach().reshape(-1).tolist()
    assert values["outputscale"] == model.covar_module.outputscale.item()
    assert "population_share" not in values
    plain = hp.plain_values(model)
    b = values["thresholds"]
    assert plain["threshold_gaps"] == pytest.approx([hi - lo for lo, hi in zip(b[:-1], b[1:])])


def test_plain_values_of_a_batched_model_are_the_members():
    fb, samples = _batched(_model())
    values = hp.hyperparameter_values(fb)
    assert values["ordinal_noise"] == fb.ordinal_likelihood.noise.detach().reshape(-1).tolist()
    assert values["thresholds"] == fb.ordinal_likelihood.thresholds.detach().reshape(3, -1).tolist()
    torch.testing.assert_close(torch.tensor(values["lengthscales"], dtype=D), samples["lengthscales"])
    assert len(values["utility_noise"]) == 3


# ---------------------------------------------------------------------------- errors
def test_clear_errors_name_the_hyperparameter():
    model = _model()
    with pytest.raises(ValueError, match="'nosie'"):
        hp.hyperparameter("nosie")
    with pytest.raises(ValueError, match="nosie"):
        hp.check_hyperparameters(["ordinal_noise", "nosie"])
    with pytest.raises(ValueError, match="'nosie'"):
        hp.prior_entry(model, "nosie")
    with pytest.raises(ValueError, match="'first_threshold' is not a positive hyperparameter"):
        hp.set_positive_values(model, {"first_threshold": 0.1})
    with pytest.raises(ValueError, match="threshold_gaps needs 3 positive value"):
        hp.set_positive_values(model, {"threshold_gaps": [0.1, 0.2]})
    with pytest.raises(ValueError, match="ordinal_noise needs 1 positive value"):
        hp.set_positive_values(model, {"ordinal_noise": -0.1})
    with pytest.raises(ValueError, match="ordinal_noise needs 1 positive value"):
        hp.set_positive_values(model, {"ordinal_noise": 0.0})
    with pytest.raises(ValueError, match="lengthscales needs a raw value of shape"):
        hp.set_raw_values(model, {"lengthscales": torch.zeros(3, dtype=D)})
    with pytest.raises(ValueError, match="'nosie'"):
        hp.set_raw_values(model, {"nosie": torch.zeros(1, dtype=D)})
    fb, _ = _batched(_model())
    with pytest.raises(ValueError, match="ordinal_noise needs 3 positive value"):
        hp.set_positive_values(fb, {"ordinal_noise": torch.ones(2, 1, dtype=D)})


def test_a_model_lacking_the_parameter_is_named():
    model = _model()
    with pytest.raises(ValueError, match="no 'population_share' hyperparameter"):
        hp.set_raw_values(model, {"population_share": torch.zeros(1, dtype=D)})
    del model.raw_utility_noise_constraint
    with pytest.raises(ValueError, match="no 'utility_noise' hyperparameter"):
        hp.positive_parameter(model, "utility_noise")
    assert hp.prior_entry(model, "population_share") is None


def test_the_module_loads_without_torch():
    import subprocess
    import sys

    code = ("import sys; import roial_torch.hyperparameters as h; "
            "assert 'torch' not in sys.modules, 'torch loaded'; print(len(h.TABLE))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(len(hp.TABLE))


def test_log_space_of_a_default_model_matches_the_posterior():
    from roial_torch.mlls.hyperparameter_posterior import LogHyperparameterPosterior

    model = _model()
    post = LogHyperparameterPosterior(model)
    theta = post.current()
    assert theta.numel() == post.dim
    torch.testing.assert_close(theta, hp.LogSpace.of(model, hp.SAMPLED_BY_DEFAULT).current())
    assert math.isfinite(post.log_prob(theta))


# ---------------------------------------------------------------------------- no second home
PACKAGE = __import__("pathlib").Path(hp.__file__).resolve().parent
HOME = PACKAGE / "hyperparameters.py"


def _strings(node):
    """The string constants of a literal collection, nested ones included (a dict: its keys)."""
    import ast

    items = node.keys if isinstance(node, ast.Dict) else getattr(node, "elts", [])
    for item in items:
        if isinstance(item, ast.Constant) and isinstance(item.value, str):
            yield item.value
        elif isinstance(item, (ast.Tuple, ast.List, ast.Set)):
            yield from _strings(item)


#: Words of the table besides the names: its owners, raw attributes and prior names.
RAW_WORDS = {h.raw for h in hp.TABLE} | {h.prior for h in hp.TABLE}
TABLE_WORDS = set(hp.OWNERS) | RAW_WORDS

#: Lists of *settings* that happen to be named as hyperparameters (a preset's, a simulated
#: user's): ``(file, line)`` -> why it is not a second home.
SETTINGS = {
    ("presets.py", 'for name in ("ordinal_noise", "preference_noise", "outputscale", "utility_noise"):'):
        "the preset's positive numbers, checked as settings",
    ("runner.py", 'for name in ("ordinal_noise", "preference_noise"):'): "a simulated study's noises, as floats",
    ("users.py", 'for name, c in (("ordinal_noise", ordinal_noise), ("preference_noise", preference_noise)):'):
        "a simulated user's noises, checked as settings",
}


def second_homes(source: str) -> list[int]:
    """The lines of ``source`` that hold hyperparameter knowledge of their own.

    A literal tuple, list, set or dict (its keys; nested tuples flattened) with two or more
    hyperparameter names (:data:`HYPERPARAMETERS`) and no other word but the table's (an owner,
    a raw attribute, a prior's name), or with a raw attribute or a prior's name among its words:
    a list or table of hyperparameters (a record that mixes them with other fields, a study's
    columns, is not one); or a raw value written through a
    constraint's ``inverse_transform`` other than a module's own setter
    (``obj.initialize(raw_x=obj.raw_x_constraint.inverse_transform(value))``) or a class's own
    ``self.inverse_transform`` (a constraint or a prior)."""
    import ast

    tree = ast.parse(source)
    own_setters = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "initialize":
            for kw in node.keywords:
                value = kw.value
                if (isinstance(value, ast.Call) and isinstance(value.func, ast.Attribute)
                        and isinstance(value.func.value, ast.Attribute)
                        and value.func.value.attr == f"{kw.arg}_constraint"
                        and ast.dump(value.func.value.value) == ast.dump(node.func.value)):
                    own_setters.add(id(value))
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "inverse_transform":
            receiver = node.func.value
            if id(node) not in own_setters and not (isinstance(receiver, ast.Name) and receiver.id == "self"):
                lines.append(node.lineno)
        elif isinstance(node, (ast.Tuple, ast.List, ast.Set, ast.Dict)):
            words = set(_strings(node))
            names = words & set(hp.HYPERPARAMETERS)
            if len(names) >= 2 and (words <= names | TABLE_WORDS or words & RAW_WORDS):
                lines.append(node.lineno)
    return sorted(set(lines))


def test_the_second_home_rule_catches_a_writer_and_a_name_list():
    writer = ("def _set(self, theta):\n"
              "    for (_, p, c), part in zip(self._slots, torch.split(theta, self.sizes)):\n"
              "        p.copy_(c.inverse_transform(part.exp()).reshape(p.shape))\n")
    assert second_homes(writer) == [3]
    assert second_homes('DEFAULT_NAMES = ("ordinal_noise", "threshold_gaps", "preference_noise")\n') == [1]
    assert second_homes('sizes = {"ordinal_noise": 1, "preference_noise": 1}\n') == [1]
    sites = ('_SITES = (("ordinal_noise", "participant_ordinal", "raw_noise"),\n'
             '          ("preference_noise", "participant_preference", "raw_noise"))\n')
    assert second_homes(sites) == [1]
    # a module's own setter, a class's own transform, one name, other words: allowed
    assert second_homes("self.initialize(raw_noise=self.raw_noise_constraint.inverse_transform(value))\n") == []
    assert second_homes("m.initialize(raw_share=m.raw_share_constraint.inverse_transform(value))\n") == []
    assert second_homes("x = self.inverse_transform(self.loc)\n") == []
    assert second_homes('names = ("ordinal_noise",)\nkinds = ("ordinal", "preference")\n') == []
    assert second_homes('columns = ("strategy", "ordinal_noise", "preference_noise")\n') == []  # a record's fields
    # another module's constraint in a setter is a second writer
    assert second_homes("m.initialize(raw_share=other.raw_share_constraint.inverse_transform(value))\n") == [1]


@pytest.mark.parametrize("path", sorted(p for p in PACKAGE.rglob("*.py") if p != HOME),
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_second_home_of_hyperparameter_knowledge(path):
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    hits = [f"{path.name}:{i}: {lines[i - 1].strip()}" for i in second_homes(text)
            if (path.name, lines[i - 1].strip()) not in SETTINGS]
    assert not hits, ("hyperparameter names or a raw writer outside roial_torch/hyperparameters.py (use its "
                      "table and functions):\n" + "\n".join(hits))
