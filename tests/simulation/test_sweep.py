import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pandas as pd
import pytest
import torch

from roial_torch.simulation.sweep import Sweep, SweepError, comparable, load_results, run_sweep

REPO = Path(__file__).resolve().parents[2]

SWEEP = """
benchmark = "tests.extension_benchmarks:TINY"
functions = 2
seeds = [5]
trials = 6
checkpoints = 3

[strategies.roial]
acquisition = "roial"

[strategies.random]
acquisition = "random"
roi_lambda = ["none"]

[grid]
roi_lambda = [-0.45, "none"]
"""


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sweep") / "tiny.toml"
    p.write_text(SWEEP)
    return p


@pytest.fixture(scope="module")
def reference_dir(sweep_file, tmp_path_factory) -> Path:
    """The uninterrupted sweep, run in this process."""
    out = tmp_path_factory.mktemp("reference")
    run_sweep(sweep_file, out)
    return out


@pytest.fixture(scope="module")
def reference(reference_dir) -> pd.DataFrame:
    return load_results(reference_dir)


def test_cells_in_sweep_order(sweep_file):
    sweep = Sweep.from_toml(sweep_file)
    cells = sweep.studies()
    assert sweep.checkpoints == (0, 3, 6)
    got = [(c.function, c.seed, c.strategy, c.preset.roi_lambda) for c in cells]
    assert got == [(k, 5, s, lam) for k in (0, 1)
                   for s, lam in (("roial", -0.45), ("roial", None), ("random", None))]
    assert all(c.preset.subset_size == "all" and c.ordinal_noise == 0.1 for c in cells)  # the benchmark's defaults
    assert len({c.key for c in cells}) == 6


def test_reference_table(reference):
    assert len(reference) == 6 * 3
    assert reference["strategy"].tolist()[:3] == ["roial"] * 3
    assert reference.groupby(["function", "strategy", "roi_lambda"]).size().eq(3).all()
    # random actions do not avoid the region of avoidance; nothing else to check for so few trials
    assert (reference["roa_visits"] >= 0).all()


def _finished(cells: Path) -> list[Path]:
    return sorted(p for p in cells.glob("*.parquet") if not p.name.startswith("."))


def test_sigkill_mid_sweep_then_resume_equals_uninterrupted(sweep_file, reference, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "roial_torch.cli", "sweep", str(sweep_file), "--out", str(out), "--workers", "1",
           "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    cells = out / "cells"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if cells.is_dir() and _finished(cells):
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    done = len(_finished(cells))
    assert 1 <= done < 6, f"the kill came after {done} of 6 cells: {proc.stderr.read().decode()[-500:]}"
    assert not (out / "results.parquet").exists()
    # a half-written cell (the temporary file of the kill) and a damaged cell file: both harmless
    (cells / ".tmp-0123456789abcdef-1-0.parquet").write_bytes(b"PAR1 half a file")
    victim = _finished(cells)[0]
    victim.write_bytes(victim.read_bytes()[:100])
    with pytest.warns(RuntimeWarning, match="unreadable cell file"):
        resumed = run_sweep(sweep_file, out)
    run = resumed.attrs["run"]
    import botorch

    import roial_torch

    versions = run["versions"]
    assert versions["roial_torch"] == roial_torch.__version__ and versions["botorch"] == botorch.__version__
    assert run["cells_skipped"] == done - 1 and run["cells_run"] == 6 - done + 1
    assert not list(cells.glob(".tmp-*"))
    pd.testing.assert_frame_equal(comparable(resumed), comparable(reference))
    pd.testing.assert_frame_equal(comparable(load_results(out)), comparable(reference))
    again = run_sweep(sweep_file, out)  # nothing left to do
    assert again.attrs["run"]["cells_run"] == 0
    pd.testing.assert_frame_equal(again, resumed)


def test_no_progress_bar_needs_no_tqdm(sweep_file, reference_dir, monkeypatch):
    # tqdm.auto warns when imported in a notebook without ipywidgets: progress=False must not import it
    monkeypatch.setitem(sys.modules, "tqdm.auto", None)  # any import of it now raises ImportError
    again = run_sweep(sweep_file, reference_dir)  # progress=False, the default
    assert again.attrs["run"]["cells_run"] == 0
    with pytest.raises(ImportError):
        run_sweep(sweep_file, reference_dir, progress=True)


def test_dask_cluster_gives_the_same_table(sweep_file, reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1",
                                  protocol="tcp", dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        table = run_sweep(sweep_file, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert table.attrs["run"]["scheduler"] == cluster.scheduler_address
    pd.testing.assert_frame_equal(comparable(table), comparable(reference))


def test_cli_sweep_resume_and_figures(sweep_file, reference_dir, reference, capsys):
    from roial_torch.cli import main

    assert main(["sweep", str(sweep_file), "--out", str(reference_dir), "--workers", "1", "--csv"]) == 0
    cap = capsys.readouterr()
    assert "6 cells: 0 run, 6 already done; 0 trials in" in cap.out and str(reference_dir) in cap.out
    assert "sweep: 100%" in cap.err and "cells 6/6" in cap.err  # tqdm's bar
    csv = pd.read_csv(reference_dir / "results.csv")
    assert len(csv) == 18 and csv["label_error"].tolist() == pytest.approx(reference["label_error"].tolist())
    assert main(["figures", str(reference_dir), "--at", "3,6"]) == 0
    files = capsys.readouterr().out.split()
    assert sorted(Path(f).name for f in files) == ["summary.md", "tiny-bump-confusion.png", "tiny-bump-curves.png"]
    assert all(Path(f).parent == reference_dir / "figures" and Path(f).stat().st_size > 1000 for f in files)
    assert main(["figures", str(reference_dir / "nothing")]) == 1
    assert "no results table" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, message",
    [
        ('benchmark = "paper-3d"\ncolour = 1\n[strategies.a]\n', r"the top level: unknown key\(s\) \['colour'\]"),
        ('benchmark = "paper-3d"\n[strategies.a]\nacqusition = "roial"\n', r"\[strategies.a\]: unknown key\(s\) \['acqusition'\]"),
        ('benchmark = "paper-3d"\n[strategies.a]\n[grid]\nlambda = [0.1]\n', r"\[grid\]: unknown key\(s\) \['lambda'\]"),
        ('benchmark = "paper-3d"\n[strategies.a]\n[grid]\nroi_lambda = ["big"]\n', "roi_lambda: entries are numbers"),
        ('benchmark = "paper-3d"\n[strategies.a]\n[grid]\nnoise = [0.1]\n', r"noise: entries are \[c_o, c_p\] pairs"),
        ('benchmark = "paper-3d"\n[strategies.a]\n[grid]\nsubset_size = [0]\n', "subset_size: entries are integers"),
        ('benchmark = "paper-3d"\ntrials = 20\ncheckpoints = [10, 30]\n[strategies.a]\n', "checkpoints: must be increasing"),
        ('benchmark = "paper-3d"\nfunctions = 0\n[strategies.a]\n', "functions: a count must be >= 1"),
        ('benchmark = "hartmann3"\nfunctions = 2\n[strategies.a]\n', "functions: benchmark 'hartmann3' has 1 function"),
        ('benchmark = "paper-4d"\n[strategies.a]\n', "benchmark: unknown benchmark 'paper-4d'"),
        ('benchmark = "paper-3d"\n', r"\[strategies\]: give at least one strategy"),
        ('benchmark = "paper-3d"\n[strategies.a]\nacquisition = "nope"\n', r"\[strategies.a\] acquisition: .*nope"),
        ('benchmark = "paper-3d"\n[strategies.a]\nsettings = {lenghtscales = 0.2}\n', r"unknown setting\(s\) \['lenghtscales'\]"),
        ('functions = 3\n[strategies.a]\n', "missing key 'benchmark'"),
        ('benchmark = "paper-3d"\n[strategies.a\n', "not valid TOML"),
    ],
)
def test_sweep_file_errors_name_the_file_table_and_key(tmp_path, text, message):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(SweepError, match=message) as info:
        Sweep.from_toml(p)
    assert str(info.value).startswith(f"{p}: ")


def test_cli_sweep_file_error_is_a_usage_error(tmp_path, capsys):
    from roial_torch.cli import main

    p = tmp_path / "bad.toml"
    p.write_text('benchmark = "paper-3d"\n[strategies.a]\nbeta = 2\n')
    assert main(["sweep", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("roial: error: ") and "unknown key(s) ['beta']" in err and "Traceback" not in err


def test_strategy_axes_settings_and_duplicates():
    sweep = Sweep.from_dict({
        "benchmark": "paper-3d", "trials": 20, "checkpoints": [10, 20], "functions": [4],
        "strategies": {
            "fit": {"acquisition": "roial", "refit_every": 10, "settings": {"lengthscales": 0.2},
                    "noise": [[0.0, 0.02]]},
            "plain": {"roi_lambda": ["none"]},
        },
        "grid": {"roi_lambda": [-0.45, 0.45], "subset_size": [5, "all"]},
    })
    cells = sweep.studies()
    fit = [c for c in cells if c.strategy == "fit"]
    plain = [c for c in cells if c.strategy == "plain"]
    assert len(fit) == 4 and all(c.ordinal_noise == 0.0 and c.preset.refit.every == 10 for c in fit)
    assert fit[0].preset.lengthscales == 0.2 and '"settings": [["lengthscales", 0.2]]' in fit[0].identity()
    assert len(plain) == 2 and {c.preset.subset_size for c in plain} == {5, "all"}
    assert all(c.preset.roi_lambda is None for c in plain) and all(c.function == 4 for c in cells)
    assert all(c.columns()["roi_lambda"] == math.inf for c in plain)  # "no ROI" in the tables
    with pytest.raises(SweepError, match=r"\[strategies.plain\] roi_lambda: repeated entries"):
        Sweep.from_dict({"benchmark": "paper-3d", "strategies": {"plain": {"roi_lambda": ["none", "inf"]}}})


def test_refit_table_reaches_the_loop_and_keys_stay_stable():
    from roial_torch.loop import RefitPolicy
    from roial_torch.simulation.benchmarks import get_benchmark
    from roial_torch.simulation.runner import SimulatedStudy, loop_for

    sweep = Sweep.from_dict({
        "benchmark": "paper-3d", "trials": 20, "checkpoints": [20], "functions": [1],
        "strategies": {
            "learn": {"acquisition": "roi-variance",
                      "refit": {"every": 5, "start_after": 10, "learn": ["ordinal_noise", "threshold_gaps"]}},
            "old": {"refit_every": 10},
        },
    })
    learn, old = sweep.studies()
    policy = RefitPolicy(every=5, start_after=10, learn=("ordinal_noise", "threshold_gaps"))
    assert learn.preset.refit == policy and old.preset.refit == RefitPolicy(every=10)
    bench = get_benchmark("paper-3d")
    assert loop_for(learn, bench).refit_policy == policy
    assert [n for n in range(1, 21) if policy.due(n)] == [10, 15, 20]
    # keys as the sweeps recorded them before a study held a preset: old sweeps' cell files stay valid
    base = SimulatedStudy(benchmark="paper-3d")
    assert base.resolved().key == "f4beb720064ca822"
    third = SimulatedStudy(benchmark="paper-3d", function=3)
    assert third.with_settings(refit=RefitPolicy(every=10)).resolved().key == "6757c00a46e0f6ab"
    assert third.with_settings(
        refit=RefitPolicy(every=10, start_after=5, learn=("ordinal_noise",))
    ).resolved().key == "1d56cf918427fcc2"
    assert base.with_settings(roi_lambda=None, lengthscales=0.2).resolved().key == "b720535c2a7f3cd7"
    assert learn.key != learn.with_settings(refit=RefitPolicy(every=5, start_after=10)).key
    with pytest.raises(ValueError, match=r"unknown hyperparameter\(s\) \['colour'\]"):
        base.with_settings(refit={"every": 5, "learn": ("colour",)})


@pytest.mark.parametrize(
    "table, message",
    [
        ('refit_every = 5\nrefit = {every = 5}', "give refit_every or a refit table, not both"),
        ('refit = {start_after = 5}', "must be a table with every"),
        ('refit = 5', "must be a table with every"),
        ('refit = {every = 5, often = true}', r"refit: unknown key\(s\) \['often'\]"),
        ('refit = {every = 0}', "every must be a positive integer"),
        ('refit = {every = 5, start_after = -1}', "start_after must be a non-negative integer"),
        ('refit = {every = 5, learn = "ordinal_noise"}', "learn: must be a list"),
        ('refit = {every = 5, learn = ["lengthscale"]}', r"unknown hyperparameter\(s\) \['lengthscale'\]"),
    ],
)
def test_refit_table_errors(tmp_path, table, message):
    p = tmp_path / "bad.toml"
    p.write_text(f'benchmark = "paper-3d"\n[strategies.a]\n{table}\n')
    with pytest.raises(SweepError, match=message) as info:
        Sweep.from_toml(p)
    assert str(info.value).startswith(f"{p}: [strategies.a]")


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_exit_when_the_sweep_process_is_killed(tmp_path, sig):
    """A killed ``roial sweep --workers 2`` leaves no worker computing cells nobody will write."""
    p = tmp_path / "slow.toml"
    p.write_text(SWEEP.replace("trials = 6", "trials = 400").replace("checkpoints = 3", "checkpoints = 200"))
    cmd = [sys.executable, "-m", "roial_torch.cli", "sweep", str(p), "--out", str(tmp_path / "out"), "--workers", "2",
           "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2 and proc.poll() is None:
        time.sleep(0.2)
        workers = [c for c in _children(proc.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    assert len(workers) == 2, "the sweep did not start its workers"
    time.sleep(1.0)  # the workers are running cells now
    proc.send_signal(sig)
    proc.wait(timeout=30)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.2)
    left = [w for w in workers if _alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived the sweep process"


def test_in_process_executor_runs_at_submit_with_one_thread_and_restores_it():
    import torch

    from roial_torch.simulation.sweep import InProcessExecutor

    before = torch.get_num_threads()
    ex = InProcessExecutor()
    fut = ex.submit(torch.get_num_threads)
    assert fut.done() and fut.result() == 1 and torch.get_num_threads() == before
    failed = ex.submit(int, "x")
    assert failed.done() and isinstance(failed.exception(), ValueError)
    ex.shutdown()
    with pytest.raises(RuntimeError, match="after shutdown"):
        ex.submit(int, "1")


def test_cells_are_submitted_no_more_than_the_executor_may_hold(monkeypatch):
    """One code path for every executor: at most ``max_pending`` cells in flight, each yielded
    as it finishes; leaving early cancels what did not start and shuts the executor down."""
    from concurrent.futures import Future

    import roial_torch.simulation.sweep as sweep_module

    class Recording(sweep_module.Executor):
        def __init__(self):
            self.submitted, self.futures, self.shut = [], [], False

        def submit(self, fn, /, *args, **kwargs):
            self.submitted.append(args[0])
            fut = Future()
            self.futures.append(fut)
            if len(self.futures) % 2:  # every other one finishes at once, the others never
                fut.set_result(f"table {args[0]}")
            return fut

        def shutdown(self, wait=True, *, cancel_futures=False):
            self.shut = True

    ex = Recording()
    cells = sweep_module._run_cells(ex, ["a", "b", "c", "d", "e"], 2)
    assert next(cells) == ("a", "table a") and ex.submitted == ["a", "b"]
    assert next(cells) == ("c", "table c") and ex.submitted == ["a", "b", "c"]
    cells.close()
    assert ex.shut and ex.futures[1].cancelled() and not ex.futures[2].cancelled()


POPULATION_SWEEP = """
benchmark = "tests.extension_benchmarks:TINY"
functions = 1
seeds = 2
trials = 4
checkpoints = 2

[population]
participants = [2]
share = [0.8]
trials = 4
newcomer = ["sharing", "stranger"]
shared_lengthscale = 0.2
personal_lengthscale = 0.2

[strategies.alone]
population = false

[strategies.informed]
"""


@pytest.fixture(scope="module")
def population_results(tmp_path_factory):
    path = tmp_path_factory.mktemp("population-sweep") / "population.toml"
    path.write_text(POPULATION_SWEEP)
    return Sweep.from_toml(path), run_sweep(path, path.parent / "out"), path


def test_a_sweep_of_simulated_populations_pairs_the_same_new_participants_alone_and_informed(population_results):
    from roial_torch.simulation.benchmarks import get_benchmark
    from roial_torch.simulation.figures import paired_differences, summary_markdown
    from roial_torch.simulation.runner import POPULATION_COLUMNS, participant_truth

    sweep, table, _ = population_results
    cells = sweep.studies()
    assert [(c.seed, c.strategy, c.population.participants, c.population.newcomer) for c in cells] == [
        (seed, strategy, n, newcomer) for seed in (0, 1) for strategy, n in (("alone", 0), ("informed", 2))
        for newcomer in ("sharing", "stranger")]
    assert len({c.key for c in cells}) == len(cells) == 8
    assert all(c in table.columns for c in (*POPULATION_COLUMNS, "learned_share"))
    alone, informed = table[table["strategy"] == "alone"], table[table["strategy"] == "informed"]
    assert alone["learned_share"].isna().all() and informed["learned_share"].between(0, 1).all()
    assert (informed["earlier_participants"] == 2).all() and (alone["earlier_trials"] == 0).all()
    # alone and informed see the same participant: the same truth
    for a, b in zip(cells[0::4], cells[2::4]):
        assert torch.equal(participant_truth(get_benchmark(a.benchmark), a).utility,
                           participant_truth(get_benchmark(b.benchmark), b).utility)
    d = paired_differences(table)
    assert set(d["reference"]) == {"alone P=0 sharing", "alone P=0 stranger"} and (d["n"] == 2).all()
    assert dict(zip(d["condition"], d["reference"]))["informed P=2 stranger"] == "alone P=0 stranger"
    assert "the reference strategy's condition of the same participants" in summary_markdown(table)


def test_a_population_sweep_resumes_to_the_same_table(population_results, tmp_path):
    _, table, path = population_results
    again = run_sweep(path, path.parent / "out")  # every cell read back
    assert again.attrs["run"]["cells_run"] == 0
    pd.testing.assert_frame_equal(comparable(again), comparable(table))


@pytest.mark.parametrize("extra, message", [
    ("[strategies.informed]\ninitial_random = 0\n", r"\[strategies.informed\] initial_random: an informed strategy"),
    ("[strategies.informed]\nhyperparameters = \"map\"\n", "hyperparameters: an informed strategy"),
])
def test_an_informed_strategy_refuses_what_the_population_sets(extra, message):
    text = POPULATION_SWEEP.replace("[strategies.informed]\n", extra)
    with pytest.raises(SweepError, match=message):
        Sweep.from_dict(tomllib.loads(text))


@pytest.mark.parametrize("text, message", [
    ('benchmark = "paper-3d"\n[strategies.a]\npopulation = true\n', r"population: needs a \[population\] table"),
    ('benchmark = "paper-3d"\n[population]\nshare = [0.5]\n[strategies.a]\n', "missing key 'participants'"),
    ('benchmark = "paper-3d"\n[population]\nshare = [1.5]\nparticipants = 2\n[strategies.a]\n',
     r"\[population\] share: must be numbers in \[0, 1\]"),
    ('benchmark = "paper-3d"\n[population]\nshare = 0.5\nparticipants = 2\nnewcomer = "alien"\n[strategies.a]\n',
     "newcomer: entries are"),
    ('benchmark = "paper-3d"\n[population]\nshare = 0.5\nparticipants = 2\ncolour = 1\n[strategies.a]\n',
     r"unknown key\(s\) \['colour'\]"),
])
def test_population_sweep_errors_name_the_table_and_key(text, message):
    with pytest.raises(SweepError, match=message):
        Sweep.from_dict(tomllib.loads(text))
