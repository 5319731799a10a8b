"""Regression tests of issue 13: studies that cannot be split, misread or silently lose an answer.

Every numbered case of the issue is a row of one of the tables below (bad study files, damaged
databases, prompt inputs, other people's files, write failures) or a test named after it,
with the message and exit code it must give. Each failed on the code before the fix
(592f92d); ``docs/robustness.md`` lists them with their tests.

The set-up is the issue's: ``roial init`` on the README's example study (here with fewer
trials), a few answered trials and a pending suggestion. Tests that need a read-only or a full
file system mount a small tmpfs (root) or use ``chattr +i``/``chmod``; they are skipped where
neither is possible. Only names that existed before the fix are imported at module level, so
that the module runs, and fails case by case, on the old code too.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import pytest

from roial_torch.cli import main
from roial_torch.studies import EXAMPLE_STUDY_TOML, StudyFileError, StudyLockedError, StudyStore
from roial_torch.studies.session import StudySession

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ENV = dict(os.environ, ROIAL_NUM_THREADS="1", PYTHONUNBUFFERED="1", PYTHONPATH=REPO, LC_ALL="C.UTF-8")
ENV.pop("PYTHONIOENCODING", None)
STUDY_TOML = EXAMPLE_STUDY_TOML.replace("training_trials = 30", "training_trials = 6").replace(
    "validation_trials = 10", "validation_trials = 2"
)


# ------------------------------------------------------------------------------ helpers
def _init(tmp_path, text=STUDY_TOML, name="s"):
    toml = tmp_path / f"{name}.toml"
    toml.write_text(text, encoding="utf-8")
    assert main(["init", str(toml)]) == 0
    return tmp_path / f"{name}.db"


def _answer(db, k):
    """Answer ``k`` trials through a session and leave the next suggestion pending."""
    with StudyStore.open(db) as store:
        session = StudySession(store)
        for i in range(k):
            trial = session.next_trial()
            session.answer(i % 4, ("better" if i % 2 else "worse") if trial.ask_preference else None)
        session.next_trial()


def _run_in_process(monkeypatch, capsys, db, answers=""):
    monkeypatch.setattr(sys, "stdin", io.StringIO(answers))
    code = main(["run", str(db)])
    return code, capsys.readouterr()


def _one_line_error(err):
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("roial: error: "), err
    assert "Traceback" not in err
    return lines[0]


def _cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "roial_torch.cli", *args], env=ENV, capture_output=True,
                          timeout=120, **kwargs)


def _trials(db):
    c = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return c.execute("SELECT idx, action, label, preference FROM trials ORDER BY idx").fetchall()
    finally:
        c.close()


@pytest.fixture
def study(tmp_path, capsys):
    db = _init(tmp_path)
    _answer(db, 3)
    capsys.readouterr()
    return db


@contextlib.contextmanager
def _tmpfs(path, size="2m"):
    """A small tmpfs mounted at ``path`` (root only), unmounted afterwards; skips otherwise."""
    path.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                                           capture_output=True).returncode != 0:
        pytest.skip("needs permission to mount a tmpfs")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _remount_read_only(path):
    assert subprocess.run(["mount", "-o", "remount,ro", str(path)], capture_output=True).returncode == 0


@contextlib.contextmanager
def _read_only_file(path):
    """``path`` made unwritable even for root (``chattr +i``), or by mode for other users."""
    if os.geteuid() == 0:
        if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
            pytest.skip("chattr +i is not supported here")
        try:
            yield
        finally:
            subprocess.run(["chattr", "-i", str(path)], capture_output=True)
    else:
        os.chmod(path, 0o444)
        yield


# ================================================================= 1: one writer per file
def test_1a_symlink_does_not_let_a_second_writer_in(study):
    alias = study.with_name("alias.db")
    alias.symlink_to(study.name)
    with StudyStore.open(study):
        with pytest.raises(StudyLockedError, match="already open for writing"):
            StudyStore.open(alias)
    with StudyStore.open(alias) as store:  # alone, the alias is the study itself
        assert store.num_trials == 3


def test_1b_hard_link_is_refused(study):
    hard = study.with_name("hard.db")
    os.link(study, hard)
    for path in (study, hard):
        for writable in (True, False):
            with pytest.raises(StudyFileError, match="hard links"):
                StudyStore.open(path, writable=writable)
    os.unlink(hard)
    with StudyStore.open(study) as store:  # a link made while the study is open stops its writes
        os.link(study, hard)
        with pytest.raises(StudyFileError, match="hard links"):
            store.log_event("note", "x")


def test_1c_deleting_a_lock_file_does_not_let_a_second_writer_in(study):
    with StudyStore.open(study):
        for p in study.parent.glob("*.lock"):
            p.unlink()
        with pytest.raises(StudyLockedError):
            StudyStore.open(study)


def test_1d_renamed_study_refuses_to_write_and_stays_locked(study):
    moved = study.with_name("moved.db")
    with StudyStore.open(study) as store:
        n = store.num_trials
        os.rename(study, moved)
        with pytest.raises(StudyFileError, match="renamed, moved, replaced or deleted") as e:
            store.append_trial(store.pending_suggestion().action, label=1, preference="better")
        assert getattr(e.value, "cause", None) == "moved"
        with pytest.raises(StudyLockedError):
            StudyStore.open(moved)
    with StudyStore.open(moved, writable=False) as reader:
        assert reader.num_trials == n


def test_1e_two_runs_through_a_symlink_cannot_misattribute_an_answer(study, tmp_path):
    alias = tmp_path / "alias.db"
    alias.symlink_to(study)
    with StudyStore.open(study):
        proc = _cli("run", str(alias), input=b"2\nb\n")
    assert proc.returncode == 3, proc.stderr
    _one_line_error(proc.stderr.decode())
    assert b"Label" not in proc.stdout and len(_trials(study)) == 3


def test_1f_the_command_line_says_what_to_do_about_a_locked_study(study):
    """A person at the command line is told to stop the other process or to read the study
    with roial status; writable=False is advice for a Python caller, not for them."""
    with StudyStore.open(study):
        proc = _cli("run", str(study), input=b"")
        status = _cli("status", str(study))
    assert proc.returncode == 3
    line = _one_line_error(proc.stderr.decode())
    assert line == (f"roial: error: {study.resolve()}: another process holds the study open for writing "
                    f"(pid {os.getpid()}); stop it (a roial run or roial serve of this study), or read the "
                    "study meanwhile with roial status (read-only)")
    assert "writable" not in line
    assert status.returncode == 0, status.stderr  # the advice works while the lock is held
    assert b"3 of" in status.stdout or b"3 trials" in status.stdout, status.stdout[:400]


# ========================================== 2 and 3: check before asking; name the real cause
EVERY = ("run", "status", "export")
DAMAGED = [
    # (case, SQL applied to a study with 3 trials and a pending suggestion, message, commands)
    ("2b-pending-suggestion-off-the-grid", "UPDATE suggestions SET action = '[0.125, 1.0, 7.5, 12.5]' "
     "WHERE trial_index = 3", r"the suggestion for trial 3 cannot be shown.*nothing was asked", ("run",)),
    ("2c-renumbered-trial", "UPDATE trials SET idx = 3 WHERE idx = 2",
     r"does not number its trials 0\.\.2 \(missing \[2\]\)", EVERY),
    ("2d-deleted-trial", "DELETE FROM trials WHERE idx = 1",
     r"does not number its trials 0\.\.1 \(missing \[1\]\)", EVERY),
    ("8a-suggestion-action-not-json", "UPDATE suggestions SET action = '[0.12, oops' WHERE id = 1",
     r"is damaged: the action of suggestion 1 is not valid JSON", EVERY),
    ("8b-suggestion-action-wrong-length", "UPDATE suggestions SET action = '[0.12, 1.0]' WHERE id = 1",
     r"the action of suggestion 1 is \[0.12, 1.0\], not a list of 4 finite numbers", EVERY),
    ("8c-suggestion-action-nan", "UPDATE suggestions SET action = '[NaN, 1.0, 7.5, 12.5]' WHERE id = 2",
     r"the action of suggestion 2 .*not a list of 4 finite numbers", EVERY),
    ("8d-metadata-json-list", "UPDATE suggestions SET metadata = '[1, 2]' WHERE id = 1",
     r"the metadata of suggestion 1 is '\[1, 2\]', not a JSON object", EVERY),
    ("8e-trial-action-not-json", "UPDATE trials SET action = 'xx' WHERE idx = 1",
     r"the action of trial 1 is not valid JSON", EVERY),
    ("8f-trial-metadata-json-list", "UPDATE trials SET suggestion = '[]' WHERE idx = 0",
     r"the suggestion metadata of trial 0 is '\[\]', not a JSON object", EVERY),
    ("8g-event-data-not-json", "UPDATE events SET data = '{' WHERE id = (SELECT MIN(id) FROM events)",
     r"the data of event \d+ is not valid JSON", EVERY),
]


@pytest.mark.parametrize("case, sql, message, commands", DAMAGED, ids=[d[0] for d in DAMAGED])
def test_damaged_tables_give_one_line_before_anything_is_asked(study, monkeypatch, capsys, case, sql, message,
                                                               commands):
    c = sqlite3.connect(study)
    c.execute(sql)
    c.commit()
    c.close()
    before = _trials(study)
    for command in commands:
        if command == "run":
            code, cap = _run_in_process(monkeypatch, capsys, study, "2\n2\nb\n2\nw\n")
            assert "Label" not in cap.out, cap.out  # nobody was asked
        else:
            extra = ["--json", str(study.with_name("out.json"))] if command == "export" else []
            code = main([command, str(study), *extra])
            cap = capsys.readouterr()
        assert code == 1, (command, cap)
        line = _one_line_error(cap.err)
        assert re.search(message, line), (command, line)
        assert str(study) in line
    assert _trials(study) == before


def test_8h_config_of_another_dimension_than_the_trials(study, monkeypatch, capsys):
    c = sqlite3.connect(study)
    d = json.loads(c.execute("SELECT json FROM config").fetchone()[0])
    d["space"]["parameters"].pop()
    d["model"]["lengthscales"].pop()
    c.execute("UPDATE config SET json = ?", (json.dumps(d),))
    c.commit()
    c.close()
    for command in ("status", "run"):
        code, cap = (_run_in_process(monkeypatch, capsys, study, "2\n") if command == "run"
                     else (main([command, str(study)]), capsys.readouterr()))
        assert code == 1
        assert re.search(r"is damaged: the action of trial 0 is .*not a list of 3 finite numbers",
                         _one_line_error(cap.err))


def test_2a_read_only_study_file_is_refused_before_anyone_is_asked(study):
    with _read_only_file(study):
        proc = _cli("run", str(study), input=b"2\nb\n")
    assert proc.returncode == 4, (proc.stdout, proc.stderr)
    line = _one_line_error(proc.stderr.decode())
    assert "read-only" in line and "writable" in line
    assert b"Label" not in proc.stdout and len(_trials(study)) == 3


def _fill(directory):
    """Fill the file system of ``directory`` to the last byte."""
    fd = os.open(directory / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        for size in (65536, 4096, 1):
            with contextlib.suppress(OSError):
                while os.write(fd, b"\0" * size):
                    pass
    finally:
        os.close(fd)


def test_2e_and_3_full_disk_is_named_and_found_before_anyone_is_asked(tmp_path, capsys):
    with _tmpfs(tmp_path / "small") as small:
        db = _init(small, name="full")
        _answer(db, 2)
        capsys.readouterr()
        with open(f"{db}.lock", "a"):  # the lock file earlier versions made: the disk fills after it
            pass
        _fill(small)
        proc = _cli("run", str(db), input=b"2\nb\n")
        assert proc.returncode == 4, (proc.stdout, proc.stderr)
        line = _one_line_error(proc.stderr.decode())
        assert "disk is full" in line and "cannot rollback" not in line and "free some disk space" in line
        assert b"Label" not in proc.stdout
        (small / "filler").unlink()
        assert len(_trials(db)) == 2


def test_3_a_failed_write_names_disk_full_not_the_rollback(study):
    with StudyStore.open(study) as store:
        session = StudySession(store)
        session.next_trial()
        pages = store.conn.execute("PRAGMA page_count").fetchone()[0]
        store.conn.execute(f"PRAGMA max_page_count = {pages}")  # the next page cannot be allocated
        store.conn.execute("PRAGMA cache_size = 0")
        with pytest.raises(StudyFileError, match="disk is full") as e:
            for _ in range(50):  # a page is full after a few rows
                store.log_event("note", {"text": "x" * 1000})
        assert "rollback" not in str(e.value)
        assert getattr(e.value, "cause", None) == "disk full"


def test_2f_answer_that_cannot_be_written_is_repeated_and_can_be_retried(study, monkeypatch, capsys):
    from roial_torch.studies import store as store_module

    original = store_module.StudyStore.append_trial
    calls = []

    def disk_full(self):
        return store_module.StudyWriteError(self.path, "cannot write: the disk is full (database or disk is full)",
                                            cause="disk full", remedy="free some disk space")

    def full_once(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise disk_full(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(store_module.StudyStore, "append_trial", full_once)
    code, cap = _run_in_process(monkeypatch, capsys, study, "2\nb\n\nq\n")  # answer, Enter (retry), q
    assert code == 0, cap
    assert "NOT RECORDED" in cap.out and "disk is full" in cap.out and "Free some disk space" in cap.out
    assert "(label 2 (neutral), preference better) is not in the study" in cap.out
    assert "Recorded trial 4: label 2 (neutral), preference better" in cap.out
    assert _trials(study)[3][2:] == (2, "better")
    monkeypatch.setattr(store_module.StudyStore, "append_trial", lambda self, *a, **k: (_ for _ in ()).throw(disk_full(self)))
    code, cap = _run_in_process(monkeypatch, capsys, study, "1\nw\nq\n")  # answer, then q at the retry
    assert code == 4
    line = _one_line_error(cap.err)
    assert "disk is full" in line and "trial 5 (label 1 (bad), preference worse) was not recorded" in line
    assert len(_trials(study)) == 4


# ================================================= 4 and 7: study files refused at init
def _finite_study(names='names = "ab"'):
    return textwrap.dedent(f"""\
        [study]
        name = "finite"
        [space]
        type = "finite"
        {names}
        points = [[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]]
        [[categories]]
        name = "bad"
        [[categories]]
        name = "good"
        [model]
        lengthscales = [0.5, 0.5]
        """)


def _named(second):
    """The study file with its second category renamed."""
    return STUDY_TOML.replace('name = "bad"\n', f'name = "{second}"\n')


BAD_STUDY_FILES = [
    # (case, study file text, message)
    ("4a-names-equal-ignoring-case", _named("Very Bad"),
     r"key 'categories'.*'very bad' and 'Very Bad' would be read as the same answer"),
    ("4b-name-that-is-a-number", _named("2"),
     r"key 'categories'.*'2' is a number"),
    ("4c-name-skip", _named("skip"),
     r"key 'categories'.*'skip' is a word of the interactive session"),
    ("4d-name-q", _named("q"),
     r"key 'categories'.*'q' is a word of the interactive session"),
    ("7a-infinite-bounds", STUDY_TOML.replace("lower = 0.09\nupper = 0.18", "lower = -1.7e308\nupper = 1.7e308"),
     r"key 'space.parameters\[0\]'.*too wide: upper - lower overflows"),
    ("7b-grid-of-2.4e11-actions", STUDY_TOML.replace("num_values = 10", "num_values = 700")
     .replace("num_values = 7\n", "num_values = 700\n").replace("num_values = 5", "num_values = 700"),
     r"key 'space'.*has 240,100,000,000 actions, more than the limit of 1,000,000"),
    ("7c-num-values-1e12", STUDY_TOML.replace("num_values = 10", "num_values = 1000000000000"),
     r"key 'space.parameters\[0\].num_values'.*more than the limit"),
    ("7d-step-1e-12", STUDY_TOML.replace("num_values = 10", "step = 1e-12"),
     r"key 'space.parameters\[0\].step'.*gives 9e\+10 values, more than the limit"),
    ("7e-num-values-int64-max", STUDY_TOML.replace("num_values = 10", "num_values = 9223372036854775807"),
     r"key 'space.parameters\[0\].num_values'.*more than the limit"),
    ("7f-lengthscale-1e-308", STUDY_TOML.replace("lengthscales = [0.02,", "lengthscales = [1e-308,"),
     r"key 'model.lengthscales'.*'step length' \(1e-308\) must be between 1e-06 and 1e\+06 times its range"),
    ("7g-outputscale-1e308", STUDY_TOML.replace("outputscale = 1.0 ", "outputscale = 1e308 "),
     r"key 'model.outputscale'.*must be between 1e-06 and 1e\+06"),
    ("7h-names-string-not-list", _finite_study(), r"key 'space.names'.*must be a list, got 'ab'"),
    ("7i-unimportable-acquisition", STUDY_TOML.replace('name = "roial" ', 'name = "no_such_pkg.mod:Acq" '),
     r"cannot build the loop.*no_such_pkg"),
]


@pytest.mark.parametrize("case, text, message", BAD_STUDY_FILES, ids=[c[0] for c in BAD_STUDY_FILES])
def test_bad_study_files_are_refused_at_init(tmp_path, capsys, case, text, message):
    toml = tmp_path / "bad.toml"
    toml.write_text(text, encoding="utf-8")
    assert main(["init", str(toml)]) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert re.search(message, line), line
    assert not list(tmp_path.glob("bad.db*")) and not list(tmp_path.glob(".bad.db*"))


def test_4_prompt_words_and_numbers_keep_their_meaning(study, monkeypatch, capsys):
    # with valid names, "2" is label 2 and "skip" declines, whatever the names are
    code, cap = _run_in_process(monkeypatch, capsys, study, "skip\nskip\n2\nnone\nq\n")
    assert code == 0
    assert "Recorded trial 4: label declined, preference none" in cap.out
    assert "Recorded trial 5: label 2 (neutral)" in cap.out


# ========================================================= 5 and 6: other people's files
def test_5a_lock_sidecar_symlink_is_never_followed(study, monkeypatch, capsys):
    victim = study.with_name("victim.txt")
    victim.write_text("precious\n")
    os.symlink(victim, f"{study}.lock")
    code, _ = _run_in_process(monkeypatch, capsys, study, "q\n")
    assert code == 0
    assert victim.read_text() == "precious\n"


def test_5b_init_never_follows_a_planted_symlink(tmp_path, capsys):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    toml = tmp_path / "s.toml"
    toml.write_text(STUDY_TOML)
    os.symlink(victim, tmp_path / "new.db.lock")
    os.symlink(victim, tmp_path / "taken.db")
    assert main(["init", str(toml), "--db", str(tmp_path / "new.db")]) == 0
    assert main(["init", str(toml), "--db", str(tmp_path / "taken.db")]) == 1  # a dangling or live link: refused
    assert "already exists" in _one_line_error(capsys.readouterr().err)
    assert victim.read_text() == "precious\n"


def test_5c_export_temp_file_is_exclusive(study, capsys):
    victim = study.with_name("victim.txt")
    victim.write_text("precious\n")
    for name in ("out.json", "out.csv"):
        os.symlink(victim, study.with_name(f".{name}.tmp-{os.getpid()}"))
    assert main(["export", str(study), "--json", str(study.with_name("out.json")),
                 "--csv", str(study.with_name("out.csv"))]) == 0
    assert victim.read_text() == "precious\n"
    assert json.loads(study.with_name("out.json").read_text())["trials"][2]["index"] == 2
    # a symlink at the target itself is replaced (with --overwrite), not written through
    os.unlink(study.with_name("out.json"))
    os.symlink(victim, study.with_name("out.json"))
    assert main(["export", str(study), "--json", str(study.with_name("out.json")), "--overwrite"]) == 0
    assert victim.read_text() == "precious\n" and not study.with_name("out.json").is_symlink()


def test_6_foreign_sqlite_file_is_not_touched(tmp_path, monkeypatch, capsys):
    other = tmp_path / "other.sqlite"
    c = sqlite3.connect(other)
    c.execute("CREATE TABLE people (name TEXT)")
    c.execute("INSERT INTO people VALUES ('ada')")
    c.commit()
    c.close()
    before = other.read_bytes()
    for command in ("run", "status"):
        code, cap = (_run_in_process(monkeypatch, capsys, other, "2\n") if command == "run"
                     else (main([command, str(other)]), capsys.readouterr()))
        assert code == 1
        assert "is an SQLite database but not a roial_torch study" in _one_line_error(cap.err)
    assert other.read_bytes() == before  # header bytes 18-19 still say "rollback journal"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.sqlite"]


# ============================================================ 9: read-only locations
def test_9_status_and_export_in_a_read_only_folder(tmp_path, capsys):
    db = _init(tmp_path)
    _answer(db, 2)
    with _tmpfs(tmp_path / "ro") as ro:
        shutil.copy(db, ro / "s.db")
        _remount_read_only(ro)
        assert main(["status", str(ro / "s.db")]) == 0
        out = capsys.readouterr().out
        assert "Trials: 2 of 8" in out and "Region of interest" in out
        assert main(["export", str(ro / "s.db"), "--csv", str(tmp_path / "t.csv")]) == 0
        assert len((tmp_path / "t.csv").read_text().splitlines()) == 3
        assert main(["run", str(ro / "s.db")]) == 4
        assert "read-only" in _one_line_error(capsys.readouterr().err)


# =================================================== 10: prompt and terminal inputs
def test_10a_superscript_digit_is_an_invalid_answer(study, monkeypatch, capsys):
    code, cap = _run_in_process(monkeypatch, capsys, study, "\u00b2\nq\n")
    assert code == 0 and "Invalid: '\u00b2' is not a category" in cap.out


def test_10b_invalid_utf8_is_an_invalid_answer(study):
    # strict UTF-8, as under a UTF-8 locale such as en_US.UTF-8 (C.UTF-8 would escape the bytes)
    proc = subprocess.run([sys.executable, "-m", "roial_torch.cli", "run", str(study)], input=b"\xff\xfe2\nq\n",
                          env=dict(ENV, PYTHONIOENCODING="utf-8:strict"), capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert b"Invalid" in proc.stdout and b"Traceback" not in proc.stderr


def test_10c_ctrl_c_during_start_up(study):
    child = subprocess.Popen([sys.executable, "-m", "roial_torch.cli", "run", str(study)], env=ENV,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(1.5)  # inside the start-up (importing torch, replaying) or at the first prompt
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=60)
    # 130, or killed by SIGINT (-2) when the interrupt lands in the interpreter's own start-up or
    # shutdown (seen under heavy load): a shell reports 128 + 2 = 130 for both
    assert child.returncode in (130, -signal.SIGINT), (out, err)
    assert b"Traceback" not in err and b"KeyboardInterrupt" not in err


def test_10d_status_into_a_closed_pipe(study):
    child = subprocess.Popen([sys.executable, "-m", "roial_torch.cli", "status", str(study)], env=ENV,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    child.stdout.close()  # like `| head -1` once it has its line
    err = child.stderr.read()
    child.wait(timeout=60)
    assert child.returncode == 141 and b"Traceback" not in err and b"BrokenPipeError" not in err, err


@pytest.mark.parametrize("args", [["--grid", "1"], ["--grid", "0"], ["--grid", "-5"], ["--dim", "12"]])
def test_10e_bad_simulation_sizes(tmp_path, capsys, args):
    assert main(["simulate", "--quiet", "--out", str(tmp_path / "x"), *args]) == 2
    err = capsys.readouterr().err  # a "Simulating ..." line, then the error
    assert err.strip().splitlines()[-1].startswith("roial: error: ") and "Traceback" not in err


def test_10f_study_path_that_is_not_utf8(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text(STUDY_TOML)
    db = os.fsencode(tmp_path) + b"/\xff-study.db"
    proc = _cli("init", str(toml), "--db", db)
    assert proc.returncode == 0, proc.stderr
    proc = _cli("status", db)
    assert proc.returncode == 0 and b"Traceback" not in proc.stderr, proc.stderr
    assert b"Trials: 0 of 8" in proc.stdout
    proc = _cli("run", db, input=b"2\nq\n")
    assert proc.returncode == 0 and b"Recorded trial 1" in proc.stdout, proc.stderr


# ================================================== 11: temporary files and messages
def test_11a_failed_export_leaves_no_temporary_file(study, monkeypatch, capsys):
    import roial_torch.studies.export as export_module

    def broken_writer(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export_module.csv, "writer", broken_writer)
    assert main(["export", str(study), "--csv", str(study.with_name("out.csv"))]) == 1
    assert "No space left on device" in _one_line_error(capsys.readouterr().err)
    assert sorted(p.name for p in study.parent.iterdir() if "out" in p.name) == []


def test_11b_overwrite_message_names_the_flag(study, capsys):
    target = study.with_name("t.json")
    target.write_text("{}")
    assert main(["export", str(study), "--json", str(target)]) == 1
    line = _one_line_error(capsys.readouterr().err)
    assert "--overwrite" in line and "overwrite=True" not in line


def test_11c_init_killed_midway_is_cleaned_up_by_the_next(tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text(STUDY_TOML)
    code = textwrap.dedent(f"""\
        import os, signal, sqlite3
        real = sqlite3.connect
        def connect_then_die(*a, **k):
            conn = real(*a, **k)
            conn.execute("CREATE TABLE half (x)")
            os.kill(os.getpid(), signal.SIGKILL)
        sqlite3.connect = connect_then_die
        from roial_torch.cli import main
        main(["init", {str(toml)!r}])
        """)
    proc = subprocess.run([sys.executable, "-c", code], env=ENV, capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL
    assert list(tmp_path.glob(".s.db.creating*")) and not (tmp_path / "s.db").exists()
    assert main(["init", str(toml)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.db", "s.toml"]


# ========================================== 12: warnings go to the log, not the prompt
def test_12_model_warnings_are_logged_not_shown_to_the_participant(study):
    driver = textwrap.dedent("""\
        import sys, warnings
        from roial_torch.loop.roial import ROIAL
        from roial_torch.models import LaplaceConvergenceWarning
        observe = ROIAL.observe
        def warning_observe(self, *a, **k):
            warnings.warn(LaplaceConvergenceWarning(
                "Newton's method did not converge in 50 iterations\\n  last whitened step 2.73e+18"))
            return observe(self, *a, **k)
        ROIAL.observe = warning_observe
        from roial_torch.cli import main
        sys.exit(main(sys.argv[1:]))
        """)
    proc = subprocess.run([sys.executable, "-c", driver, "run", str(study)], env=ENV, input=b"2\nb\nq\n",
                          capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    shown = proc.stdout + proc.stderr
    assert b"LaplaceConvergenceWarning" not in shown and b"whitened" not in shown, shown
    status = _cli("status", str(study))
    assert status.returncode == 0 and b"Warnings logged: 1" in status.stdout, status.stdout
    assert b"LaplaceConvergenceWarning: Newton's method did not converge" in status.stdout
    with StudyStore.open(study, writable=False) as store:
        (w,) = store.events("warning")
        assert "2.73e+18" in w["data"]["message"]


# ===================================== 13: the Python API (settings refused by the loop)
@pytest.mark.parametrize("kwargs, message", [
    ({"training_trials": 0}, "training_trials"),
    ({"validation_trials": -1}, "validation_trials"),
    ({"seed": 1.5}, "seed"),
    ({"lengthscales": float("inf")}, "lengthscales"),
])
def test_13_loop_refuses_bad_settings(kwargs, message):
    from roial_torch.loop import ROIAL
    from roial_torch.spaces import unit_grid

    with pytest.raises((ValueError, TypeError), match=message):
        ROIAL(unit_grid(2, 5), **kwargs)


def test_13_numpy_integer_label_is_accepted():
    import numpy as np

    from roial_torch.loop import ROIAL
    from roial_torch.spaces import unit_grid

    loop = ROIAL(unit_grid(2, 5))
    assert loop.observe(loop.suggest().action, ordinal=np.int64(2)).label == 2


# ======================================================== schema: older studies open
def test_study_written_before_the_fix_still_opens_and_resumes(tmp_path, monkeypatch, capsys):
    """tests/data/study-592f92d.db: made by the code before the fix (3 answers, one pending)."""
    db = tmp_path / "old.db"
    shutil.copy(os.path.join(REPO, "tests", "data", "study-592f92d.db"), db)
    with StudyStore.open(db, writable=False) as store:
        assert store.num_trials == 3
        pending = store.pending_suggestion()
        assert pending is not None and pending.trial_index == 3
    assert main(["status", str(db)]) == 0
    assert "Trials: 3 of 8" in capsys.readouterr().out
    code, cap = _run_in_process(monkeypatch, capsys, db, "1\nb\nq\n")
    assert code == 0 and "Recorded trial 4" in cap.out
    shown = re.search(r"Try: ([^\n]+)", cap.out).group(1)
    with StudyStore.open(db, writable=False) as store:
        assert store.config.space.format(store.trial(3).action) == shown
        assert store.trial(3).action == pending.action
