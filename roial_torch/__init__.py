"""roial_torch: Region of Interest Active Learning on PyTorch, GPyTorch and BoTorch.

Importing the package loads nothing heavy, so that the ``roial`` command's ``--help``,
``status`` and ``export`` answer without torch; import what you need from its modules
(``roial_torch.loop``, ``roial_torch.likelihoods``, ``roial_torch.studies`` ...).
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
