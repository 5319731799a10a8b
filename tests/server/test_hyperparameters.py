"""The hyperparameters the served model uses: ``/api/status`` says which, and the page shows them.

One study of the README's example with a policy that refreshes early (a MAP fit of c_o, the
gaps and c_p after training trials 2 and 4): after three answers the status names the policy,
the refresh after trial 2 and its values, which are those of the loop rebuilt from the study
(``ROIAL.hyperparameters_in_force``), of ``noise_report`` and of ``roial status`` (with
``--noise`` too); the page
shows them in its small block. Before the first refresh the status says the preset's values
are in force.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from roial_torch.studies.client import StudyClient
from served import ENV, REPO, bench, status_after

REFIT_LINE = "refit_every = 5                          # refit hyperparameters every k trials; omit for never"
CHROMIUM = Path("/usr/bin/chromium")


def _study(directory: Path) -> Path:
    text = bench.study_text(4, 1)
    assert REFIT_LINE in text
    text = text.replace(REFIT_LINE, 'hyperparameters = {mode = "map", every = 2, start_after = 2}')
    return bench.create_study(directory / "hyperparameters.db", text)


def _answer(client: StudyClient, i: int) -> None:
    trial = client.suggestion()
    client.answer(trial["trial_index"], bench.label_of(i), bench.preference_of(i, trial["ask_preference"]))


def test_the_status_and_the_page_show_the_values_the_served_model_uses(workdir, capsys):
    db = _study(workdir)
    with bench.ServedStudy(db) as server:
        client = StudyClient(server.url)
        _answer(client, 0)
        first = status_after(client, 1)["hyperparameters"]
        assert (first["policy"], first["mode"], first["source"], first["after_trial"]) == ("custom", "map", "preset",
                                                                                           None)
        assert first["values"]["ordinal_noise"] == pytest.approx(0.1) and first["next_refresh"] == 2  # the file's c_o
        for i in (1, 2):
            _answer(client, i)
        status = status_after(client, 3)
        shown = status["hyperparameters"]
        assert (shown["source"], shown["after_trial"], shown["trial_index"], shown["next_refresh"]) == (
            "refresh", 2, 1, 4)
        assert shown["learned"] == ["ordinal_noise", "threshold_gaps", "preference_noise"]
        assert shown["values"]["ordinal_noise"] != 0.1  # learned

        # the same values as the loop rebuilt from the study, its noise report and roial status
        from roial_torch.mlls import noise_report
        from roial_torch.studies import StudyStore
        from roial_torch.studies.session import loop_from_store

        with StudyStore.open(db, writable=False) as store:
            loop = loop_from_store(store)
        in_force = loop.hyperparameters_in_force()
        rebuilt = in_force.to_dict()
        assert set(rebuilt["values"]) == set(shown["values"])
        for name, value in shown["values"].items():  # a replay refits the same answers alike
            assert rebuilt["values"][name] == pytest.approx(value), name
        assert {k: v for k, v in rebuilt.items() if k != "values"} == {k: v for k, v in shown.items() if k != "values"}
        report = noise_report(loop, num_samples=4)
        assert report.in_force["c_o"] == pytest.approx(shown["values"]["ordinal_noise"])
        assert report.fitted_at == 1 and report.trials == (0, 1)
        out = subprocess.run([sys.executable, "-m", "roial_torch.cli", "status", str(db)], env=ENV, cwd=REPO,
                             capture_output=True, text=True, timeout=120, check=True).stdout
        assert f"Hyperparameters in force: {in_force.describe()}" in out
        from roial_torch.cli import main

        capsys.readouterr()
        assert main(["status", str(db), "--noise"]) == 0  # the served model's values, not a refit of its own
        noise = capsys.readouterr().out
        assert f"Noise in force: {in_force.describe()}" in noise
        assert re.search(rf"^  c_o\s+in force {report.in_force['c_o']:<9.4g}", noise, re.M), noise

        # the page's block says the same
        if not CHROMIUM.exists():
            pytest.skip(f"no chromium binary at {CHROMIUM}: the page's block is not checked")
        playwright = pytest.importorskip("playwright.sync_api", reason="Playwright's Python package is not installed")
        with playwright.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                                         args=["--headless", "--no-sandbox", "--disable-gpu"], timeout=60_000)
            try:
                page = browser.new_page()
                page.set_default_timeout(60_000)
                page.goto(server.url + "/")
                page.wait_for_selector("#hyperparameters:not([hidden])")
                text = page.text_content("#hyperparameters")
            finally:
                browser.close()
    c_o = f"{shown['values']['ordinal_noise']:.3g}"
    assert text.startswith("Hyperparameters in force (policy custom): c_o " + c_o), text
    assert "MAP, fitted on the answers up to trial 2; next refresh after training trial 4" in text
    assert re.search(r"gaps \d\S* / \d\S*", text), text
