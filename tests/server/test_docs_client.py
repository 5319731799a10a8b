"""The ``StudyClient`` example of the README and of docs/server.md runs as written.

Each file's Python block that uses ``StudyClient`` is taken from the file itself and run, in a
fresh interpreter, against a ``roial serve`` of a study like the README's (3 training + 1
validation trials); only the address ``http://127.0.0.1:8765`` is replaced by the test
server's (it listens on a free port). The README's block answers the first trial, the
docs' block the second, and the study file then holds exactly those answers.
"""

from __future__ import annotations

import re
import subprocess
import sys

from roial_torch.studies import StudyStore
from served import ENV, REPO, bench, make_study

DOCUMENTS = ("README.md", "docs/server.md")


def client_block(path) -> str:
    text = (REPO / path).read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "StudyClient(" in b]
    assert len(blocks) == 1, f"{path}: {len(blocks)} Python blocks use StudyClient"
    assert "http://127.0.0.1:8765" in blocks[0]
    return blocks[0]


def test_the_documented_client_example_runs_against_a_served_study(workdir):
    blocks = [client_block(p) for p in DOCUMENTS]
    assert blocks[0] == blocks[1], "the README and docs/server.md show different StudyClient examples"
    db = make_study(workdir, "docs-client", training=3, validation=1)
    with bench.ServedStudy(db) as server:
        for n, (path, block) in enumerate(zip(DOCUMENTS, blocks), start=1):
            code = block.replace("http://127.0.0.1:8765", server.url)
            proc = subprocess.run([sys.executable, "-c", code], env=ENV, capture_output=True, text=True,
                                  timeout=300, cwd=REPO)
            assert proc.returncode == 0, (path, proc.stderr)
            lines = proc.stdout.splitlines()
            assert lines[0] == f"exoskeleton gait preferences: {n - 1} of 4 trials recorded", (path, lines)
            assert lines[1].startswith("set the device to {'step length': "), (path, lines)
            assert lines[2] == f"recorded trial {n} created: True", (path, lines)
    with StudyStore.open(db, writable=False) as store:
        trials = store.trials()
    assert [(t.index, t.label, t.label_name) for t in trials] == [(0, 2, "neutral"), (1, 2, "neutral")]
    assert trials[0].preference is None
