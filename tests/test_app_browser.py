"""`langservo app` in a real browser: headless Debian Chromium driven by Playwright.

The server runs in a subprocess on a free port of 127.0.0.1 and is stopped also when a test
fails. Screenshots are kept under each test's tmp folder (and LANGSERVO_APP_SCREENSHOT, when
set, receives the Run tab's, for the README).
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gradio")
sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
if CHROMIUM is None:
    pytest.skip("Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True)

from PIL import Image  # noqa: E402

from langservo.app.samples import samples  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 240
SEGMENT_TIMEOUT_MS = 300_000  # the first request loads the model; this machine is shared
pytestmark = pytest.mark.e2e  # a server start, a model load and a browser: minutes on a busy 2-core machine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_up(url: str, proc: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"langservo app exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        try:
            with urllib.request.urlopen(url, timeout=5) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(1.0)
    raise RuntimeError(f"langservo app did not answer at {url} within {START_TIMEOUT_S} s:\n{log.read_text()[-3000:]}")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """URL of a `langservo app` subprocess; terminated (then killed) however the tests end."""
    folder = tmp_path_factory.mktemp("app-server")
    log = folder / "server.log"
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "GRADIO_ANALYTICS_ENABLED": "False", "GRADIO_TEMP_DIR": str(folder / "gradio")}
    with log.open("w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "langservo.cli", "app", "--port", str(port),
                                 "--max-upload-mb", "1"],
                                cwd=folder, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        url = f"http://127.0.0.1:{port}/"
        _wait_up(url, proc, log)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=20)


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser, server, tmp_path):
    """A fresh browser context (its own Gradio session) on the page; a screenshot is kept at the end."""
    context = browser.new_context(viewport={"width": 1280, "height": 1400})
    pg = context.new_page()
    pg.goto(server)
    pg.wait_for_selector("#seg-run", timeout=60_000)
    try:
        yield pg
    finally:
        pg.screenshot(path=str(tmp_path / "page.png"), full_page=True)
        context.close()


def _fetch_image(pg, src: str) -> np.ndarray:
    data = pg.request.get(src).body()
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _gallery_image(pg, caption: str) -> np.ndarray:
    item = pg.locator("#seg-gallery .gallery-item", has_text=caption).first
    return _fetch_image(pg, item.locator("img").get_attribute("src"))


def test_segment_an_uploaded_image_shows_mask_features_and_a_constraint(page, tmp_path):
    image = tmp_path / "frame.png"
    shutil.copy(samples()[0].path, image)  # the lemon and its bowl, as the simulator renders them
    page.set_input_files("#seg-upload input[type=file]", str(image))
    page.wait_for_selector("#seg-preview img", timeout=30_000)
    page.fill("#seg-phrases textarea", "the lemon")
    page.click("#seg-run")
    page.wait_for_selector("#seg-gallery .gallery-item img", timeout=SEGMENT_TIMEOUT_MS)
    page.screenshot(path=str(tmp_path / "segment.png"), full_page=True)

    mask = _gallery_image(page, "mask: the lemon")[:, :, 0] > 127
    assert mask.shape == (256, 256) and 50 < mask.sum() < 0.25 * mask.size  # a lemon-sized region
    features = _gallery_image(page, "features: the lemon").astype(int)
    source = np.asarray(Image.open(image).convert("RGB")).astype(int)
    magenta = lambda im: ((im[:, :, 0] > 180) & (im[:, :, 1] < 90) & (im[:, :, 2] > 180)).sum()  # noqa: E731
    assert magenta(features) > magenta(source) + 100  # the principal line, its end points and the centroid
    assert "point (" in page.inner_text("#seg-message")
    link = page.wait_for_selector("#seg-masks a[download='mask0_the_lemon.png']", timeout=30_000)  # the download
    assert np.array_equal(_fetch_image(page, link.get_attribute("href"))[:, :, 0] > 127, mask)

    page.click("#con-run")  # p2p from the gripper to the lemon, the defaults after segmenting
    page.wait_for_selector("#con-image img", timeout=60_000)
    assert "e = [" in page.inner_text("#con-text") and "px" in page.inner_text("#con-text")


def test_bad_uploads_get_a_clear_message(page, tmp_path):
    fake = tmp_path / "notes.png"
    fake.write_text("this is not a picture\n" * 10)
    page.set_input_files("#seg-upload input[type=file]", str(fake))
    page.wait_for_function("document.querySelector('#seg-message').innerText.includes('not an image')",
                           timeout=30_000)
    assert "/tmp" not in page.inner_text("#seg-message")  # no server paths on the page
    page.reload()
    page.wait_for_selector("#seg-run", timeout=60_000)
    big = tmp_path / "big.png"
    rng = np.random.default_rng(0)
    Image.fromarray(rng.integers(0, 255, (800, 800, 3), dtype=np.uint8)).save(big)  # ~1.9 MB > the 1 MB limit
    page.set_input_files("#seg-upload input[type=file]", str(big))
    # Gradio refuses it before the upload (its toast names the file and the limit)
    page.wait_for_function("document.body.innerText.includes('exceed the maximum allowed size of 1.0')",
                           timeout=30_000)
    page.screenshot(path=str(tmp_path / "too-large.png"), full_page=True)
    page.click("#seg-run")  # nothing usable was uploaded: the page says so instead of running
    page.wait_for_function("document.querySelector('#seg-message').innerText.includes('no image')", timeout=30_000)


def test_plan_an_instruction_and_a_failure(page):
    page.click("#tab-plan-button")
    page.fill("#plan-text input, #plan-text textarea", "put the lemon in the bowl")
    page.click("#plan-run")
    page.wait_for_function("document.querySelector('#plan-summary').innerText.includes('pick-and-place')",
                           timeout=60_000)
    summary = page.inner_text("#plan-summary")
    assert "'the bowl'" in summary and "carried 'the lemon'" in summary and "p2p" in summary and "place" in summary
    page.fill("#plan-text input, #plan-text textarea", "juggle three oranges")
    page.click("#plan-run")
    page.wait_for_function("document.querySelector('#plan-summary').innerText.includes('cannot plan')",
                           timeout=60_000)
    assert "no known verb pattern" in page.inner_text("#plan-summary")


def test_run_a_suite_task_with_oracle_masks_to_its_outcome(page, tmp_path):
    page.click("#tab-run-button")
    page.fill("#run-typed input, #run-typed textarea", "grasp the apple")  # rg01; oracle, 128 px, top view
    page.click("#run-go")
    page.wait_for_function("document.querySelector('#run-status textarea').value.includes('iteration')",
                           timeout=180_000)
    page.wait_for_function("document.querySelector('#run-outcome').innerText.includes('success')"
                           " || document.querySelector('#run-outcome').innerText.includes('failed')",
                           timeout=400_000)
    page.wait_for_selector("#run-video video", timeout=60_000)
    page.wait_for_selector("#run-plots .gallery-item img", timeout=60_000)
    page.screenshot(path=str(tmp_path / "run.png"), full_page=True)
    if os.environ.get("LANGSERVO_APP_SCREENSHOT"):
        page.screenshot(path=os.environ["LANGSERVO_APP_SCREENSHOT"], full_page=True)
    outcome = page.inner_text("#run-outcome")
    assert outcome.startswith("success") and "rg01" in outcome, outcome
    assert "[grasp] p2p on the apple: converged" in page.input_value("#run-status textarea")
    frame = _fetch_image(page, page.locator("#run-live img").get_attribute("src"))
    assert frame.shape[1] == 2 * frame.shape[0]  # the eye-in-hand overlay beside the third-person view


def test_a_run_can_be_cancelled_and_sessions_are_separate(page, browser, server):
    page.click("#tab-run-button")
    page.fill("#run-typed input, #run-typed textarea", "put the lemon in the bowl")
    page.click("#run-go")
    page.wait_for_function("document.querySelector('#run-status textarea').value.includes('iteration')",
                           timeout=180_000)
    # Cancel at once: on an idle machine the whole task ends within the time a second page takes to load.
    page.click("#run-cancel")
    page.wait_for_function("document.querySelector('#run-outcome').innerText.includes('cancelled')", timeout=120_000)
    other = browser.new_context().new_page()  # a second person: sees none of the first one's run
    other.goto(server)
    other.wait_for_selector("#seg-run", timeout=60_000)
    other.click("#tab-run-button")
    other.click("#run-cancel")
    other.wait_for_function("document.querySelector('#run-status textarea').value.includes('nothing is running')",
                            timeout=30_000)
    assert other.inner_text("#run-outcome").strip() == ""
    other.context.close()
