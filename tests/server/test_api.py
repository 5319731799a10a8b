"""The contract of ``roial serve`` (issue 19, items 1 and 2), against the command itself.

One ``roial serve`` subprocess on 127.0.0.1 and a free port, with a token, serves a study of
3 training + 1 validation trials. Tests that change the study do it in one scenario (a study
from its first trial to its end, as a device would drive it); the others record nothing and
check that. Expected values come from the study file through the library (the grid, the
loop rebuilt from the stored trials), not from the server.
"""

from __future__ import annotations

import http.client
import io
import json
import os
import re
import subprocess
import sys
import time

import pytest
import torch

from roial_torch.cli import main
from roial_torch.studies import StudyStore
from roial_torch.studies.session import loop_from_store

from served import ENV, LOG_LINE, bench, make_study

TOKEN = "a-token-of-the-tests-0123456789"
API_ROUTES = [("GET", "/api/status"), ("GET", "/api/suggestion"), ("POST", "/api/trials"), ("GET", "/api/trials"),
              ("GET", "/api/export.csv"), ("GET", "/api/landscape")]


@pytest.fixture(scope="module")
def served(workdir):
    """The study served with its token in the environment (ROIAL_TOKEN), not on the command line."""
    db = make_study(workdir, "api", training=3, validation=1)
    with bench.ServedStudy(db, env={"ROIAL_TOKEN": TOKEN}) as server:
        yield server


def api(server, path, method="GET", body=None, **kwargs):
    return bench.call(server.url + path, method, body, token=TOKEN, **kwargs)


def num_trials(server) -> int:
    status, info = api(server, "/api/status")
    assert status == 200, info
    return info["num_trials"]


def one_line_error(reply) -> str:
    assert isinstance(reply, dict) and set(reply) == {"error"}, reply
    message = reply["error"]
    assert "\n" not in message and "Traceback" not in message, message
    return message


def post(server, trial_index, label, preference=None):
    return api(server, "/api/trials", "POST", {"trial_index": trial_index, "label": label, "preference": preference})


def test_status_names_the_study_its_schedule_and_categories(served):
    status, info = api(served, "/api/status")
    assert status == 200
    assert info["name"] == "exoskeleton gait preferences"
    assert (info["total_trials"], info["training"]["total"], info["validation"]["total"]) == (4, 3, 1)
    assert info["category_names"] == ["very bad", "bad", "neutral", "good"]
    assert [c["label"] for c in info["categories"]] == [0, 1, 2, 3]
    assert [p["name"] for p in info["parameters"]] == ["step length", "step duration", "pelvis roll", "pelvis pitch"]
    assert info["parameters"][0] == {"name": "step length", "units": "m", "lower": 0.09, "upper": 0.18}


BAD_BODIES = [
    ("label-out-of-range", b'{"trial_index": 0, "label": 7}', "label: label 7 is out of range"),
    ("label-not-a-category", b'{"trial_index": 0, "label": "awful"}', "label: label 'awful' is not a category"),
    ("label-a-float", b'{"trial_index": 0, "label": 1.5}', "label: must be an integer 0..r-1"),
    ("label-a-bool", b'{"trial_index": 0, "label": true}', "label: must be an integer 0..r-1"),
    ("label-a-list", b'{"trial_index": 0, "label": [1]}', "label: must be an integer 0..r-1"),
    ("label-missing", b'{"trial_index": 0}', "label: is required"),
    ("index-a-string", b'{"trial_index": "0", "label": 1}', "trial_index: Input should be a valid integer, got '0'"),
    ("index-negative", b'{"trial_index": -1, "label": 1}', "trial_index: Input should be greater than or equal to 0"),
    ("index-nan", b'{"trial_index": NaN, "label": 1}', "trial_index: Input should be a valid integer"),
    ("index-missing", b'{"label": 1}', "trial_index: is required"),
    ("preference-unknown", b'{"trial_index": 0, "label": 1, "preference": "maybe"}', "preference: Input should be"),
    ("a-setting", b'{"trial_index": 0, "label": 1, "acquisition": "random"}',
     "acquisition: is not a field of an answer"),
    ("not-json", b'{"trial_index": 0,', "the body is not valid JSON"),
    ("a-list", b"[0, 1]", "the body must be a JSON object with the fields trial_index, label, preference"),
    ("a-string", b'"good"', "the body must be a JSON object"),
    ("empty", b"", "the body must be a JSON object"),
    ("nested-too-deeply", b"[" * 6000 + b"]" * 6000, "the body cannot be read as JSON: it is nested too deeply"),
    ("not-utf8", b'{"trial_index": 0, "label": "\xff\xfe"}', "the body"),
    # a message quotes at most a short prefix of what was sent
    ("label-10000-characters", b'{"trial_index": 0, "label": "' + b"x" * 10000 + b'"}',
     "label: label '" + "x" * 40 + "'… (10000 characters) is not a category"),
    ("label-1000-digits", b'{"trial_index": 0, "label": ' + b"9" * 1000 + b"}",
     "label: label " + "9" * 40 + "… (1000 digits) is out of range"),
    ("index-5000-digits", b'{"trial_index": ' + b"1" * 5000 + b', "label": 1}',
     "the body cannot be read as JSON: a number in it has more than 4300 digits"),
    ("index-a-long-string", b'{"trial_index": "' + b"7" * 3000 + b'", "label": 1}',
     "trial_index: Input should be a valid integer, got '" + "7" * 40 + "'… (3000 characters)"),
    ("preference-long", b'{"trial_index": 0, "label": 1, "preference": "' + b"p" * 5000 + b'"}',
     "'… (5000 characters)"),
    ("a-long-field", b'{"trial_index": 0, "label": 1, "' + b"f" * 5000 + b'": 1}', "… (5000 characters)"),
]


@pytest.mark.parametrize("case,raw,message", BAD_BODIES, ids=[c[0] for c in BAD_BODIES])
def test_a_bad_body_is_422_naming_the_field_and_records_nothing(served, case, raw, message):
    before = num_trials(served)
    status, reply = api(served, "/api/trials", "POST", raw=raw, headers={"Content-Type": "application/json"})
    assert status == 422, (status, reply)
    assert message in one_line_error(reply)
    assert len(reply["error"]) < 300, reply["error"][:400]
    assert num_trials(served) == before


@pytest.mark.parametrize("content_type", [None, "text/plain", "application/x-www-form-urlencoded"])
def test_a_body_that_is_not_sent_as_json_is_refused(served, content_type):
    """A web page of another site can send these without asking the server first (CSRF)."""
    before = num_trials(served)
    headers = {} if content_type is None else {"Content-Type": content_type}
    status, reply = api(served, "/api/trials", "POST", raw=b'{"trial_index": 0, "label": 1}', headers=headers)
    assert status == 422
    assert "Content-Type: application/json" in one_line_error(reply)
    assert num_trials(served) == before


def _best_predicted(loop):
    X = loop.space.candidates()
    mean, _ = loop.predict(X)
    return tuple(X[int(mean.argmax())].tolist())


def test_a_study_from_its_first_trial_to_its_end(served):
    grid = {p["name"]: p for p in api(served, "/api/status")[1]["parameters"]}
    with StudyStore.open(served.db, writable=False) as store:
        space = store.config.space
    assert num_trials(served) == 0

    # the pending suggestion, recorded, the same when asked again
    status, s0 = api(served, "/api/suggestion")
    assert status == 200
    assert api(served, "/api/suggestion")[1] == s0
    assert (s0["trial_index"], s0["phase"], s0["ask_preference"], s0["previous_action"]) == (0, "training", False, None)
    assert list(s0["action"]) == list(grid) and list(s0["action"].values()) == s0["values"]
    assert space.contains(torch.tensor(s0["values"], dtype=torch.float64))
    with StudyStore.open(served.db, writable=False) as store:
        assert store.pending_suggestion().action == tuple(s0["values"])

    # the answer: 200 once committed; the same answer again: 200, nothing added
    status, reply = post(served, 0, "good", "better")
    assert status == 422 and one_line_error(reply).startswith("preference: the first trial has no previous action")
    assert "null" in reply["error"] and "None" not in reply["error"]  # JSON's word, not Python's
    status, reply = post(served, 0, "good")
    assert status == 200 and reply["created"] is True
    t0 = reply["trial"]
    assert (t0["index"], t0["phase"], t0["label"], t0["label_name"], t0["preference"]) == (
        0, "training", 3, "good", None)
    assert t0["action"] == s0["action"]
    for same in ("good", 3, "Good", "3", 3.0):  # 3.0: a whole number, as the library's parser takes it
        status, again = post(served, 0, same)
        assert status == 200 and again == {"created": False, "trial": t0}
    with StudyStore.open(served.db, writable=False) as store:
        assert [(t.index, t.label, t.preference) for t in store.trials()] == [(0, 3, None)]

    # another answer to a recorded trial, or to a trial that is not the pending one: 409
    # (each trial named by its trial_index from 0 and its number from 1, as the page shows it)
    status, reply = post(served, 0, 1)
    assert status == 409
    assert one_line_error(reply) == ("trial_index 0 (trial 1) is already recorded with label 3 (good), preference "
                                     "none; this answer (label 1 (bad), preference none) differs and was not recorded.")
    for index in (2, 5, 10**12):
        status, reply = post(served, index, 1)
        assert status == 409
        assert one_line_error(reply) == (f"the answer is for trial_index {index} (trial {index + 1}), which has not "
                                         "been suggested yet; the pending trial is trial_index 1 (trial 2).")
    # a huge index is quoted as a 422 quotes a value: its first 40 digits and its length
    status, reply = post(served, int("7" * 4001), 1)
    assert status == 409 and one_line_error(reply) == (
        f"the answer is for trial_index {'7' * 40}… (4001 digits), which has not been suggested yet; the pending "
        "trial is trial_index 1 (trial 2).")
    assert num_trials(served) == 1

    status, s1 = api(served, "/api/suggestion")
    assert (s1["trial_index"], s1["previous_action"]) == (1, s0["action"])
    assert s1["ask_preference"] == (s1["values"] != s0["values"])
    preference = "worse" if s1["ask_preference"] else None

    # a study that cannot be written (renamed while served): 503, nothing recorded; then it can
    moved = served.db.with_name("moved.db")
    os.rename(served.db, moved)
    try:
        status, reply = post(served, 1, "bad", preference)
        assert status == 503
        message = one_line_error(reply)
        assert "renamed, moved, replaced or deleted" in message and message.endswith("nothing was recorded")
    finally:
        os.rename(moved, served.db)
    assert num_trials(served) == 1
    status, reply = post(served, 1, "bad", preference)
    assert status == 200 and reply["created"] and reply["trial"]["preference"] == preference

    s2 = api(served, "/api/suggestion")[1]
    assert post(served, 2, 0, "better" if s2["ask_preference"] else None)[0] == 200

    # the landscape: the loop's posterior over the pair, the others at the best predicted action
    status, land = api(served, "/api/landscape?x=pelvis%20roll&y=step%20length")
    assert status == 200
    pending = api(served, "/api/suggestion")[1]
    with StudyStore.open(served.db, writable=False) as store:
        loop = loop_from_store(store)
    assert land["num_trials"] == 3 and land["x"]["name"] == "pelvis roll" and land["y"]["units"] == "m"
    assert land["x"]["values"] == space.values("pelvis roll").tolist()
    assert land["y"]["values"] == space.values("step length").tolist()
    best = _best_predicted(loop)
    # the slice is cut at the pending suggestion (its other parameters set the slice's)
    assert land["cut_at"] == "pending" and tuple(land["fixed"].values()) == tuple(pending["values"])
    cut = pending["values"]
    for r, yv in enumerate(land["y"]["values"]):
        for c, xv in enumerate(land["x"]["values"]):
            action = torch.tensor([[yv, cut[1], xv, cut[3]]], dtype=torch.float64)
            mean, variance = loop.predict(action)
            assert land["mean"][r][c] == pytest.approx(float(mean), abs=1e-9)
            assert land["std"][r][c] == pytest.approx(float(variance.sqrt()), abs=1e-9)
            assert land["roi"][r][c] == bool(loop.roi_mask(action)[0])
    # a tried action is on the slice when its other parameters (step duration, pelvis pitch) are the cut's
    # (within 1% of their range: exactly, on this grid)
    on = lambda a, at: a[1] == at[1] and a[3] == at[3]  # noqa: E731
    assert [(t["index"], t["x"], t["y"], t["label"], t["on_slice"]) for t in land["tried"]] == [
        (t.index, t.action[2], t.action[0], t.label, on(t.action, cut)) for t in loop.trials]
    assert land["pending"] == {"x": pending["values"][2], "y": pending["values"][0], "on_slice": True}
    assert land["best"] == {"x": best[2], "y": best[0], "on_slice": on(best, cut)}
    assert land["slice_tolerance"] == 0.01
    assert land["thresholds"] == loop.thresholds.tolist()
    status, at_best = api(served, "/api/landscape?x=pelvis%20roll&y=step%20length&at=best")
    assert status == 200 and at_best["cut_at"] == "best" and tuple(at_best["fixed"].values()) == best
    assert at_best["best"]["on_slice"] and at_best["pending"]["on_slice"] == on(tuple(cut), best)
    action = torch.tensor([[at_best["y"]["values"][0], best[1], at_best["x"]["values"][0], best[3]]],
                          dtype=torch.float64)
    assert at_best["mean"][0][0] == pytest.approx(float(loop.predict(action)[0]), abs=1e-9)
    for query, field in (("x=nope", "x: 'nope' is not a parameter"), ("x=pelvis%20roll&y=pelvis%20roll", "y: x and y"),
                         ("at=middle", "at: must be 'pending' or 'best', got 'middle'"),
                         ("x=" + "q" * 3000, "x: '" + "q" * 40 + "'… (3000 characters) is not a parameter")):
        status, reply = api(served, f"/api/landscape?{query}")
        assert status == 422 and one_line_error(reply).startswith(field)

    # the validation phase, then the end of the study
    assert pending["trial_index"] == 3 and pending["phase"] == "validation"
    assert api(served, "/api/status")[1]["phase"] == "validation"
    assert post(served, 3, "neutral", "better" if pending["ask_preference"] else None)[0] == 200
    # one decision (the session's) that the study is complete, for a suggestion and for an answer
    complete = "the study is complete: all 4 trials are recorded (trial_index 0..3, trials 1..4)"
    status, reply = api(served, "/api/suggestion")
    assert status == 409 and one_line_error(reply) == complete
    for index in (4, 9):
        status, reply = post(served, index, 1)
        assert status == 409 and one_line_error(reply) == complete
    info = api(served, "/api/status")[1]
    assert (info["num_trials"], info["phase"], info["finished"]) == (4, "complete", True)
    assert (info["training"]["done"], info["validation"]["done"]) == (3, 1)

    # the trials in the layout of roial export --json; the CSV, the very bytes of roial export --csv
    status, trials = api(served, "/api/trials")
    assert [(t["index"], t["trial_number"], t["label"]) for t in trials] == [(0, 1, 3), (1, 2, 1), (2, 3, 0), (3, 4, 2)]
    with StudyStore.open(served.db, writable=False) as store:
        assert [t["action"] for t in trials] == [dict(zip(space.names, t.action)) for t in store.trials()]
    out, out_json = served.db.with_name("export.csv"), served.db.with_name("export.json")
    for flag, target in (("--csv", out), ("--json", out_json)):
        proc = subprocess.run([sys.executable, "-m", "roial_torch.cli", "export", str(served.db), flag, str(target)],
                              env=ENV, capture_output=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
    assert trials == json.loads(out_json.read_text(encoding="utf-8"))["trials"]
    reply = _raw(served, "GET", "/api/export.csv", headers={"Authorization": f"Bearer {TOKEN}"})
    assert reply.status == 200 and reply.payload == out.read_bytes()
    assert reply.payload.count(b"\r\n") == 5 and b"\n" not in reply.payload.replace(b"\r\n", b"")

    # the model summary roial status shows, logged once the last answer is in
    for _ in range(40):
        model = api(served, "/api/status")[1]["model"]
        if model is not None:
            break
        time.sleep(0.25)
    assert model is not None and model["num_trials"] == 4 and "validation" in model


@pytest.mark.parametrize("command", ["serve", "run"])
def test_a_second_server_or_run_of_the_study_is_refused_with_the_store_message(served, command, capsys,
                                                                                monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    args = [command, str(served.db)] + (["--port", "0"] if command == "serve" else [])
    assert main(args) == 3
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"roial: error: {served.db}: another process holds the study open for writing "
                     f"(pid {served.proc.pid}); stop it (a roial run or roial serve of this study), or read the "
                     "study meanwhile with roial status (read-only)"]


# ---------------------------------------------------------------------- security (item 2)
def test_every_api_route_needs_the_token(served):
    before = num_trials(served)
    for method, path in API_ROUTES:
        body = {"trial_index": before, "label": 1} if method == "POST" else None
        for token in (None, "a-wrong-token-of-the-same-size-0"):
            status, reply = bench.call(served.url + path, method, body, token=token)
            assert status == 401, (method, path, token, status)
            assert "token" in one_line_error(reply)
    assert num_trials(served) == before
    http_reply = _raw(served, "GET", "/api/status")
    assert http_reply.status == 401 and http_reply.getheader("WWW-Authenticate") == "Bearer"
    # the token is checked before the body is read: a bad or huge body without it is a 401 too
    for body in (b"{not json", b"\xff\xfe", b"x" * (2 * 16384)):
        http_reply = _raw(served, "POST", "/api/trials", body=body, headers={"Content-Type": "application/json"})
        assert http_reply.status == 401, (body[:10], http_reply.status)
        assert "token" in json.loads(http_reply.payload)["error"]
    assert num_trials(served) == before
    from roial_torch.studies.client import StudyClient, StudyServerError

    assert StudyClient(served.url, token=TOKEN).status()["name"] == "exoskeleton gait preferences"
    with pytest.raises(StudyServerError, match="HTTP 401: this server needs its token"):
        StudyClient(served.url).status()


def _raw(server, method, path, body=None, headers=None, chunks=None):
    host, port = server.url.removeprefix("http://").rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=60)
    conn.request(method, path, body=chunks if chunks is not None else body, headers=headers or {},
                 encode_chunked=chunks is not None)
    reply = conn.getresponse()
    reply.payload = reply.read()
    conn.close()
    return reply


def test_the_page_the_reference_and_the_schema_need_no_token_and_load_nothing_from_elsewhere(served):
    from roial_torch.server.app import STATIC

    for path in ("/", "/docs"):
        reply = _raw(served, "GET", path)
        assert reply.status == 200 and reply.getheader("Content-Type").startswith("text/html")
        assert reply.getheader("Content-Security-Policy").startswith("default-src 'self'")
    status, schema = bench.call(served.url + "/openapi.json")
    assert status == 200
    assert {(m.upper(), p) for p, ops in schema["paths"].items() for m in ops} == set(API_ROUTES)
    files = sorted(p for p in STATIC.rglob("*") if p.is_file())
    assert {p.name for p in files} >= {"index.html", "app.js", "style.css", "docs.html", "docs.js"}
    for p in files:
        text = p.read_text(encoding="utf-8")
        assert "http:" not in text and "https:" not in text and "//cdn" not in text, p.name
        status, served_text = bench.call(f"{served.url}/static/{p.name}")
        assert status == 200 and served_text == text


def test_a_body_over_the_size_limit_is_413_with_or_without_its_length(served):
    from roial_torch.server.app import MAX_BODY_BYTES

    before = num_trials(served)
    big = b'{"trial_index": 0, "label": "' + b"x" * MAX_BODY_BYTES + b'"}'
    headers = {"Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"}
    for reply in (_raw(served, "POST", "/api/trials", body=big, headers=headers),
                  _raw(served, "POST", "/api/trials", headers=headers, chunks=iter([big[:9000], big[9000:]]))):
        assert reply.status == 413
        assert one_line_error(json.loads(reply.payload)) == f"the request body is larger than {MAX_BODY_BYTES} bytes"
    assert num_trials(served) == before


def test_a_foreign_host_name_is_refused_on_loopback(served):
    """A web page whose DNS name points at 127.0.0.1 (DNS rebinding) gets nothing."""
    reply = _raw(served, "GET", "/api/status", headers={"Host": "attacker.example:8765",
                                                         "Authorization": f"Bearer {TOKEN}"})
    assert reply.status == 400 and "loopback" in json.loads(reply.payload)["error"]
    for host in ("127.0.0.1", "localhost:1234", "[::1]:80"):
        reply = _raw(served, "GET", "/api/status", headers={"Host": host, "Authorization": f"Bearer {TOKEN}"})
        assert reply.status == 200, host


def test_unknown_routes_and_methods_are_one_line_json(served):
    status, reply = api(served, "/api/nope")
    assert status == 404 and one_line_error(reply) == "no such route: GET /api/nope"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for method, path, allow in (("DELETE", "/api/trials", "GET, HEAD, POST"), ("PUT", "/api/status", "GET, HEAD"),
                                ("POST", "/api/suggestion", "GET, HEAD"), ("DELETE", "/", "GET, HEAD")):
        reply = _raw(served, method, path, headers=auth)
        assert reply.status == 405 and reply.getheader("Allow") == allow, (method, path, reply.getheader("Allow"))
        assert one_line_error(json.loads(reply.payload)) == f"{method} is not a method of {path} (it takes {allow})"


def test_it_listens_on_loopback_only_by_default(served):
    port = int(served.url.rsplit(":", 1)[1])
    with open("/proc/net/tcp", encoding="ascii") as fh:
        listening = [line.split()[1] for line in fh.readlines()[1:] if line.split()[3] == "0A"]
    assert f"0100007F:{port:04X}" in listening  # 127.0.0.1, not 0.0.0.0 (00000000)


def test_any_other_address_needs_a_token_given_or_generated():
    from roial_torch.cli.common import CLIError
    from roial_torch.cli.serve import MIN_TOKEN_LENGTH, resolve_token

    assert resolve_token(None, loopback=True, environ={}) == (None, None)
    token, source = resolve_token(None, loopback=False, environ={})
    assert source == "generated for this run" and len(token) == 32 and token.isascii()
    assert resolve_token(None, loopback=False, environ={})[0] != token
    assert resolve_token(TOKEN, loopback=False, environ={}) == (TOKEN, "--token")
    assert resolve_token(None, loopback=True, environ={"ROIAL_TOKEN": TOKEN}) == (TOKEN, "ROIAL_TOKEN")
    for bad in ("short", "x" * (MIN_TOKEN_LENGTH - 1), "with a space in it 0123456789", "é" * 20):
        with pytest.raises(CLIError, match="--token must be at least 16 printable ASCII characters") as e:
            resolve_token(bad, loopback=True, environ={})
        assert e.value.code == 2
        with pytest.raises(CLIError, match="ROIAL_TOKEN must be at least 16 printable ASCII characters"):
            resolve_token(None, loopback=True, environ={"ROIAL_TOKEN": bad})
    with pytest.raises(CLIError, match="give the token one way, not --token and ROIAL_TOKEN"):
        resolve_token(TOKEN, loopback=True, environ={"ROIAL_TOKEN": TOKEN})


def test_a_token_file_is_written_once_then_read_and_must_be_the_owner_s_only(tmp_path):
    from roial_torch.cli.common import CLIError
    from roial_torch.cli.serve import resolve_token

    path = tmp_path / "token"
    token, source = resolve_token(None, loopback=True, token_file=str(path), environ={})
    assert source == f"written to --token-file {path}" and len(token) == 32
    assert path.read_text() == token + "\n" and (path.stat().st_mode & 0o777) == 0o600
    assert resolve_token(None, loopback=False, token_file=str(path), environ={}) == (token, f"--token-file {path}")
    path.chmod(0o644)
    with pytest.raises(CLIError, match=f"other users can read it \\(mode 644\\); make it readable by its owner only: "
                                       f"chmod 600 {path}"):
        resolve_token(None, loopback=True, token_file=str(path), environ={})
    path.chmod(0o600)
    path.write_text("too short\n")
    with pytest.raises(CLIError, match=f"the token in --token-file {path} must be at least 16"):
        resolve_token(None, loopback=True, token_file=str(path), environ={})
    with pytest.raises(CLIError, match="give the token one way, not --token-file and ROIAL_TOKEN"):
        resolve_token(None, loopback=True, token_file=str(path), environ={"ROIAL_TOKEN": TOKEN})


def test_the_token_is_compared_in_constant_time(monkeypatch):
    from roial_torch.server import app as server_app

    compared = []

    def compare_digest(a, b):
        compared.append((a, b))
        return a == b

    monkeypatch.setattr(server_app.hmac, "compare_digest", compare_digest)
    guard = server_app.RequestGuard(None, max_body_bytes=100, allowed_hosts=None, token=TOKEN)
    scope = {"type": "http", "path": "/api/status", "headers": [(b"authorization", f"Bearer {TOKEN}x".encode())]}
    assert guard._token_refusal(scope).status_code == 401
    scope["headers"] = [(b"authorization", f"Bearer {TOKEN}".encode())]
    assert guard._token_refusal(scope) is None
    assert compared == [(f"{TOKEN}x".encode(), TOKEN.encode()), (TOKEN.encode(), TOKEN.encode())]


def test_the_token_file_keeps_the_token_across_a_restart_and_out_of_the_process_list(workdir):
    db = make_study(workdir, "token-file", training=3, validation=1)
    path = workdir / "serve.token"
    seen, outputs = [], []
    for _ in range(2):
        with bench.ServedStudy(db, args=("--token-file", str(path))) as server:
            token = path.read_text().strip()
            seen.append(token)
            assert bench.call(server.url + "/api/status", token=token)[0] == 200
            assert bench.call(server.url + "/api/status")[0] == 401
            with open(f"/proc/{server.proc.pid}/cmdline", "rb") as fh:
                assert token.encode() not in fh.read()
            with open(f"/proc/{server.proc.pid}/environ", "rb") as fh:
                assert token.encode() not in fh.read()
        outputs.append(server.output)
    assert seen[0] == seen[1] and len(seen[0]) == 32
    # the token is never printed: its file's path is, and how to open the page with it
    assert f"token: generated and written to {path} (mode 600), not shown;" in outputs[0]
    assert f"token: from --token-file {path}, not shown;" in outputs[1]
    log = server.log.read_text(errors="replace")
    assert all(seen[0] not in text for text in (*outputs, log)), "the token of --token-file was printed"
    assert all("#token=TOKEN" in out and "#token=" + seen[0] not in out for out in outputs)


def test_a_port_in_use_is_one_line(served):
    from roial_torch.cli.common import CLIError
    from roial_torch.cli.serve import listen

    port = int(served.url.rsplit(":", 1)[1])
    with pytest.raises(CLIError, match=f"cannot listen on 127.0.0.1:{port}: Address already in use"):
        listen("127.0.0.1", port)


#: The request of issue 29 that wrote a line of its own into the log (a field name with a newline).
FORGING = b'{"trial_index":2,"label":1,"x\\n10:00:00 roial serve: SPOOFED":1}'


def new_log_lines(server, request) -> tuple[http.client.HTTPResponse, list[str]]:
    """The reply of ``request()`` and the lines the server's log gains meanwhile (each is written as its reply
    ends)."""
    before = server.log.read_text(errors="replace").splitlines()
    reply = request()
    for _ in range(100):  # give the pipe a moment
        new = server.log.read_text(errors="replace").splitlines()[len(before):]
        if new:
            break
        time.sleep(0.05)
    return reply, new


def test_every_request_is_one_line_of_the_log_without_bodies_queries_or_tokens(served):
    auth = {"Authorization": f"Bearer {TOKEN}"}
    as_json = {**auth, "Content-Type": "application/json"}
    cases = [("GET", "/api/status", None, auth, 200, "/api/status", None),
             ("HEAD", "/api/status", None, auth, 200, "/api/status", None),
             ("GET", "/", None, {}, 200, "/", None),
             ("GET", "/favicon.ico", None, {}, 204, "/favicon.ico", None),
             ("GET", "/api/landscape?x=secret-query-value", None, auth, 422, "/api/landscape", "invalid x"),
             ("GET", "/api/trials?secret-name=secret-query-value", None, auth, 422, "/api/trials",
              "unknown query parameter"),
             ("GET", "/api/status", None, {}, 401, "/api/status", "no token"),
             ("GET", "/api/status", None, {"Authorization": "Bearer wrong-token-0123456789"}, 401, "/api/status",
              "wrong token"),
             ("GET", "/api/nothing-here", None, auth, 404, "/api/nothing-here", "no such route"),
             ("DELETE", "/api/trials", None, auth, 405, "/api/trials", "no such method"),
             ("POST", "/api/trials", b'{"trial_index": 0, "label": "secret-label-text"}', as_json, 422, "/api/trials",
              "invalid label"),
             ("POST", "/api/trials", FORGING, as_json, 422, "/api/trials", "1 unknown field"),
             ("GET", "/api/x%0A10:00:00%20roial%20serve:%20SPOOFED", None, auth, 404,
              "/api/x%0A10:00:00%20roial%20serve:%20SPOOFED", "no such route"),
             ("POST", "/api/trials", b'{"trial_index": 0, "label": 1}' + b" " * 20000, as_json, 413, "/api/trials",
              "body over 16384 bytes"),
             ("GET", "/api/status", None, {**auth, "Host": "evil.example"}, 400, "/api/status",
              "Host is not a loopback name")]
    if num_trials(served) < 4:
        cases.append(("POST", "/api/trials", b'{"trial_index": 99, "label": 1}', as_json, 409, "/api/trials",
                      "conflicts with the records"))
    for method, target, body, headers, status, path, reason in cases:
        reply, new = new_log_lines(served, lambda: _raw(served, method, target, body=body, headers=headers))
        assert reply.status == status, (method, target, reply.status)
        assert len(new) == 1, new  # the forging requests too: one line each
        line = LOG_LINE.fullmatch(new[0])
        assert line, new[0]
        assert (line["method"], line["path"], int(line["status"]), line["reason"]) == (method, path, status, reason)
    log = served.log.read_text(errors="replace")
    for secret in (TOKEN, "wrong-token", "secret-label-text", "secret-query-value", "secret-name", "evil"):
        assert secret not in log, secret
    assert not any(line.startswith("10:00:00") for line in log.splitlines())


def test_a_refusal_quotes_what_was_sent_escaped_and_bounded(served):
    status, reply = api(served, "/api/trials", "POST", raw=FORGING, headers={"Content-Type": "application/json"})
    assert status == 422
    assert one_line_error(reply) == ("'x\\n10:00:00 roial serve: SPOOFED': is not a field of an answer (the fields: "
                                     "trial_index, label, preference)")
    many = b'{"trial_index": 0, "label": 1, ' + b", ".join(b'"f%d": 1' % i for i in range(500)) + b"}"
    status, reply = api(served, "/api/trials", "POST", raw=many, headers={"Content-Type": "application/json"})
    assert status == 422 and one_line_error(reply) == ("f0, f1, f2 and 497 more: are not fields of an answer (the "
                                                       "fields: trial_index, label, preference)")


def test_head_answers_as_get_without_a_body_and_the_favicon_is_no_refusal(served):
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for path in ("/", "/api/status"):
        head, get = _raw(served, "HEAD", path, headers=auth), _raw(served, "GET", path, headers=auth)
        assert (head.status, get.status) == (200, 200), path
        assert head.payload == b"" and get.payload
        assert head.getheader("Content-Type") == get.getheader("Content-Type")
    assert _raw(served, "HEAD", "/api/status").status == 401  # the token still needed
    reply = _raw(served, "GET", "/favicon.ico")
    assert reply.status == 204 and reply.payload == b""


def test_a_query_parameter_a_route_does_not_take_is_refused_naming_it(served):
    before = num_trials(served)
    for method, path in API_ROUTES:
        body = {"trial_index": before, "label": 1} if method == "POST" else None
        status, reply = api(served, path + "?colour=red", method, body)
        takes = "its query parameters: x, y, at" if path == "/api/landscape" else "it takes none"
        assert status == 422, (path, status)
        assert one_line_error(reply) == f"colour: is not a query parameter of {method} {path} ({takes})"
    status, reply = api(served, "/api/landscape?x=step%20length&x=pelvis%20roll")
    assert status == 422 and one_line_error(reply) == ("x: given more than once; give each query parameter of GET "
                                                       "/api/landscape once")
    status, reply = api(served, "/api/status?a%0Ab=1&c=2&d=3&e=4")
    assert status == 422 and one_line_error(reply) == ("'a\\nb', c, d and 1 more: are not query parameters of GET "
                                                       "/api/status (it takes none)")
    assert num_trials(served) == before


def test_a_token_the_user_gave_is_never_printed(served):
    """The served study's token comes from ROIAL_TOKEN: neither stdout nor stderr has it."""
    assert served.output.startswith("Serving study ")
    assert "token: from ROIAL_TOKEN, not shown;" in served.output
    assert TOKEN not in served.output and TOKEN not in served.log.read_text(errors="replace")
    assert f"page: {served.url}/\n" in served.output


def test_a_generated_token_is_printed_once_and_a_given_one_never():
    from roial_torch.cli.serve import GENERATED, start_lines

    url = "http://host:8765"
    printed = "\n".join(start_lines(url, TOKEN, GENERATED))
    assert printed.count(TOKEN) == 1 and f"page: {url}/#token={TOKEN}\n" in printed
    for source in ("ROIAL_TOKEN", "--token", "--token-file /x/t", "written to --token-file /x/t"):
        printed = "\n".join(start_lines(url, TOKEN, source))
        assert TOKEN not in printed, source
        assert f"page: {url}/\n" in printed and f"open the page as {url}/#token=TOKEN" in printed
    assert "generated and written to /x/t (mode 600), not shown" in "\n".join(
        start_lines(url, TOKEN, "written to --token-file /x/t"))
    assert "token" not in "\n".join(start_lines(url, None, None))


def _strings(node):
    if isinstance(node, dict):
        for v in node.values():
            yield from _strings(v)
    elif isinstance(node, list):
        for v in node:
            yield from _strings(v)
    elif isinstance(node, str):
        yield node


def test_the_reference_has_no_markup_every_status_and_the_landscape_fields(served):
    status, schema = bench.call(served.url + "/openapi.json")
    assert status == 200
    markup = [t for t in _strings(schema) if re.search(r"``|:(func|class|meth|data|attr|mod):|\*\*|^\.\. \w+::", t, re.M)]
    assert not markup, markup
    # every route may answer 422: a query parameter it does not take
    expected = {("GET", "/api/status"): {200, 400, 401, 413, 422, 500},
                ("GET", "/api/suggestion"): {200, 400, 401, 409, 413, 422, 500, 503},
                ("POST", "/api/trials"): {200, 400, 401, 409, 413, 422, 500, 503},
                ("GET", "/api/trials"): {200, 400, 401, 413, 422, 500},
                ("GET", "/api/export.csv"): {200, 400, 401, 413, 422, 500},
                ("GET", "/api/landscape"): {200, 400, 401, 413, 422, 500}}
    for (method, path), codes in expected.items():
        op = schema["paths"][path][method.lower()]
        assert {int(c) for c in op["responses"]} == codes, (method, path, sorted(op["responses"]))
        assert op["description"] and all(op["responses"][c]["description"] for c in op["responses"])
        for code, response in op["responses"].items():
            if code != "200":
                assert response["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/Error"}
    assert "404" in schema["info"]["description"] and "405" in schema["info"]["description"]
    land = schema["paths"]["/api/landscape"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert land == {"$ref": "#/components/schemas/Landscape"}
    fields = schema["components"]["schemas"]["Landscape"]["properties"]
    assert set(fields) == {"x", "y", "cut_at", "fixed", "slice_tolerance", "mean", "std", "roi", "thresholds",
                           "roi_lambda", "num_trials", "tried", "pending", "best"}
    assert all(f.get("description") for f in fields.values()), [n for n, f in fields.items() if not f.get("description")]
    assert "trial_number" in schema["components"]["schemas"]["TrialOut"]["properties"]


def test_no_request_left_a_traceback_in_the_server_log(served):
    assert served.proc.poll() is None
    log = served.log.read_text(errors="replace")
    assert "Traceback" not in log and "Internal Server Error" not in log, log[-3000:]
