"""The live page in a real browser (issue 19, items 3 and 6; issue 23): Debian's headless
Chromium, driven by Playwright's Python package (no browser is downloaded).

The page answers two trials by clicking, and the suggestion and the drawn landscape change
after each; the landscape is the slice cut at the pending suggestion (or, chosen, at the best
predicted action), says so, draws the tried actions off the slice apart (hollow, faded), has a
legend of the label colours, round ticks that reach no axis title, and hover text that
follows the axes; on a tablet-sized touch screen the cards stack and a tap answers the third
trial, which brings the validation phase; an answer posted by the device's software ends the
study and the page, polling, says so and shows the validation table whole. The browser may
only reach the server: every other request is refused and counted. Screenshots are saved in
the test's folder.
"""

from __future__ import annotations

from pathlib import Path

import json
import re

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


def overlaps(a: dict, b: dict) -> bool:
    return a["x0"] < b["x1"] and b["x0"] < a["x1"] and a["y0"] < b["y1"] and b["y0"] < a["y1"]


def check_landscape(page, client: StudyClient) -> None:
    """The drawn slice against /api/landscape: the cut and its rule, the marks on and off the
    slice, the legend, the ticks."""
    drawn = page.evaluate("(() => { const c = document.getElementById('landscape'); return {axes: c.dataset.axes, "
                          "cut: c.dataset.cutAt, tried: c.dataset.tried, marks: JSON.parse(c.dataset.marks), "
                          "layout: JSON.parse(c.dataset.layout)}; })()")
    x, y = drawn["axes"].split("|")
    cut = page.input_value("#cut")
    land = client.landscape(x, y, at=cut)
    assert drawn["cut"] == land["cut_at"]
    on = sum(t["on_slice"] for t in land["tried"])
    assert drawn["tried"] == f"{on} on, {len(land['tried']) - on} off"
    # the rule, on the page: where the slice is cut, at which values, and what the marks mean
    note = page.text_content("#slice-note")
    assert ("the pending suggestion" if land["cut_at"] == "pending" else "the best predicted action") in note
    units = {p["name"]: p["units"] for p in client.status()["parameters"]}
    for name, value in land["fixed"].items():
        if name not in (x, y):
            assert f"{name} = {value:g} {units[name]}" in note, (name, note)
    assert "within 1% of its range" in note and "off the slice" in note
    # a filled mark is its label's colour at its centre; a mark off the slice is hollow
    ratio = page.evaluate("window.devicePixelRatio")
    for mark in drawn["marks"]:
        pixel = page.evaluate(f"Array.from(document.getElementById('landscape').getContext('2d')"
                              f".getImageData({round(mark['x'] * ratio)}, {round(mark['y'] * ratio)}, 1, 1).data)")
        colour = page.evaluate(f"labelColor({json.dumps(mark['label'])}, {len(units)})")
        label_rgb = [int(v) for v in re.findall(r"\d+", colour)]
        if mark["on_slice"]:
            assert max(abs(a - b) for a, b in zip(pixel[:3], label_rgb)) <= 3, (mark, pixel, colour)
        else:
            assert max(abs(a - b) for a, b in zip(pixel[:3], label_rgb)) > 20, (mark, pixel, colour)
    # the legend: one colour per label (the dots' colours), declined, and every other mark
    categories = client.status()["categories"]
    legend = page.eval_on_selector_all("#legend .item", "items => items.map(i => [i.textContent, i.dataset.label || '', "
                                       "i.firstChild.style ? i.firstChild.style.backgroundColor : ''])")
    for c in categories:
        assert [f"{c['label']} {c['name']}", str(c["label"]),
                page.evaluate(f"labelColor({c['label']}, {len(categories)})")] in legend
    texts = [t for t, _, _ in legend]
    assert "declined" in texts and "validation trial" in texts and "pending suggestion" in texts
    assert any(t.startswith("off the slice") for t in texts) and "\u2605 best predicted action" in texts
    # round ticks (one number of decimals per axis, at most 3), none on another or on a title, all inside
    layout = drawn["layout"]
    view = layout["view"]
    for axis in ("xTicks", "yTicks"):
        texts = [t["text"] for t in layout[axis]]
        assert len(texts) >= 2, (axis, texts)
        assert all(re.fullmatch(r"-?\d+(\.\d{1,3})?", t) for t in texts), texts
        assert len({len(t.partition(".")[2]) for t in texts}) == 1, texts
    boxes = layout["xTicks"] + layout["yTicks"] + [layout["xTitle"], layout["yTitle"]]
    for i, a in enumerate(boxes):
        assert a["x0"] >= 0 and a["y0"] >= 0 and a["x1"] <= view["width"] and a["y1"] <= view["height"], a
        for b in boxes[i + 1:]:
            assert not overlaps(a, b), (a, b)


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
            # the slice, cut at the pending suggestion; at the best predicted action when chosen
            check_landscape(page, client)
            page.select_option("#cut", "best")
            page.wait_for_function("() => document.getElementById('landscape').dataset.cutAt === 'best'")
            check_landscape(page, client)
            page.select_option("#cut", "pending")
            page.wait_for_function("() => document.getElementById('landscape').dataset.cutAt === 'pending'")
            # the hover text names the axes drawn, also after switching them without moving the pointer
            box = page.locator("#landscape").bounding_box()
            page.mouse.move(box["x"] + box["width"] * 0.55, box["y"] + box["height"] * 0.45)
            assert page.text_content("#landscape-hover").startswith("step length ")
            for x in ("pelvis roll", "step length"):
                page.select_option("#axis-x", x)
                page.wait_for_function(
                    f"() => document.getElementById('landscape').dataset.axes === '{x}|step duration'")
                hover = page.text_content("#landscape-hover")
                assert hover.startswith(f"{x} ") and ", step duration " in hover, hover
                check_landscape(page, client)
            page.screenshot(path=str(workdir / "page.png"), full_page=True)
            assert len(client.trials()) == 2

            # a tablet: the cards stack, a tap answers; the validation phase is shown as such
            tablet = open_page(browser, server.url, foreign, viewport={"width": 820, "height": 1180},
                               has_touch=True, is_mobile=True, device_scale_factor=2)
            wait_for_trial(tablet, 3, 4)
            check_landscape(tablet, client)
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
            # the validation table, once logged, shown whole (nothing clipped), on both screens
            for shown in (page, tablet):
                shown.wait_for_function("() => !document.getElementById('validation').hidden")
                text = shown.text_content("#validation")
                assert "reported \\ predicted" in text and "accuracy" in text
                assert shown.evaluate("(() => { const v = document.getElementById('validation'); "
                                      "return v.scrollWidth <= v.clientWidth && v.scrollHeight <= v.clientHeight; })()")
            page.screenshot(path=str(workdir / "page-complete.png"), full_page=True)
        finally:
            browser.close()
    assert foreign == [], f"the page asked for something other than the server: {foreign}"
    for name in ("page.png", "page-tablet.png", "page-complete.png"):
        assert (workdir / name).stat().st_size > 10_000
