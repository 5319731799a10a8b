r"""Simulated studies: the loop against a simulated user, measured at checkpoints.

- :class:`SimulatedStudy` is one simulated study, a (benchmark function, strategy with its
  settings, seed) triple held as plain values (so it can be hashed, stored and sent to another
  process); :func:`run_study` runs it and returns a tidy :class:`pandas.DataFrame`, one row per
  checkpoint (:data:`COLUMNS`). The sweeps (:mod:`roial_torch.simulation.sweep`) run many.
- :func:`simulate` is what ``roial simulate`` runs: one 2-D (or any ``d``) GP-prior run with
  a summary dict.

Both go through :func:`run_trials`, the one trial loop: suggest, answer, observe.

**Determinism.** A study's table is a function of its fields: function ``k`` of a benchmark
is seeded by the benchmark's name and ``k``, the loop's and the user's random streams by
``(seed, benchmark, k)`` (the same for every strategy, so strategies are compared on the same
functions and users), the evaluation pairs by ``(benchmark, k)``. Only
:data:`TIMING_COLUMNS` are measurements of the machine.

**Throughput.** Everything that depends only on the function (its utility and labels on the
evaluation actions, the user's thresholds, the evaluation pairs) is computed once per process
and function (:func:`function_truth`); a checkpoint costs one posterior mean over the
evaluation actions (:func:`~roial_torch.simulation.metrics.posterior_mean`, no variances).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from roial_torch.checks import check_integer
from roial_torch.loop import ROIAL, AcquisitionStep, GenerationStrategy, RandomStep
from roial_torch.loop.seeds import derived_seed, generator
from roial_torch.presets import Preset, get_preset
from roial_torch.simulation.benchmarks import Benchmark, get_benchmark
from roial_torch.simulation.landscapes import GPPriorLandscape
from roial_torch.simulation.metrics import evaluate_predictions, posterior_mean, random_pairs, to_model_scale
from roial_torch.simulation.users import SimulatedUser
from roial_torch.spaces import unit_grid

__all__ = [
    "COLUMNS",
    "DEFAULT_GRID",
    "FunctionTruth",
    "SIMULATE_MAX_ACTIONS",
    "SimulatedStudy",
    "TIMING_COLUMNS",
    "TrialRecord",
    "comparable",
    "function_truth",
    "loop_for",
    "user_for",
    "run_study",
    "run_trials",
    "simulate",
]

#: Values per axis of the :func:`simulate` grid by dimension (8 beyond 3-D).
DEFAULT_GRID = {1: 200, 2: 30, 3: 20}
#: Largest grid :func:`simulate` builds (actions): a simulated user's space, held in memory and
#: scored by a loop that lists it; larger than a study's :data:`roial_torch.studies.MAX_ACTIONS`,
#: which bounds what a participant's study stores and summarises.
SIMULATE_MAX_ACTIONS = 2_000_000

#: Columns describing the study (constant within a study).
STUDY_COLUMNS = (
    "benchmark", "function", "strategy", "acquisition", "roi_lambda", "subset_size", "ordinal_noise",
    "preference_noise", "seed",
)
#: Columns measured at each checkpoint (``trial``: trials completed), before the confusion counts.
METRIC_COLUMNS = (
    "trial", "label_error", "label_error_roi", "preference_error", "preference_error_roi", "paper_error",
    "utility_error_roi", "roi_accuracy", "roa_visits", "roi_fallbacks", "roi_fraction",
)
#: Evaluation actions on which the estimated ROI's size (``roi_fraction``) is measured.
ROI_SAMPLE = 1000
#: Wall-clock measurements (the only columns that differ between two runs of a study).
TIMING_COLUMNS = ("seconds_per_trial", "elapsed")


def comparable(table: Any) -> Any:
    """The table without :data:`TIMING_COLUMNS`: what two runs of the same studies must agree on exactly."""
    return table.drop(columns=[c for c in TIMING_COLUMNS if c in table.columns])


def confusion_columns(num_categories: int) -> tuple[str, ...]:
    """``confusion_<true><predicted>`` column names, row-major (``r <= 10``)."""
    return tuple(f"confusion_{t}{p}" for t in range(num_categories) for p in range(num_categories))


#: Every column of a study's table, for 5 categories (the paper's).
COLUMNS = STUDY_COLUMNS + METRIC_COLUMNS + confusion_columns(5) + TIMING_COLUMNS


def _items(mapping: Mapping[str, Any] | Sequence | None) -> tuple[tuple[str, Any], ...]:
    if not mapping:
        return ()
    pairs = mapping.items() if isinstance(mapping, Mapping) else mapping
    return tuple(sorted((str(k), tuple(v) if isinstance(v, list) else v) for k, v in pairs))


#: Preset fields a study's identity lists by name when they differ from the benchmark's (the
#: acquisition, the ROI, the subset size and the refit policy are listed on their own).
_OWN_KEYS = ("name", "description", "acquisition", "roi_lambda", "subset_size", "refit")


@dataclass(frozen=True)
class SimulatedStudy:
    r"""One simulated study: a benchmark function, a strategy with its settings, a seed.

    Attributes:
        benchmark: A benchmark name or ``"package.module:attr"``
            (:mod:`roial_torch.simulation.benchmarks`).
        function: The function ``k``.
        strategy: A label for the strategy (a column of the table).
        preset: The loop's settings (:class:`~roial_torch.presets.Preset`: its acquisition,
            ROI, subset size, refit policy and model); ``None``: the benchmark's
            (:meth:`resolved` fills it in, :meth:`with_settings` changes some).
        options: Keyword arguments of an acquisition class (a mapping, stored sorted).
        initial_random: Random trials first (the paper: 1).
        ordinal_noise: The user's :math:`\tilde c_o` (0: noiseless labels); ``None``: the
            benchmark's.
        preference_noise: The user's :math:`\tilde c_p`; ``None``: the benchmark's.
        seed: The seed of the loop and of the user.
        trials: Trials to run.
        checkpoints: Trial counts at which the metrics are measured (0: before any trial).
        num_pairs: Random pairs for each preference error.

    Example:
        >>> study = SimulatedStudy(benchmark="paper-3d", function=2).with_settings(roi_lambda=None)
    """

    benchmark: str
    function: int = 0
    strategy: str = "roial"
    preset: Preset | None = None
    options: Any = ()
    initial_random: int = 1
    ordinal_noise: float | None = None
    preference_noise: float | None = None
    seed: int = 0
    trials: int = 80
    checkpoints: Sequence[int] = (10, 20, 30, 40, 50, 60, 70, 80)
    num_pairs: int = 1000

    def __post_init__(self) -> None:
        object.__setattr__(self, "options", _items(self.options))
        if self.preset is not None and not isinstance(self.preset, Preset):
            raise TypeError(f"preset must be a Preset or None (the benchmark's), got {self.preset!r}.")
        cps = tuple(int(c) for c in self.checkpoints)
        object.__setattr__(self, "checkpoints", cps)
        check_integer(self.trials, "trials", minimum=1)
        for name in ("function", "seed", "initial_random", "num_pairs"):
            check_integer(getattr(self, name), name, minimum=0)
        if not cps or any(c < 0 or c > self.trials for c in cps) or list(cps) != sorted(set(cps)):
            raise ValueError(f"checkpoints must be increasing trial counts in 0..{self.trials}, got {list(cps)}.")
        for name in ("ordinal_noise", "preference_noise"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, float(v))

    def with_settings(self, **changes: Any) -> SimulatedStudy:
        """A copy whose preset (the benchmark's when ``None``) has some settings changed, e.g.
        ``roi_lambda=None`` (no ROI), ``subset_size="all"``, ``acquisition="random"``,
        ``refit=RefitPolicy(every=10)``.

        Raises:
            TypeError: naming a setting that does not exist.
            ValueError: for a value the setting cannot take.
        """
        base = self.preset if self.preset is not None else get_benchmark(self.benchmark).preset
        return dataclasses.replace(self, preset=base.replace(**changes))

    @property
    def key(self) -> str:
        """A 16-hex-digit digest of every field: the study's identity (its file name in a sweep)."""
        return hashlib.sha256(self.identity().encode()).hexdigest()[:16]

    def identity(self) -> str:
        """Every field as sorted JSON: the study's own fields, and the preset as the settings a
        sweep gives (``acquisition``, ``roi_lambda`` with ``inf`` for no ROI, ``subset_size``,
        ``refit_every``, ``refit_start_after`` and ``refit_learn`` when not at their defaults,
        and ``settings``: the other fields that differ from the benchmark's preset). This is the
        layout the cell files of every sweep are named by, so it does not change."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "preset"}
        fields["checkpoints"] = list(self.checkpoints)
        p = self.preset
        if p is None:
            fields.update(acquisition=None, roi_lambda=None, subset_size=None, refit_every=None, settings=[])
        else:
            base = get_benchmark(self.benchmark).preset
            fields.update(
                acquisition=p.acquisition, roi_lambda=math.inf if p.roi_lambda is None else p.roi_lambda,
                subset_size=p.subset_size, refit_every=None if p.refit is None else p.refit.every,
                settings=[
                    (f.name, getattr(p, f.name)) for f in dataclasses.fields(p)
                    if f.name not in _OWN_KEYS and getattr(p, f.name) != getattr(base, f.name)
                ],
            )
            if p.refit is not None:
                if p.refit.start_after:
                    fields["refit_start_after"] = p.refit.start_after
                if p.refit.learn is not None:
                    fields["refit_learn"] = p.refit.learn
                if p.refit.fit_options:
                    fields["refit_fit_options"] = p.refit.fit_options
        return json.dumps(fields, sort_keys=True, default=repr)

    def resolved(self) -> SimulatedStudy:
        """A copy with the benchmark's defaults filled in (the preset, the user's noises)."""
        bench = get_benchmark(self.benchmark)
        return dataclasses.replace(
            self,
            preset=self.preset if self.preset is not None else bench.preset,
            ordinal_noise=self.ordinal_noise if self.ordinal_noise is not None else bench.ordinal_noise,
            preference_noise=self.preference_noise if self.preference_noise is not None else bench.preference_noise,
        )

    def columns(self) -> dict[str, Any]:
        """The values of :data:`STUDY_COLUMNS` of a resolved study (``roi_lambda``: ``inf`` for
        no ROI, the paper's :math:`\\lambda = \\infty`; ``subset_size`` as text)."""
        if self.preset is None:
            raise ValueError("the study is not resolved (SimulatedStudy.resolved()).")
        p = self.preset
        return {
            "benchmark": get_benchmark(self.benchmark).name, "function": self.function, "strategy": self.strategy,
            "acquisition": p.acquisition, "roi_lambda": math.inf if p.roi_lambda is None else p.roi_lambda,
            "subset_size": str(p.subset_size), "ordinal_noise": self.ordinal_noise,
            "preference_noise": self.preference_noise, "seed": self.seed,
        }


@dataclass(frozen=True)
class FunctionTruth:
    """What a study needs to know about its function, computed once per process.

    Attributes:
        X: ``N x d`` evaluation actions (user units).
        U: The same on the unit cube.
        utility: ``N`` true utilities.
        thresholds: The user's true thresholds (fractions of the range of ``utility``).
        labels: ``N`` true labels.
        pairs: Random pairs of evaluation actions (the preference error).
        roi_pairs: Random pairs among those in the true ROI.
        roi_sample: Indices of :data:`ROI_SAMPLE` random evaluation actions (the size of the
            estimated ROI is measured on them: it needs posterior variances).
    """

    X: Tensor
    U: Tensor
    utility: Tensor
    thresholds: Tensor
    labels: Tensor
    pairs: Tensor
    roi_pairs: Tensor
    roi_sample: Tensor


@functools.lru_cache(maxsize=16)
def function_truth(benchmark: Benchmark, function: int, num_pairs: int = 1000) -> FunctionTruth:
    """The :class:`FunctionTruth` of function ``function`` (cached per process)."""
    X = benchmark.evaluation_actions()
    user = benchmark.user(function)  # thresholds from the range over X
    utility = user.f(X).to(torch.float64)
    labels = user.true_label(X)
    g = generator(0, "pairs", benchmark.name, function)
    return FunctionTruth(
        X=X,
        U=benchmark.space.normalize(X).to(torch.float64),
        utility=utility,
        thresholds=user.thresholds.clone(),
        labels=labels,
        pairs=random_pairs(X.shape[0], num_pairs, g),
        roi_pairs=random_pairs((labels > 0).nonzero().flatten(), num_pairs, g),
        roi_sample=torch.randperm(X.shape[0], generator=g)[:ROI_SAMPLE],
    )


@dataclass(frozen=True)
class TrialRecord:
    """One answered trial of :func:`run_trials`.

    Attributes:
        suggestion: What the loop suggested.
        label: The user's (noisy) label.
        preference: ``"better"``/``"worse"`` against the previous action, or ``None``.
        true_label: The user's noiseless label of the action.
        seconds: Wall time of suggest, answer and observe.
    """

    suggestion: Any
    label: int
    preference: str | None
    true_label: int
    seconds: float


def run_trials(loop: ROIAL, user: SimulatedUser, trials: int, *, true_labels: Tensor | None = None,
               progress: bool = False) -> Iterator[TrialRecord]:
    """Run ``trials`` trials of ``loop`` answered by ``user``, yielding each as it is answered.

    Args:
        loop: The loop (its trials continue from where it is).
        user: Answers in the loop's user units.
        trials: Number of trials.
        true_labels: Optional true labels of a finite space's actions (by index), to skip
            evaluating the utility again.
        progress: Show a tqdm bar on standard error.
    """
    steps: Any = range(trials)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="trials", unit="trial", leave=True)
    previous = loop.trials[-1].as_tensor() if loop.trials else None
    for _ in steps:
        start = time.perf_counter()
        s = loop.suggest()
        x = s.as_tensor()
        label, pref = user.answer(x, previous)
        loop.observe(x, ordinal=label, preference=pref)
        seconds = time.perf_counter() - start
        if true_labels is not None and s.index is not None:
            true = int(true_labels[s.index])
        else:
            true = int(user.true_label(x.unsqueeze(0))[0])
        previous = x
        yield TrialRecord(s, label, pref, true, seconds)


def loop_for(study: SimulatedStudy, bench: Benchmark) -> ROIAL:
    """The loop of a resolved study (its strategy, preset and seed) on the benchmark's space."""
    strategy = GenerationStrategy([
        RandomStep(study.initial_random),
        AcquisitionStep(study.preset.acquisition, options=dict(study.options)),
    ])
    return ROIAL(
        bench.space,
        strategy=strategy,
        preset=study.preset,
        seed=derived_seed(study.seed, "loop", bench.name, study.function),
    )


def user_for(study: SimulatedStudy, bench: Benchmark) -> SimulatedUser:
    """The simulated user of a resolved study (its function, noise and seed)."""
    return bench.user(
        study.function, seed=derived_seed(study.seed, "user", bench.name, study.function),
        ordinal_noise=study.ordinal_noise, preference_noise=study.preference_noise,
        thresholds=function_truth(bench, study.function, study.num_pairs).thresholds,
    )


def run_study(study: SimulatedStudy | None = None, /, **fields: Any) -> Any:
    r"""Run one simulated study; a :class:`pandas.DataFrame` with one row per checkpoint.

    Args:
        study: The study; or give its fields as keywords
            (``run_study(benchmark="paper-3d", function=3, trials=80)``).

    Returns:
        The table, columns :data:`STUDY_COLUMNS` (the resolved study; ``benchmark`` is the
        benchmark's name), the metrics of
        :func:`~roial_torch.simulation.metrics.evaluate_predictions` at each checkpoint
        (``trial`` trials done; the labels are predicted from the posterior mean, truths
        over every action of a finite space), ``roa_visits`` and ``roi_fallbacks`` (cumulative
        counts), ``roi_fraction`` (share of :data:`ROI_SAMPLE` random evaluation actions
        inside the estimated ROI :math:`\mu + \lambda\sigma > b_1`; 1 without an ROI), the
        confusion counts ``confusion_<true><predicted>``, and :data:`TIMING_COLUMNS` (mean
        seconds per trial since the previous checkpoint, and cumulative seconds of the
        trials, metrics excluded).

    Example:
        >>> table = run_study(benchmark="paper-3d", function=0, trials=20, checkpoints=(10, 20))
        >>> table[["trial", "label_error", "roa_visits"]]
    """
    import pandas as pd

    if study is None:
        study = SimulatedStudy(**fields)
    elif fields:
        raise TypeError("give a SimulatedStudy or its fields, not both.")
    study = study.resolved()
    bench = get_benchmark(study.benchmark)
    bench.check_function(study.function)
    truth = function_truth(bench, study.function, study.num_pairs)
    user = user_for(study, bench)
    loop = loop_for(study, bench)
    r = user.num_categories
    ident = study.columns()
    rows: list[dict[str, Any]] = []
    counts = {"roa_visits": 0, "roi_fallbacks": 0}
    clock = {"elapsed": 0.0, "since": 0.0, "trials": 0}

    def checkpoint(trial: int) -> None:
        model = loop.model
        mean = torch.zeros_like(truth.utility) if model is None else posterior_mean(model, truth.U)
        b = loop.thresholds
        mixture = getattr(model, "_is_fully_bayesian", False)
        m = evaluate_predictions(
            mean, b, truth.utility, truth.labels, pairs=truth.pairs, roi_pairs=truth.roi_pairs,
            model_utility=to_model_scale(truth.utility, truth.thresholds, b),
            predicted_labels=loop.predict_labels(truth.X) if mixture else None,
        )
        C = m.pop("confusion").reshape(-1).tolist()
        roi_fraction = float(loop.roi_mask(truth.X[truth.roi_sample]).double().mean())
        row = {**ident, "trial": trial, **m, **counts, "roi_fraction": roi_fraction}
        row.update(zip(confusion_columns(r), C))
        row["seconds_per_trial"] = clock["since"] / clock["trials"] if clock["trials"] else math.nan
        row["elapsed"] = clock["elapsed"]
        rows.append(row)
        clock["since"], clock["trials"] = 0.0, 0

    todo = set(study.checkpoints)
    if 0 in todo:
        checkpoint(0)
    for i, rec in enumerate(run_trials(loop, user, study.trials, true_labels=truth.labels), start=1):
        counts["roa_visits"] += rec.true_label == 0
        counts["roi_fallbacks"] += bool(rec.suggestion.roi_fallback)
        clock["elapsed"] += rec.seconds
        clock["since"] += rec.seconds
        clock["trials"] += 1
        if i in todo:
            checkpoint(i)
    table = pd.DataFrame(rows, columns=list(STUDY_COLUMNS + METRIC_COLUMNS + confusion_columns(r) + TIMING_COLUMNS))
    return table.astype({"roa_visits": "int64", "roi_fallbacks": "int64"})


def simulate(
    *,
    dim: int = 2,
    trials: int = 60,
    seed: int = 0,
    acquisition: Any = None,
    grid: int | None = None,
    preset: str | Preset = "paper-simulation",
    hyperparameters: Any = None,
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
        acquisition: Any acquisition :class:`~roial_torch.loop.ROIAL` accepts; ``None``: the preset's
            (``"roial"`` for ``"paper-simulation"``, ``"roi-variance"`` for ``"roial"``).
        grid: Values per axis (default :data:`DEFAULT_GRID`).
        preset: The loop's settings (default ``"paper-simulation"``).
        hyperparameters: The loop's :class:`~roial_torch.presets.HyperparameterPolicy` or its
            name (``"fixed"``, ``"map"``, ``"posterior"``); ``None``: the preset's.
        num_test: Held-out points for the label error.
        progress: Show a progress bar (tqdm, on standard error).

    Returns:
        ``acquisition`` (its name), ``preset`` and ``preset_description`` (the settings used:
        ``roial simulate`` prints them, since its default is not the library's), ``dim``,
        ``grid``, ``num_actions``, ``trials``, ``seed``, ``label_error``, ``num_test_actions``,
        ``visits_to_region_of_avoidance``, ``true_region_of_avoidance_fraction``,
        ``roi_fallbacks``, ``seconds``, ``hyperparameters`` (the loop's
        :meth:`~roial_torch.loop.ROIAL.hyperparameter_report`) and ``trial_log`` (one dict per
        trial).

    Raises:
        ValueError: for a non-positive ``dim``, ``trials`` or ``grid`` below 2, or a grid of
            more than :data:`SIMULATE_MAX_ACTIONS` actions.
    """
    for name, value in (("dim", dim), ("trials", trials), ("num_test", num_test)):
        check_integer(value, name, minimum=1)
    if grid is None:
        grid = DEFAULT_GRID.get(dim, 8)
    check_integer(grid, "grid (values per axis)", minimum=2)
    if grid**dim > SIMULATE_MAX_ACTIONS:
        raise ValueError(
            f"a grid of {grid} values on {dim} axes has {grid**dim:.3g} actions, more than {SIMULATE_MAX_ACTIONS:,}."
        )
    settings = get_preset(preset)
    if hyperparameters is not None:
        settings = settings.replace(refit=None, hyperparameters=hyperparameters)
    if acquisition is None:
        acquisition = settings.acquisition
    ls = settings.lengthscales
    space = unit_grid(dim, grid)
    landscape = GPPriorLandscape(dim, lengthscale=ls if isinstance(ls, float) else list(ls), seed=seed)
    user = SimulatedUser(landscape, num_categories=5, ordinal_noise=0.1, preference_noise=0.02, seed=seed, space=space)
    loop = ROIAL(space, acquisition=acquisition, preset=settings, seed=seed)
    rows = []
    start = time.perf_counter()
    for i, rec in enumerate(run_trials(loop, user, trials, progress=progress)):
        s = rec.suggestion
        rows.append({
            "trial": i, "action": list(s.action), "label": rec.label, "preference": rec.preference,
            "true_label": rec.true_label, "acquisition_value": s.acquisition_value, "roi_fallback": s.roi_fallback,
        })
    elapsed = time.perf_counter() - start
    g = torch.Generator().manual_seed(10_000 + seed)
    X_test = space.unnormalize(torch.rand(num_test, dim, generator=g, dtype=torch.float64))
    err = (loop.predict_labels(X_test) - user.true_label(X_test)).abs().double().mean().item()
    name = acquisition if isinstance(acquisition, str) else getattr(acquisition, "__name__", repr(acquisition))
    return {
        "acquisition": name,
        "preset": settings.name,
        "preset_description": settings.description,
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
        "hyperparameters": loop.hyperparameter_report(),
        "trial_log": rows,
    }
