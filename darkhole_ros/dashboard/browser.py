"""The page in a real browser: Debian's headless Chromium driven by Selenium (tests, benchmark).

Selenium talks to ``chromedriver`` (Debian's ``chromium-driver``, the same version as
``chromium``): both are system packages (``apt-get install chromium chromium-driver``,
which ``.ci/run`` does when they are missing); nothing is downloaded at run time.
"""

from __future__ import annotations

import shutil
import time
from typing import Any

__all__ = ["browser_missing", "open_page", "wait_for"]

CHROMIUM, CHROMEDRIVER = "chromium", "chromedriver"


def browser_missing() -> str | None:
    """Why no headless Chromium can be started here (None when it can)."""
    absent = [name for name in (CHROMIUM, CHROMEDRIVER) if shutil.which(name) is None]
    if absent:
        return (f"{' and '.join(absent)} not installed (apt-get install chromium chromium-driver; "
                ".ci/run installs them)")
    return None


def open_page(url: str, width: int = 1400, height: int = 1000) -> Any:
    """A headless Chromium (a Selenium ``WebDriver``) showing ``url``; ``quit()`` it when done."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which(CHROMIUM)
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     f"--window-size={width},{height}", "--disable-background-networking"):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(shutil.which(CHROMEDRIVER)), options=options)
    try:
        driver.get(url)
    except Exception:
        driver.quit()
        raise
    return driver


def wait_for(driver: Any, script: str, timeout: float, what: str) -> Any:
    """Run the JavaScript ``script`` (``return ...``) in the page until its value is truthy; return it.

    Raises
    ------
    TimeoutError
        After ``timeout`` s, naming ``what`` and the page's last value.
    """
    deadline = time.monotonic() + timeout
    value = None
    while time.monotonic() < deadline:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(0.05)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what} (the page returned {value!r})")

