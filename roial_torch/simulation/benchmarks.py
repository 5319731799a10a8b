r"""Named, seeded simulation benchmarks: the same function ``k`` on every machine.

A :class:`Benchmark` is an action space, a family of true utilities indexed by an integer
``k`` (function ``k`` is a fixed function: a GP-prior draw seeded from the benchmark's name
and ``k``), the simulated user's defaults and the loop's settings. Built in
(:data:`BENCHMARKS`):

==================  ===========================================================================
name                what it is
==================  ===========================================================================
``paper-3d``        the paper's 3-D synthetic functions: GP-prior draws (squared exponential,
                    lengthscale 0.15, outputscale 1) on the 20 x 20 x 20 grid of the unit
                    cube; :data:`~roial_torch.presets.PAPER_SIMULATION` settings (lambda -0.45,
                    M = 500); users with 5 categories, thresholds at the paper's fractions of
                    the function's range on the grid, ``c_o = 0.1``, ``c_p = 0.02``
``hartmann3``       the negated Hartmann3 function (:class:`~roial_torch.simulation.Hartmann3Utility`)
                    on the same grid and settings; one function (repeat it with seeds)
``illustration-1d`` the paper's 1-D illustration: GP-prior draws, lengthscale 0.15, on 200
                    points of ``[0, 1]``, every action scored, lambda = 0.5 (its Fig. 1)
==================  ===========================================================================

Your own: construct a :class:`Benchmark` (any callable ``k -> utility on the unit cube`` as
``landscape``) and name it ``"package.module:attr"`` in a sweep file (the attribute is the
benchmark or a function of no argument returning one), or :func:`register_benchmark` it for
the current process.

The true thresholds of a user are at the fractions
:data:`~roial_torch.simulation.PAPER_THRESHOLD_FRACTIONS` of the function's range over the
benchmark's evaluation actions (:meth:`Benchmark.evaluation_actions`: every action of a finite
space, else :data:`BOX_EVALUATION_POINTS` seeded random points).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from roial_torch.checks import is_integer
from roial_torch.loop.seeds import derived_seed
from roial_torch.presets import PAPER_SIMULATION, Preset
from roial_torch.simulation.landscapes import GPPriorLandscape, Hartmann3Utility
from roial_torch.simulation.users import SimulatedUser
from roial_torch.spaces import ActionSpace, unit_grid

__all__ = ["BENCHMARKS", "BOX_EVALUATION_POINTS", "Benchmark", "get_benchmark", "register_benchmark"]

#: Evaluation points of a benchmark on a continuous (box) space.
BOX_EVALUATION_POINTS = 4096


@dataclass(frozen=True, eq=False)
class Benchmark:
    """A family of simulated participants on one action space, with the loop's settings.

    Attributes:
        name: The benchmark's name (it seeds its functions).
        space: The action space the loop explores.
        landscape: ``k -> utility``: a callable on ``n x d`` unit-cube points for function ``k``
            (deterministic in ``k``).
        preset: The loop's settings (a sweep overrides ``roi_lambda`` and ``subset_size``).
        num_functions: How many distinct functions there are (``None``: any ``k >= 0``).
        num_categories: The user's ``r``.
        ordinal_noise: The user's default ``c~_o`` (the paper: 0.1).
        preference_noise: The user's default ``c~_p`` (the paper: 0.02).
        description: One line for listings.
    """

    name: str
    space: ActionSpace
    landscape: Callable[[int], Callable[[Tensor], Tensor]]
    preset: Preset = PAPER_SIMULATION
    num_functions: int | None = None
    num_categories: int = 5
    ordinal_noise: float = 0.1
    preference_noise: float = 0.02
    description: str = ""
    _evaluation: list = field(default_factory=list, repr=False)

    def check_function(self, index: int) -> int:
        """``index`` if it names one of the benchmark's functions.

        Raises:
            ValueError: for a negative index or one beyond :attr:`num_functions`.
        """
        if not is_integer(index) or index < 0:
            raise ValueError(f"function index must be an integer >= 0, got {index!r}.")
        if self.num_functions is not None and index >= self.num_functions:
            raise ValueError(
                f"benchmark {self.name!r} has {self.num_functions} function(s) (0..{self.num_functions - 1}), "
                f"not function {index}; repeat a function with more seeds instead."
            )
        return index

    def function(self, index: int) -> Callable[[Tensor], Tensor]:
        """The true utility of function ``index`` (on unit-cube coordinates)."""
        return self.landscape(self.check_function(index))

    def evaluation_actions(self) -> Tensor:
        """``N x d`` actions (user units) on which metrics and true thresholds are computed."""
        if not self._evaluation:
            if self.space.is_finite:
                X = self.space.candidates()
            else:
                X = self.space.sample(BOX_EVALUATION_POINTS, generator=derived_seed(0, "evaluation", self.name))
            self._evaluation.append(X.to(torch.float64))
        return self._evaluation[0]

    def user(
        self,
        index: int,
        *,
        seed: int = 0,
        ordinal_noise: float | None = None,
        preference_noise: float | None = None,
        thresholds: Tensor | None = None,
    ) -> SimulatedUser:
        """The simulated participant of function ``index``.

        Args:
            index: The function.
            seed: Seed of the user's answers.
            ordinal_noise: ``c~_o`` (default :attr:`ordinal_noise`; 0: noiseless labels).
            preference_noise: ``c~_p`` (default :attr:`preference_noise`).
            thresholds: The true thresholds if already known (they are a property of the
                function: fractions of its range over :meth:`evaluation_actions`).
        """
        return SimulatedUser(
            self.function(index),
            num_categories=self.num_categories,
            thresholds=thresholds,
            ordinal_noise=self.ordinal_noise if ordinal_noise is None else ordinal_noise,
            preference_noise=self.preference_noise if preference_noise is None else preference_noise,
            link=self.preset.link,
            seed=seed,
            reference_points=None if thresholds is not None else self.evaluation_actions(),
            space=self.space,
        )

    def __repr__(self) -> str:
        return f"Benchmark({self.name!r}, {self.space.size if self.space.is_finite else 'box'} actions)"


def _gp_prior(name: str, dim: int, lengthscale: float) -> Callable[[int], GPPriorLandscape]:
    def make(k: int) -> GPPriorLandscape:
        return GPPriorLandscape(dim, lengthscale=lengthscale, seed=derived_seed(0, "benchmark", name, k))

    return make


def _hartmann3(k: int) -> Hartmann3Utility:
    return Hartmann3Utility()


BENCHMARKS: dict[str, Benchmark] = {}
_LOADED: dict[str, Benchmark] = {}  # "module:attr" -> its benchmark (one object per process)


def register_benchmark(benchmark: Benchmark, *, replace: bool = False) -> Benchmark:
    """Make ``benchmark`` known by its name in this process (for :func:`get_benchmark`).

    Raises:
        ValueError: when the name is taken and ``replace`` is false.
    """
    if not isinstance(benchmark, Benchmark):
        raise TypeError(f"expected a Benchmark, got {type(benchmark).__name__}.")
    if benchmark.name in BENCHMARKS and not replace:
        raise ValueError(f"a benchmark named {benchmark.name!r} exists already.")
    BENCHMARKS[benchmark.name] = benchmark
    return benchmark


for _b in (
    Benchmark(
        "paper-3d", unit_grid(3, 20), _gp_prior("paper-3d", 3, 0.15), PAPER_SIMULATION,
        description="the paper's 3-D GP-prior functions on the 20^3 grid (lengthscale 0.15)",
    ),
    Benchmark(
        "hartmann3", unit_grid(3, 20), _hartmann3, PAPER_SIMULATION, num_functions=1,
        description="negated Hartmann3 on the 20^3 grid",
    ),
    Benchmark(
        "illustration-1d", unit_grid(1, 200), _gp_prior("illustration-1d", 1, 0.15),
        PAPER_SIMULATION.replace(roi_lambda=0.5, subset_size="all"),
        description="the paper's 1-D illustration: GP-prior functions on 200 points, lambda 0.5",
    ),
):
    register_benchmark(_b)


def get_benchmark(benchmark: str | Benchmark) -> Benchmark:
    """A benchmark by name, ``"package.module:attr"``, or the benchmark itself.

    Raises:
        ValueError: for an unknown name (listing the known ones) or an attribute that is not
            a benchmark.
    """
    if isinstance(benchmark, Benchmark):
        return benchmark
    if not isinstance(benchmark, str):
        raise TypeError(f"benchmark must be a name or a Benchmark, got {type(benchmark).__name__}.")
    if benchmark in BENCHMARKS:
        return BENCHMARKS[benchmark]
    if benchmark in _LOADED:
        return _LOADED[benchmark]
    if ":" not in benchmark:
        raise ValueError(f"unknown benchmark {benchmark!r}; the benchmarks are {sorted(BENCHMARKS)} "
                         "(or 'package.module:attr' for your own).")
    module, _, attr = benchmark.partition(":")
    try:
        obj: Any = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"cannot load benchmark {benchmark!r}: {err}") from None
    if callable(obj) and not isinstance(obj, Benchmark):
        obj = obj()
    if not isinstance(obj, Benchmark):
        raise ValueError(f"{benchmark!r} is a {type(obj).__name__}, not a Benchmark.")
    _LOADED[benchmark] = obj
    return obj
