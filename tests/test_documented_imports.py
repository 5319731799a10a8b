"""Every name the README and docs/architecture.md say a module holds can be imported from it.

Three kinds of claims are read from the two pages:

- ``from roial_torch.X import a, b`` lines (in code blocks, parenthesised or not);
- dotted references in backticks, ```roial_torch.X.name``` (a module, or a name of one);
- the module tables: a backticked name in the README row of ```roial_torch.X``` or in the
  architecture row of ```X/y.py``` is a claim that the module holds it, when it is a class or
  constant (``CamelCase``, ``UPPER_CASE``) or written as a call (``name(...)``).

Some names in the tables are methods, arguments or another library's names; :data:`ELSEWHERE`
says where each one lives, and the test checks that it lives there.
"""

from __future__ import annotations

import importlib
import keyword
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ("README.md", "docs/architecture.md")

#: Names a table row shows that are not attributes of the row's module: where each one is.
ELSEWHERE = {
    "posterior": "roial_torch.models.OrdinalPreferenceGP.posterior",
    "predict": "roial_torch.models.OrdinalPreferenceGP.predict",
    "condition_on_feedback": "roial_torch.models.OrdinalPreferenceGP.condition_on_feedback",
    "Model": "botorch.models.model.Model",
    "GaussianMixturePosterior": "botorch.posteriors.fully_bayesian.GaussianMixturePosterior",
    "suggest": "roial_torch.loop.ROIAL.suggest",
    "observe": "roial_torch.loop.ROIAL.observe",
    "candidates_at": "roial_torch.spaces.GridSpace.candidates_at",
    "roial_strategy": "roial_torch.loop.roial_strategy",
    "soft": "roial_torch.acquisition.RegionOfInterest.soft",
    "hard": "roial_torch.acquisition.RegionOfInterest.hard",
    "answer": "roial_torch.studies.session.StudySession.answer",
    "ModelFittingError": "botorch.exceptions.errors.ModelFittingError",
    "DEFAULT": "roial_torch.presets.DEFAULT",
}


def _resolve(dotted: str) -> object:
    """The object at ``dotted``: the longest importable module prefix, then attributes."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)  # AttributeError: the name is not there
        return obj
    raise ImportError(dotted)


def _names(listed: str) -> list[str]:
    return [n.split(" as ")[0].strip() for n in listed.strip().strip("()").replace("\n", " ").split(",") if n.strip()]


def _claim(token: str) -> str | None:
    """The name a table's backticked token claims, or ``None`` for an argument, field or path."""
    match = re.fullmatch(r"([A-Za-z_]\w*)(\(.*\))?", token, re.S)
    if not match:
        return None
    name, call = match.groups()
    if keyword.iskeyword(name):
        return None
    if call is not None or name[0].isupper():
        return name
    return None


def documented_names() -> list[tuple[str, str, str]]:
    """``(page, module, name)`` for every claim of the two pages (``name`` empty: the module itself)."""
    claims = []
    for page in DOCS:
        text = (ROOT / page).read_text()
        for m in re.finditer(r"^\s*from\s+(roial_torch[\w.]*)\s+import\s+(\([^)]*\)|[^\n]+)", text, re.M):
            claims += [(page, m.group(1), n) for n in _names(m.group(2))]
        for m in re.finditer(r"`(roial_torch(?:\.\w+)+)", text):
            claims.append((page, m.group(1), ""))
        rows = [(m.group(1), m.group(2)) for m in re.finditer(r"^\| `(roial_torch[\w.]*)` \| (.*) \|$", text, re.M)]
        rows += [
            ("roial_torch." + m.group(1).replace("/", "."), m.group(2))
            for m in re.finditer(r"^\| `([\w/]+)\.py` \| (.*) \|$", text, re.M)
        ]
        for module, cell in rows:
            for token in re.findall(r"`([^`]+)`", cell):
                name = _claim(token)
                if name is not None:
                    claims.append((page, module, name))
    return sorted(set(claims))


CLAIMS = documented_names()


def test_the_pages_are_read():
    modules = {(page, module) for page, module, _ in CLAIMS}
    assert ("README.md", "roial_torch.mlls") in modules and ("docs/architecture.md", "roial_torch.mlls.noise") in modules
    assert ("README.md", "roial_torch.mlls", "sample_hyperparameters") in CLAIMS
    assert ("README.md", "roial_torch.models", "OrdinalPreferenceGP") in CLAIMS  # a from-import line
    assert len(CLAIMS) > 100


@pytest.mark.parametrize("page, module, name", CLAIMS, ids=[f"{p}:{m}:{n}" for p, m, n in CLAIMS])
def test_every_documented_name_imports_from_its_module(page, module, name):
    if not name:
        _resolve(module)
        return
    owner = _resolve(module)
    if hasattr(owner, name) or _is_submodule(module, name):
        return
    assert name in ELSEWHERE, f"{page} lists {name} under {module}, which does not hold it"
    _resolve(ELSEWHERE[name])


def _is_submodule(module: str, name: str) -> bool:
    try:
        importlib.import_module(f"{module}.{name}")
    except ImportError:
        return False
    return True


def test_the_documented_mlls_names_import_as_written():
    from roial_torch.mlls import LaplaceMarginalLogLikelihood, fit_hyperparameters, noise_report, sample_hyperparameters
    from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters as original

    assert sample_hyperparameters is original
    assert callable(LaplaceMarginalLogLikelihood) and callable(fit_hyperparameters) and callable(noise_report)


def test_every_exception_is_still_named_by_the_pages():
    named = {name for _, _, name in CLAIMS}
    assert set(ELSEWHERE) <= named, f"no longer in the pages: {sorted(set(ELSEWHERE) - named)}"
