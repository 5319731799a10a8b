"""The kill -9 soak of ``roial run`` (benchmarks/soak_kill9.py) in its quick mode: a few kills."""

import importlib.util
import os

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_quick_kill9_soak_loses_duplicates_and_misattributes_nothing(tmp_path):
    spec = importlib.util.spec_from_file_location("soak_kill9", os.path.join(REPO, "benchmarks", "soak_kill9.py"))
    soak = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(soak)
    counts = soak.soak(tmp_path, kills=3, seconds=20, seed=0, training=4, validation=1)
    assert counts["kills"] >= 1 and counts["runs"] >= 2, counts
    assert (counts["lost"], counts["duplicated"], counts["misattributed"], counts["resume_mismatches"]) == (0, 0, 0, 0), counts
