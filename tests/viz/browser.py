"""Debian's headless Chromium for the page tests (nothing is downloaded): whether it is there,
and a driver with the browser's console log kept."""

import contextlib
import shutil


def browser():
    """(chromium, chromedriver) paths, or None where either or selenium is missing."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    try:
        import selenium  # noqa: F401
    except ImportError:
        return None
    return (chromium, driver) if chromium and driver else None


REASON = "Debian's chromium + chromium-driver and selenium are needed (.ci/run installs them)"


@contextlib.contextmanager
def chrome(profile):
    """A headless Chrome driver (1200 x 900, its profile in the folder ``profile``), quit after
    the block."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver = browser()
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--disable-background-networking", "--disable-component-update",
              "--disable-sync", "--no-first-run", "--window-size=1200,900",
              f"--user-data-dir={profile}"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(service=Service(executable_path=driver), options=opts)
    try:
        yield d
    finally:
        d.quit()
