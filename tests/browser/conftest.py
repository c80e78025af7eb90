"""The browser harness: a real headless Chromium driven by Selenium (marker ``browser``).

The browser is Debian's ``chromium`` with its ``chromium-driver`` (``make browser``
installs both); Selenium is told the driver's path, so its driver manager never looks
for one on the network. Without ``/usr/bin/chromium`` (or the driver, or Selenium) every
test that uses :func:`browser` is skipped, saying which is missing.

Chromium runs as root here, hence ``--no-sandbox``; ``--disable-background-networking``,
``--disable-component-update``, ``--disable-sync`` and ``--disable-quic`` keep it off a
network the machine does not have, and each module gets a fresh ``--user-data-dir``.
Screenshots go to ``test-artifacts/`` (gitignored).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support import REPO

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
ARTIFACTS = REPO / "test-artifacts"
WINDOW = (1000, 760)

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",  # a container's /dev/shm is small
    "--disable-background-timer-throttling",  # a headless page is never "visible"
    "--disable-renderer-backgrounding",
    f"--window-size={WINDOW[0]},{WINDOW[1]}",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if "tests/browser/" in str(item.fspath).replace("\\", "/"):
            item.add_marker(pytest.mark.browser)


def missing() -> str:
    """Why no browser test can run here ("" when all is installed)."""
    if not CHROMIUM.exists():
        return f"no browser: {CHROMIUM} is absent (make browser installs chromium)"
    if not CHROMEDRIVER.exists():
        return f"no driver: {CHROMEDRIVER} is absent (make browser installs chromium-driver)"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    return ""


def start_chromium(profile: Path, log_path: Path | None = None) -> Any:
    """A headless Chromium WebDriver on a fresh profile (the caller quits it)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = str(CHROMIUM)
    for flag in CHROMIUM_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={profile}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    service = Service(
        executable_path=str(CHROMEDRIVER), log_output=str(log_path) if log_path else None
    )
    driver = webdriver.Chrome(options=opts, service=service)
    driver.set_page_load_timeout(10)
    driver.set_script_timeout(10)
    return driver


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """A Selenium WebDriver on a headless Chromium, one per test module."""
    why = missing()
    if why:
        pytest.skip(why)
    ARTIFACTS.mkdir(exist_ok=True)
    profile = Path(tempfile.mkdtemp(prefix="mimics-chromium-"))
    driver = start_chromium(profile)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def artifacts() -> Path:
    """Where a browser test saves its screenshots."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


@pytest.fixture(autouse=True)
def no_zenoh_threads_left() -> Iterator[None]:
    """The station here is module-scoped (its sessions outlive a test): its fixture's
    teardown closes them (``BridgeThread.stop``), so the per-test check is off."""
    yield
