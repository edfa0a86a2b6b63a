"""The trajectory view composing several objects, in headless Chromium, on the simulated daa-5x5.

daa-5x5 carries two 22 mm plates, ``left`` at (4950, 4950) µm and ``right`` at (34650, 4950) µm.
Each is sent 3 mm up (a short plan, both moving in the same windows): the page sends the
``objects`` document, draws each object's planned path in its colour with its name (legend and
label), its footprints at the start and the end, names a refused object's problem by the object
and its field, and draws each object's measured path chunk by chunk as the job announces its
windows (``trajectory_windows``), then whole from the job's result.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import pytest
from playwright.sync_api import Page, expect

from tests.browser.conftest import Pages, audit, sign_in
from tests.integration.conftest import ROOT, LiveServer

pytestmark = pytest.mark.timeout(180)

UP = {"left": [4950, 7950], "right": [34650, 7950]}


class FiveByFive(LiveServer):
    """The service on the simulated 5 × 5 array of two plates."""

    def command(self) -> list[str]:
        cmd = super().command()
        cmd[cmd.index("--rig") + 1] = str(ROOT / "deploy/rigs/daa-5x5.toml")
        return cmd


@pytest.fixture(scope="module")
def web_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """This module's pages talk to daa-5x5 (the fixture of the same name in conftest is daa-2x2's)."""
    s = FiveByFive(tmp_path_factory.mktemp("web5") / "state", 20.0)
    s.start()
    yield s
    s.stop()


def _open_trajectory(page: Page) -> None:
    page.get_by_role("tab", name="Trajectory").click()
    expect(page.locator("#traj-svg")).to_be_visible()


def _add_object(page: Page, k: int, name: str, target: list[int]) -> None:
    """Add object k (from 0) by the form: its name and one target typed in, the rest left blank."""
    page.get_by_role("button", name="Add object").click()
    name_box = page.locator(f"#traj-obj-{k}-name")
    expect(name_box).to_be_focused()  # the keyboard goes to the new object's name
    name_box.fill(name)
    page.get_by_label(f"{name}: new target x (µm)").fill(str(target[0]))
    page.get_by_label(f"{name}: new target y (µm)").fill(str(target[1]))
    page.get_by_role("button", name=f"add target to {name}").click()
    expect(page.locator(f"#traj-obj-{k}-targets li")).to_have_count(1)


def _svg_point(page: Page, x_um: float, y_um: float) -> tuple[float, float]:
    """Where on the screen the canvas shows (x, y) µm."""
    pt: dict[str, float] = page.evaluate(
        """([x, y]) => { const svg = document.querySelector('#traj-svg');
             const p = svg.createSVGPoint(); p.x = x; p.y = -y;
             const s = p.matrixTransform(svg.getScreenCTM()); return {x: s.x, y: s.y}; }""",
        [x_um, y_um],
    )
    return pt["x"], pt["y"]


def _plan(page: Page) -> str:
    page.get_by_role("button", name="Plan", exact=True).click()
    result = page.locator("#traj-result p")
    expect(result).to_contain_text(re.compile("Planned|Not planned"), timeout=90_000)
    return result.inner_text()


def _api_plan(server: LiveServer, **fields: Any) -> dict[str, Any]:
    doc = {"objects": [{"name": n, "targets_um": [t]} for n, t in UP.items()], **fields}
    with server.http("viewer") as h:
        r = h.post("/api/v1/trajectories/plan", json={"trajectory": doc})
    assert r.status_code == 200, r.text
    plan: dict[str, Any] = r.json()
    return plan


def test_two_objects_are_composed_planned_drawn_and_run(pages: Pages, web_server: LiveServer, clean: None) -> None:
    page = pages.open()
    sign_in(page)
    _open_trajectory(page)
    for k, (name, target) in enumerate(UP.items()):
        _add_object(page, k, name, target)
    page.fill("#traj-replan", "8")  # closed loop: a chunk of 8 windows at a time, each announced
    # the one-object fields give way to the objects' own
    expect(page.locator("#traj-one-targets")).to_be_hidden()
    expect(page.locator("#traj-footprint")).to_be_hidden()
    expect(page.locator("#traj-key")).to_be_hidden()  # the one-object key gives way to the legend
    text = _plan(page)
    assert text.startswith("Planned: 2 objects"), text
    plan = _api_plan(web_server, replan_every_steps=8)  # the document the page sent, planned by the API
    assert f"in {plan['window_count']} windows" in text, text
    for obj in plan["objects"]:
        name = obj["name"]
        path = page.locator(f'#traj-svg path[data-kind="planned"][data-object="{name}"]')
        expect(path).to_have_count(1)
        assert path.get_attribute("d").count("L") == obj["step_count"] == len(obj["predicted_um"]) - 1
        end = obj["predicted_um"][-1]
        assert abs(end[0] - UP[name][0]) < 100 and abs(end[1] - UP[name][1]) < 100, end
        assert f"{name} {obj['step_count']} steps" in text
        # its footprints at the start and where the plan leaves it, its name on the canvas and in the legend
        expect(page.locator(f'#traj-svg rect.footprint[data-object="{name}"]')).to_have_count(2)
        expect(page.locator(f'#traj-svg rect.footprint.end[data-object="{name}"]')).to_have_count(1)
        expect(page.locator(f'#traj-svg text[data-label="{name}"]')).to_have_text(name)
        expect(page.locator(f'#traj-legend li[data-object="{name}"]')).to_contain_text(
            f"{name}: {obj['step_count']} steps planned"
        )
    # one colour each: the two paths are told apart by their class (and so their stroke)
    strokes = page.evaluate(
        """() => [...document.querySelectorAll('#traj-svg path[data-kind="planned"]')]
                 .map((p) => getComputedStyle(p).stroke)"""
    )
    assert len(set(strokes)) == 2, strokes
    assert audit(page, "trajectory, two objects planned") == []
    pages.shot(page, "two-objects-planned", full_page=True)

    # every line the result box shows, kept as it changes (a chunk's line lasts a moment)
    page.evaluate(
        """() => { window.trajLines = []; const box = document.querySelector('#traj-result');
             new MutationObserver(() => window.trajLines.push(box.innerText))
               .observe(box, {childList: true, subtree: true, characterData: true}); }"""
    )
    run = page.get_by_role("button", name="Run", exact=True).last
    expect(run).to_be_enabled()
    run.click()
    result = page.locator("#traj-result p")
    expect(result).to_contain_text("succeeded", timeout=120_000)
    job_id = re.search(r"Job ([0-9a-f]{8})", result.inner_text()).group(1)  # type: ignore[union-attr]
    with web_server.http("viewer") as h:
        job = next(j for j in h.get("/api/v1/jobs", params={"limit": 5}).json()["jobs"] if j["id"].startswith(job_id))
        job = h.get(f"/api/v1/jobs/{job['id']}").json()
    done = job["summary"]["multi_trajectory"]
    lines: list[str] = page.evaluate("window.trajLines")
    chunks = [ln for ln in lines if re.match(r"Windows \d+ of \d+: measured left \(", ln)]
    assert len(chunks) >= 2, lines  # followed chunk by chunk, before the result
    assert any(ln.startswith(f"Windows {done['windows']} of ") for ln in chunks), (chunks, done["windows"])
    for obj in done["objects"]:
        name = obj["name"]
        measured = page.locator(f'#traj-svg path[data-kind="measured"][data-object="{name}"]')
        expect(measured).to_have_count(1)
        known = [p for p in obj["measured_um"] if p is not None]
        assert measured.get_attribute("d").count("L") == len(known) - 1
        ex, ey = obj["final_error_um"]
        assert f"{name}: final error" in result.inner_text()
        assert abs(ex) < 200 and abs(ey) < 200, obj["final_error_um"]
    pages.shot(page, "two-objects-run", full_page=True)


def test_a_problem_is_named_by_object_and_field(pages: Pages, web_server: LiveServer) -> None:
    page = pages.open(dark=True)  # the objects' colours and forms audited on the dark background
    sign_in(page, "viewer")
    _open_trajectory(page)
    for k, (name, target) in enumerate(UP.items()):
        _add_object(page, k, name, target)
    page.get_by_label("right: width (µm), blank: the plate's").fill("-1")
    page.get_by_label("right: height (µm), blank: the plate's").fill("22000")
    text = _plan(page)
    assert text.startswith("Not planned:"), text
    assert "right, object_um: " in text and "greater than 0" in text, text
    expect(page.locator("#traj-result p[role=alert]")).to_have_count(1)
    expect(page.locator('#traj-svg path[data-kind="planned"]')).to_have_count(0)
    # a name the rig has no plate of: the service knows no start for it, and says which object
    page.get_by_label("right: width (µm), blank: the plate's").fill("")
    page.locator("#traj-obj-1-name").fill("nobody")
    text = _plan(page)
    assert "nobody, start_um: required" in text, text
    assert audit(page, "trajectory, a refused object") == []


def test_objects_are_composed_and_removed_with_the_keyboard(pages: Pages, web_server: LiveServer) -> None:
    page = pages.open()
    sign_in(page, "viewer")
    _open_trajectory(page)
    add = page.get_by_role("button", name="Add object")
    add.focus()
    page.keyboard.press("Enter")
    expect(page.locator("#traj-obj-0-name")).to_be_focused()
    page.keyboard.press("Control+A")
    page.keyboard.type("left")
    page.locator("#traj-obj-0-tx").focus()
    page.keyboard.type("4950")
    page.keyboard.press("Tab")
    expect(page.locator("#traj-obj-0-ty")).to_be_focused()
    page.keyboard.type("7950")
    page.keyboard.press("Enter")  # submits the target's form
    expect(page.locator("#traj-obj-0-targets li")).to_have_text(["(4950, 7950) remove"])
    expect(page.locator("#traj-obj-0-tx")).to_be_focused()  # ready for the next target
    expect(page.locator('#traj-svg circle.target[data-object="left"]')).to_have_count(1)
    # the objects are kept over a reload, as the one-object targets are
    page.reload()
    page.wait_for_selector("#conn.live", timeout=20_000)
    _open_trajectory(page)
    expect(page.locator("#traj-obj-0-name")).to_have_value("left")
    expect(page.locator("#traj-obj-0-targets li")).to_have_text(["(4950, 7950) remove"])
    expect(page.locator('#traj-legend li[data-object="left"]')).to_have_text("left")
    # a click on the canvas adds a target to the object chosen for it
    expect(page.locator("#traj-obj-0-active")).to_be_checked()
    expect(page.locator("#traj-hint")).to_have_text("Click to add a target to left (in order).")
    page.get_by_role("button", name="Whole object").click()
    x, y = _svg_point(page, 4950, 10950)
    page.mouse.click(x, y)
    expect(page.locator("#traj-obj-0-targets li")).to_have_count(2)
    expect(page.locator('#traj-svg circle.target[data-object="left"]')).to_have_count(2)
    clicked = [float(v) for v in re.findall(r"-?[\d.]+", page.locator("#traj-obj-0-targets li").nth(1).inner_text())]
    assert abs(clicked[0] - 4950) <= 60 and abs(clicked[1] - 10950) <= 60, clicked
    # Tab reaches the object's remove buttons; removing the last object is the one-object view again
    page.get_by_role("button", name="remove target 1 of left").focus()
    page.keyboard.press("Enter")
    expect(page.locator("#traj-obj-0-targets li")).to_have_count(1)
    page.get_by_role("button", name="remove object left").focus()
    page.keyboard.press("Enter")
    expect(page.locator("fieldset.traj-object")).to_have_count(0)
    expect(add).to_be_focused()
    expect(page.locator("#traj-one-targets")).to_be_visible()
    expect(page.locator("#traj-legend")).to_be_hidden()
