"""roial_torch: Region of Interest Active Learning on PyTorch, GPyTorch and BoTorch.

The names a user reaches for first can be imported from the package itself::

    from roial_torch import ROIAL, unit_grid, noise_report

Each is the object of its module (``roial_torch.ROIAL is roial_torch.loop.ROIAL``); everything
else is imported from its module (``roial_torch.loop``, ``roial_torch.likelihoods``,
``roial_torch.studies`` ...). Importing the package itself loads nothing heavy, so that the
``roial`` command's ``--help``, ``status`` and ``export`` answer without torch: the names of
:data:`__all__` are imported from their modules when first used (PEP 562 ``__getattr__``; the
one exception to the eager imports of the subpackages, and only for this reason). In the
package's layers (``docs/architecture.md``) this file sits with the loop: it imports the loop
and what lies below it, and only the studies, the server and the command line import it (for
:data:`__version__`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:  # for type checkers and readers; at run time __getattr__ imports them
    from roial_torch.loop import ROIAL, GenerationStrategy, RefitPolicy
    from roial_torch.mlls import fit_hyperparameters, noise_report, sample_hyperparameters
    from roial_torch.models import FullyBayesianOrdinalPreferenceGP, OrdinalPreferenceGP
    from roial_torch.presets import DEFAULT, HyperparameterPolicy, Preset, get_preset
    from roial_torch.spaces import BoxSpace, FiniteSpace, GridSpace, Parameter, paper_gait_space, unit_grid

#: Each name importable from the package -> the module that holds it.
_EXPORTS: dict[str, str] = {
    "ROIAL": "roial_torch.loop",
    "GenerationStrategy": "roial_torch.loop",
    "RefitPolicy": "roial_torch.loop",
    "HyperparameterPolicy": "roial_torch.presets",
    "Preset": "roial_torch.presets",
    "DEFAULT": "roial_torch.presets",
    "get_preset": "roial_torch.presets",
    "OrdinalPreferenceGP": "roial_torch.models",
    "FullyBayesianOrdinalPreferenceGP": "roial_torch.models",
    "fit_hyperparameters": "roial_torch.mlls",
    "sample_hyperparameters": "roial_torch.mlls",
    "noise_report": "roial_torch.mlls",
    "Parameter": "roial_torch.spaces",
    "GridSpace": "roial_torch.spaces",
    "BoxSpace": "roial_torch.spaces",
    "FiniteSpace": "roial_torch.spaces",
    "unit_grid": "roial_torch.spaces",
    "paper_gait_space": "roial_torch.spaces",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    """The object ``name`` of :data:`__all__`, imported from its module on first use."""
    # one explicit import per module, so that tests/test_structure.py reads every edge
    module = _EXPORTS.get(name)
    if module == "roial_torch.loop":
        from roial_torch import loop as found
    elif module == "roial_torch.presets":
        from roial_torch import presets as found
    elif module == "roial_torch.models":
        from roial_torch import models as found
    elif module == "roial_torch.mlls":
        from roial_torch import mlls as found
    elif module == "roial_torch.spaces":
        from roial_torch import spaces as found
    else:
        raise AttributeError(
            f"module 'roial_torch' has no attribute {name!r}; the package itself holds {sorted(__all__)}, "
            "everything else is imported from its module (roial_torch.loop, roial_torch.models, ...)."
        )
    value = getattr(found, name)
    globals()[name] = value  # found once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
