"""Headless Chromium for the report tests (Debian's chromium; `make test` installs it).

A test that calls it carries the ``browser`` marker, which `make test-fast` leaves out;
in `make test` a missing browser is a failure, never a skip."""

import shutil
import subprocess

import pytest


def chromium_console(page, tmp_path):
    """(console lines, screenshot RGB) of ``page`` in headless Chromium."""
    import cv2

    browser = shutil.which("chromium")
    if browser is None:
        pytest.fail("chromium is not installed: `make test` installs it (apt-get install chromium)")
    shot = tmp_path / "shot.png"
    shot.unlink(missing_ok=True)
    proc = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
                           "--v=0", "--window-size=1280,1800", f"--screenshot={shot}", page.resolve().as_uri()],
                          capture_output=True, text=True, timeout=120)
    console = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]
    image = cv2.imread(str(shot))
    assert image is not None, proc.stderr[-2000:]
    return console, image[..., ::-1]
