"""Screenshots of the demo in a real browser (Chromium driven by Playwright): the README's
docs/demo.png, and the helpers the browser test uses.

    python -m app.screenshot [OUT.png]      (default docs/demo.png)

Needs Playwright for Python (a test extra) and Chromium (Debian's `chromium` package at
/usr/bin/chromium, or set JSSA_CHROMIUM). Headless Chromium renders WebGL in software.
"""

from __future__ import annotations

import os
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHROMIUM = os.environ.get("JSSA_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_FLAGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1280, "height": 800}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(playwright):
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS, headless=True)


def camera_of(server):
    """The camera of the first connected browser tab (viser's CameraHandle), or None."""
    for client in server.get_clients().values():
        cam = client.camera
        if cam.image_width > 0:
            return cam
    return None


def project(camera, point) -> tuple[float, float]:
    """Pixel (x, y) in the page of a world point, for a viser camera (OpenCV convention:
    +z forward, +y down; `fov` is the vertical field of view in radians)."""
    import viser.transforms as tf

    R = tf.SO3(np.asarray(camera.wxyz)).as_matrix()
    c = R.T @ (np.asarray(point, dtype=float) - np.asarray(camera.position))
    f = 0.5 * camera.image_height / np.tan(0.5 * camera.fov)
    return float(0.5 * camera.image_width + f * c[0] / c[2]), float(0.5 * camera.image_height + f * c[1] / c[2])


def canvas_pixels(page) -> np.ndarray:
    """The 3D canvas as an RGB array (a page screenshot clipped to the canvas: an element
    screenshot waits for the canvas to be still, which a live scene need not be)."""
    from io import BytesIO

    from PIL import Image

    png = page.screenshot(clip=page.locator("canvas").first.bounding_box())
    return np.asarray(Image.open(BytesIO(png)).convert("RGB"))


def robot_drawn(rgb: np.ndarray) -> bool:
    """The scene is drawn: many colours, and FANUC-yellow pixels of the arm among them."""
    yellow = (rgb[..., 0] > 190) & (rgb[..., 1] > 140) & (rgb[..., 1] < 225) & (rgb[..., 2] < 110)
    colours = len(np.unique(rgb.reshape(-1, 3)[::37], axis=0))
    return bool(yellow.sum() > 200 and colours > 50)


def wait_for_scene(page, server, timeout: float = 60.0):
    """Wait until the tab reported its camera and the arm is drawn; returns the camera."""
    end = time.monotonic() + timeout
    while True:
        cam = camera_of(server)
        if cam is not None and robot_drawn(canvas_pixels(page)):
            return cam
        if time.monotonic() > end:
            raise TimeoutError("the demo scene did not render in the browser")
        time.sleep(0.5)


def close_notifications(page) -> None:
    """Dismiss viser's toasts (the software-WebGL notice), so they do not hide the scene."""
    for button in page.locator(".mantine-Notification-closeButton, .mantine-Notification-root button").all():
        try:
            button.click(timeout=1000)
        except Exception:  # noqa: BLE001 - a toast that went away by itself
            pass


def run_action(coro):
    """Run one of DemoApp's async GUI actions from synchronous code (Playwright's sync API
    keeps an event loop of its own in this thread)."""
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as ex:
        return ex.submit(asyncio.run, coro).result(30)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0] if argv else Path(__file__).resolve().parent.parent / "docs" / "demo.png")
    from playwright.sync_api import sync_playwright

    from .server import DemoApp, DemoConfig

    app = DemoApp(DemoConfig(port=free_port(), rerun_port=free_port(), rerun_grpc_port=free_port(),
                             recordings_dir=Path(tempfile.mkdtemp())))
    app.start()
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(app.url)
            wait_for_scene(page, app.server)
            close_notifications(page)
            run_action(app.play("approach_retreat"))
            end = time.monotonic() + 30
            while time.monotonic() < end:  # the human close, the safe control acting
                rec = app.loop.latest
                if rec is not None and rec.tick.active and app.human.pose().x < 0.9:
                    break
                time.sleep(0.05)
            time.sleep(0.3)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
            browser.close()
    finally:
        app.shutdown()
    print(f"screenshot: {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
