"""Synthetic utility landscapes, simulated participants, and simulated studies run with the loop."""

from roial_torch.simulation.landscapes import (
    GaussianBumpLandscape,
    GPPriorLandscape,
    Hartmann3Utility,
    Landscape,
    squared_exponential,
)
from roial_torch.simulation.users import PAPER_THRESHOLD_FRACTIONS, SimulatedUser, default_threshold_fractions
from roial_torch.simulation.runner import simulate

__all__ = [
    "GPPriorLandscape",
    "GaussianBumpLandscape",
    "Hartmann3Utility",
    "Landscape",
    "PAPER_THRESHOLD_FRACTIONS",
    "SimulatedUser",
    "default_threshold_fractions",
    "simulate",
    "squared_exponential",
]
