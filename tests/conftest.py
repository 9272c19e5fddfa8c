"""Shared fixtures: the optional ../shared data and headless Chromium."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HEADFIT_SHARED", ROOT.parent / "shared")).resolve()
CHROMIUM = os.environ.get("HEADFIT_CHROMIUM", "/usr/bin/chromium")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; skips the test when it is absent (CI has it)."""
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip(f"third-party data not present at {d}")
    return d


@pytest.fixture(scope="session")
def chromium_path() -> str:
    """Path of Debian's Chromium; skips when it or Playwright is missing."""
    if not (Path(CHROMIUM).exists() or shutil.which(CHROMIUM)):
        pytest.skip(f"headless Chromium not installed at {CHROMIUM} (apt-get install chromium)")
    pytest.importorskip("playwright.sync_api", reason="playwright not installed")
    return CHROMIUM


CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture()
def browser(chromium_path, tmp_path):
    """A Playwright Chromium browser (Debian's binary, no downloads)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()
