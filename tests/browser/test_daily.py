"""The page as a lab's daily tool, at a lab PC's 1366×768 and at 800 px: defaults for blank fields,
trajectories that end off target said so, the route's progress, plan errors in view, the composer's
layout and words, work kept over a reload, downloads and filters, the narrow layout, the rig drawing.

One service for the module; the test that leaves the plate at the edge of its reach is last.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import LAPTOP, NARROW, Pages, show_json, sign_in
from tests.integration.conftest import LiveServer

pytestmark = pytest.mark.timeout(150)


def _trajectory_tab(page: Page) -> None:
    page.get_by_role("tab", name="Trajectory").click()
    expect(page.locator("#traj-svg")).to_be_visible(timeout=20_000)


def _add_target(page: Page, x: float, y: float) -> None:
    if not page.locator("#traj-tx").is_visible():
        page.get_by_text("Add by coordinates (µm)").click()
    page.fill("#traj-tx", str(x))
    page.fill("#traj-ty", str(y))
    page.get_by_role("button", name="Add target").click()


def _plan_body(page: Page) -> dict[str, Any]:
    with page.expect_request(lambda r: r.url.endswith("/api/v1/trajectories/plan")) as req:
        page.get_by_role("button", name="Plan", exact=True).click()
    body: dict[str, Any] = json.loads(req.value.post_data or "{}")
    expect(page.locator("#traj-result p")).to_contain_text(re.compile("Planned|Not planned"), timeout=60_000)
    return body


def _in_view(page: Page, selector: str) -> bool:
    box = page.locator(selector).bounding_box()
    vh = page.viewport_size["height"] if page.viewport_size else 0
    return box is not None and box["y"] >= 0 and box["y"] + box["height"] <= vh


def test_blank_fields_mean_the_documented_default(pages: Pages, web_server: LiveServer, clean: None) -> None:
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    for sel, default in (("#f-pulse_ms", "20"), ("#f-settle_ms", "0")):
        assert page.get_attribute(sel, "placeholder") == default, sel  # an empty field shows what it means
    _trajectory_tab(page)
    page.fill("#traj-margin", "")
    page.fill("#traj-holding", "")
    assert "1000" in (page.get_attribute("#traj-margin", "placeholder") or "")
    assert "1" in (page.get_attribute("#traj-holding", "placeholder") or "")
    start = [float(v) for v in re.findall(r"-?\d+", page.locator("#traj-start").inner_text())[-2:]]
    _add_target(page, start[0] + 300, start[1])
    doc = _plan_body(page)["trajectory"]
    assert doc.get("safety_margin_um", 1000) == 1000, doc  # blank is the default, never 0 µm
    assert doc.get("holding_a", 1.0) == 1.0, doc  # ... never 0 A
    expect(page.locator("#traj-result p")).to_contain_text("Planned")


def test_an_off_target_trajectory_is_not_a_success_and_its_route_is_followed(
    pages: Pages, web_server: LiveServer, clean: None
) -> None:
    """The rectangle with a tolerance it cannot meet: the run is followed step by step, target by
    target, and ends failed saying what to do; the job has a name and its details format the RMSE."""
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    _trajectory_tab(page)
    page.get_by_role("button", name="[DAA2x2] rectangle").click()
    page.fill("#traj-tolerance", "0.001")
    assert _plan_body(page)["trajectory"]["tolerance_um"] == 0.001
    # every text the rig panel's progress line shows, recorded as it changes (a step plays in ms)
    page.evaluate(
        """() => { window.__running = [];
             new MutationObserver(() => window.__running.push(document.querySelector('#running').textContent))
               .observe(document.querySelector('#running'), {childList: true, subtree: true, characterData: true}); }"""
    )
    page.get_by_role("button", name="Run", exact=True).last.click()
    result = page.locator("#traj-result p")
    expect(result).to_contain_text("failed", timeout=60_000)
    shown: list[str] = page.evaluate("window.__running")
    assert any(re.search(r"step \d+ of \d+, target \d of 4", t) for t in shown), shown[-5:]
    expect(result).to_contain_text("beyond its tolerance")
    expect(result).to_contain_text("replan_every_steps")
    expect(result).to_have_class("bad-line")
    page.get_by_role("tab", name=re.compile("Jobs")).click()
    row = page.locator("#jobs tbody tr").first
    expect(row.locator(".name")).to_contain_text("trajectory to (")
    expect(row.locator(".state")).to_have_text("failed")
    row.get_by_role("button", name=re.compile("^details")).click()
    detail = page.locator("#job-detail")
    expect(detail).to_contain_text(re.compile(r"step-end RMSE x [\d.]+ µm, y [\d.]+ µm"))
    expect(detail).not_to_contain_text("NaN")
    expect(detail).to_contain_text("not reached")


def test_plan_errors_are_in_view_once_and_count_targets_from_one(
    pages: Pages, web_server: LiveServer, clean: None
) -> None:
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    _trajectory_tab(page)
    _add_target(page, 4950, 40000)  # far outside the reachable area, and off the canvas
    page.evaluate("window.scrollTo(0, 0)")
    _plan_body(page)
    result = page.locator("#traj-result p")
    expect(result).to_contain_text("Not planned")
    text = result.inner_text()
    assert "target 1" in text and "target 0" not in text, text
    assert "targets_um[0]" not in text, f"field paths doubled in: {text}"
    assert _in_view(page, "#traj-result p"), "the plan error is below the fold"
    expect(page.locator("#traj-svg .boundary")).to_have_count(1)  # the reachable area, after a failed plan too
    # read from the target drawn last: the drawing is redone when the geometry arrives, and a node
    # read while it is replaced has left the canvas (seen on a loaded machine)
    inside = page.wait_for_function(
        """() => { const t = document.querySelector('#traj-svg [data-target="0"]');
                   if (!t || !t.ownerSVGElement) return null;
                   const s = t.ownerSVGElement.getBoundingClientRect(), b = t.getBoundingClientRect();
                   return {inside: b.x >= s.x && b.y >= s.y && b.right <= s.right && b.bottom <= s.bottom}; }""",
        timeout=10_000,
    ).json_value()
    assert inside["inside"], "the target that cannot be reached is off the canvas"
    # an obstacle, and the plan fails: what it keeps clear is drawn as the service computed it
    page.fill("#traj-ox0", "20000")
    page.fill("#traj-oy0", "3000")
    page.fill("#traj-ox1", "21000")
    page.fill("#traj-oy1", "4000")
    page.fill("#traj-margin", "700")
    with page.expect_response(lambda r: r.url.endswith("/api/v1/trajectories/geometry")) as asked:
        page.get_by_role("button", name="Add obstacle").click()
    assert asked.value.status == 200
    _plan_body(page)
    expect(page.locator("#traj-result p")).to_contain_text("Not planned")
    drawn = page.locator('#traj-svg [data-kind="inflated-preview"]')
    expect(drawn).to_have_count(1)
    expect(page.locator("#traj-svg .boundary")).to_have_count(1)
    obstacle = {"rect_um": [20000, 3000, 21000, 4000]}
    doc = {"targets_um": [[4950, 40000]], "obstacles": [obstacle], "safety_margin_um": 700}
    with web_server.http("viewer") as h:
        geometry = h.post("/api/v1/trajectories/geometry", json={"trajectory": doc}).json()
    outline = [[float(v) for v in pt.split(",")] for pt in (drawn.get_attribute("points") or "").split()]
    assert outline == [[x, -y] for x, y in geometry["inflated_obstacles"][0]["polygon_um"]], "not the service's outline"
    bx0, by0, bx1, by1 = geometry["boundary_um"]
    area = page.locator("#traj-svg .boundary")
    shown = [float(area.get_attribute(k) or "nan") for k in ("x", "y", "width", "height")]
    assert shown == [bx0, -by1, bx1 - bx0, by1 - by0], shown
    # before any plan too (the targets cleared): drawn from the service's answer
    page.get_by_role("button", name="clear").first.click()
    expect(drawn).to_have_count(1)


def test_the_validation_summary_keeps_each_label_with_its_value(
    pages: Pages, web_server: LiveServer, clean: None
) -> None:
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    # Validate and Run are in view at 1366×768, Run's reason beside it (not only in a tooltip)
    assert _in_view(page, "#validate") and _in_view(page, "#run"), "Validate / Run below the fold"
    expect(page.locator("#run-why")).to_be_visible()
    expect(page.locator("#run-why")).to_contain_text("validate it first")
    page.get_by_role("button", name="Validate").click()
    expect(page.locator("#validation dt").first).to_be_visible()
    pairs = page.evaluate(
        """() => [...document.querySelectorAll('#validation dt')].map(dt => {
             const dd = dt.nextElementSibling, a = dt.getBoundingClientRect(), b = dd.getBoundingClientRect();
             return [dt.textContent, a.left, a.bottom, b.left, b.top]; })"""
    )
    assert len(pairs) >= 8
    for name, dt_left, dt_bottom, dd_left, dd_top in pairs:
        assert abs(dt_left - dd_left) < 2 and 0 <= dd_top - dt_bottom < 12, f"{name!r}: its value is elsewhere"


def test_composer_errors_in_words_with_units_and_no_reflow(pages: Pages, web_server: LiveServer, clean: None) -> None:
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    show_json(page).fill(
        '{"name": "two faults", "items": [{"type": "step", "axis": "x", "direction": "+", "driving_a": 11, '
        '"holding_a": 1, "return_a": 7}, {"type": "wait", "ms": 50}]}'
    )
    fields = page.locator("#items > li").first.locator(".field")
    before = [b["x"] for b in (fields.nth(i).bounding_box() for i in range(fields.count())) if b]
    page.get_by_role("button", name="Validate").click()
    msg = page.locator("#f-items-0-driving_a-msg")
    expect(msg).to_contain_text("at most 10 A")
    after = [b["x"] for b in (fields.nth(i).bounding_box() for i in range(fields.count())) if b]
    assert before == after, f"the fields moved when the error appeared: {before} → {after}"
    line = page.locator("#validation .bad-line")
    expect(line).to_contain_text("(1 problem)")
    expect(page.locator("#items > li .idx").first).to_have_text("1")  # items count from 1, as targets do


def test_every_problem_comes_at_once_and_a_budget_refusal_says_at_which_item_and_time(
    pages: Pages, web_server: LiveServer, clean: None
) -> None:
    """An 11 A field error does not hide a 150 ms pulse two items on; an I²t refusal names item and time."""
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    show_json(page).fill(
        '{"name": "two faults", "items": [{"type": "step", "axis": "x", "direction": "+", "driving_a": 11, '
        '"holding_a": 1, "return_a": 7}, {"type": "wait", "ms": 50}, '
        '{"type": "pulse", "coils": ["A1.x"], "current_a": 9, "width_ms": 150}]}'
    )
    page.get_by_role("button", name="Validate").click()
    expect(page.locator("#f-items-0-driving_a-msg")).to_contain_text("at most 10 A")
    third = page.locator("#items > li").nth(2)
    expect(third.locator(".item-problems")).to_contain_text("153.4 ms without a break")
    expect(third.locator(".item-problems")).to_contain_text("the pulse starts in item 3")
    expect(page.locator("#validation .bad-line")).to_contain_text("(2 problems)")
    expect(run_button := page.locator("#run")).to_be_disabled()
    # the heat: 9 A, 80 ms on / 120 ms off after 1 s at rest, runs out of I²t in the 24th pulse
    train = [{"type": "wait", "ms": 1000}] + [
        {"type": "pulse", "coils": ["A1.x"], "current_a": 9, "width_ms": 80},
        {"type": "wait", "ms": 120},
    ] * 30
    show_json(page).fill(json.dumps({"name": "too hot", "items": train}))
    page.get_by_role("button", name="Validate").click()
    said = page.locator("#items > li", has=page.locator(".item-problems li", has_text="the budget runs out"))
    expect(said).to_have_count(1)
    m = re.search(r"the budget runs out (\d+(?:\.\d+)?) s into the sequence, in item (\d+)", said.inner_text())
    assert m, said.inner_text()
    assert said.locator(".idx").inner_text() == m.group(2)  # at the item it names, counted as the page counts
    n = int(m.group(2))
    pulse_s = 1.0 + (n - 2) // 2 * 0.2  # item n (even) is a pulse of the train: where it starts
    assert n % 2 == 0 and pulse_s <= float(m.group(1)) <= pulse_s + 0.08, m.group(0)
    expect(page.locator("#validation .bad-line")).to_contain_text("Not valid")
    expect(run_button).to_be_disabled()
    pages.shot(page, "budget-refusal")


def test_a_reload_keeps_the_composer_and_the_trajectory(pages: Pages, web_server: LiveServer, clean: None) -> None:
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    page.fill("#f-name", "my afternoon's sequence")
    _trajectory_tab(page)
    page.get_by_role("button", name="[DAA2x2] rectangle").click()
    page.fill("#traj-replan", "6")
    expect(page.locator("#traj-targets li")).to_have_count(4)
    page.reload()
    page.wait_for_selector("#conn.live", timeout=20_000)
    expect(page.locator("#f-name")).to_have_value("my afternoon's sequence")
    _trajectory_tab(page)
    expect(page.locator("#traj-targets li")).to_have_count(4)
    expect(page.locator("#traj-replan")).to_have_value("6")


def test_jobs_have_dates_a_filter_downloads_and_open_in_composer(
    pages: Pages, web_server: LiveServer, clean: None
) -> None:
    with web_server.client() as c:
        job = c.wait(
            c.submit(
                {
                    "name": "two +x for the record",
                    "items": [
                        {
                            "type": "step",
                            "axis": "x",
                            "direction": "+",
                            "driving_a": 3,
                            "holding_a": 1,
                            "return_a": 7,
                            "repeat": 2,
                        }
                    ],
                }
            ).id,
            timeout=60,
        )
        c.wait(c.submit({"name": "a short wait", "items": [{"type": "wait", "ms": 20}]}).id, timeout=60)
    assert job.state == "succeeded"
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    # a validation goes stale when pulses play after it (the coils heat)
    page.get_by_role("button", name="Validate").click()
    expect(page.locator("#validation")).to_contain_text("Valid at")
    with web_server.client() as c:
        pulse = {"type": "pulse", "coils": ["A1.x"], "current_a": 2, "width_ms": 20}
        c.wait(c.submit({"items": [pulse]}).id, timeout=60)
    expect(page.locator("#validation")).to_contain_text("validate again", timeout=10_000)
    page.get_by_role("tab", name=re.compile("Jobs")).click()
    row = page.locator(f'#jobs tr[data-job="{job.id}"]')
    expect(row.locator("td").first).to_have_text(re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d$"))
    page.fill("#jobs-filter", "record")
    expect(page.locator("#jobs tbody tr")).to_have_count(1)
    expect(row).to_be_visible()
    page.fill("#jobs-filter", "")
    row.get_by_role("button", name=re.compile("^details")).click()
    detail = page.locator("#job-detail")
    with page.expect_download() as dl:
        detail.get_by_role("button", name="Summary (JSON)").click()
    saved = json.loads(Path(dl.value.path()).read_text(encoding="utf-8"))
    assert saved["id"] == job.id and saved["summary"]["step_count"] == 2
    with page.expect_download() as dl:
        detail.get_by_role("button", name="Plate path (CSV)").click()
    rows = Path(dl.value.path()).read_text(encoding="utf-8").splitlines()
    assert rows[0] == "step,dx_um,dy_um,x_um,y_um" and len(rows) == 3
    with page.expect_download() as dl:
        detail.get_by_role("button", name="Waveform (CSV)").click()
    wave = Path(dl.value.path()).read_text(encoding="utf-8").splitlines()
    assert wave[0] == "coil,t_s,current_a" and len(wave) > 10
    detail.get_by_role("button", name="Open in composer").click()
    expect(page.locator("#f-name")).to_have_value("two +x for the record")
    # the trajectory canvas zooms and pans, and "Zoom to the path" zooms with an obstacle present
    _trajectory_tab(page)
    svg = page.locator("#traj-svg")
    expect(svg).to_have_attribute("viewBox", re.compile(r"\S"))
    whole = svg.get_attribute("viewBox")
    page.get_by_role("button", name="zoom in").click()
    zoomed = svg.get_attribute("viewBox")
    assert zoomed != whole
    page.get_by_role("button", name="pan left").click()
    assert svg.get_attribute("viewBox") != zoomed
    page.get_by_role("button", name="Whole object").click()
    page.get_by_text("Add by coordinates (µm)").click()
    page.fill("#traj-ox0", "17000")
    page.fill("#traj-oy0", "16200")
    page.fill("#traj-ox1", "17400")
    page.fill("#traj-oy1", "16600")
    page.get_by_role("button", name="Add obstacle").click()
    page.get_by_role("button", name="[DAA2x2] rectangle").click()
    wide = float((svg.get_attribute("viewBox") or "0 0 0 0").split()[2])
    page.get_by_role("button", name="Zoom to the path").click()
    close = float((svg.get_attribute("viewBox") or "0 0 0 0").split()[2])
    assert close < wide / 4, f"Zoom to the path: {wide} → {close} µm"
    ticks = svg.locator("text.tick").all_text_contents()
    assert ticks and all(re.fullmatch(r"-?\d+", t) for t in ticks), ticks  # µm, as the inputs are


def test_below_1100_px_the_views_come_first_and_the_bar_stays_small(
    pages: Pages, web_server: LiveServer, clean: None
) -> None:
    page = pages.open(viewport=NARROW)
    sign_in(page)
    tabs = page.locator(".tabs").bounding_box()
    assert tabs is not None and tabs["y"] < 250, f"the tabs start {tabs} down"
    bar = page.locator("header.bar").bounding_box()
    assert bar is not None and bar["height"] <= 90, f"the bar takes {bar['height'] if bar else None} px"
    page.keyboard.press("Escape")
    expect(page.locator("#latch-banner")).to_be_visible()
    bar = page.locator("header.bar").bounding_box()
    assert bar is not None and bar["height"] <= 150, f"latched, the bar takes {bar['height']} px"
    pages.shot(page, "narrow-latched")
    # after a reset the keyboard is back on the e-stop, not on <body>
    page.get_by_role("button", name="Reset e-stop…").click()
    page.get_by_role("button", name="Reset the e-stop").click()
    expect(page.locator("#estop-state")).to_have_text("E-stop clear")
    expect(page.locator("#estop")).to_be_focused()


def test_the_rig_drawing_has_axes_a_scale_solid_cavities_and_the_reachable_area(
    pages: Pages, web_server: LiveServer, clean: None
) -> None:
    """Last in the module: 80 +x steps leave the plate at the edge of its reach; later steps warn."""
    page = pages.open(viewport=LAPTOP)
    sign_in(page)
    rig = page.locator("#rig-svg")
    cavity = rig.locator(".cavity").first
    assert cavity.evaluate("e => getComputedStyle(e).strokeDasharray") == "none", "broken dashes"
    expect(rig.locator('[data-kind="scale"]')).to_have_count(1)
    expect(rig.locator("text", has_text=re.compile(r"^\+x$"))).to_have_count(1)
    expect(rig.locator("text", has_text=re.compile(r"^\+y$"))).to_have_count(1)
    expect(rig.locator('[data-kind="reachable"]')).to_have_count(1)
    expect(page.locator("#rig-legend")).to_contain_text("where the plate's centre may go")
    step = {"type": "step", "axis": "x", "driving_a": 3, "holding_a": 1, "return_a": 7}
    with web_server.client() as c:
        c.wait(c.submit({"name": "to the edge", "items": [{**step, "direction": "+", "repeat": 80}]}).id, timeout=120)
        stuck = c.wait(c.submit({"name": "back", "items": [{**step, "direction": "-", "repeat": 10}]}).id, timeout=60)
    assert stuck.state == "succeeded" and stuck.summary is not None
    assert stuck.summary.warnings and "weak move" in stuck.summary.warnings[0]
    page.get_by_role("tab", name=re.compile("Jobs")).click()
    row = page.locator(f'#jobs tr[data-job="{stuck.id}"]')
    expect(row.locator(".result")).to_contain_text("weak move", timeout=10_000)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and "reachable" not in row.locator(".result").inner_text():
        time.sleep(0.1)
    assert "reachable area" in row.locator(".result").inner_text()
    pages.shot(page, "weak-move")
