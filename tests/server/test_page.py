"""The live page in a real browser (issue 19, items 3 and 6; issues 23 and 29): Debian's headless
Chromium, driven by Playwright's Python package (no browser is downloaded).

The server has a token (from ROIAL_TOKEN). Opened without it, the page tells the operator to
open the printed address (not to send a header); a ``#token=`` typed into the same tab is taken
without a reload. Before any trial the posterior is flat: no best predicted action is drawn and
the colour bar says the value is the same everywhere. The page answers two trials by clicking,
and the suggestion and the drawn landscape change after each; the landscape is the slice cut at
the pending suggestion (or, chosen, at the best predicted action), says so in its note and its
"slice at", draws the tried actions off the slice apart (hollow, faded), has a legend of the
label colours, a colour bar with its title and the label thresholds on it, ticks on the grid's
values that reach no axis title, and hover text that follows the axes. On an 800-pixel touch
screen the cards stack, the trials table shows the label, preference and time columns without
scrolling, and the third trial, answered by the device's software as the tablet taps its own
answer, is refused with a message that names the trial as the page does ("trial 3"). An answer
posted by the device ends the study and the page, polling, says so, slices at the best
predicted action, and shows the validation table whole and the validation row of the trials
table as large as the others. The browser may only reach the server: every other request is
refused and counted; the server's log has no refusal but the ones the test asks for (no
favicon). Screenshots are saved in the test's folder.
"""

from __future__ import annotations

from pathlib import Path

import json
import re

import pytest

from roial_torch.studies.client import StudyClient
from served import LOG_LINE, bench, make_study

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1"]
TIMEOUT_MS = 60_000
TOKEN = "a-token-of-the-page-test-0123456789"

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"no chromium binary at {CHROMIUM} (Debian's "
                                "chromium package; .ci/run installs it)")


def open_page(browser, url: str, foreign: list[str], token: str | None = TOKEN, **context):
    """A page of ``url`` (with ``#token=``) whose requests to anything but the server are refused
    (and listed)."""
    page = browser.new_context(**context).new_page()
    page.set_default_timeout(TIMEOUT_MS)

    def only_the_server(route):
        if route.request.url.startswith(url + "/"):
            route.continue_()
        else:
            foreign.append(route.request.url)
            route.abort()

    page.route("**/*", only_the_server)
    page.goto(url + "/" + (f"#token={token}" if token else ""))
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
    assert drawn["cut"] == land["cut_at"] == cut  # "slice at" says what the slice is at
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
    assert "declined" in texts and "validation trial" in texts
    assert ("pending suggestion" in texts) == (land["pending"] is not None)
    assert any(t.startswith("off the slice") for t in texts) and "\u2605 best predicted action" in texts
    # round ticks (one number of decimals per axis, at most 3) on the grid's values, none on another
    # or on a title, all inside
    layout = drawn["layout"]
    view = layout["view"]
    for axis, name in (("xTicks", "x"), ("yTicks", "y")):
        texts = [t["text"] for t in layout[axis]]
        assert len(texts) >= 2, (axis, texts)
        assert all(re.fullmatch(r"-?\d+(\.\d{1,3})?", t) for t in texts), texts
        assert len({len(t.partition(".")[2]) for t in texts}) == 1, texts
        grid = land[name]["values"]
        assert all(min(abs(float(t) - v) for v in grid) < 1e-9 for t in texts), (axis, texts, grid)
    check_colorbar(page, client, land)
    boxes = layout["xTicks"] + layout["yTicks"] + [layout["xTitle"], layout["yTitle"]]
    for i, a in enumerate(boxes):
        assert a["x0"] >= 0 and a["y0"] >= 0 and a["x1"] <= view["width"] and a["y1"] <= view["height"], a
        for b in boxes[i + 1:]:
            assert not overlaps(a, b), (a, b)


def check_colorbar(page, client: StudyClient, land: dict) -> None:
    """The colour bar of the posterior mean: its title, its range, and a mark at each label
    threshold within its range, named by the two categories it parts."""
    assert page.input_value("#quantity") == "mean"
    assert page.text_content("#color-title") == "Posterior mean of the utility"
    values = [v for row in land["mean"] for v in row if v is not None]
    lo, hi = min(values), max(values)
    assert page.is_visible("#color-scale") and page.is_hidden("#color-flat")
    assert [float(page.text_content(f"#color-{e}")) for e in ("low", "high")] == pytest.approx([lo, hi], rel=1e-2)
    marks = page.eval_on_selector_all("#color-ramp .threshold", "ms => ms.map(m => [Number(m.dataset.threshold), "
                                      "parseFloat(m.style.left)])")
    assert [b for b, _ in marks] == [b for b in land["thresholds"] if lo <= b <= hi]
    for b, left in marks:
        assert left == pytest.approx(100 * (b - lo) / (hi - lo), abs=1e-3)  # (the style keeps 6 digits)
    names = [c["name"] for c in client.status()["categories"]]
    text = page.text_content("#color-thresholds")
    for k in range(len(land["thresholds"])):
        assert f"b{k + 1} = " in text and f"({names[k]} | {names[k + 1]})" in text, text


def check_flat(page) -> None:
    """Before any trial: no best predicted action, and a colour bar that says the value is the same everywhere."""
    assert page.evaluate("document.getElementById('landscape').dataset.best") == "none"
    legend = page.eval_on_selector_all("#legend .item", "items => items.map(i => i.textContent)")
    assert not any("best predicted action" in t for t in legend), legend
    assert page.is_hidden("#color-scale") and page.is_visible("#color-flat")
    assert page.text_content("#color-flat").startswith("the same everywhere on this slice: 0")
    assert page.evaluate("document.querySelector(\"#cut option[value='best']\").disabled")
    assert "No best predicted action yet" in page.text_content("#landscape-note")


def columns_in_view(page) -> dict[str, bool]:
    """Whether each column of the trials table is in view without scrolling the table."""
    return page.evaluate("(() => { const box = document.querySelector('#trials-card .scroll').getBoundingClientRect(); "
                         "return Object.fromEntries([...document.querySelectorAll('#trials thead th')].map(h => { "
                         "const r = h.getBoundingClientRect(); return [h.textContent, r.left >= box.left - 0.5 && "
                         "r.right <= box.right + 0.5]; })); })()")


def row_sizes(page) -> list[tuple[str, str, float]]:
    """The phase, font size and height of each row of the trials table."""
    return [tuple(r) for r in page.evaluate(
        "[...document.querySelectorAll('#trials tbody tr')].map(r => [r.cells[1].textContent, "
        "getComputedStyle(r.cells[0]).fontSize, r.getBoundingClientRect().height])")]


def units_of(client: StudyClient) -> list[str]:
    return [p["units"] for p in client.status()["parameters"]]


def test_the_page_answers_trials_and_shows_the_landscape_the_phases_and_the_end(workdir):
    playwright = pytest.importorskip("playwright.sync_api", reason="Playwright's Python package is not installed")
    db = make_study(workdir, "page", training=3, validation=1)
    foreign: list[str] = []
    with bench.ServedStudy(db, env={"ROIAL_TOKEN": TOKEN}) as server, playwright.sync_playwright() as pw:
        client = StudyClient(server.url, token=TOKEN)
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=FLAGS, timeout=TIMEOUT_MS)
        try:
            # without the token: what the operator does about it; then #token= typed into the same tab
            page = open_page(browser, server.url, foreign, token=None, viewport={"width": 1280, "height": 960})
            page.wait_for_function("() => !document.getElementById('error').hidden")
            error = page.text_content("#error")
            assert error.startswith("This server needs its token. Open the page at the address roial serve printed")
            assert f"{server.url}/#token=" in error and "Authorization" not in error, error
            page.evaluate("window.sameDocument = true")
            page.evaluate(f"location.hash = '#token={TOKEN}'")
            wait_for_trial(page, 1, 4)
            assert page.evaluate("window.sameDocument") is True  # taken without a reload
            assert page.evaluate("location.hash") == "" and page.is_hidden("#error")
            assert page.text_content("#trial-title") == "Trial 1 of 4 (training) trial_index 0"
            assert page.text_content("#phase") == "training" and page.is_hidden("#banner")
            check_flat(page)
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

            # an 800-pixel tablet: the cards stack, the answers' columns are in view; a tap answers the
            # third trial, which the device's software answers first (differently): the refusal names
            # the trial as the page does; the validation phase is shown as such
            tablet = open_page(browser, server.url, foreign, viewport={"width": 800, "height": 1180},
                               has_touch=True, is_mobile=True, device_scale_factor=2)
            wait_for_trial(tablet, 3, 4)
            check_landscape(tablet, client)
            card, land = (tablet.locator(f"#{i}").bounding_box() for i in ("trial-card", "landscape-card"))
            assert card["y"] + card["height"] <= land["y"] + 1, "the cards do not stack on a narrow screen"
            assert min(b["height"] for b in tablet.locator("#labels button").evaluate_all(
                "bs => bs.map(b => b.getBoundingClientRect().toJSON())")) >= 44
            in_view = columns_in_view(tablet)
            assert all(in_view[c] for c in ("label", "preference", "recorded")), in_view
            assert tablet.text_content("#trial-title").startswith("Trial 3 of 4")

            def the_device_answers_first(route):
                if route.request.method == "POST":
                    pending = client.suggestion()
                    client.answer(pending["trial_index"], 0, "worse" if pending["ask_preference"] else None)
                route.continue_()

            tablet.route("**/api/trials", the_device_answers_first)
            answer_by_clicking(tablet, client, 1, "better", tap=True)
            wait_for_trial(tablet, 4, 4)
            error = tablet.text_content("#error")
            assert error.startswith("Not recorded: trial_index 2 (trial 3) is already recorded with label 0 "
                                    "(very bad)"), error
            tablet.unroute("**/api/trials", the_device_answers_first)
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
            # the validation table, once logged, shown whole (nothing clipped), on both screens; the
            # validation row of the trials table as large as the training rows
            for shown in (page, tablet):
                shown.wait_for_function("() => !document.getElementById('validation').hidden")
                text = shown.text_content("#validation")
                assert "reported \\ predicted" in text and "accuracy" in text
                assert shown.evaluate("(() => { const v = document.getElementById('validation'); "
                                      "return v.scrollWidth <= v.clientWidth && v.scrollHeight <= v.clientHeight; })()")
                sizes = row_sizes(shown)
                assert sorted(phase for phase, _, _ in sizes) == ["training"] * 3 + ["validation"]
                assert len({font for _, font, _ in sizes}) == 1, sizes
                assert max(h for _, _, h in sizes) - min(h for _, _, h in sizes) < 0.5, sizes
            # nothing is pending: the slice is at the best predicted action, and says so (ticks on the grid
            # in the one-column layout of a complete study too)
            page.wait_for_function("() => document.getElementById('landscape').dataset.cutAt === 'best'")
            assert page.input_value("#cut") == "best"
            assert page.evaluate("document.querySelector(\"#cut option[value='pending']\").disabled")
            check_landscape(page, client)
            page.screenshot(path=str(workdir / "page-complete.png"), full_page=True)
        finally:
            browser.close()
    assert foreign == [], f"the page asked for something other than the server: {foreign}"
    # the log: one line per request, refusals only where the test asked for them (no favicon)
    lines = server.log.read_text(errors="replace").splitlines()
    assert lines and all(LOG_LINE.fullmatch(line) for line in lines), [x for x in lines if not LOG_LINE.fullmatch(x)]
    refused = {(m["method"], m["path"], m["status"]) for m in map(LOG_LINE.fullmatch, lines) if m["reason"]}
    asked = {("GET", "/api/status", "401"), ("POST", "/api/trials", "409")}
    # (a page may ask for the suggestion just as the device's answer completes the study: 409)
    assert asked <= refused <= asked | {("GET", "/api/suggestion", "409")}, refused
    assert TOKEN not in server.output and TOKEN not in "\n".join(lines)
    for name in ("page.png", "page-tablet.png", "page-complete.png"):
        assert (workdir / name).stat().st_size > 10_000
