"""Headless Chromium for the viewer's tests and benchmark (Debian's ``chromium`` and
``chromium-driver``, driven by Selenium; nothing downloads a browser).

WebGL2 comes from ANGLE on SwiftShader with the flags of :data:`CHROMIUM_FLAGS`
(``../shared/ENVIRONMENT.md``). Selenium is the ``[browser]`` extra.
"""

from __future__ import annotations

import base64
import contextlib
import os
import shutil
import threading

import numpy as np

from vhr.errors import InputError

CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--window-size=1400,1000")


def browser_paths() -> tuple[str | None, str | None]:
    """(chromium, chromedriver) executables found (``VHR_CHROMIUM`` / ``VHR_CHROMEDRIVER`` override)."""
    chrome = os.environ.get("VHR_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    driver = os.environ.get("VHR_CHROMEDRIVER") or shutil.which("chromedriver")
    return chrome, driver


def missing() -> str | None:
    """Why a headless browser cannot run here, or None."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install 'vhr[browser]', or run scripts/setup.sh)"
    chrome, driver = browser_paths()
    if not chrome or not driver:
        return "Debian's chromium and chromium-driver are not installed (apt-get install -y chromium chromium-driver)"
    return None


@contextlib.contextmanager
def headless_chromium(timeout_s: float = 60.0):
    """A Selenium Chrome driver on headless Chromium with WebGL2; quit on exit."""
    why = missing()
    if why:
        raise InputError(f"headless_chromium(): {why}")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chrome, driver_path = browser_paths()
    opts = webdriver.ChromeOptions()
    opts.binary_location = chrome
    for f in CHROMIUM_FLAGS:
        opts.add_argument(f)
    driver = webdriver.Chrome(options=opts, service=Service(driver_path))
    try:
        driver.set_page_load_timeout(timeout_s)
        driver.set_script_timeout(timeout_s)
        yield driver
    finally:
        driver.quit()


@contextlib.contextmanager
def serving(server):
    """Run a :func:`~vhr.render.viewer.server.make_server` server in a thread; stop and close it on exit."""
    t = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    t.start()
    try:
        yield server.url
    finally:
        server.shutdown()
        server.server_close()
        t.join(timeout=10)


def open_viewer(driver, url: str) -> None:
    """Load the page and wait for its first render; raise with the page's error if it failed."""
    driver.get(url)
    ok = driver.execute_async_script("const done = arguments[arguments.length - 1];"
                                     "window.vhrViewer.ready.then(done, () => done(false));")
    if not ok:
        err = driver.execute_script("return window.vhrViewer.lastError")
        raise RuntimeError(f"the viewer page failed: {err}")


def set_state(driver, **state) -> None:
    """``vhrViewer.set(state)`` and wait for its render (camera, hdri, rotate, stops, solo, muted, reference)."""
    err = driver.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        "window.vhrViewer.set(arguments[0]).then(() => done(null), (e) => done(String(e.message || e)));", state)
    if err:
        raise RuntimeError(f"vhrViewer.set({state}) failed: {err}")


def read_canvas(driver, panel: int = 0) -> np.ndarray:
    """(H, W, 3) uint8: a panel as the canvas shows it (sRGB; 0 relit, 1 ground truth)."""
    b64 = driver.execute_script("return window.vhrViewer.readPixels(arguments[0])", int(panel))
    h, w = driver.execute_script("return [window.vhrViewer.meta.height, window.vhrViewer.meta.width]")
    return np.frombuffer(base64.b64decode(b64), dtype=np.uint8).reshape(h, w, 3)


def page_weights(driver) -> np.ndarray:
    """(C, 3) the HDRI weights the page computed."""
    w = driver.execute_script("return Array.from(window.vhrViewer.weights)")
    return np.asarray(w, dtype=np.float64).reshape(-1, 3)


def page_exposure(driver) -> float:
    return float(driver.execute_script("return window.vhrViewer.exposure()"))


def benchmark(driver, frames: int = 10) -> dict:
    """The page's frame time (ms; median, min, max of ``frames`` synchronized draws) and
    the weight computation of one rotation (ms), with the WebGL renderer string."""
    return driver.execute_script("return window.vhrViewer.benchmark(arguments[0])", int(frames))
