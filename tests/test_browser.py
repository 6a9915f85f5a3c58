"""The demo in a real browser: Debian's Chromium driven by Playwright, rendering the page with
software WebGL. The scene must draw, a mouse drag of the body gizmo must move the server's
human and change the distance the controller sees, and the "Add person" button must bring a
second person (drawn, and guarded by the controller) and "Remove person" take them away."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from app.screenshot import (CHROMIUM, VIEWPORT, canvas_pixels, close_notifications, free_port, launch, project,
                            robot_drawn, scene_box, wait_for_scene)

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(),
                                reason=f"Chromium not installed at {CHROMIUM} (apt-get install -y chromium)")


def green_pixels(page) -> int:
    """Pixels of the second person's green shirt (app.scene.SHIRTS[1], shaded) in the page left of
    the GUI panel (a page screenshot: no wait for the canvas to be still)."""
    from io import BytesIO

    from PIL import Image

    rgb = np.asarray(Image.open(BytesIO(page.screenshot())).convert("RGB"))[:, : VIEWPORT["width"] * 7 // 10]
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return int(np.sum((g > 100) & (g > r + 45) & (g > b + 25) & (r < 120)))


@pytest.fixture()
def demo(tmp_path):
    from app.server import DemoApp, DemoConfig

    app = DemoApp(DemoConfig(port=free_port(), rerun=False, recordings_dir=tmp_path / "recordings"))
    app.start()
    try:
        yield app
    finally:
        app.shutdown()


def test_page_renders_the_scene_and_a_mouse_drag_moves_the_human(demo, tmp_path):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = launch(p)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(demo.url)
            camera = wait_for_scene(page, demo.server)
            close_notifications(page)
            shot = tmp_path / "demo.png"
            page.screenshot(path=str(shot))
            assert shot.stat().st_size > 10_000
            rgb = canvas_pixels(page)
            assert robot_drawn(rgb)
            assert rgb.std() > 10  # not one flat colour

            before = demo.human.pose()
            d_before = demo.loop.latest.tick.d
            assert (before.x, before.y, before.yaw) == (2.0, 0.0, math.pi)
            # the body gizmo faces the robot: its local x arrow points along world -x. Grab the
            # arrow near its tip and pull it 0.6 m further toward the robot.
            length = 0.8  # the gizmo's scale (app/scene.py)
            box = scene_box(page)
            grab = project(camera, (before.x - 0.95 * length, 0.0, 0.0), box)
            to = project(camera, (before.x - 0.95 * length - 0.6, 0.0, 0.0), box)
            assert 0 < grab[0] < VIEWPORT["width"] and 0 < grab[1] < VIEWPORT["height"]
            page.mouse.move(*grab)
            page.mouse.down()
            for i in range(1, 21):
                page.mouse.move(grab[0] + (to[0] - grab[0]) * i / 20, grab[1] + (to[1] - grab[1]) * i / 20)
                time.sleep(0.03)
            page.mouse.up()

            end = time.monotonic() + 10
            while time.monotonic() < end and demo.human.pose().x > before.x - 0.3:
                time.sleep(0.05)
            after = demo.human.pose()
            assert after.x < before.x - 0.3, f"the human did not follow the drag: {after}"
            assert abs(after.y) < 0.05 and after.yaw == pytest.approx(math.pi)  # along the arrow only
            time.sleep(0.2)
            d_after = demo.loop.latest.tick.d
            assert d_after < d_before - 0.2
            page.screenshot(path=str(tmp_path / "after-drag.png"))
            assert demo.human.refused() == 0  # a real browser's drag is clean input

            # the People panel: "Add person" brings a second, green-shirted avatar into the page
            # (software WebGL takes a few seconds to draw new meshes), "Remove person" takes it away
            before_green = green_pixels(page)
            page.get_by_role("button", name="Add person").click()
            end = time.monotonic() + 10
            while time.monotonic() < end and len(demo.scene_view.avatars) < 2:
                time.sleep(0.05)
            assert len(demo.people) == 2 and demo.loop.guarded == 2
            end = time.monotonic() + 40
            while time.monotonic() < end and green_pixels(page) < before_green + 800:
                time.sleep(0.5)
            page.screenshot(path=str(tmp_path / "two-people.png"))
            assert green_pixels(page) >= before_green + 800, "person 2 is not drawn"
            page.get_by_role("button", name="Remove person").click()
            end = time.monotonic() + 10
            while time.monotonic() < end and len(demo.scene_view.avatars) > 1:
                time.sleep(0.05)
            assert len(demo.people) == 1 and demo.loop.guarded == 1
        finally:
            browser.close()
    assert np.isfinite(d_after)
