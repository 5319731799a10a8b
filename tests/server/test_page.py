"""The live page in a real browser (issue 19, items 3 and 6): Debian's headless Chromium,
driven by Playwright's Python package (no browser is downloaded).

The page answers two trials by clicking, and the suggestion and the drawn landscape change
after each; on a tablet-sized touch screen the cards stack and a tap answers the third
trial, which brings the validation phase; an answer posted by the device's software ends the
study and the page, polling, says so. The browser may only reach the server: every other
request is refused and counted. Screenshots are saved in the test's folder.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from roial_torch.studies.client import StudyClient
from served import bench, make_study

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1"]
TIMEOUT_MS = 60_000

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"no chromium binary at {CHROMIUM} (Debian's "
                                "chromium package; .ci/run installs it)")


def open_page(browser, url: str, foreign: list[str], **context):
    """A page of ``url`` whose requests to anything but the server are refused (and listed)."""
    page = browser.new_context(**context).new_page()
    page.set_default_timeout(TIMEOUT_MS)

    def only_the_server(route):
        if route.request.url.startswith(url + "/"):
            route.continue_()
        else:
            foreign.append(route.request.url)
            route.abort()

    page.route("**/*", only_the_server)
    page.goto(url + "/")
    return page


def wait_for_trial(page, n: int, total: int) -> None:
    page.wait_for_function(
        f"() => document.getElementById('trial-title').textContent.startsWith('Trial {n} of {total}')")
    page.wait_for_function(f"() => document.getElementById('landscape').dataset.numTrials === '{n - 1}'")


def canvas(page) -> str:
    return page.evaluate("document.getElementById('landscape').toDataURL()")


def shown_action(page) -> list[str]:
    return page.eval_on_selector_all("#action td.value", "cells => cells.map(c => c.textContent)")


def answer_by_clicking(page, client: StudyClient, label: int, preference: str, *, tap: bool = False) -> str | None:
    """Answer the shown trial with the page's buttons (taps on a touch screen); returns the
    preference given (``None`` when none is asked)."""
    press = page.tap if tap else page.click
    press(f"#labels button[data-label='{label}']")
    asked = client.suggestion()["ask_preference"]
    if asked:
        assert page.is_disabled("#record")  # a preference is asked: not ready yet
        press(f"#preferences button[data-preference='{preference}']")
    else:
        assert page.is_disabled("#preferences button[data-preference='better']")
    press("#record")
    return preference if asked else None


def units_of(client: StudyClient) -> list[str]:
    return [p["units"] for p in client.status()["parameters"]]


def test_the_page_answers_trials_and_shows_the_landscape_the_phases_and_the_end(workdir):
    playwright = pytest.importorskip("playwright.sync_api", reason="Playwright's Python package is not installed")
    db = make_study(workdir, "page", training=3, validation=1)
    foreign: list[str] = []
    with bench.ServedStudy(db) as server, playwright.sync_playwright() as pw:
        client = StudyClient(server.url)
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=FLAGS, timeout=TIMEOUT_MS)
        try:
            page = open_page(browser, server.url, foreign, viewport={"width": 1280, "height": 960})
            wait_for_trial(page, 1, 4)
            assert page.text_content("#phase") == "training" and page.is_hidden("#banner")
            labels = page.eval_on_selector_all("#labels button", "bs => bs.map(b => b.textContent.trim())")
            assert labels == ["very bad 0", "bad 1", "neutral 2", "good 3", "skip s"]
            assert page.is_disabled("#record")
            units = units_of(client)
            pictures, given = [canvas(page)], []
            assert shown_action(page) == [f"{v:g} {u}" for v, u in zip(client.suggestion()["values"], units)]

            for n, (label, preference) in enumerate([(2, "better"), (3, "worse")], start=1):
                given.append(answer_by_clicking(page, client, label, preference))
                wait_for_trial(page, n + 1, 4)  # the next suggestion is shown ...
                pending = client.suggestion()
                assert pending["trial_index"] == n
                assert shown_action(page) == [f"{v:g} {u}" for v, u in zip(pending["values"], units)]
                pictures.append(canvas(page))  # ... and the landscape redrawn with the answer
                assert pictures[-1] != pictures[-2], "the landscape was not redrawn after the answer"
                assert page.eval_on_selector_all("#trials tbody tr", "rows => rows.length") == n
            trials = client.trials()
            assert [(t["label"], t["preference"]) for t in trials] == [(2, given[0]), (3, given[1])]
            assert given[0] is None  # the first trial asks no preference
            assert page.text_content("#landscape-note").startswith("Posterior mean of the utility after 2 trials")

            # keyboard shortcuts choose; Esc clears; nothing is recorded without Enter
            page.keyboard.press("1")
            assert page.get_attribute("#labels button[data-label='1']", "aria-pressed") == "true"
            page.keyboard.press("Escape")
            assert page.get_attribute("#labels button[data-label='1']", "aria-pressed") == "false"
            for x in ("pelvis roll", "step length"):
                page.select_option("#axis-x", x)
                page.wait_for_function(
                    f"() => document.getElementById('landscape').dataset.axes === '{x}|step duration'")
            page.screenshot(path=str(workdir / "page.png"), full_page=True)
            assert len(client.trials()) == 2

            # a tablet: the cards stack, a tap answers; the validation phase is shown as such
            tablet = open_page(browser, server.url, foreign, viewport={"width": 820, "height": 1180},
                               has_touch=True, is_mobile=True, device_scale_factor=2)
            wait_for_trial(tablet, 3, 4)
            card, land = (tablet.locator(f"#{i}").bounding_box() for i in ("trial-card", "landscape-card"))
            assert card["y"] + card["height"] <= land["y"] + 1, "the cards do not stack on a narrow screen"
            assert min(b["height"] for b in tablet.locator("#labels button").evaluate_all(
                "bs => bs.map(b => b.getBoundingClientRect().toJSON())")) >= 44
            answer_by_clicking(tablet, client, 1, "better", tap=True)
            wait_for_trial(tablet, 4, 4)
            assert tablet.text_content("#phase") == "validation"
            assert tablet.text_content("#banner").startswith("Validation trial 1 of 1")
            tablet.screenshot(path=str(workdir / "page-tablet.png"), full_page=True)

            # the device's software answers the last trial: the page (polling) shows the end
            last = client.suggestion()
            client.answer(last["trial_index"], "good", "better" if last["ask_preference"] else None)
            page.wait_for_function("() => document.getElementById('trial-title').textContent === 'Study complete'")
            assert page.text_content("#phase") == "complete"
            assert page.text_content("#banner").startswith("Study complete: all 4 trials are recorded")
            assert page.is_hidden("#answer") and page.is_visible("#export")
            page.screenshot(path=str(workdir / "page-complete.png"), full_page=True)
        finally:
            browser.close()
    assert foreign == [], f"the page asked for something other than the server: {foreign}"
    for name in ("page.png", "page-tablet.png", "page-complete.png"):
        assert (workdir / name).stat().st_size > 10_000
