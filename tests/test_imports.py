"""Every module imports under ``python -OO`` (no docstring is used as data)."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import roial_torch


def test_every_module_imports_without_docstrings():
    modules = pkgutil.walk_packages(roial_torch.__path__, "roial_torch.")
    names = sorted(m.name for m in modules if not m.name.endswith(".__main__"))  # __main__ runs the CLI
    assert "roial_torch.cli.study" in names and "roial_torch.loop.strategy" in names
    code = "import importlib\nfor n in %r:\n    importlib.import_module(n)\n" % (names,)
    proc = subprocess.run([sys.executable, "-OO", "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_the_names_a_user_guesses_are_there():
    import torch

    import roial_torch.loop
    import roial_torch.models
    import roial_torch.presets
    from roial_torch import ROIAL, unit_grid

    assert ROIAL is roial_torch.loop.ROIAL and unit_grid is roial_torch.spaces.unit_grid
    for name in roial_torch.__all__:
        assert getattr(roial_torch, name) is not None, name
    assert set(roial_torch.__all__) <= set(dir(roial_torch))
    assert roial_torch.loop.HyperparameterPolicy is roial_torch.presets.HyperparameterPolicy
    assert roial_torch.loop.HYPERPARAMETER_POLICIES is roial_torch.presets.HYPERPARAMETER_POLICIES
    from botorch.sampling import SobolQMCNormalSampler

    model = roial_torch.models.OrdinalPreferenceGP(torch.rand(3, 2, dtype=torch.float64), [0, 1, 2], [0, 2, 4])
    fantasy = model.fantasize(torch.rand(1, 2, dtype=torch.float64), SobolQMCNormalSampler(torch.Size([2])))
    assert type(fantasy) is roial_torch.models.GaussianFantasyModel  # what fantasize returns, where it is guessed
    try:
        roial_torch.StudySession  # noqa: B018
    except AttributeError as err:
        assert "imported from its module" in str(err)
    else:  # pragma: no cover
        raise AssertionError("an unknown name of the package must raise AttributeError")


def test_importing_the_package_loads_no_torch():
    # roial --help, status and export answer without torch; `from roial_torch import ROIAL` loads it then
    code = ("import sys, roial_torch\nassert 'torch' not in sys.modules, 'torch loaded'\n"
            "from roial_torch import ROIAL\nassert 'torch' in sys.modules\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
