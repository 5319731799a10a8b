r"""Sweeps: many simulated studies from one TOML file, into one results table.

A sweep file names a benchmark, its functions, seeds, trials and checkpoints, a set of
strategies, and a grid of settings; every combination is a
:class:`~roial_torch.simulation.runner.SimulatedStudy` (a *cell*)::

    benchmark = "paper-3d"        # or "hartmann3", "illustration-1d", "package.module:attr"
    functions = 10                # functions 0..9 (or a list of indices)
    seeds = 1                     # seeds 0..0 (or a list)
    trials = 80
    checkpoints = 10              # 0, 10, 20, ..., trials (or a list of trial counts; 0: before any)
    num_pairs = 1000              # optional: random pairs for the preference errors

    [strategies.roial]            # one table per strategy; the name labels its rows
    acquisition = "roial"         # a built-in name or "package.module:attr"

    [strategies.random]
    acquisition = "random"
    roi_lambda = ["none"]         # a strategy may replace any grid axis

    [grid]                        # crossed with every strategy (optional; default: the benchmark's)
    roi_lambda = [-0.45, 0.45, "none"]   # "none" (or "inf"): no ROI, the paper's lambda = infinity
    subset_size = [500, "all"]
    noise = [[0.1, 0.02], [0.3, 0.06]]   # the user's (c_o, c_p); c_o = 0: noiseless labels

**Simulated populations.** A ``[population]`` table makes every cell's participant a new member
of a simulated population (:class:`~roial_torch.simulation.population.PopulationCell`): function
``k`` is population ``k`` (its shared landscape and everyone's own), seed ``i`` its new
participant; the table's axes cross with the others::

    [population]
    participants = [3, 6]         # earlier participants (an axis)
    share = [0.5, 0.8]            # the shared part of each one's variance (an axis)
    trials = 40                   # each earlier participant's trials (default: the sweep's trials)
    newcomer = ["sharing", "stranger"]   # optional axis: the new participant shares, or nothing
    shared_lengthscale = 0.15     # optional, one or one per parameter (default 0.15)
    personal_lengthscale = 0.15

    [strategies.alone]
    population = false            # the same new participants without the population: the baseline

    [strategies.informed]         # population = true (the default with a [population] table)

An informed strategy's loop is ``ROIAL(space, population=...)``: its first trial and its
hyperparameter policy are the population's, so it takes neither ``initial_random`` nor a refit
or hyperparameter policy (refused by name); an alone strategy has one cell per share and
newcomer (the earlier participants do not change it). The table has the columns
:data:`~roial_torch.simulation.runner.POPULATION_COLUMNS` and ``learned_share``; the figures
pair each informed condition with the alone one of the same participants
(:mod:`roial_torch.simulation.figures`). A sweep without ``[population]`` is as it always was,
its cells' keys unchanged.

A strategy table takes ``acquisition``, ``options`` (a table of keyword arguments),
``initial_random``, ``hyperparameters`` (a :class:`~roial_torch.presets.HyperparameterPolicy`
by name, ``hyperparameters = "posterior"``, or as a table, ``hyperparameters = {mode = "map",
every = 10}``), ``refit_every`` or ``refit`` (a :class:`~roial_torch.presets.RefitPolicy`
as a table, e.g. ``refit = {every = 5, start_after = 30, learn = ["ordinal_noise",
"threshold_gaps"]}``), ``settings`` (a table of :class:`~roial_torch.presets.Preset` fields
for the loop) and the grid axes. Unknown keys are errors naming the key and the table. A
strategy is the benchmark's preset with these settings (:attr:`StrategySpec.preset`); each
cell replaces its ``roi_lambda`` and ``subset_size`` by the cell's.

**Results on disk** (:func:`run_sweep`, ``roial sweep SWEEP.toml``), in the output folder:

- ``cells/<key>.parquet``: one file per finished cell, named by the cell's digest
  (:attr:`~roial_torch.simulation.runner.SimulatedStudy.key`), written to a temporary file
  and renamed into place (:func:`~roial_torch.studies.files.write_atomically`), so a cell
  file is either complete or absent; the cell's fields are in the file's metadata and checked when it is read back;
- ``results.parquet`` (and ``results.csv`` on request): every cell of the sweep in the sweep's
  order, rebuilt from the cell files at the end of each run (atomically too);
- ``runs.jsonl``: one line per run (cells run and skipped, trials, wall seconds, workers, and
  the versions of roial_torch, torch, gpytorch and botorch: a resumed run reuses the cells
  an older version wrote, so compare the versions before mixing runs).

**Resuming.** A run skips every cell whose file is there and valid (a damaged file is run
again, with a warning), so a killed sweep restarts where it was and its table equals an
uninterrupted one. A changed sweep file reuses the cells it still contains.

**Where cells run.** In this process (``workers=1``), in local worker processes
(``workers > 1``, spawned, one torch thread each; they exit when the sweep process dies, even
by SIGKILL), or on a Dask distributed cluster
(``scheduler="tcp://HOST:PORT"``; the workers need ``roial_torch`` installed, and the
benchmark's module for a user-defined one). One code path runs them all: the cells are
submitted to a :class:`concurrent.futures.Executor` (:class:`InProcessExecutor`, a
:class:`~concurrent.futures.ProcessPoolExecutor`, or the Dask client's
``Client.get_executor()``) and written as they finish. Results come back to this process,
which alone writes the files, so workers need no shared disk. A cell's table is a function of
the cell (:mod:`~roial_torch.simulation.runner`), so all three give identical tables except
for the timing columns.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from roial_torch.checks import SettingError, is_integer, is_number
from roial_torch.presets import Preset, RefitPolicy, get_hyperparameter_policy
from roial_torch.simulation.population import NEWCOMERS, PopulationCell
from roial_torch.simulation.runner import SimulatedStudy, comparable, run_study
from roial_torch.studies.files import write_atomically

__all__ = [
    "InProcessExecutor", "StrategySpec", "Sweep", "SweepError", "comparable", "load_results", "run_cell", "run_sweep",
]

_TOP_KEYS = ("benchmark", "functions", "seeds", "trials", "checkpoints", "num_pairs", "strategies", "grid",
             "population")
_GRID_KEYS = ("roi_lambda", "subset_size", "noise")
_STRATEGY_KEYS = (
    "acquisition", "options", "initial_random", "refit_every", "refit", "hyperparameters", "settings", *_GRID_KEYS,
    "population",
)
_POPULATION_KEYS = ("participants", "share", "trials", "newcomer", "shared_lengthscale", "personal_lengthscale")
#: What an informed strategy takes from its population, and so refuses.
_POPULATION_SET = ("initial_random", "refit_every", "refit", "hyperparameters")
_REFIT_KEYS = ("every", "start_after", "learn")
#: Preset fields a strategy's ``settings`` may set (the acquisition and the refit have keys of their own).
_PRESET_FIELDS = tuple(
    f.name for f in dataclasses.fields(Preset)
    if f.name not in ("name", "description", "acquisition", "refit", "hyperparameters")
)
#: Metadata key of a cell file holding the cell's fields (JSON).
CELL_METADATA_KEY = b"roial_simulated_study"
RESULTS_FILE = "results.parquet"
#: Prefix of the temporary files of cells and results being written (a killed run leaves them).
_TEMP_PREFIX = ".tmp-"


class SweepError(ValueError):
    """A sweep file that cannot be run; the message names the file, the table and the key."""


@dataclass(frozen=True)
class StrategySpec:
    """One ``[strategies.NAME]`` table: the loop's settings and the strategy's grid axes.

    Attributes:
        name: The strategy's label in the results.
        preset: The loop's settings: the benchmark's preset with the strategy's acquisition,
            refit policy and ``settings``.
        options: Keyword arguments of an acquisition class.
        initial_random: Random trials first.
        roi_lambda: The lambdas of the cells (``None``: no ROI).
        subset_size: The subset sizes of the cells.
        noise: The user's ``(c_o, c_p)`` pairs (``None``: the benchmark's).
        population: Whether its loop is informed by the sweep's population (``False``: alone,
            or a sweep without one).
    """

    name: str
    preset: Preset
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    initial_random: int = 1
    roi_lambda: tuple[float | None, ...] = ()
    subset_size: tuple[int | str, ...] = ()
    noise: tuple[tuple[float, float] | None, ...] = (None,)
    population: bool = False

    def __post_init__(self) -> None:
        if not self.roi_lambda:
            object.__setattr__(self, "roi_lambda", (self.preset.roi_lambda,))
        if not self.subset_size:
            object.__setattr__(self, "subset_size", (self.preset.subset_size,))


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file (see the module docstring).

    Attributes:
        benchmark: The benchmark's name or ``"package.module:attr"``.
        functions: Function indices.
        seeds: Seeds.
        trials: Trials per cell.
        checkpoints: Trial counts at which the metrics are measured.
        strategies: The strategies, in file order.
        num_pairs: Random pairs for the preference errors.
        source: Where the sweep came from (for messages).
        population: The ``[population]`` axes (``participants``, ``share``, ``trials``,
            ``newcomer``, ``shared_lengthscale``, ``personal_lengthscale``), or ``None``.
    """

    benchmark: str
    functions: tuple[int, ...]
    seeds: tuple[int, ...]
    trials: int
    checkpoints: tuple[int, ...]
    strategies: tuple[StrategySpec, ...]
    num_pairs: int = 1000
    source: str = "<sweep>"
    population: Mapping[str, Any] | None = None

    @classmethod
    def from_toml(cls, path: str | os.PathLike) -> Sweep:
        """Read and check a sweep file.

        Raises:
            SweepError: naming what is wrong (unreadable file, TOML syntax, unknown key, bad value).
        """
        if sys.version_info >= (3, 11):
            import tomllib
        else:  # pragma: no cover
            import tomli as tomllib
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except OSError as err:
            raise SweepError(f"{p}: cannot read the sweep file: {err.strerror or err}") from None
        except tomllib.TOMLDecodeError as err:
            raise SweepError(f"{p}: not valid TOML: {err}") from None
        return cls.from_dict(data, source=str(p))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "<sweep>") -> Sweep:
        """Check a sweep given as a dict (the TOML file's contents).

        Raises:
            SweepError: naming what is wrong.
        """
        def fail(where: str, message: str) -> SweepError:
            return SweepError(f"{source}: {where}: {message}")

        _check_keys(data, _TOP_KEYS, "the top level", fail)
        from roial_torch.simulation.benchmarks import get_benchmark

        if "benchmark" not in data:
            raise fail("the top level", "missing key 'benchmark' (e.g. benchmark = \"paper-3d\")")
        name = data["benchmark"]
        if not isinstance(name, str):
            raise fail("benchmark", f"must be a string, got {name!r}")
        try:
            bench = get_benchmark(name)
        except (ValueError, TypeError) as err:
            raise fail("benchmark", str(err)) from None
        trials = data.get("trials", 80)
        if not is_integer(trials) or trials < 1:
            raise fail("trials", f"must be an integer >= 1, got {trials!r}")
        functions = _indices(data.get("functions", 1), "functions", fail)
        for k in functions:
            try:
                bench.check_function(k)
            except ValueError as err:
                raise fail("functions", str(err)) from None
        seeds = _indices(data.get("seeds", 1), "seeds", fail)
        checkpoints = _checkpoints(data.get("checkpoints", 10), trials, fail)
        num_pairs = data.get("num_pairs", 1000)
        if not is_integer(num_pairs) or num_pairs < 1:
            raise fail("num_pairs", f"must be an integer >= 1, got {num_pairs!r}")
        grid = data.get("grid", {})
        if not isinstance(grid, Mapping):
            raise fail("grid", "must be a table ([grid])")
        _check_keys(grid, _GRID_KEYS, "[grid]", fail)
        axes = {k: _axis(k, grid[k], "[grid]", fail) for k in grid}
        raw = data.get("strategies")
        if not isinstance(raw, Mapping) or not raw:
            raise fail("[strategies]", "give at least one strategy, e.g. [strategies.roial] acquisition = \"roial\"")
        population = None if "population" not in data else _population_axes(data["population"], trials, fail)
        strategies = tuple(_strategy(n, t, axes, bench.preset, fail, population is not None) for n, t in raw.items())
        return cls(
            benchmark=name, functions=functions, seeds=seeds, trials=trials, checkpoints=checkpoints,
            strategies=strategies, num_pairs=num_pairs, source=source, population=population,
        )

    def studies(self) -> list[SimulatedStudy]:
        """Every cell, resolved against the benchmark's defaults, in the sweep's order
        (function, seed, strategy, lambda, subset size, noise, then with a population its share,
        earlier participants and newcomer; the last varies fastest)."""
        out: list[SimulatedStudy] = []
        for k in self.functions:
            for seed in self.seeds:
                for st in self.strategies:
                    for lam in st.roi_lambda:
                        for M in st.subset_size:
                            for noise in st.noise:
                                for cell in self._population_cells(st):
                                    s = SimulatedStudy(
                                        benchmark=self.benchmark, function=k, strategy=st.name,
                                        preset=st.preset.replace(roi_lambda=lam, subset_size=M), options=st.options,
                                        initial_random=st.initial_random,
                                        ordinal_noise=None if noise is None else noise[0],
                                        preference_noise=None if noise is None else noise[1],
                                        seed=seed, trials=self.trials, checkpoints=self.checkpoints,
                                        num_pairs=self.num_pairs, population=cell,
                                    ).resolved()
                                    out.append(s)
        return out

    def _population_cells(self, strategy: StrategySpec) -> list[PopulationCell | None]:
        """The population cells of one strategy's cells (``[None]`` without a population): an
        informed strategy crosses every axis, an alone one the share and newcomer only."""
        p = self.population
        if p is None:
            return [None]
        counts = p["participants"] if strategy.population else (0,)
        trials = p["trials"] if strategy.population else 0
        return [PopulationCell(share, n, trials if n else 0, newcomer, p["shared_lengthscale"],
                               p["personal_lengthscale"])
                for share in p["share"] for n in counts for newcomer in p["newcomer"]]


def _check_keys(table: Mapping[str, Any], allowed: Sequence[str], where: str, fail) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise fail(where, f"unknown key(s) {unknown}; allowed: {list(allowed)}")


def _indices(value: Any, name: str, fail) -> tuple[int, ...]:
    if is_integer(value):
        if value < 1:
            raise fail(name, f"a count must be >= 1, got {value}")
        return tuple(range(value))
    if isinstance(value, list) and value and all(is_integer(v) and v >= 0 for v in value):
        if len(set(value)) != len(value):
            raise fail(name, f"repeated entries in {value}")
        return tuple(value)
    raise fail(name, f"must be a count (an integer >= 1) or a non-empty list of integers >= 0, got {value!r}")


def _checkpoints(value: Any, trials: int, fail) -> tuple[int, ...]:
    if is_integer(value):
        if value < 1:
            raise fail("checkpoints", f"an interval must be >= 1, got {value}")
        cps = list(range(0, trials + 1, value))
        if not cps or cps[-1] != trials:
            cps.append(trials)
        return tuple(cps)
    if isinstance(value, list) and value and all(is_integer(v) for v in value):
        if sorted(set(value)) != value or value[0] < 0 or value[-1] > trials:
            raise fail("checkpoints", f"must be increasing trial counts in 0..{trials}, got {value}")
        return tuple(value)
    raise fail("checkpoints", f"must be an interval (integer) or a list of trial counts, got {value!r}")


def _axis(name: str, value: Any, where: str, fail) -> tuple:
    if not isinstance(value, list) or not value:
        raise fail(f"{where} {name}", f"must be a non-empty list, got {value!r}")
    out = []
    for v in value:
        if name == "roi_lambda":
            if isinstance(v, str) and v.lower() in ("none", "inf"):
                out.append(None)
            elif is_number(v, finite=True):
                out.append(float(v))
            else:
                raise fail(f"{where} roi_lambda", f"entries are numbers or \"none\" (no ROI), got {v!r}")
        elif name == "subset_size":
            if v == "all" or (is_integer(v) and v >= 1):
                out.append(v)
            else:
                raise fail(f"{where} subset_size", f"entries are integers >= 1 or \"all\", got {v!r}")
        else:  # noise
            ok = isinstance(v, list) and len(v) == 2 and all(is_number(c, finite=True) and c >= 0 for c in v)
            if not ok:
                raise fail(f"{where} noise", f"entries are [c_o, c_p] pairs of numbers >= 0, got {v!r}")
            out.append((float(v[0]), float(v[1])))
    if len(set(out)) != len(out):
        raise fail(f"{where} {name}", f"repeated entries in {value}")
    return tuple(out)


def _population_axes(table: Any, trials: int, fail) -> dict[str, Any]:
    """The ``[population]`` table's axes, checked."""
    where = "[population]"
    if not isinstance(table, Mapping):
        raise fail(where, "must be a table")
    _check_keys(table, _POPULATION_KEYS, where, fail)
    for key in ("participants", "share"):
        if key not in table:
            raise fail(where, f"missing key {key!r} (e.g. participants = [6], share = [0.7])")

    def axis(key: str, check, problem: str) -> tuple:
        value = table[key]
        values = value if isinstance(value, list) else [value]
        if not values or not all(check(v) for v in values):
            raise fail(f"{where} {key}", f"{problem}, got {value!r}")
        if len(set(values)) != len(values):
            raise fail(f"{where} {key}", f"repeated entries in {value}")
        return tuple(values)

    out = {
        "participants": axis("participants", lambda v: is_integer(v) and v >= 1, "must be integers >= 1"),
        "share": tuple(float(v) for v in axis("share", lambda v: is_number(v, finite=True) and 0 <= v <= 1,
                                              "must be numbers in [0, 1]")),
        "newcomer": axis("newcomer", lambda v: v in NEWCOMERS, f"entries are {list(NEWCOMERS)}")
        if "newcomer" in table else ("sharing",),
    }
    earlier = table.get("trials", trials)
    if not is_integer(earlier) or earlier < 1:
        raise fail(f"{where} trials", f"must be an integer >= 1, got {earlier!r}")
    out["trials"] = earlier
    for key in ("shared_lengthscale", "personal_lengthscale"):
        value = table.get(key, 0.15)
        ok = (is_number(value, finite=True) and value > 0) or (
            isinstance(value, list) and value and all(is_number(v, finite=True) and v > 0 for v in value))
        if not ok:
            raise fail(f"{where} {key}", f"must be a positive number or a list of them (one per parameter), got "
                                         f"{value!r}")
        out[key] = tuple(float(v) for v in value) if isinstance(value, list) else float(value)
    return out


def _strategy(name: str, table: Any, axes: Mapping[str, tuple], base: Preset, fail,
              populated: bool = False) -> StrategySpec:
    where = f"[strategies.{name}]"
    if not isinstance(table, Mapping):
        raise fail(where, "must be a table")
    _check_keys(table, _STRATEGY_KEYS, where, fail)
    informed = table.get("population", populated)
    if informed is not True and informed is not False:  # a TOML boolean, not 1 or "yes"
        raise fail(f"{where} population", f"must be true or false, got {informed!r}")
    if informed and not populated:
        raise fail(f"{where} population", "needs a [population] table (the simulated populations)")
    if informed:
        given = [k for k in _POPULATION_SET if k in table]
        if given:
            raise fail(f"{where} {given[0]}", "an informed strategy's first trial and hyperparameter policy are the "
                                              "population's (docs/population.md); remove it, or set population = false")
    acq = table.get("acquisition", "roial")
    if not isinstance(acq, str):
        raise fail(f"{where} acquisition", f"must be a name or \"package.module:attr\", got {acq!r}")
    try:
        from roial_torch.acquisition.factory import resolve_acquisition

        resolve_acquisition(acq, options=table.get("options") or None)
    except (ValueError, TypeError, ImportError, AttributeError) as err:
        raise fail(f"{where} acquisition", str(err)) from None
    for key in ("options", "settings"):
        if not isinstance(table.get(key, {}), Mapping):
            raise fail(f"{where} {key}", "must be a table")
    settings = dict(table.get("settings", {}))
    bad = sorted(set(settings) - set(_PRESET_FIELDS))
    if bad:
        raise fail(f"{where} settings", f"unknown setting(s) {bad}; allowed: {list(_PRESET_FIELDS)}")
    if set(settings) & set(_GRID_KEYS) - {"noise"}:
        raise fail(f"{where} settings",
                   "give roi_lambda and subset_size as grid axes (roi_lambda = [...]), not settings")
    initial = table.get("initial_random", 1)
    if not is_integer(initial) or initial < 0:
        raise fail(f"{where} initial_random", f"must be an integer >= 0, got {initial!r}")
    refit = None
    if "refit_every" in table:
        if "refit" in table:
            raise fail(where, "give refit_every or a refit table, not both")
        try:
            refit = RefitPolicy(every=table["refit_every"])
        except SettingError as err:
            raise fail(f"{where} refit_every", err.problem) from None
    elif "refit" in table:
        policy = table["refit"]
        if not isinstance(policy, Mapping) or "every" not in policy:
            raise fail(f"{where} refit", "must be a table with every (and optionally start_after, learn)")
        _check_keys(policy, _REFIT_KEYS, f"{where} refit", fail)
        learn = policy.get("learn")
        if learn is not None and (isinstance(learn, str) or not isinstance(learn, Sequence)):
            raise fail(f"{where} refit learn", f"must be a list of hyperparameter names, got {learn!r}")
        try:
            refit = RefitPolicy.from_dict(policy)
        except ValueError as err:
            raise fail(f"{where} refit", str(err)) from None
    if "hyperparameters" in table:
        if refit is not None:
            raise fail(where, "give a refit policy or hyperparameters, not both")
        try:
            settings["hyperparameters"] = get_hyperparameter_policy(table["hyperparameters"])
        except SettingError as err:
            raise fail(f"{where} hyperparameters", err.problem) from None
    try:
        preset = base.replace(acquisition=acq, refit=refit, **settings)
    except (ValueError, TypeError) as err:
        raise fail(f"{where} settings", str(err)) from None
    own = {k: _axis(k, table[k], where, fail) for k in _GRID_KEYS if k in table}
    merged = {k: own[k] if k in own else axes.get(k, ()) for k in _GRID_KEYS}
    if not merged["noise"]:
        merged["noise"] = (None,)
    return StrategySpec(
        name=str(name), preset=preset, options=dict(table.get("options", {})), initial_random=initial,
        population=informed, **merged,
    )


# ---------------------------------------------------------------------- cell files
def _study_json(study: SimulatedStudy) -> str:
    return study.identity()


def _write_cell(path: Path, study: SimulatedStudy, table: Any) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pa.Table.from_pandas(table, preserve_index=False)
    t = t.replace_schema_metadata({**(t.schema.metadata or {}), CELL_METADATA_KEY: _study_json(study).encode()})
    write_atomically(path, lambda fh: pq.write_table(t, fh), prefix=_TEMP_PREFIX)


def _read_cell(path: Path, study: SimulatedStudy) -> Any | None:
    """The cell's table, or ``None`` (with a warning) when the file is damaged or another cell's."""
    import pyarrow.parquet as pq

    try:
        t = pq.read_table(path)
    except Exception as err:  # a damaged file of any kind: the cell is run again
        warnings.warn(f"{path}: unreadable cell file ({type(err).__name__}: {err}); running the cell again.",
                      RuntimeWarning, stacklevel=3)
        return None
    meta = (t.schema.metadata or {}).get(CELL_METADATA_KEY)
    if meta is None or meta.decode() != _study_json(study) or t.num_rows != len(study.checkpoints):
        warnings.warn(f"{path}: the file does not hold this cell's results; running the cell again.",
                      RuntimeWarning, stacklevel=3)
        return None
    return t.to_pandas()


# ---------------------------------------------------------------------- execution
def _init_worker() -> None:
    if "torch" not in sys.modules:  # a fresh worker: its thread pools are not made yet
        os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def _init_pool_worker(parent: int) -> None:
    """A local worker's initialiser: one torch thread, and exit as soon as the sweep process
    is gone (killed by SIGKILL or SIGTERM, which run no clean-up), instead of finishing cells
    nobody will write."""
    import threading

    _init_worker()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="roial-sweep-parent-watch", daemon=True).start()


def run_cell(study: SimulatedStudy) -> Any:
    """A worker's task: :func:`~roial_torch.simulation.runner.run_study` with one torch thread."""
    _init_worker()
    return run_study(study)


class InProcessExecutor(Executor):
    """A synchronous :class:`concurrent.futures.Executor`: :meth:`submit` runs the call at once,
    in this process, and returns its finished future. The call runs with one torch thread, as
    a worker's does; the process's thread count is restored after it."""

    def __init__(self) -> None:
        self._shutdown = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        if self._shutdown:
            raise RuntimeError("cannot schedule new futures after shutdown")
        import torch

        future: Future = Future()
        threads = torch.get_num_threads()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as err:  # the future holds it, as a worker's would
            future.set_exception(err)
        finally:
            torch.set_num_threads(threads)
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._shutdown = True


@contextlib.contextmanager
def _executor(workers: int, scheduler: str | None, cells: int) -> Iterator[tuple[Executor, int]]:
    """The executor of a run and how many cells it may hold at once: in this process (one at a
    time, so each is written as it finishes), local worker processes, or a Dask cluster's
    (``Client.get_executor``)."""
    if scheduler is not None:
        from distributed import Client

        with Client(scheduler, set_as_default=False) as client:
            yield client.get_executor(pure=False), cells
    elif workers == 1:
        yield InProcessExecutor(), 1
    else:
        import multiprocessing

        workers = min(workers, cells)
        ctx = multiprocessing.get_context("spawn")  # no fork of a process holding torch's thread pools
        yield ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_pool_worker,
                                  initargs=(os.getpid(),)), workers


def _run_cells(
    executor: Executor, studies: Sequence[SimulatedStudy], max_pending: int
) -> Iterator[tuple[SimulatedStudy, Any]]:
    """``(study, table)`` of each study as its cell finishes, from ``executor``, with at most
    ``max_pending`` cells submitted and not yet returned. Leaving early (an error, an
    interrupt) cancels the cells not started and does not wait for the running ones."""
    todo = iter(studies)
    pending: dict[Future, SimulatedStudy] = {}
    try:
        while True:
            for s in itertools.islice(todo, max(max_pending - len(pending), 0)):
                pending[executor.submit(run_cell, s)] = s
            if not pending:
                return
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield pending.pop(fut), fut.result()
    finally:
        for fut in pending:
            fut.cancel()
        executor.shutdown(wait=False)


class _NoProgress:
    """What :func:`run_sweep` uses for a bar when ``progress=False``: nothing is imported or shown."""

    def set_postfix_str(self, *args: Any, **kwargs: Any) -> None:
        pass

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total_trials: int, done_trials: int, cells: int, done_cells: int, enabled: bool):
    if not enabled:  # no tqdm import: in a notebook without ipywidgets tqdm.auto warns on import
        return _NoProgress()
    from tqdm.auto import tqdm

    bar = tqdm(total=total_trials, initial=done_trials, unit="trial", desc="sweep", dynamic_ncols=True,
               smoothing=0.1)
    bar.set_postfix_str(f"cells {done_cells}/{cells}")
    return bar


def run_sweep(
    sweep: Sweep | str | os.PathLike,
    out: str | os.PathLike | None = None,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    progress: bool = False,
    csv: bool = False,
) -> Any:
    """Run every cell of a sweep that is not finished yet; return the whole results table.

    Args:
        sweep: A :class:`Sweep` or the path of a sweep file.
        out: The output folder (default: ``<sweep file stem>-results`` beside the file).
        workers: Local worker processes (1: in this process).
        scheduler: A Dask scheduler address (``tcp://HOST:PORT``) to run the cells on instead.
        progress: Show a tqdm bar (trials done, trials per second, time left, cells done).
        csv: Also write ``results.csv``.

    Returns:
        The :class:`pandas.DataFrame` of every cell, in the sweep's order (also in
        ``results.parquet``).

    Raises:
        SweepError: for a bad sweep file.
        ValueError: for ``workers < 1`` or no output folder for a sweep given as an object.
    """
    import pandas as pd

    if not isinstance(sweep, Sweep):
        if out is None:
            p = Path(sweep)
            out = p.with_name(f"{p.stem}-results")
        sweep = Sweep.from_toml(sweep)
    if out is None:
        raise ValueError("give the output folder (out=...) for a Sweep object.")
    if not is_integer(workers) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}.")
    out = Path(out)
    cells_dir = out / "cells"
    cells_dir.mkdir(parents=True, exist_ok=True)
    for stale in cells_dir.glob(f"{_TEMP_PREFIX}*"):  # a cell being written when a run was killed
        stale.unlink()
    studies = sweep.studies()
    tables: dict[str, Any] = {}
    for s in studies:
        path = cells_dir / f"{s.key}.parquet"
        if path.exists():
            t = _read_cell(path, s)
            if t is not None:
                tables[s.key] = t
    pending = [s for s in studies if s.key not in tables]
    total_trials = sum(s.trials for s in studies)
    done_trials = total_trials - sum(s.trials for s in pending)
    bar = _progress(total_trials, done_trials, len(studies), len(tables), progress)
    start = time.perf_counter()
    ran = 0
    try:
        if pending:
            with _executor(workers, scheduler, len(pending)) as (executor, max_pending):
                for s, table in _run_cells(executor, pending, max_pending):
                    _write_cell(cells_dir / f"{s.key}.parquet", s, table)
                    tables[s.key] = table
                    ran += 1
                    bar.set_postfix_str(f"cells {len(tables)}/{len(studies)}", refresh=False)
                    bar.update(s.trials)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    results = pd.concat([tables[s.key] for s in studies], ignore_index=True)
    write_atomically(out / RESULTS_FILE, lambda fh: results.to_parquet(fh, index=False), prefix=_TEMP_PREFIX)
    if csv:
        write_atomically(out / "results.csv", lambda fh: results.to_csv(fh, index=False), text=True,
                         prefix=_TEMP_PREFIX)
    record = {
        "sweep": sweep.source, "cells": len(studies), "cells_run": ran, "cells_skipped": len(studies) - len(pending),
        "trials_run": sum(s.trials for s in pending), "wall_seconds": round(wall, 3), "workers": workers,
        "scheduler": scheduler, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "versions": _versions(),
    }
    with open(out / "runs.jsonl", "a", encoding="utf-8") as fh:
        fh.write(json.dumps(record) + "\n")
    results.attrs["run"] = record
    return results


def _versions() -> dict[str, str]:
    """The versions that computed a run's cells (a resumed sweep reuses cells of any version)."""
    from importlib.metadata import PackageNotFoundError, version

    import roial_torch

    out = {"roial_torch": roial_torch.__version__}
    for name in ("torch", "gpytorch", "botorch"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:  # pragma: no cover - they are dependencies
            out[name] = "unknown"
    return out


def load_results(path: str | os.PathLike) -> Any:
    """A results table from ``results.parquet``, a ``.csv`` file, or a sweep's output folder.

    Raises:
        FileNotFoundError: when there is no results table there.
    """
    import pandas as pd

    p = Path(path)
    if p.is_dir():
        p = p / RESULTS_FILE
    if not p.exists():
        raise FileNotFoundError(f"{p}: no results table (run the sweep first: roial sweep SWEEP.toml).")
    return pd.read_csv(p) if p.suffix == ".csv" else pd.read_parquet(p)
