"""A user-defined benchmark, loaded by name in the tests: ``"tests.extension_benchmarks:TINY"``."""

from roial_torch.presets import PAPER_SIMULATION
from roial_torch.simulation import Benchmark, GaussianBumpLandscape
from roial_torch.spaces import unit_grid

#: Three Gaussian bumps on 25 points of [0, 1], every action scored: a sweep of it takes seconds.
TINY = Benchmark(
    "tiny-bump",
    unit_grid(1, 25),
    lambda k: GaussianBumpLandscape((0.2 + 0.3 * k,), width=0.2),
    PAPER_SIMULATION.replace(subset_size="all"),
    num_functions=3,
    description="three Gaussian bumps on 25 points (tests)",
)


def make_tiny() -> Benchmark:
    """The same benchmark from a function (a sweep file may name either)."""
    return TINY
