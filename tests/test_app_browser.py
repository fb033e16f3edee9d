"""The dashboard in a real browser: Playwright driving Debian's Chromium, headless.

The page is served by the endpoint of a daemon running against a lockstep emulator (S1, TRUTH
frames on). It must connect, show numbers that change while the emulator runs, and choosing
"wall" in its scene selector must change the daemon's scene, seen by a second client in the
state stream. A screenshot is saved (``HAPTICS_DASHBOARD_PNG=PATH`` also writes it there: that
is how docs/img/dashboard.png is made).

Without Chromium or the playwright package the test skips with the reason; with
``HAPTICS_BROWSER_REQUIRED=1`` (set by .ci/run) that is a failure instead. Playwright never
downloads a browser here: it is pointed at the system's.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from tools.hil.app_run import AppRun

CHROMIUM = os.environ.get("HAPTICS_CHROMIUM", "/usr/bin/chromium")
REQUIRED_ENV = "HAPTICS_BROWSER_REQUIRED"
ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--no-first-run"]


def _unavailable() -> str | None:
    if not Path(CHROMIUM).exists():
        return f"no Chromium at {CHROMIUM} (`apt-get install chromium`, or set HAPTICS_CHROMIUM)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError as err:
        return f"the playwright package is missing (pip install -e '.[test]'): {err}"
    return None


@pytest.fixture
def browser_page(tmp_path):
    why = _unavailable()
    if why is not None:
        if os.environ.get(REQUIRED_ENV) == "1":
            pytest.fail(f"{REQUIRED_ENV}=1 but {why}")
        pytest.skip(why)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, headless=True, args=ARGS,
            viewport={"width": 1600, "height": 860})
        try:
            yield ctx.pages[0] if ctx.pages else ctx.new_page()
        finally:
            ctx.close()


def test_the_dashboard_connects_shows_live_numbers_and_sets_the_scene(browser_page, hil_options, tmp_path):
    page = browser_page
    with AppRun(hil_options, 1) as run:
        watcher = run.client
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"http://127.0.0.1:{run.port}/")
        page.wait_for_function("document.getElementById('conn').textContent === 'connected'", timeout=15000)
        page.wait_for_function("document.getElementById('t').textContent !== '–'", timeout=15000)
        first = page.text_content("#t"), page.text_content("#x-2"), page.text_content("#st-states")
        time.sleep(0.5)
        page.wait_for_function(f"document.getElementById('t').textContent !== '{first[0]}'", timeout=15000)
        later = page.text_content("#t"), page.text_content("#x-2"), page.text_content("#st-states")
        assert float(later[0]) > float(first[0]) and later[1] != first[1] and int(later[2]) > int(first[2])
        assert page.text_content("#ftrue-2") not in ("–", "")  # TRUTH frames reach the page

        page.select_option("#scene", "wall")  # the default: a floor at z = 120 mm, normal +z
        deadline = time.monotonic() + 15
        for s in watcher.states(100.0):
            if s.status["scene"]["type"] == "wall":
                break
            assert time.monotonic() < deadline, "the daemon's scene never became the page's wall"
        assert s.status["scene"]["point"] == [0.0, 0.0, 0.12] and s.status["scene"]["normal"] == [0, 0, 1]
        assert not s.status["in_control"] and s.status["controlled"]  # the page holds control
        page.wait_for_function("document.getElementById('scene-now').textContent === 'wall'", timeout=15000)
        page.wait_for_function("document.getElementById('control').textContent.includes('this page')",
                               timeout=15000)
        page.wait_for_function("document.getElementById('st-cycles').textContent !== '–'", timeout=15000)
        deadline = time.monotonic() + 15
        for s in watcher.states(100.0):  # the page's wall pushes back when the hand presses into it
            if s.F_rendered[2] > 0.2:
                break
            assert time.monotonic() < deadline, "the page's wall never pushed back"
        time.sleep(0.05)  # the page draws it
        shot = tmp_path / "dashboard.png"
        page.screenshot(path=str(shot), full_page=True)
        assert shot.stat().st_size > 20_000 and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        if os.environ.get("HAPTICS_DASHBOARD_PNG"):
            dest = Path(os.environ["HAPTICS_DASHBOARD_PNG"])
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, dest)
        assert errors == []
