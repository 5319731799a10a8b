import csv
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap

import pytest

from roial_torch.vocabulary import Suggestion
from roial_torch.studies import (
    EXAMPLE_STUDY_TOML,
    StudyConfig,
    StudyFileError,
    StudyLockedError,
    StudyStore,
    parse_study_toml,
)

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def config():
    return parse_study_toml(EXAMPLE_STUDY_TOML)


@pytest.fixture
def short_config(config):
    d = config.to_dict()
    d["study"]["training_trials"] = 2
    d["study"]["validation_trials"] = 1
    return StudyConfig.from_dict(d)


A0 = [0.12, 1.0, 7.5, 12.5]
A1 = [0.13, 0.95, 7.5, 12.5]
A2 = [0.18, 1.15, 9.5, 14.5]


def test_append_is_durable_before_close(tmp_path, config):
    p = tmp_path / "p01.roial"
    store = StudyStore.create(p, config)
    t0 = store.append_trial(A0, label=2)
    t1 = store.append_trial(A1, label="good", preference="better", suggestion={"acq": 0.31, "roi_fallback": False})
    assert (t0.index, t0.phase, t0.label, t0.label_name, t0.preference) == (0, "training", 2, "neutral", None)
    assert (t1.label, t1.label_name, t1.preference, t1.suggestion) == (3, "good", "better", {"acq": 0.31, "roi_fallback": False})
    assert t0.timestamp.endswith("+00:00")
    # a fresh, independent connection sees both trials while the writer is still open
    raw = sqlite3.connect(p)
    rows = raw.execute("SELECT idx, phase, action, label, preference FROM trials ORDER BY idx").fetchall()
    raw.close()
    assert rows == [(0, "training", json.dumps(A0), 2, None), (1, "training", json.dumps(A1), 3, "better")]
    with StudyStore.open(p, writable=False) as reader:
        assert reader.num_trials == 2
        assert reader.trials()[1].action == tuple(A1)
        assert reader.config == config
    store.close()
    with StudyStore.open(p) as again:
        assert [t.label for t in again.trials()] == [2, 3]
        again.append_trial(A2, label=None, preference=None)
        assert again.num_trials == 3 and again.trial(2).label is None
        assert again.actions().shape == (3, 4)


def test_create_refuses_to_overwrite(tmp_path, config):
    p = tmp_path / "taken.roial"
    p.write_bytes(b"precious data")
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        StudyStore.create(p, config)
    assert p.read_bytes() == b"precious data"
    with StudyStore.create(tmp_path / "new.roial", config):
        pass
    with pytest.raises(FileExistsError):
        StudyStore.create(tmp_path / "new.roial", config)
    assert [f.name for f in tmp_path.iterdir() if "creating" in f.name] == []


def test_second_writer_in_same_process_is_refused(tmp_path, config):
    p = tmp_path / "s.roial"
    store = StudyStore.create(p, config)
    with pytest.raises(StudyLockedError, match="s.roial.*already open for writing"):
        StudyStore.open(p)
    with StudyStore.open(p, writable=False) as r:  # readers need no lock
        assert r.num_trials == 0
        with pytest.raises(StudyFileError, match="read-only"):
            r.append_trial(A0, label=1)
    store.close()
    store.close()  # idempotent
    with StudyStore.open(p) as s2:
        assert s2.writable


def test_lock_held_by_other_process_released_by_sigkill(tmp_path, config):
    p = tmp_path / "s.roial"
    StudyStore.create(p, config).close()
    child = textwrap.dedent(
        f"""
        import sys, time
        from roial_torch.studies import StudyStore
        store = StudyStore.open({str(p)!r})
        store.append_trial({A0!r}, label=1)
        print("ready", flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, cwd=REPO, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        with pytest.raises(StudyLockedError) as e:
            StudyStore.open(p)
        assert str(p) in str(e.value) and f"pid {proc.pid}" in str(e.value)
        with StudyStore.open(p, writable=False) as r:
            assert r.num_trials == 1
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    with StudyStore.open(p) as s:  # the kernel released the lock; the answer survived
        assert s.num_trials == 1 and s.trial(0).label == 1
        s.append_trial(A1, label=0, preference="worse")


def test_append_validation(tmp_path, short_config):
    with StudyStore.create(tmp_path / "v.roial", short_config) as s:
        with pytest.raises(ValueError, match=r"label 4 is out of range.*labels 0..3"):
            s.append_trial(A0, label=4)
        with pytest.raises(ValueError, match="label"):
            s.append_trial(A0, label=True)
        with pytest.raises(ValueError, match=r"'great' is not a category"):
            s.append_trial(A0, label="great")
        with pytest.raises(ValueError, match="first trial has no previous"):
            s.append_trial(A0, label=1, preference="better")
        with pytest.raises(ValueError, match="step length = 0.125 is not one of its values"):
            s.append_trial([0.125, 1.0, 7.5, 12.5], label=1)
        with pytest.raises(ValueError, match="4 values"):
            s.append_trial([0.12, 1.0, 7.5], label=1)
        with pytest.raises(ValueError, match="phase"):
            s.append_trial(A0, label=1, phase="test")
        with pytest.raises(ValueError, match="JSON"):
            s.append_trial(A0, label=1, suggestion={"acq": float("nan")})
        assert s.num_trials == 0  # nothing was recorded by failed calls
        t = s.append_trial([0.12 + 1e-12, 1.0, 7.5, 12.5], label=1)
        assert t.action == (0.12, 1.0, 7.5, 12.5)  # canonical grid value stored
        with pytest.raises(ValueError, match="'better', 'worse' .*or None"):
            s.append_trial(A1, label=1, preference="same")
        s.append_trial(A1, label=1, preference="worse")
        t2 = s.append_trial(A2, label="very bad")
        assert (t2.phase, t2.label) == ("validation", 0)  # phase from training_trials = 2
        with pytest.raises(ValueError, match="training trial cannot follow a validation"):
            s.append_trial(A0, label=1, phase="training")
        assert [t.phase for t in s.trials()] == ["training", "training", "validation"]
        assert len(s.trials(phase="validation")) == 1


def test_a_preference_for_a_repeated_action_is_refused_and_amending_one_in_too(tmp_path, config):
    with StudyStore.create(tmp_path / "r.roial", config) as s:
        s.append_trial(A0, label=1)
        s.append_trial(A1, label=2, preference="better")
        with pytest.raises(ValueError, match=r"trial_index 2 \(trial 3\) repeats the action of the previous trial"):
            s.append_trial(A1, label=2, preference="worse")
        assert s.num_trials == 2
        s.append_trial([a + 1e-12 for a in A1], label=2)  # the same grid action, snapped: no preference
        with pytest.raises(ValueError, match=r"trial_index 2 \(trial 3\) repeats the action of the previous trial"):
            s.amend_trial(2, preference="better", reason="typo")
        with pytest.raises(ValueError, match="first trial has no previous"):
            s.amend_trial(0, preference="better", reason="typo")
        assert s.amend_trial(1, preference="worse", reason="typo").preference == "worse"


def test_amend_suggestions_and_events(tmp_path, config):
    with StudyStore.create(tmp_path / "a.roial", config) as s:
        s.append_trial(A0, label=1)
        s.append_trial(A1, label=3, preference="better")
        fixed = s.amend_trial(1, label=2, reason="participant said neutral, typed good")
        assert fixed.label == 2 and fixed.preference == "better"
        (ev,) = s.events("amend")
        assert ev["data"]["old"] == {"label": 3, "preference": "better"}
        assert ev["data"]["new"] == {"label": 2, "preference": "better"}
        with pytest.raises(ValueError, match="reason"):
            s.amend_trial(0, label=0, reason="")
        with pytest.raises(ValueError, match="for trial 5, but the next trial is 2"):
            s.record_suggestion(Suggestion(5, A2))
        sug = s.record_suggestion(Suggestion(2, A2, acquisition_value=0.8, roi_fallback=True, notes={"info": 1}))
        assert sug.trial_index == 2 and sug.timestamp is not None and sug.roi_fallback
        assert s.pending_suggestion() == sug
        s.append_trial(A2, label=0, preference="worse", suggestion=sug)
        assert s.pending_suggestion() is None and len(s.suggestions()) == 1
        assert s.trial(2).suggestion["acquisition_value"] == 0.8 and s.trial(2).suggestion["notes"] == {"info": 1}
        s.log_event("refit", {"ordinal_noise": 0.12})
        assert [e["kind"] for e in s.events()] == ["amend", "refit"]


def test_export_csv_and_json(tmp_path, config):
    p = tmp_path / "e.roial"
    with StudyStore.create(p, config) as s:
        s.append_trial(A0, label=2)
        s.append_trial(A1, label=None, preference="better", suggestion={"acq": 0.5})
        out = s.export_csv(tmp_path / "trials.csv")
        with open(out, newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert list(rows[0]) == [
            "index", "trial_number", "phase",
            "step length (m)", "step duration (s)", "pelvis roll (deg)", "pelvis pitch (deg)",
            "label", "label_name", "preference", "timestamp", "suggestion",
        ]
        assert rows[0]["step length (m)"] == "0.12" and rows[1]["step duration (s)"] == "0.95"
        assert (rows[0]["label"], rows[0]["label_name"], rows[0]["preference"]) == ("2", "neutral", "")
        assert (rows[1]["label"], rows[1]["label_name"], rows[1]["preference"]) == ("", "", "better")
        assert json.loads(rows[1]["suggestion"]) == {"acq": 0.5}
        assert [(r["index"], r["trial_number"]) for r in rows] == [("0", "1"), ("1", "2")]  # API, screen
        with pytest.raises(FileExistsError):
            s.export_csv(tmp_path / "trials.csv")
        with pytest.raises(ValueError, match="study file itself"):
            s.export_csv(p, overwrite=True)
        doc = json.loads(s.export_json(tmp_path / "trials.json").read_text())
        assert StudyConfig.from_dict(doc["config"]) == config
        assert doc["categories"] == ["very bad", "bad", "neutral", "good"]
        assert doc["trials"][1]["action"] == {
            "step length": 0.13, "step duration": 0.95, "pelvis roll": 7.5, "pelvis pitch": 12.5
        }
        assert doc["trials"][0]["label_name"] == "neutral" and doc["trials"][1]["label"] is None
        assert [(t["index"], t["trial_number"]) for t in doc["trials"]] == [(0, 1), (1, 2)]
    assert StudyStore.open(p, writable=False).num_trials == 2


def _study_with_trials(path, config, n=30):
    with StudyStore.create(path, config) as s:
        X = config.space.sample(n, generator=0)
        for i, x in enumerate(X):
            s.append_trial(x.tolist(), label=i % 4, preference=None if i == 0 else "better",
                           suggestion={"note": "x" * 200})
    assert not os.path.exists(f"{path}-wal") or os.path.getsize(f"{path}-wal") == 0


@pytest.mark.parametrize("damage", ["overwrite", "truncate", "header"])
def test_damaged_file_gives_study_file_error(tmp_path, config, damage):
    p = tmp_path / "d.roial"
    _study_with_trials(p, config)
    data = bytearray(p.read_bytes())
    assert len(data) >= 3 * 4096
    if damage == "overwrite":
        data[4096:len(data)] = bytes((i * 37 + 11) % 256 for i in range(len(data) - 4096))
    elif damage == "truncate":
        data = data[: len(data) // 2 + 100]
    else:
        data[0:16] = b"garbage garbage!"
    p.write_bytes(bytes(data))
    with pytest.raises(StudyFileError) as e:
        with StudyStore.open(p, writable=False) as s:
            s.trials()
    assert str(p) in str(e.value)
    with pytest.raises(StudyFileError):
        with StudyStore.open(p) as s:
            s.trials()
    # the failed writable open released its lock
    assert not _locked(p)


def _locked(p):
    import fcntl

    with open(p, "rb") as fh:  # the writer lock is a flock on the study file itself
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(fh, fcntl.LOCK_UN)
        return False


def test_foreign_and_non_sqlite_files(tmp_path):
    foreign = tmp_path / "other.db"
    c = sqlite3.connect(foreign)
    c.execute("CREATE TABLE people (name TEXT)")
    c.commit()
    c.close()
    with pytest.raises(StudyFileError, match="SQLite database but not a roial_torch study"):
        StudyStore.open(foreign)
    text = tmp_path / "notes.txt"
    text.write_text("step length 0.12, good\n")
    with pytest.raises(StudyFileError, match="not an SQLite database"):
        StudyStore.open(text, writable=False)
    empty = tmp_path / "empty.roial"
    empty.write_bytes(b"")
    with pytest.raises(StudyFileError):
        StudyStore.open(empty)
    with pytest.raises(FileNotFoundError, match="no study file"):
        StudyStore.open(tmp_path / "missing.roial")


def test_newer_schema_and_bad_config_are_refused(tmp_path, config):
    p = tmp_path / "n.roial"
    StudyStore.create(p, config).close()
    c = sqlite3.connect(p)
    c.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    c.commit()
    c.close()
    with pytest.raises(StudyFileError, match="schema version 99"):
        StudyStore.open(p)
    q = tmp_path / "b.roial"
    StudyStore.create(q, config).close()
    c = sqlite3.connect(q)
    c.execute("UPDATE config SET json = '{\"study\": {}}'")
    c.commit()
    c.close()
    with pytest.raises(StudyFileError, match="invalid stored configuration"):
        StudyStore.open(q, writable=False)


def test_without_flock_writable_opens_are_refused_and_reads_work(tmp_path, config, monkeypatch):
    import roial_torch.studies.files as files_module

    path = tmp_path / "s.db"
    StudyStore.create(path, config).close()
    monkeypatch.setattr(files_module, "fcntl", None)
    with pytest.raises(StudyFileError, match="cannot be opened for writing on this platform"):
        StudyStore.open(path)
    with StudyStore.open(path, writable=False) as reader:
        assert reader.num_trials == 0
