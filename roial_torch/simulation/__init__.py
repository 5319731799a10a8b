"""Synthetic landscapes, simulated participants, benchmarks, metrics, simulated studies and sweeps."""

from roial_torch.simulation.landscapes import (
    GaussianBumpLandscape,
    GPPriorLandscape,
    Hartmann3Utility,
    Landscape,
    squared_exponential,
)
from roial_torch.simulation.users import PAPER_THRESHOLD_FRACTIONS, SimulatedUser, default_threshold_fractions
from roial_torch.simulation.benchmarks import BENCHMARKS, Benchmark, get_benchmark, register_benchmark
from roial_torch.simulation.metrics import evaluate
from roial_torch.simulation.runner import SimulatedStudy, run_study, run_trials, simulate

__all__ = [
    "BENCHMARKS",
    "Benchmark",
    "GPPriorLandscape",
    "GaussianBumpLandscape",
    "Hartmann3Utility",
    "Landscape",
    "PAPER_THRESHOLD_FRACTIONS",
    "SimulatedStudy",
    "SimulatedUser",
    "default_threshold_fractions",
    "evaluate",
    "get_benchmark",
    "register_benchmark",
    "run_study",
    "run_trials",
    "simulate",
    "squared_exponential",
]
