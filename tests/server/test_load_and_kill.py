"""The guarantees of the store, through ``roial serve`` (issue 19, item 5).

The load and kill tests of ``benchmarks/bench_server.py`` (its module docstring says what each
counts), at the size the issue asks for: 20 clients and 2,000 requests mixing reads, duplicate
and conflicting answers; ``SIGKILL`` right after an acknowledged answer and right after a
suggestion, then a restart. Every request loop is bounded in count and in time.
"""

from __future__ import annotations

from served import bench, make_study


def test_twenty_clients_and_2000_requests_lose_duplicate_and_misattribute_nothing(workdir):
    db = make_study(workdir, "load", training=40, validation=2)
    with bench.ServedStudy(db) as server:
        result = bench.load_test(server.url, clients=20, requests=2000, seconds=240)
    assert result["requests"] == 2000, result
    bad = {k: result[k] for k in ("lost", "duplicated", "misattributed", "suggestion_mismatches", "unexpected",
                                  "server_errors")}
    assert bad == dict.fromkeys(bad, 0), result["problems"]
    assert result["trials_recorded"] >= 10 and result["answers_created"] == result["trials_recorded"]
    assert result["answers_acknowledged"] > 3 * result["answers_created"]  # most answers were duplicates
    assert result["conflicts_refused"] > 100
    assert "Traceback" not in server.log.read_text(errors="replace")


def test_sigkill_after_an_answer_or_a_suggestion_loses_nothing_and_resumes_the_same(workdir):
    counts = bench.kill_test(workdir, kills=2, training=3, validation=1, seconds=240)
    assert (counts["kills"], counts["kills_after_answer"], counts["kills_after_suggestion"]) == (2, 1, 1), counts
    assert counts["acknowledged"] == 1
    bad = {k: counts[k] for k in ("lost", "duplicated", "misattributed", "resume_mismatches", "unexpected")}
    assert bad == dict.fromkeys(bad, 0), counts["problems"]
