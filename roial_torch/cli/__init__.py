r"""The ``roial`` command line: create, run, inspect and export studies; simulate the loop.

Subcommands::

    roial init STUDY.toml [--db PATH]      create a study database (default STUDY.db)
    roial run STUDY.db                     interactive trials (stop with q / Ctrl-C / EOF, resume any time)
    roial status STUDY.db [--model] [--noise [--refit]]   progress, last trial, ROI, predicted labels, warnings
    roial export STUDY.db --csv OUT.csv | --json OUT.json [--overwrite]
    roial serve STUDY.db [--host 127.0.0.1] [--port 8765] [--token TOKEN]   HTTP API and live page
    roial simulate [--dim 2] [--trials 60] [--seed 0] [--acquisition NAME|module:attr] [--out DIR]
    roial sweep SWEEP.toml [--out DIR] [--workers N | --scheduler tcp://HOST:PORT] [--csv]
    roial figures RESULTS [--out DIR] [--format png,pdf] [--at 80,240] [--reference CONDITION]

The command line only parses, prints and maps errors to exit codes; the work is done by the
library (:mod:`roial_torch.studies`, :mod:`roial_torch.simulation`,
:mod:`roial_torch.simulation.sweep`, :mod:`roial_torch.simulation.figures`). Each subcommand's
module is imported when it runs, and ``--help``, ``status`` and ``export`` never import torch,
so they answer at once.

``run`` commits every answer to the database before the next suggestion is computed, and
records every suggestion before it is shown, so that a run stopped at any point (even
killed) resumes with all answered trials and shows the same pending suggestion. Every failure
is one line ``roial: error: ...`` and an exit code (:mod:`roial_torch.cli.common`): 0 success
(or stopped by the user), 1 unusable study or output file, 2 bad arguments or study file
(TOML), 3 study locked by another process, 4 study cannot be written (the pending answer was
not recorded), 130 interrupted by Ctrl-C, 141 output closed early.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from collections.abc import Sequence

from roial_torch.cli.common import (
    EXIT_BROKEN_PIPE,
    EXIT_CODES,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    CLIError,
    describe_library_error,
)
from roial_torch.cli.serve import add_parser as add_serve_parser
from roial_torch.presets import DEFAULT, PRESETS
from roial_torch.vocabulary import ACQUISITION_NAMES

__all__ = ["build_parser", "main"]


def _import_holding_interrupts(name: str):
    """Import ``name`` with Ctrl-C held until the import is done, then deliver it.

    A ``KeyboardInterrupt`` that lands inside an import (torch, NumPy and SciPy take a second or
    more to import) leaves a package half-initialised; the next import of it then recurses
    without end and the command dies of a ``RecursionError`` with a traceback instead of
    exiting 130. Signal handlers belong to the main thread: elsewhere the import is plain.
    """
    if threading.current_thread() is not threading.main_thread():
        return importlib.import_module(name)
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        module = importlib.import_module(name)
    finally:
        signal.signal(signal.SIGINT, previous)
        if held:  # delivered again to the handler it was meant for (KeyboardInterrupt by default)
            signal.raise_signal(signal.SIGINT)
    return module


def _command(module: str, name: str):
    def run(args: argparse.Namespace) -> int:
        return getattr(_import_holding_interrupts(f"roial_torch.cli.{module}"), name)(args)

    return run


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="roial",
        description="ROIAL: learn a person's preference landscape from ordinal labels and pairwise preferences.",
        epilog=EXIT_CODES,
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    q = sub.add_parser("init", help="create a study database from a TOML study file")
    q.add_argument("study", metavar="STUDY.toml", help="the study file (space, categories, model, trials)")
    q.add_argument("--db", metavar="PATH", help="database to create (default: STUDY.db next to the TOML file)")
    q.set_defaults(func=_command("study", "cmd_init"))

    q = sub.add_parser("run", help="run (or resume) the interactive trials of a study")
    q.add_argument("study", metavar="STUDY.db", help="the study database (made by roial init)")
    q.set_defaults(func=_command("study", "cmd_run"))

    q = sub.add_parser("status", help="show a study's progress, current model and logged warnings")
    q.add_argument("study", metavar="STUDY.db", help="the study database (read only; a running study can be watched)")
    q.add_argument("--model", action="store_true",
                   help="rebuild the model from the trials instead of showing the summary roial run recorded")
    q.add_argument("--noise", action="store_true",
                   help="rebuild the model from the trials and report the participant's label and preference noise "
                        "as the model uses it (c_o, c_p, gaps/c_o, c_p/c_o: the values in force, from the "
                        "hyperparameter policy's last refresh, with 90%% posterior intervals)")
    q.add_argument("--refit", action="store_true",
                   help="with --noise: a fresh posterior of every answer (lengthscales included) instead of the "
                        "values in force")
    q.set_defaults(func=_command("records", "cmd_status"))

    q = sub.add_parser("export", help="export a study's trials as CSV and/or JSON")
    q.add_argument("study", metavar="STUDY.db", help="the study database (read only)")
    q.add_argument("--csv", metavar="OUT.csv",
                   help="write the trials as CSV, one row per trial (index from 0, trial_number from 1)")
    q.add_argument("--json", metavar="OUT.json", help="write the configuration and the trials as JSON")
    q.add_argument("--overwrite", action="store_true", help="replace existing output files")
    q.set_defaults(func=_command("records", "cmd_export"))

    add_serve_parser(sub)

    q = sub.add_parser("simulate", help="run the whole loop against a simulated user (no files needed)")
    q.add_argument("--dim", type=int, default=2, help="parameters of the simulated action space (default: %(default)s)")
    q.add_argument("--trials", type=int, default=60, help="trials to run (default: %(default)s)")
    q.add_argument("--seed", type=int, default=0,
                   help="seed of the simulated user, its landscape and the loop (default: %(default)s)")
    q.add_argument(
        "--acquisition", default=None, metavar="NAME",
        help=f"{', '.join(ACQUISITION_NAMES)}, or package.module:attr (a BoTorch acquisition class or a factory; "
        "a module in the working folder is found); default: the preset's ("
        + ", ".join(f"{p.acquisition} for {name}" for name, p in PRESETS.items()) + ")",
    )
    q.add_argument("--preset", default="paper-simulation",
                   help=f"loop settings: {', '.join(PRESETS)} ({DEFAULT.name}: the library default, ROIAL(space)'s) "
                   "(default: %(default)s, the paper's 3-D simulation)")
    q.add_argument("--hyperparameters", default=None, metavar="POLICY",
                   help="what the loop learns of the participant: fixed, map, posterior (learned values for "
                   "what you see, fixed queries) or map-queries (default: the preset's)")
    q.add_argument("--grid", type=int, default=None, help="values per axis (default: 30 in 2-D, 20 in 3-D)")
    q.add_argument("--out", metavar="DIR", default="roial-simulation", help="results folder (default: %(default)s)")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_command("simulate", "cmd_simulate"))

    q = sub.add_parser("sweep", help="run (or resume) a simulation sweep from a TOML sweep file")
    q.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (benchmarks, strategies, settings, seeds)")
    q.add_argument("--out", metavar="DIR", help="results folder (default: SWEEP-results beside the file)")
    q.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: the number of CPUs; 1: in this process)")
    q.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the cells on this Dask distributed scheduler")
    q.add_argument("--csv", action="store_true", help="also write results.csv")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_command("sweep", "cmd_sweep"))

    q = sub.add_parser("figures", help="draw the simulation figures and a Markdown summary from a results table")
    q.add_argument("results", metavar="RESULTS", help="a sweep's results folder, results.parquet or a .csv")
    q.add_argument("--out", metavar="DIR", help="figures folder (default: RESULTS/figures)")
    q.add_argument("--format", default="png", help="comma-separated: png, pdf, svg (default: %(default)s)")
    q.add_argument("--at", metavar="TRIALS",
                   help="checkpoints of the confusion matrices and summary (default: 80,last)")
    q.add_argument("--reference", metavar="CONDITION", help="reference condition of the paired differences")
    q.add_argument("--prefix", default="", help="prefix of the file names")
    q.set_defaults(func=_command("sweep", "cmd_figures"))
    return p


def _quiet_stdout() -> None:
    """After a closed pipe: send what is left to /dev/null, so exiting prints nothing more."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass  # no real stdout (tests): nothing to silence


def _import_from_working_folder() -> None:
    """Let ``module:attr`` names (``--acquisition mymodule:Rule``, a study file's acquisition)
    find modules in the working folder, as ``python -m roial_torch.cli`` finds them.

    ``python -m`` puts the working folder first on ``sys.path``; the ``roial`` console script
    puts its own folder there instead, so without this ``mymodule.py`` beside the study would
    not be found. Sweep workers started as new processes inherit ``sys.path``.
    """
    try:
        cwd = os.getcwd()
    except OSError:  # the working folder was deleted: nothing to import from it
        return
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)


def _flush_stdout(code: int) -> int:
    """Flush standard output here, where a closed pipe can be handled: ``code``, or
    :data:`~roial_torch.cli.common.EXIT_BROKEN_PIPE` if the reader is gone.

    A buffered stdout (a pipe or a file) is otherwise flushed by the interpreter as it exits,
    too late to catch: Python then prints "Exception ignored ... BrokenPipeError" and exits 120.
    """
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except (AttributeError, ValueError):
        pass  # no stdout, or a closed one: nothing to flush
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``roial`` console script; returns the exit code."""
    try:  # a path that is not UTF-8 is printed with escapes, never an exception
        sys.stdout.reconfigure(errors="backslashreplace")
    except (AttributeError, ValueError):
        pass  # a replaced stdout (tests) keeps its own setting
    _import_from_working_folder()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit:  # --help printed, or a usage error reported on stderr
        if _flush_stdout(EXIT_OK) == EXIT_BROKEN_PIPE:
            return EXIT_BROKEN_PIPE
        raise
    # The loop's matrices are small (n x n with n the number of trials): one BLAS thread is
    # fastest; on a loaded 2-core machine more threads made the default simulation 5x slower.
    threads = os.environ.get("ROIAL_NUM_THREADS", "1")
    if not (threads.strip().isascii() and threads.strip().isdigit()) or int(threads) < 1:
        print(f"roial: error: ROIAL_NUM_THREADS must be a positive integer, got {threads!r}", file=sys.stderr)
        return EXIT_USAGE
    os.environ["ROIAL_NUM_THREADS"] = threads.strip()
    try:
        return _flush_stdout(int(args.func(args)))
    except CLIError as e:
        print(f"roial: error: {e}", file=sys.stderr)
        return _flush_stdout(e.code)
    except KeyboardInterrupt:
        print("\nroial: interrupted", file=sys.stderr)
        return _flush_stdout(EXIT_INTERRUPTED)
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except Exception as e:  # the library's own one-line errors
        described = describe_library_error(e, getattr(args, "study", ""))
        if described is None:
            raise
        print(f"roial: error: {described[0]}", file=sys.stderr)
        return _flush_stdout(described[1])
