"""Synthetic utility landscapes and simulated participants (no model dependency)."""

from roial_torch.simulation.landscapes import (
    GaussianBumpLandscape,
    GPPriorLandscape,
    Hartmann3Utility,
    Landscape,
    squared_exponential,
)
from roial_torch.simulation.users import PAPER_THRESHOLD_FRACTIONS, SimulatedUser, default_threshold_fractions

__all__ = [
    "GPPriorLandscape",
    "GaussianBumpLandscape",
    "Hartmann3Utility",
    "Landscape",
    "PAPER_THRESHOLD_FRACTIONS",
    "SimulatedUser",
    "default_threshold_fractions",
    "squared_exponential",
]
