"""The torch-free client (:mod:`roial_torch.studies.client`) and the example device loop
(``examples/device_loop.py``) against ``roial serve`` (issue 19, item 4)."""

from __future__ import annotations

import importlib.util
import socket
import subprocess
import sys

import pytest

from roial_torch.studies import StudyStore
from roial_torch.studies.client import ServerUnreachableError, StudyClient, StudyConflictError, StudyServerError
from served import ENV, REPO, bench, make_study


def _example():
    spec = importlib.util.spec_from_file_location("device_loop", REPO / "examples" / "device_loop.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_client_needs_neither_torch_nor_the_server_packages():
    code = ("import sys, roial_torch.studies.client\n"
            "heavy = [m for m in ('torch', 'fastapi', 'uvicorn', 'pydantic') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    proc = subprocess.run([sys.executable, "-c", code], env=ENV, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_the_client_and_the_example_device_loop_run_a_study(workdir):
    db = make_study(workdir, "client", training=3, validation=1)
    with bench.ServedStudy(db) as server:
        client = StudyClient(server.url)
        status = client.status()
        assert (status["num_trials"], status["total_trials"]) == (0, 4)
        first = client.suggestion()
        assert client.suggestion() == first and first["trial_index"] == 0
        reply = client.answer(0, "bad")
        assert reply["created"] and reply["trial"]["label"] == 1
        assert client.answer(0, 1) == {"created": False, "trial": reply["trial"]}
        with pytest.raises(StudyConflictError, match=r"trial_index 0 \(trial 1\) is already recorded with label 1") as conflict:
            client.answer(0, 2)
        assert conflict.value.status == 409
        with pytest.raises(StudyServerError, match="label: label 9 is out of range") as invalid:
            client.answer(1, 9)
        assert invalid.value.status == 422 and not isinstance(invalid.value, StudyConflictError)
        assert [t["index"] for t in client.trials()] == [0]
        assert client.export_csv().splitlines()[0].startswith("index,trial_number,phase,step length (m),step duration (s)")
        land = client.landscape("pelvis pitch", "step duration")
        assert (land["x"]["name"], land["y"]["name"], land["num_trials"]) == ("pelvis pitch", "step duration", 1)
        assert client.landscape("pelvis pitch", "step duration", at="best")["cut_at"] == "best"

        proc = subprocess.run([sys.executable, str(REPO / "examples" / "device_loop.py"), "--url", server.url,
                               "--simulate", "--max-trials", "10"], env=ENV, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip().endswith("Stopped: the study is complete: all 4 trials are recorded (trial_index 0..3, trials 1..4)")
        with pytest.raises(StudyConflictError, match="the study is complete"):
            client.suggestion()
    with StudyStore.open(db, writable=False) as store:
        trials = store.trials()
    participant = _example().SimulatedParticipant(status["parameters"], status["categories"])
    assert [t.label for t in trials] == [1] + [participant.answer(list(t.action), False)[0] for t in trials[1:]]
    assert [t.phase for t in trials] == ["training"] * 3 + ["validation"]


def test_no_server_is_its_own_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ServerUnreachableError, match=f"no answer from http://127.0.0.1:{port}") as err:
        StudyClient(f"http://127.0.0.1:{port}", timeout=10).status()
    assert err.value.status is None
