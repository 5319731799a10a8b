"""What the server tests share: a study made like ``roial init`` makes it, and ``roial serve``
as a subprocess on 127.0.0.1 and a free port (:class:`ServedStudy` of ``benchmarks/bench_server.py``)."""

from __future__ import annotations

import importlib.util
import os
import re
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _load_bench():
    spec = importlib.util.spec_from_file_location("bench_server", REPO / "benchmarks" / "bench_server.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench = _load_bench()
#: A line of the server's request log: time, client, method, path, status, duration and, for a
#: refusal, its reason.
LOG_LINE = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} roial serve: 127\.0\.0\.1:\d+ (?P<method>\S+) "
                      r"(?P<path>\S+) (?P<status>\d{3}) \d+\.\d ms(?: refused: (?P<reason>.+))?")
ENV = dict(os.environ, ROIAL_NUM_THREADS="1", PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO), LC_ALL="C.UTF-8")


def make_study(directory: Path, name: str = "s", training: int = 3, validation: int = 1) -> Path:
    """A study of the README's example with ``training`` + ``validation`` trials."""
    return bench.create_study(directory / f"{name}.db", bench.study_text(training, validation))


def status_after(client, n: int, timeout: float = 120) -> dict:
    """``client.status()`` once the model summary after ``n`` answers is recorded (the writer logs
    it when it prepares the next suggestion); fails after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = client.status()
        if status["num_trials"] == n and status["model"] is not None:
            return status
        time.sleep(0.2)
    raise AssertionError(f"no model summary after {n} answers: {status}")
