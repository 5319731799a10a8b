"""Tests of the ``roial`` command line (roial_torch/cli.py), interactive runs driven by pexpect."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import textwrap

import pexpect
import pytest
import torch

from roial_torch.cli import main
from roial_torch.loop import ROIAL
from roial_torch.studies import StudyStore

STUDY_TOML = textwrap.dedent(
    """\
    [study]
    name = "cli test"
    seed = 3
    training_trials = 4
    validation_trials = 2

    [space]
    type = "grid"

    [[space.parameters]]
    name = "step length"
    lower = 0.1
    upper = 0.2
    num_values = 6
    units = "m"

    [[space.parameters]]
    name = "duration"
    lower = 0.8
    upper = 1.2
    num_values = 5
    units = "s"

    [[categories]]
    name = "bad"
    description = "You never want to repeat this."

    [[categories]]
    name = "ok"
    description = "Acceptable."

    [[categories]]
    name = "good"
    description = "You would walk like this all day."

    [model]
    lengthscales = [0.03, 0.12]
    thresholds = [-0.5, 0.5]
    ordinal_noise = 0.1
    preference_noise = 0.015

    [acquisition]
    roi_lambda = 0.45
    subset_size = "all"
    """
)

ENV = dict(os.environ, ROIAL_NUM_THREADS="1", PYTHONUNBUFFERED="1", TERM="dumb")
TRY = re.compile(r"Try: ([^\r\n]+)\r?\n")


def _init(tmp_path, name="study"):
    toml = tmp_path / f"{name}.toml"
    toml.write_text(STUDY_TOML)
    assert main(["init", str(toml)]) == 0
    return tmp_path / f"{name}.db"


def _spawn(*args):
    return pexpect.spawn(
        sys.executable, ["-m", "roial_torch.cli", *args], env=ENV, encoding="utf-8", timeout=60, echo=False
    )


def _next_action(child) -> str:
    child.expect(TRY)
    return child.match.group(1).strip()


def test_init_errors_are_clear(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(STUDY_TOML.replace("thresholds = [-0.5, 0.5]", "thresholds = [0.5, -0.5]"))
    assert main(["init", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "model.thresholds" in err and "increasing" in err and "Traceback" not in err
    broken = tmp_path / "broken.toml"
    broken.write_text("[study\nname = 1")
    assert main(["init", str(broken)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert not (tmp_path / "bad.db").exists() and not (tmp_path / "broken.db").exists()
    db = _init(tmp_path)
    assert db.exists()
    out = capsys.readouterr().out
    assert "Created study 'cli test'" in out and "30 actions" in out
    assert main(["init", str(tmp_path / "study.toml")]) == 1  # never overwrites
    assert "already exists" in capsys.readouterr().err
    assert main(["init", str(tmp_path / "study.toml"), "--db", str(tmp_path / "other.db")]) == 0


def test_run_killed_mid_trial_resumes_with_the_same_suggestion(tmp_path):
    db = _init(tmp_path)
    (tmp_path / "ref").mkdir()
    ref_db = _init(tmp_path / "ref")

    # --- interrupted run: two answered trials (with invalid answers re-asked), killed at the third
    child = _spawn("run", str(db))
    child.expect("0 = bad: You never want to repeat this.")
    a1 = _next_action(child)
    child.expect(r"Label \[0-2 or name\]: ")
    child.sendline("7")
    child.expect("Invalid")
    child.sendline("excellent")
    child.expect("Invalid")
    child.sendline("1")
    child.expect("Recorded trial 1")
    a2 = _next_action(child)
    child.expect("Label")
    child.sendline("Good")  # names are case-insensitive
    child.expect("better or worse")
    child.sendline("maybe")
    child.expect("Invalid")
    child.sendline("w")
    child.expect("Recorded trial 2")
    a3 = _next_action(child)
    child.expect("Label")
    os.kill(child.pid, signal.SIGKILL)  # mid-trial: suggestion shown, not answered
    child.wait()

    with StudyStore.open(db, writable=False) as store:
        trials = store.trials()
        assert [(t.label, t.preference) for t in trials] == [(1, None), (2, "worse")]
        assert store.pending_suggestion() is not None
        shown = store.config.space.format(torch.tensor(store.pending_suggestion().action))
        assert shown == a3
        assert [store.config.space.format(torch.tensor(t.action)) for t in trials] == [a1, a2]
        config = store.config

    # --- uninterrupted reference run with the same seed and answers
    ref = _spawn("run", str(ref_db))
    assert _next_action(ref) == a1
    ref.expect("Label")
    ref.sendline("ok")
    assert _next_action(ref) == a2
    ref.expect("Label")
    ref.sendline("2")
    ref.expect("better or worse")
    ref.sendline("worse")
    assert _next_action(ref) == a3
    ref.expect("Label")
    ref.sendline("q")
    ref.expect("Stopped with 2 of 6 trials recorded")
    ref.expect(pexpect.EOF)
    ref.close()
    assert ref.exitstatus == 0

    # --- resume: same pending suggestion; a concurrent writer is refused
    child = _spawn("run", str(db))
    child.expect("2 of 6 trials done")
    assert _next_action(child) == a3
    child.expect("Label")
    other = subprocess.run(
        [sys.executable, "-m", "roial_torch.cli", "run", str(db)], env=ENV, capture_output=True, text=True,
        timeout=60, input="1\n",
    )
    assert other.returncode not in (0, None)
    assert "another process holds the study open for writing" in other.stderr and "Traceback" not in other.stderr + other.stdout
    # finish the study: two training trials, then two validation trials
    answers = ["0", "2", "1", "1"]
    for k, y in enumerate(answers):
        if k > 0:
            _next_action(child)
            child.expect("Label")
        child.sendline(y)
        idx = child.expect(["better or worse", "no preference asked"])
        if idx == 0:
            child.sendline("none" if k % 2 else "b")
        child.expect(f"Recorded trial {k + 3}")
    child.expect("Study complete")
    child.expect("accuracy")
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 0

    with StudyStore.open(db, writable=False) as store:
        trials = store.trials()
        assert len(trials) == 6
        assert [t.label for t in trials] == [1, 2, 0, 2, 1, 1]
        assert [t.phase for t in trials] == ["training"] * 4 + ["validation"] * 2
        assert all(t.suggestion is not None for t in trials)
        assert trials[2].suggestion["kind"] == "acquisition"
        # the model is exactly what replaying the stored trials gives
        loop = ROIAL.from_config(config).replay(trials)
        assert loop.validation_report().num_trials == 2
        assert not store.events("suggestion_mismatch")


def test_status_export_and_corrupted_files(tmp_path, capsys):
    db = _init(tmp_path)
    capsys.readouterr()
    with StudyStore.open(db) as store:
        space = store.config.space
        X = space.candidates()
        store.append_trial(X[0].tolist(), label=0)
        store.append_trial(X[17].tolist(), label="good", preference="better")
        store.append_trial(X[9].tolist(), label=None, preference=None)
    assert main(["status", str(db)]) == 0
    out = capsys.readouterr().out
    assert "Trials: 3 of 6 (training 3/4, validation 0/2)" in out
    assert "Last trial: #3" in out and "label declined" in out
    m = re.search(r"Region of interest: (\d+) of 30 actions", out)
    assert m and 0 < int(m.group(1)) <= 30
    m = re.search(r"Predicted labels: bad: (\d+), ok: (\d+), good: (\d+)", out)
    assert m and sum(int(v) for v in m.groups()) == 30

    assert main(["export", str(db), "--csv", str(tmp_path / "t.csv"), "--json", str(tmp_path / "t.json")]) == 0
    out = capsys.readouterr().out
    assert "Wrote 3 trials" in out
    rows = list(csv.DictReader(open(tmp_path / "t.csv")))
    assert [r["label"] for r in rows] == ["0", "2", ""] and rows[1]["preference"] == "better"
    doc = json.load(open(tmp_path / "t.json"))
    assert [t["label_name"] for t in doc["trials"]] == ["bad", "good", None]
    assert main(["export", str(db), "--csv", str(tmp_path / "t.csv")]) == 1  # no silent overwrite
    assert "already exists" in capsys.readouterr().err
    assert main(["export", str(db)]) == 2

    # a damaged study and a foreign file: clear messages, no traceback
    damaged = tmp_path / "damaged.db"
    data = bytearray(db.read_bytes())
    data[100:] = b"\xff" * (len(data) - 100)
    damaged.write_bytes(bytes(data))
    foreign = tmp_path / "notes.db"
    foreign.write_text("not a database")
    for path in (damaged, foreign, tmp_path / "missing.db"):
        for cmd in ("status", "run"):
            assert main([cmd, str(path)]) == 1
            err = capsys.readouterr().err
            assert err.startswith("roial: error:") and str(path) in err and "Traceback" not in err
    proc = subprocess.run(
        [sys.executable, "-m", "roial_torch.cli", "run", str(damaged)], env=ENV, capture_output=True, text=True,
        timeout=60,
    )
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and "roial: error:" in proc.stderr


def test_simulate_smoke(tmp_path, capsys):
    out_dir = tmp_path / "sim"
    assert main(["simulate", "--trials", "6", "--grid", "10", "--seed", "1", "--out", str(out_dir)]) == 0
    cap = capsys.readouterr()
    assert "6/6" in cap.err and "trials: 100%" in cap.err  # tqdm's progress bar on stderr
    assert re.search(r"Held-out ordinal label error .* over 1000 random actions: \d\.\d{3}", cap.out)
    assert "Visits to the true region of avoidance" in cap.out and str(out_dir) in cap.out
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["acquisition"] == "roial" and summary["preset"] == "paper-simulation"
    assert summary["trials"] == 6 and summary["num_actions"] == 100
    assert 0 <= summary["label_error"] <= 4
    lines = (out_dir / "trials.csv").read_text().splitlines()
    assert len(lines) == 7 and lines[0].startswith("trial,x1,x2,label")
    assert main(["simulate", "--trials", "3", "--grid", "5", "--acquisition", "random", "--quiet",
                 "--out", str(tmp_path / "r")]) == 0
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["acquisition"] == "random"
    capsys.readouterr()
    for bad in (["--grid", "1"], ["--grid", "0"], ["--grid", "-5"], ["--dim", "12"], ["--trials", "0"],
                ["--acquisition", "nope"], ["--acquisition", "no.such.module:thing"], ["--preset", "paper"]):
        assert main(["simulate", "--quiet", "--out", str(tmp_path / "bad"), *bad]) == 2, bad
        err = capsys.readouterr().err
        last = err.strip().splitlines()[-1]
        assert last.startswith("roial: error: ") and "Traceback" not in err, (bad, err)


def test_bad_thread_setting_is_an_error_not_ignored(monkeypatch, capsys):
    monkeypatch.setenv("ROIAL_NUM_THREADS", "two")
    assert main(["simulate", "--trials", "2", "--quiet"]) == 2
    assert "ROIAL_NUM_THREADS must be a positive integer" in capsys.readouterr().err


def _roial_entry_point() -> list[str]:
    """The installed ``roial`` console script, which (unlike ``python -m``) does not put the working
    folder on ``sys.path``; where it is not installed, an interpreter started the same way (``-P``)."""
    script = os.path.join(os.path.dirname(sys.executable), "roial")
    if os.path.exists(script):
        return [script]
    return [sys.executable, "-P", "-c", "import sys; from roial_torch.cli import main; sys.exit(main())"]


def test_a_module_in_the_working_folder_is_found_by_simulate_and_by_a_study_file(tmp_path):
    (tmp_path / "mymodule.py").write_text(textwrap.dedent('''\
        from botorch.acquisition import PosteriorMean


        class Rule(PosteriorMean):
            """A research user's own rule: the action of highest posterior mean."""
        '''))
    env = {k: v for k, v in ENV.items() if k != "PYTHONUNBUFFERED"}
    roial = _roial_entry_point()

    def run(*args, **kw):
        return subprocess.run([*roial, *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
                              **kw)

    proc = run("simulate", "--acquisition", "mymodule:Rule", "--trials", "4", "--grid", "5", "--quiet", "--out", "sim")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "sim" / "summary.json").read_text())["acquisition"] == "mymodule:Rule"
    study = STUDY_TOML.replace("[acquisition]\n", '[acquisition]\nname = "mymodule:Rule"\n')
    (tmp_path / "study.toml").write_text(study)
    proc = run("init", "study.toml")
    assert proc.returncode == 0, proc.stderr
    proc = run("run", "study.db", input="1\n2\nskip\nq\n")
    assert proc.returncode == 0 and "Recorded trial 2" in proc.stdout, proc.stdout + proc.stderr
    with StudyStore.open(tmp_path / "study.db", writable=False) as store:
        assert store.trial(1).suggestion["acquisition"] == "mymodule:Rule"


def test_status_into_a_pipe_closed_before_the_first_write_exits_quietly(tmp_path):
    db = _init(tmp_path)
    read, write = os.pipe()
    os.close(read)  # the reader is gone before anything is written
    env = {k: v for k, v in ENV.items() if k != "PYTHONUNBUFFERED"}  # stdout buffered, as into a pipe
    try:
        proc = subprocess.run([*_roial_entry_point(), "status", str(db)], stdout=write, stderr=subprocess.PIPE,
                              env=env, timeout=120)
    finally:
        os.close(write)
    assert proc.returncode == 141 and proc.stderr == b"", proc.stderr  # 141: output closed (roial --help)


def test_every_option_of_every_command_has_help():
    import argparse

    from roial_torch.cli import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    missing = [
        f"{name} {action.option_strings or action.dest}"
        for name, command in commands.items()
        for action in command._actions
        if not action.help
    ]
    assert sorted(commands) == ["export", "figures", "init", "run", "serve", "simulate", "status", "sweep"]
    assert missing == []


def test_ctrl_c_inside_a_command_import_is_held_until_the_import_is_done(tmp_path, monkeypatch):
    # A KeyboardInterrupt inside an import leaves the package half-initialised (NumPy's then
    # recursed without end, a RecursionError instead of exit 130): it is delivered after the import.
    from roial_torch.cli import _import_holding_interrupts

    (tmp_path / "interrupted_import.py").write_text(
        "import os, signal\nos.kill(os.getpid(), signal.SIGINT)\nimport json\nDONE = True\n", encoding="utf-8"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "interrupted_import", raising=False)
    inherited = signal.getsignal(signal.SIGINT)  # SIG_IGN when the suite runs as a background job
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        with pytest.raises(KeyboardInterrupt):
            _import_holding_interrupts("interrupted_import")
        assert sys.modules["interrupted_import"].DONE  # the import ran to its end
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        # ignored interrupts stay ignored
        monkeypatch.delitem(sys.modules, "interrupted_import")
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        assert _import_holding_interrupts("interrupted_import").DONE
    finally:
        signal.signal(signal.SIGINT, inherited)


def test_status_noise_reports_the_participants_noise_from_the_stored_trials(tmp_path, capsys):
    db = _init(tmp_path)
    assert main(["status", str(db), "--noise"]) == 0
    assert "Noise: cannot be estimated: no trials yet" in capsys.readouterr().out
    with StudyStore.open(db) as store:
        X = store.config.space.candidates()
        for i, (j, label) in enumerate([(0, 0), (17, 2), (9, 1), (29, 2)]):
            store.append_trial(X[j].tolist(), label=label, preference=None if i == 0 else "better")
    capsys.readouterr()
    assert main(["status", str(db), "--noise"]) == 0  # the values the model uses: nothing learned yet
    out = capsys.readouterr().out
    with StudyStore.open(db, writable=False) as store:
        from roial_torch.studies.session import loop_from_store

        in_force = loop_from_store(store).hyperparameters_in_force()
    assert in_force.source == "preset"
    assert f"Hyperparameters in force: {in_force.describe()}" in out and f"Noise in force: {in_force.describe()}" in out
    assert "noise_report(loop, refit=True), roial status --noise --refit" in out and "MAP" not in out
    assert main(["status", str(db), "--noise", "--refit"]) == 0  # a fresh posterior of every answer, asked for
    out = capsys.readouterr().out
    assert "Model after trial #4 (rebuilt from the trials):" in out
    assert "A fresh posterior of every answer (refit=True), not the values the user's model uses" in out
    assert "Noise from 4 labels and 3 comparisons (laplace posterior, 64 samples" in out
    rows = {m.group(1): [float(m.group(k)) for k in (2, 3, 4)]
            for m in re.finditer(r"^  (\S+)\s+(\S+) \[\s*(\S+),\s*(\S+)\]  MAP", out, re.M)}
    assert list(rows) == ["c_o", "c_p", "gap_1", "gap_1/c_o", "c_p/c_o"]  # 3 categories: one gap
    for median, lower, upper in rows.values():
        assert 0 < lower < median < upper
    # the same numbers as noise_report on the loop rebuilt in Python
    from roial_torch.mlls import noise_report
    from roial_torch.studies.session import loop_from_store

    with StudyStore.open(db, writable=False) as store:
        report = noise_report(loop_from_store(store), refit=True)
    assert rows["c_p/c_o"] == pytest.approx(list(report.quantities["c_p/c_o"]), rel=1e-3)
    assert main(["status", str(db), "--refit"]) == 2  # --refit goes with --noise
    assert "--refit goes with --noise" in capsys.readouterr().err


def test_plain_status_stays_torch_free_and_noise_rebuilds_the_model(tmp_path, capsys):
    db = _init(tmp_path)
    with StudyStore.open(db) as store:
        from roial_torch.studies.session import StudySession

        session = StudySession(store)
        for label in (2, 0, 1):
            trial = session.next_trial()
            session.answer(label, "better" if trial.ask_preference else None)
        session.flush()  # logs the model summary of trial 3, as roial run does before it asks again
    code = f"import sys; from roial_torch.cli import main; main(['status', {str(db)!r}]); print('torch' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], env=ENV, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "Model after trial #3 (as recorded by roial run):" in proc.stdout and "Noise" not in proc.stdout
    assert ("Hyperparameters in force: policy fixed: c_o 0.1, c_p 0.015, gaps 1 (the preset's values; the policy "
            "learns nothing)") in proc.stdout  # as recorded after trial 3, read without torch
    assert proc.stdout.strip().splitlines()[-1] == "False"  # torch was not imported
    capsys.readouterr()
    assert main(["status", str(db), "--noise", "--refit"]) == 0
    out = capsys.readouterr().out
    assert "Model after trial #3 (rebuilt from the trials):" in out
    assert "Noise from 3 labels and 2 comparisons" in out and re.search(r"^  c_p/c_o\s+\S+ \[", out, re.M)


def test_status_noise_of_a_labels_only_study_says_c_p_is_its_prior_and_names_the_trials(tmp_path, capsys):
    db = _init(tmp_path)
    with StudyStore.open(db) as store:
        X = store.config.space.candidates()
        for j, label in [(0, 0), (17, 2), (9, 1), (29, 2), (5, 1)]:
            store.append_trial(X[j].tolist(), label=label, preference=None)
    capsys.readouterr()
    assert main(["status", str(db), "--noise", "--refit"]) == 0
    out = capsys.readouterr().out
    assert "Noise from 4 labels and 0 comparisons" in out  # the study has 4 training trials, then validation
    assert "  trials used: 4 (#1-#4: the training trials with an answer; validation trials never train" in out
    c_p = re.search(r"^  c_p\s+\S+ \[.*\]  MAP \S+  prior \[\S+, \S+\], width \S+  \(prior only: no comparisons\)$",
                    out, re.M)
    assert c_p, out
    assert re.search(r"^  c_p/c_o .*\(c_p from its prior only: no comparisons\)$", out, re.M)
    assert re.search(r"^  c_o .*  prior \[", out, re.M) and "(prior only" not in re.search(r"^  c_o .*$", out, re.M).group(0)
    assert "a label differs from the noiseless one at a typical tried action with probability" in out
    assert "units: c_o, c_p and the gaps are in the model's utility units" in out
