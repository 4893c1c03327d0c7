"""``twinfit view`` in a real browser: headless Chromium (Debian packages) driven by selenium.

The page of the demo's reference bag loads, the scene holds the cell's bodies, moving the time
slider (through the server's GUI handle and through the page's slider) moves the arms on screen,
the clearance plot is drawn, and a screenshot is kept as bench/results/viewer-demo.png.
Skips with a message where chromium, chromedriver or selenium is not installed (``.ci/run``
installs the packages).
"""

from __future__ import annotations

import contextlib
import io
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
REFERENCE_BAG = REPO / "bags" / "reference"
RESULTS = REPO / "bench" / "results"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--window-size=1280,800")
CURVE_RGB = (0x1F, 0x6F, 0xD1)  # the clearance series' stroke (twinfit_core.viewer.app)


def _require_browser() -> None:
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).exists()]
    if missing:
        pytest.skip(f"no headless browser: {', '.join(missing)} not installed "
                    f"(apt-get install chromium chromium-driver; .ci/run does it)")
    pytest.importorskip("selenium", reason="selenium is not installed (requirements/dev.txt)")


@pytest.fixture(scope="module")
def app():
    _require_browser()
    from twinfit_core.viewer import load_source, model_from_source
    from twinfit_core.viewer.app import ViewerApp

    model = model_from_source(load_source(REFERENCE_BAG), samples=120)
    viewer = ViewerApp(model, host="127.0.0.1", port=0)
    yield viewer
    viewer.close()


@pytest.fixture(scope="module")
def browser(app, tmp_path_factory):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


def _wait(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout:g} s waiting for {what}")


def _close_notifications(driver) -> None:
    """Close the client's notices (e.g. that WebGL runs in software here) so they do not cover the scene."""
    from selenium.webdriver.common.by import By

    time.sleep(0.5)
    for button in driver.find_elements(By.CSS_SELECTOR, ".mantine-Notification-root button"):
        with contextlib.suppress(Exception):  # already gone
            button.click()


def _scene_pixels(driver) -> np.ndarray:
    """The 3D canvas (the largest canvas of the page) as an RGB array."""
    from PIL import Image
    from selenium.webdriver.common.by import By

    canvases = driver.find_elements(By.TAG_NAME, "canvas")
    canvas = max(canvases, key=lambda c: c.size["width"] * c.size["height"])
    return np.asarray(Image.open(io.BytesIO(canvas.screenshot_as_png)).convert("RGB"), dtype=np.int16)


def _settled(driver, after: float = 0.8) -> np.ndarray:
    """A screenshot once two in a row agree (the client has applied the last updates)."""
    time.sleep(after)
    last = _scene_pixels(driver)
    for _ in range(20):
        time.sleep(0.3)
        now = _scene_pixels(driver)
        if np.mean(np.abs(now - last)) < 0.05:
            return now
        last = now
    return last


def test_viewer_page_in_chromium(app, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    model = app.model
    # server-side scene: the cell, both arms with their grippers, the parts, the executed arms
    for key in ("table", "left/base", "left/forearm", "right/wrist_3", "right/gripper_body",
                "left/finger_left_pad@open", "right/finger_right_pad@closed", "B1", "B2"):
        assert key in app.planned, key
    assert set(app.executed) == {b.key for b in app.bodies if b.arm is not None}
    assert app.plot is not None and len(app.plot.data[0]) == len(model.clearance.times)

    browser.get(app.url)
    _wait(lambda: len(app.server.get_clients()) > 0, 30, "the page to connect to the viser server")
    _wait(lambda: browser.find_elements(By.TAG_NAME, "canvas"), 30, "the 3D canvas")
    _wait(lambda: "time (s)" in browser.find_element(By.TAG_NAME, "body").text, 30, "the timeline controls")
    _wait(lambda: browser.find_elements(By.CSS_SELECTOR, ".uplot canvas"), 30, "the clearance plot")
    _wait(lambda: np.ptp(_scene_pixels(browser)) > 50, 30, "the scene to render")
    _close_notifications(browser)

    # the clearance plot is drawn: its curve's colour on the plot's canvas
    from PIL import Image

    plot = browser.find_element(By.CSS_SELECTOR, ".uplot canvas")
    plot_px = np.asarray(Image.open(io.BytesIO(plot.screenshot_as_png)).convert("RGB"), dtype=np.int16)
    curve = np.all(np.abs(plot_px - np.array(CURVE_RGB)) < 40, axis=2).sum()
    assert curve > 100, f"the clearance curve has only {curve} pixels on the plot"

    # moving the slider (the server's handle) moves the arms on screen
    home = _settled(browser)
    assembly = next(p for p in model.phases if p.name == "assembly")
    app.slider.value = round((assembly.start + assembly.end) / 2, 2)
    moved = _settled(browser)
    assert app.model.state(app.time).phase == "assembly"
    changed = np.any(np.abs(moved - home) > 30, axis=2).mean()
    assert changed > 0.01, f"only {changed:.2%} of the scene's pixels changed"
    assert "assembly" in browser.find_element(By.TAG_NAME, "body").text
    RESULTS.mkdir(parents=True, exist_ok=True)
    browser.save_screenshot(str(RESULTS / "viewer-demo.png"))

    # the page's own slider: keyboard on its thumb moves the server's time (and the scene)
    thumb = browser.find_element(By.CSS_SELECTOR, ".mantine-Slider-thumb")
    thumb.send_keys(Keys.HOME)
    _wait(lambda: app.time < 0.05, 10, "the page's slider to move the time to 0")
    back = _settled(browser)
    assert np.any(np.abs(back - moved) > 30, axis=2).mean() > 0.01
