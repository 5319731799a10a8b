"""roial_torch: Region of Interest Active Learning on PyTorch, GPyTorch and BoTorch."""

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood

__version__ = "0.1.0"

__all__ = ["OrdinalLikelihood", "PreferenceLikelihood", "__version__"]
