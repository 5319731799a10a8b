r"""Load and kill test of ``roial serve``: no answer lost, duplicated or misattributed, no 500.

Both run a real ``roial serve`` subprocess on 127.0.0.1 and a free port (nothing else is ever
addressed), with answers that are a fixed function of the trial number
(:func:`label_of`, :func:`preference_of`), and every loop bounded in count and in time.

**Load** (:func:`load_test`): ``clients`` threads send ``requests`` requests in all, each
drawn at random: the pending suggestion, the status, the trials, the CSV export, the
landscape, the right answer to the pending trial (posted by several clients at once, so most
are duplicates), the right answer again to a recorded trial (a duplicate), and conflicting
answers (another label for a recorded trial, or a trial after the last). It checks:

- **unexpected**: a status other than the contract's (a 500 above all): a suggestion 200 or
  409 once the study is complete, the right answer 200, a conflicting one 409;
- **lost**: an answer acknowledged as recorded (200) that is not in the study at the end;
- **duplicated**: more answers acknowledged as new (``created``) than trials, or a trial
  acknowledged as new twice;
- **misattributed**: a stored trial whose label, preference or action is not the one answered
  for it and shown in its suggestion, or a conflicting answer that was recorded;
- **suggestion mismatches**: two suggestions for the same trial with different actions.

**Kill** (:func:`kill_test`): the server is killed with ``SIGKILL`` right after it
acknowledged an answer, or right after it returned a suggestion, and restarted. Each time the
acknowledged answer must be in the study, the suggestion after the restart must be the one
returned before the kill (or, after an answer, the next trial's), and every stored action
must be that of an uninterrupted run with the same answers (the determinism promise).

Usage::

    python benchmarks/bench_server.py                        # 20 clients, 5,000 requests, 10 kills
    python benchmarks/bench_server.py --quick                # 20 clients, 2,000 requests, 4 kills

``tests/server/test_load_and_kill.py`` runs the quick figures.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import selectors
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from collections import defaultdict
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
PREFERENCES = ("better", "worse", None)
#: Every request this script sends is bounded by this many seconds.
REQUEST_TIMEOUT = 60.0


def study_text(training: int, validation: int, subset_size: int = 100) -> str:
    """The README's example study with fewer trials and candidates."""
    from roial_torch.studies import EXAMPLE_STUDY_TOML

    return (EXAMPLE_STUDY_TOML.replace("training_trials = 30", f"training_trials = {training}")
            .replace("validation_trials = 10", f"validation_trials = {validation}")
            .replace("subset_size = 500", f"subset_size = {subset_size}"))


def label_of(i: int, num_categories: int = 4) -> int:
    """The label answered to trial ``i``."""
    return (3 * i + 1) % num_categories


def preference_of(i: int, ask: bool) -> str | None:
    """The preference answered to trial ``i`` (``None`` when none is asked)."""
    return PREFERENCES[i % 3] if ask else None


def create_study(path: Path, text: str) -> Path:
    from roial_torch.studies import StudyStore, parse_study_toml

    with StudyStore.create(path, parse_study_toml(text)):
        pass
    return path


class ServedStudy:
    """``roial serve STUDY --port 0`` as a subprocess; :attr:`url` once it listens.

    Args:
        db: The study file.
        args: More arguments of ``roial serve`` (``--token``, ``--host``).
        log: A file that receives the server's standard error.
        startup_timeout: Seconds to wait for the server to print its address.
        env: More environment variables of the server (``ROIAL_TOKEN``).
    """

    def __init__(self, db: Path, *, args: tuple[str, ...] = (), log: Path | None = None,
                 startup_timeout: float = 120.0, env: dict[str, str] | None = None) -> None:
        self.db, self.args, self.startup_timeout = db, args, startup_timeout
        self.env = dict(env or {})
        self.log = log if log is not None else db.with_suffix(".serve.log")
        self.proc: subprocess.Popen | None = None
        self.url = ""
        self.output = ""

    def start(self) -> ServedStudy:
        env = dict(os.environ, ROIAL_NUM_THREADS="1", PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO),
                   NO_PROXY="127.0.0.1,localhost")
        env.pop("ROIAL_TOKEN", None)  # the server's token is the one this object is given, or none
        env.update(self.env)
        with open(self.log, "ab") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "roial_torch.cli", "serve", str(self.db), "--port", "0", *self.args],
                stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, env=env, cwd=REPO,
            )
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + self.startup_timeout
        self.output = ""
        try:
            while time.monotonic() < deadline:
                if sel.select(0.1):
                    data = os.read(self.proc.stdout.fileno(), 65536)
                    if not data:
                        break
                    self.output += data.decode("utf-8", errors="replace")
                    for line in self.output.splitlines():
                        if line.strip().startswith("page: http://") and self.output.endswith("\n"):
                            self.url = line.split("page: ", 1)[1].split("/#", 1)[0].rstrip("/")
                            return self
                elif self.proc.poll() is not None:
                    break
        finally:
            sel.close()
        self.kill()
        raise RuntimeError(f"roial serve did not start (exit {self.proc.returncode}): {self.output!r} "
                           f"{self.log.read_text(errors='replace')[-2000:]!r}")

    def kill(self) -> None:
        """``SIGKILL``, then wait for the process."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self._reap()

    def stop(self, timeout: float = 30.0) -> int:
        """``SIGTERM`` (a clean stop) and the exit code; ``SIGKILL`` after ``timeout`` seconds."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self._reap()
        return self.proc.returncode

    def _reap(self) -> None:
        if self.proc is not None:
            self.proc.wait()
            if not self.proc.stdout.closed:
                rest = self.proc.stdout.read()
                self.output += rest.decode("utf-8", errors="replace") if rest else ""
                self.proc.stdout.close()

    def __enter__(self) -> ServedStudy:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.stop()


_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))


def call(url: str, method: str = "GET", body: Any = None, *, token: str | None = None,
         headers: dict[str, str] | None = None, raw: bytes | None = None) -> tuple[int, Any]:
    """One request: ``(status, JSON body or text)``; ``status`` 0 when no reply came."""
    hdrs = dict(headers or {})
    data = raw
    if body is not None:
        data = json.dumps(body).encode()
        hdrs.setdefault("Content-Type", "application/json")
    if token is not None:
        hdrs["Authorization"] = f"Bearer {token}"
    request = urllib.request.Request(url, data=data, headers=hdrs, method=method)
    try:
        with _OPENER.open(request, timeout=REQUEST_TIMEOUT) as reply:
            status, payload, kind = reply.status, reply.read(), reply.headers.get("Content-Type", "")
    except urllib.error.HTTPError as e:
        status, payload, kind = e.code, e.read(), e.headers.get("Content-Type", "")
        e.close()
    except (urllib.error.URLError, OSError):
        return 0, None
    text = payload.decode("utf-8", errors="replace")
    return status, json.loads(text) if "json" in kind else text


def percentile(values: list[float], q: float) -> float:
    """The ``q``-quantile (0..1) of ``values`` by the nearest rank."""
    s = sorted(values)
    return s[min(len(s) - 1, max(0, int(round(q * len(s) + 0.5)) - 1))] if s else float("nan")


# ---------------------------------------------------------------------- load
_WEIGHTS = {"suggestion": 25, "status": 12, "trials": 8, "export": 3, "landscape": 2, "answer": 25,
            "repeat": 10, "conflict": 10, "beyond": 5}
_EXPECTED = {"suggestion": {200, 409}, "status": {200}, "trials": {200}, "export": {200}, "landscape": {200},
             "answer": {200}, "repeat": {200}, "conflict": {409}, "beyond": {409}}


def load_test(url: str, *, clients: int = 20, requests: int = 2000, seconds: float = 300.0, seed: int = 0,
              token: str | None = None) -> dict[str, Any]:
    """Run the load test against the server at ``url`` (see the module docstring)."""
    status, info = call(f"{url}/api/status", token=token)
    if status != 200:
        raise RuntimeError(f"GET /api/status gave {status}: {info}")
    r, total = len(info["category_names"]), info["total_trials"]
    ops, weights = list(_WEIGHTS), list(_WEIGHTS.values())
    lock = threading.Lock()
    sent = [0]
    latencies: dict[str, list[float]] = defaultdict(list)
    statuses: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
    shown: dict[int, set] = defaultdict(set)
    asked: dict[int, bool] = {}
    created: dict[int, int] = defaultdict(int)
    acknowledged: dict[int, tuple] = {}
    problems: list[str] = []
    counts = dict(unexpected=0, misattributed=0)
    complete_at = [float("inf")]  # when a client first saw the study complete
    started: list[float] = []
    deadline = time.monotonic() + seconds

    def answer_of(i: int) -> tuple[int, str | None]:
        return label_of(i, r), preference_of(i, asked[i])

    def client(k: int) -> None:
        rng = random.Random(seed * 1000 + k)
        pending: dict[str, Any] | None = None
        recorded = 0  # trials this client knows to be recorded (the count never goes down)
        while time.monotonic() < deadline:
            with lock:
                if sent[0] >= requests:
                    return
                sent[0] += 1
            op = rng.choices(ops, weights)[0]
            if op in ("answer", "repeat", "conflict") and (pending is None if op == "answer" else recorded == 0):
                op = "suggestion"
            body, path, method = None, "/api/" + {"export": "export.csv"}.get(op, op), "GET"
            if op in ("answer", "repeat", "conflict", "beyond"):
                method, path = "POST", "/api/trials"
                if op == "answer":
                    i = pending["trial_index"]
                elif op == "repeat":
                    i = rng.randrange(recorded)
                elif op == "conflict":
                    i = rng.randrange(recorded)
                else:
                    i = total + rng.randint(0, 3)
                if op == "beyond":
                    label, pref = rng.randrange(r), None
                else:
                    label, pref = answer_of(i)
                    if op == "conflict":
                        label = (label + rng.randint(1, r - 1)) % r
                body = {"trial_index": i, "label": label, "preference": pref}
            t0 = time.perf_counter()
            code, reply = call(url + path, method, body, token=token)
            elapsed = time.perf_counter() - t0
            with lock:
                started.append(t0)
                latencies[op].append(elapsed)
                statuses[op][code] += 1
                if code not in _EXPECTED[op]:
                    counts["unexpected"] += 1
                    problems.append(f"{op} {body}: {code} {str(reply)[:200]}")
                    continue
                if op == "suggestion" and code == 200:
                    pending = reply
                    shown[reply["trial_index"]].add(tuple(reply["values"]))
                    asked[reply["trial_index"]] = reply["ask_preference"]
                    recorded = max(recorded, reply["trial_index"])
                elif op == "suggestion":
                    pending, recorded = None, total
                    complete_at[0] = min(complete_at[0], t0)
                elif op == "status":
                    recorded = max(recorded, reply["num_trials"])
                elif method == "POST" and code == 200:
                    t = reply["trial"]
                    got = (t["index"], t["label"], t["preference"])
                    if got != (i, body["label"], body["preference"]) or op in ("conflict", "beyond"):
                        counts["misattributed"] += 1
                        problems.append(f"{op} {body} was recorded as {got}")
                    acknowledged[i] = got
                    created[i] += bool(reply["created"])
                    recorded = max(recorded, i + 1)
                    if pending is not None and pending["trial_index"] == i:
                        pending = None

    threads = [threading.Thread(target=client, args=(k,), daemon=True) for k in range(clients)]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(max(0.0, deadline - time.monotonic()) + REQUEST_TIMEOUT)
    wall = time.perf_counter() - start
    code, stored = call(f"{url}/api/trials", token=token)
    if code != 200:
        raise RuntimeError(f"GET /api/trials gave {code} after the load")
    by_index = {t["index"]: t for t in stored}
    lost = sum(1 for i in acknowledged if i not in by_index)
    duplicated = sum(1 for n in created.values() if n > 1) + int(len(by_index) != len(stored))
    duplicated += max(0, sum(created.values()) - len(stored))
    for t in stored:
        i = t["index"]
        want = (label_of(i, r), preference_of(i, asked.get(i, False)))
        action = tuple(t["action"].values())
        if (t["label"], t["preference"]) != want or (i in shown and shown[i] != {action}):
            counts["misattributed"] += 1
            problems.append(f"trial {i} stored {(t['label'], t['preference'], action)}, answered {want}, "
                            f"shown {shown.get(i)}")
    done = sum(sum(s.values()) for s in statuses.values())
    every = [x for v in latencies.values() for x in v]
    return {
        "clients": clients, "requests": done, "seconds": round(wall, 2), "requests_per_second": round(done / wall, 1),
        "trials_recorded": len(stored), "total_trials": total,
        "requests_before_complete": sum(t < complete_at[0] for t in started),
        "answers_acknowledged": sum(statuses[o][200] for o in ("answer", "repeat")),
        "answers_created": sum(created.values()),
        "conflicts_refused": sum(statuses[o][409] for o in ("conflict", "beyond")),
        "lost": lost, "duplicated": duplicated, "misattributed": counts["misattributed"],
        "suggestion_mismatches": sum(1 for s in shown.values() if len(s) > 1),
        "unexpected": counts["unexpected"], "server_errors": sum(s.get(500, 0) for s in statuses.values()),
        "latency_ms": {op: {"n": len(v), "p50": round(1e3 * percentile(v, 0.5), 1),
                            "p90": round(1e3 * percentile(v, 0.9), 1), "p99": round(1e3 * percentile(v, 0.99), 1),
                            "max": round(1e3 * max(v), 1)} for op, v in sorted(latencies.items())},
        "latency_ms_all": {"p50": round(1e3 * percentile(every, 0.5), 1), "p90": round(1e3 * percentile(every, 0.9), 1),
                           "p99": round(1e3 * percentile(every, 0.99), 1)},
        "statuses": {op: dict(s) for op, s in sorted(statuses.items())},
        "problems": problems[:20],
    }


# ---------------------------------------------------------------------- kill
def reference_actions(text: str, directory: Path) -> list[tuple[float, ...]]:
    """The action of every trial of an uninterrupted session answered with the same answers."""
    from roial_torch.studies import StudyStore, parse_study_toml
    from roial_torch.studies.session import StudySession

    config = parse_study_toml(text)
    with StudyStore.create(directory / "reference.db", config) as store:
        session = StudySession(store)
        while not session.finished:
            trial = session.next_trial()
            i = trial.trial_index
            session.answer(label_of(i, config.num_categories), preference_of(i, trial.ask_preference))
        return [t.action for t in store.trials()]


def kill_test(directory: Path, *, kills: int = 4, training: int = 6, validation: int = 1,
              seconds: float = 300.0) -> dict[str, Any]:
    """Kill ``roial serve`` with ``SIGKILL`` after answers and suggestions (see the module docstring)."""
    from roial_torch.studies import StudyStore

    text = study_text(training, validation)
    reference = reference_actions(text, directory)
    db = create_study(directory / "killed.db", text)
    counts = dict(kills=0, kills_after_answer=0, kills_after_suggestion=0, restarts=0, acknowledged=0, lost=0,
                  duplicated=0, misattributed=0, resume_mismatches=0, unexpected=0)
    problems: list[str] = []
    restart_seconds: list[float] = []
    deadline = time.monotonic() + seconds
    server = ServedStudy(db, log=directory / "killed.serve.log")
    t0 = time.perf_counter()
    server.start()
    restart_seconds.append(time.perf_counter() - t0)
    before_kill: dict[str, Any] | None = None
    while counts["kills"] < kills and time.monotonic() < deadline:
        code, s = call(f"{server.url}/api/suggestion")
        if code == 409:
            break
        if code != 200:
            counts["unexpected"] += 1
            problems.append(f"suggestion: {code} {s}")
            break
        if before_kill is not None:
            want_index, want = before_kill["trial_index"], before_kill.get("values")
            if s["trial_index"] != want_index or (want is not None and tuple(s["values"]) != tuple(want)):
                counts["resume_mismatches"] += 1
                problems.append(f"after a restart: trial {s['trial_index']} {s['values']}, expected trial "
                                f"{want_index} {want}")
        i = s["trial_index"]
        if tuple(s["values"]) != reference[i]:
            counts["misattributed"] += 1
            problems.append(f"trial {i}: suggested {s['values']}, the uninterrupted run {reference[i]}")
        after_answer = counts["kills"] % 2 == 0
        if after_answer:
            body = {"trial_index": i, "label": label_of(i), "preference": preference_of(i, s["ask_preference"])}
            code, reply = call(f"{server.url}/api/trials", "POST", body)
            server.kill()  # right after the acknowledgement
            if code != 200 or not reply["created"]:
                counts["unexpected"] += 1
                problems.append(f"answer {body}: {code} {reply}")
            else:
                counts["acknowledged"] += 1
            before_kill = {"trial_index": i + 1, "values": reference[i + 1] if i + 1 < len(reference) else None}
        else:
            server.kill()  # right after the suggestion was returned
            before_kill = {"trial_index": i, "values": s["values"]}
        counts["kills"] += 1
        counts["kills_after_answer" if after_answer else "kills_after_suggestion"] += 1
        with StudyStore.open(db, writable=False) as store:
            stored = store.trials()
        if after_answer and code == 200:
            if len(stored) <= i:
                counts["lost"] += 1
                problems.append(f"acknowledged trial {i} is not in the study")
            elif (stored[i].label, stored[i].preference) != (body["label"], body["preference"]):
                counts["misattributed"] += 1
                problems.append(f"trial {i} stored {stored[i]}, answered {body}")
        if len(stored) != len({t.index for t in stored}) or len(stored) > i + 1:
            counts["duplicated"] += 1
            problems.append(f"{len(stored)} trials stored after trial {i}")
        for t in stored:
            if t.action != reference[t.index]:
                counts["misattributed"] += 1
                problems.append(f"trial {t.index} stored action {t.action}, the uninterrupted run {reference[t.index]}")
        t0 = time.perf_counter()
        server.start()
        restart_seconds.append(time.perf_counter() - t0)
        counts["restarts"] += 1
    if before_kill is not None and counts["kills"] and time.monotonic() < deadline:
        code, s = call(f"{server.url}/api/suggestion")
        want = before_kill.get("values")
        if code == 200 and (s["trial_index"] != before_kill["trial_index"]
                            or (want is not None and tuple(s["values"]) != tuple(want))):
            counts["resume_mismatches"] += 1
            problems.append(f"after the last restart: trial {s['trial_index']} {s['values']}, expected {before_kill}")
    server.stop()
    counts["mean_start_seconds"] = round(sum(restart_seconds) / len(restart_seconds), 2)
    counts["problems"] = problems[:20]
    return counts


# ---------------------------------------------------------------------- report
def _table(load: dict[str, Any], kill: dict[str, Any]) -> str:
    rows = ["| request | n | p50 ms | p90 ms | p99 ms | max ms |", "|---|---:|---:|---:|---:|---:|"]
    for op, v in load["latency_ms"].items():
        rows.append(f"| {op} | {v['n']} | {v['p50']} | {v['p90']} | {v['p99']} | {v['max']} |")
    a = load["latency_ms_all"]
    rows.append(f"| all | {load['requests']} | {a['p50']} | {a['p90']} | {a['p99']} | |")
    summary = [
        f"load: {load['clients']} clients, {load['requests']} requests in {load['seconds']} s "
        f"({load['requests_per_second']} requests/s); {load['trials_recorded']} of {load['total_trials']} trials "
        f"recorded, {load['requests_before_complete']} requests before the study was complete; answers "
        f"acknowledged {load['answers_acknowledged']} (new {load['answers_created']}), "
        f"conflicts refused {load['conflicts_refused']}; lost {load['lost']}, duplicated {load['duplicated']}, "
        f"misattributed {load['misattributed']}, suggestion mismatches {load['suggestion_mismatches']}, "
        f"unexpected statuses {load['unexpected']} (500: {load['server_errors']})",
        f"kill: {kill['kills']} SIGKILLs ({kill['kills_after_answer']} right after an acknowledged answer, "
        f"{kill['kills_after_suggestion']} right after a suggestion), {kill['restarts']} restarts "
        f"(mean start {kill['mean_start_seconds']} s); acknowledged {kill['acknowledged']}, lost {kill['lost']}, "
        f"duplicated {kill['duplicated']}, misattributed {kill['misattributed']}, resume mismatches "
        f"{kill['resume_mismatches']}, unexpected {kill['unexpected']}",
    ]
    return "\n".join(rows + [""] + summary)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clients", type=int, default=20)
    p.add_argument("--requests", type=int, default=5000)
    p.add_argument("--kills", type=int, default=10)
    p.add_argument("--training", type=int, default=120, help="training trials of the load test's study")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="2,000 requests on a 42-trial study, 4 kills")
    p.add_argument("--json", action="store_true", help="print the full results as JSON too")
    args = p.parse_args(argv)
    if args.quick:
        args.requests, args.kills, args.training = 2000, 4, 40
    with tempfile.TemporaryDirectory(prefix="roial-bench-server-") as d:
        d = Path(d)
        db = create_study(d / "load.db", study_text(args.training, 2))
        with ServedStudy(db) as server:
            load = load_test(server.url, clients=args.clients, requests=args.requests, seed=args.seed)
        kill = kill_test(d, kills=args.kills, training=max(6, args.kills // 2 + 2))
    print(_table(load, kill))
    if args.json:
        print(json.dumps({"load": load, "kill": kill}, indent=2))
    bad = sum(load[k] for k in ("lost", "duplicated", "misattributed", "suggestion_mismatches", "unexpected"))
    bad += sum(kill[k] for k in ("lost", "duplicated", "misattributed", "resume_mismatches", "unexpected"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
