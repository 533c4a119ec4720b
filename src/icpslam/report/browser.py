"""Open an HTML report in headless Chromium (through chromedriver) and check that it rendered.

Uses the system's Chromium and chromedriver (Debian packages ``chromium`` and ``chromium-driver``:
``/usr/bin/chromium``, ``/usr/bin/chromedriver``) with selenium; the driver path is given explicitly, so Selenium
Manager never runs and nothing is downloaded. Chromium runs headless in a fresh profile with its background
networking (updates, sync, QUIC, first-run pages) off: the report must render from the file alone.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from icpslam.errors import DataNotFoundError
from icpslam.outputs import write_bytes, write_with
from icpslam.report import MissingExtraError

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
)

# Read in the page once it has loaded: every image (loaded = complete with a natural width), tables, sections,
# and every resource or reference that does not come from the file itself.
_PROBE = """
const imgs = Array.from(document.images);
const refs = Array.from(document.querySelectorAll('[src],[href]'))
  .map(e => e.getAttribute('src') || e.getAttribute('href'));
return {
  images: imgs.length,
  broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt),
  image_widths: imgs.map(i => i.naturalWidth),
  tables: document.querySelectorAll('table').length,
  sections: Array.from(document.querySelectorAll('section h2')).map(h => h.textContent),
  external: refs.filter(r => !(r.startsWith('data:') || r.startsWith('#'))),
  resources: performance.getEntriesByType('resource').map(r => r.name).filter(n => !n.startsWith('data:')),
  title: document.title,
  height: document.body.scrollHeight,
};
"""


@dataclass(frozen=True)
class BrowserCheck:
    """What headless Chromium saw in a report."""

    images: int
    broken: list[str]
    image_widths: list[int]
    tables: int
    sections: list[str]
    external: list[str]
    resources: list[str]
    title: str
    height: int
    screenshot: Path | None


def chromium_available() -> str | None:
    """None when Chromium, chromedriver and selenium are all there, else what is missing (and how to install it)."""
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.is_file()]
    if missing:
        return f"{', '.join(missing)} not found: apt-get install chromium chromium-driver (make test does it)"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium not installed: pip install 'icpslam[test]' (or: pip install selenium)"
    return None


def check_in_browser(report: str | Path, screenshot: str | Path | None = None, width: int = 1280) -> BrowserCheck:
    """Load ``report`` (a file) in headless Chromium, probe it (see :class:`BrowserCheck`), optionally save a
    screenshot of the whole page (PNG)."""
    why = chromium_available()
    if why is not None:
        raise MissingExtraError(f"the browser check needs Chromium and selenium: {why}")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    page = Path(report).resolve()
    if not page.is_file():
        raise DataNotFoundError(f"{page}: no such report")
    with tempfile.TemporaryDirectory(prefix="icpslam-chromium-") as profile:
        opts = Options()
        opts.binary_location = str(CHROMIUM)
        for flag in (*CHROMIUM_FLAGS, f"--window-size={width},1000", f"--user-data-dir={profile}"):
            opts.add_argument(flag)
        driver = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=opts)
        try:
            driver.set_page_load_timeout(120)
            driver.get(page.as_uri())
            probe: dict[str, Any] = driver.execute_script(_PROBE)
            shot = None
            if screenshot is not None:
                shot = Path(screenshot)
                shot.parent.mkdir(parents=True, exist_ok=True)
                _full_page_screenshot(driver, shot, width, int(probe["height"]))
        finally:
            driver.quit()
    return BrowserCheck(
        int(probe["images"]),
        list(probe["broken"]),
        [int(w) for w in probe["image_widths"]],
        int(probe["tables"]),
        list(probe["sections"]),
        list(probe["external"]),
        list(probe["resources"]),
        str(probe["title"]),
        int(probe["height"]),
        shot,
    )


def _full_page_screenshot(driver: Any, path: Path, width: int, height: int) -> None:
    """The whole page (up to 16000 px tall) through the DevTools protocol; the window otherwise."""
    import base64

    try:
        shot = driver.execute_cdp_cmd(
            "Page.captureScreenshot",
            {
                "format": "png",
                "captureBeyondViewport": True,
                "clip": {"x": 0, "y": 0, "width": width, "height": min(height, 16000), "scale": 1},
            },
        )
        write_bytes(path, base64.b64decode(shot["data"]))
    except Exception:  # an older driver without the command: the visible window
        write_with(path, lambda tmp: driver.save_screenshot(str(tmp)))
