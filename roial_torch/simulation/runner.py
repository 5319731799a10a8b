r"""One simulated study: the loop against a simulated user on a synthetic landscape.

:func:`simulate` is what ``roial simulate`` runs (the command line only parses and prints):
a GP-prior utility on a grid of the unit cube, a :class:`~roial_torch.simulation.SimulatedUser`
with the paper's thresholds (fractions of the utility's range) and noise, and a
:class:`~roial_torch.loop.ROIAL` loop with the :data:`~roial_torch.presets.PAPER_SIMULATION`
settings and any acquisition.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from roial_torch.loop import ROIAL
from roial_torch.presets import Preset, get_preset
from roial_torch.simulation.landscapes import GPPriorLandscape
from roial_torch.simulation.users import SimulatedUser
from roial_torch.spaces import unit_grid

__all__ = ["DEFAULT_GRID", "simulate"]

#: Values per axis of the simulation grid by dimension (8 beyond 3-D).
DEFAULT_GRID = {1: 200, 2: 30, 3: 20}
#: Largest grid :func:`simulate` builds (actions).
MAX_ACTIONS = 2_000_000


def simulate(
    *,
    dim: int = 2,
    trials: int = 60,
    seed: int = 0,
    acquisition: Any = "roial",
    grid: int | None = None,
    preset: str | Preset = "paper-simulation",
    num_test: int = 1000,
    progress: bool = False,
) -> dict[str, Any]:
    """Run the loop against a simulated user on a GP-prior landscape; return a summary dict.

    The landscape is a GP-prior draw with the preset's lengthscale (the paper: 0.15) on
    ``grid`` values per axis of ``[0, 1]^dim``; the user has 5 categories with thresholds at
    the paper's fractions of the landscape's range and noise ``c_o = 0.1``, ``c_p = 0.02``.
    The held-out label error is ``mean |y_pred - y_true|`` over ``num_test`` uniform random
    points of the box (true labels: the user's noiseless ones).

    Args:
        dim: Number of parameters.
        trials: Trials to run.
        seed: Seed of the landscape, the user and the loop.
        acquisition: Any acquisition :class:`~roial_torch.loop.ROIAL` accepts.
        grid: Values per axis (default :data:`DEFAULT_GRID`).
        preset: The loop's settings (default ``"paper-simulation"``).
        num_test: Held-out points for the label error.
        progress: Show a progress bar (tqdm, on standard error).

    Returns:
        ``method``/``acquisition``, ``dim``, ``grid``, ``num_actions``, ``trials``, ``seed``,
        ``label_error``, ``num_test_actions``, ``visits_to_region_of_avoidance``,
        ``true_region_of_avoidance_fraction``, ``roi_fallbacks``, ``seconds`` and
        ``trial_log`` (one dict per trial).

    Raises:
        ValueError: for a non-positive ``dim``, ``trials`` or ``grid`` below 2, or a grid of
            more than :data:`MAX_ACTIONS` actions.
    """
    for name, value, low in (("dim", dim, 1), ("trials", trials, 1), ("num_test", num_test, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}.")
    if grid is None:
        grid = DEFAULT_GRID.get(dim, 8)
    if isinstance(grid, bool) or not isinstance(grid, int) or grid < 2:
        raise ValueError(f"grid must be an integer >= 2 (values per axis), got {grid!r}.")
    if grid**dim > MAX_ACTIONS:
        raise ValueError(f"a grid of {grid} values on {dim} axes has {grid**dim:.3g} actions, more than {MAX_ACTIONS:,}.")
    settings = get_preset(preset)
    ls = settings.lengthscales
    space = unit_grid(dim, grid)
    landscape = GPPriorLandscape(dim, lengthscale=ls if isinstance(ls, float) else list(ls), seed=seed)
    user = SimulatedUser(landscape, num_categories=5, ordinal_noise=0.1, preference_noise=0.02, seed=seed, space=space)
    loop = ROIAL(space, acquisition=acquisition, preset=settings, seed=seed)
    start = time.perf_counter()
    rows = []
    previous = None
    steps = range(trials)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="trials", unit="trial", leave=True)
    for i in steps:
        s = loop.suggest()
        x = s.as_tensor()
        label, pref = user.answer(x, previous)
        loop.observe(x, ordinal=label, preference=pref)
        rows.append(
            {
                "trial": i,
                "action": list(s.action),
                "label": label,
                "preference": pref,
                "true_label": int(user.true_label(x.unsqueeze(0))[0]),
                "acquisition_value": s.acquisition_value,
                "roi_fallback": s.roi_fallback,
            }
        )
        previous = x
    elapsed = time.perf_counter() - start
    g = torch.Generator().manual_seed(10_000 + seed)
    X_test = space.unnormalize(torch.rand(num_test, dim, generator=g, dtype=torch.float64))
    err = (loop.predict_labels(X_test) - user.true_label(X_test)).abs().double().mean().item()
    name = acquisition if isinstance(acquisition, str) else getattr(acquisition, "__name__", repr(acquisition))
    return {
        "acquisition": name,
        "preset": settings.name,
        "dim": dim,
        "grid": grid,
        "num_actions": space.size,
        "trials": trials,
        "seed": seed,
        "label_error": err,
        "num_test_actions": int(X_test.shape[0]),
        "visits_to_region_of_avoidance": sum(r["true_label"] == 0 for r in rows),
        "true_region_of_avoidance_fraction": float(user.in_region_of_avoidance(space.candidates()).double().mean()),
        "roi_fallbacks": sum(bool(r["roi_fallback"]) for r in rows),
        "seconds": elapsed,
        "trial_log": rows,
    }
