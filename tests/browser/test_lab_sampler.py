"""The prompt sampler in a real browser: JupyterLab on 127.0.0.1, Debian's chromium via
selenium. Runs every cell of a sampler notebook, types a prompt, clicks Sample, waits for the
animation, and screenshots the page. The timeline editor likewise: on a tiny prior trained
for the test, adds a row, types its prompt and seconds, moves it up, clicks Compose, and
waits for the long motion's animation and downloads.

Run it with `MOGEFLOW_BROWSER_TESTS=1 .venv/bin/python -m pytest tests/browser -q` (needs
`apt-get install chromium chromium-driver` and `pip install selenium`); it skips otherwise.
The screenshot goes to $MOGEFLOW_BROWSER_OUT (default: the test's tmp folder). Every server
and kernel it starts is stopped by its id.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")

pytestmark = [
    pytest.mark.skipif(os.environ.get("MOGEFLOW_BROWSER_TESTS") != "1",
                       reason="browser test: set MOGEFLOW_BROWSER_TESTS=1 (make test-browser)"),
    pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                       reason="needs Debian's chromium and chromium-driver"),
]
webdriver = pytest.importorskip("selenium.webdriver")
from selenium.common.exceptions import (  # noqa: E402
    StaleElementReferenceException,
    TimeoutException,
)
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

SAMPLER_CELLS = [
    "from mogeflow.data import load_dataset\n"
    "from mogeflow.viz import SamplerApp, open_source",
    'source = open_source(None, dataset=load_dataset("builtin", size="tiny", progress=False))\n'
    'app = SamplerApp(source, prompt="")\n'
    "app.num_samples.value = 1\n"
    "app.length.value = 60\n"
    "app",
]
PROMPT = "a person jumps in place two times"
TIMELINE_CELLS = [
    "from mogeflow.pipeline import MoGeFlowPipeline\n"
    "from mogeflow.viz import MatplotlibRenderer\n"
    "from mogeflow.viz.timeline_panel import TimelinePanel",
    "pipe = MoGeFlowPipeline.from_pretrained(PRIOR)\n"
    'panel = TimelinePanel(pipe, rows=[("a person walks forward", 12.0), '
    '("a person jumps", 10.0)],\n'
    "                      renderer=MatplotlibRenderer(width=320, height=320), step=8)\n"
    "panel.steps.value = 3\n"
    "panel",
]
NEW_ROW = "a person turns left"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _api(base: str, path: str, token: str, method: str = "GET"):
    request = urllib.request.Request(f"{base}{path}", method=method,
                                     headers={"Authorization": f"token {token}"})
    with urllib.request.urlopen(request, timeout=30) as response:
        data = response.read()
    return json.loads(data) if data else None


@contextmanager
def _lab_server(tmp_path: Path, cells: list[str], name: str):
    """A JupyterLab server in tmp_path with a notebook of `cells`; yields (url, token)."""
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {
        "name": "python3", "display_name": "Python 3", "language": "python"}})
    nb.cells = [nbformat.v4.new_code_cell(src) for src in cells]
    nbformat.write(nb, tmp_path / name)
    port, token = _free_port(), secrets.token_hex(16)
    env = {**os.environ, "MPLBACKEND": "Agg", "HF_HUB_OFFLINE": "1",
           "TRANSFORMERS_OFFLINE": "1", "JUPYTER_CONFIG_DIR": str(tmp_path / "jupyter-config"),
           "PYTHONPATH": str(ROOT)}
    log = (tmp_path / "lab.log").open("w")
    server = subprocess.Popen(
        [sys.executable, "-m", "jupyterlab", "--no-browser", "--ip=127.0.0.1",
         f"--port={port}", f"--IdentityProvider.token={token}",
         f"--ServerApp.root_dir={tmp_path}", "--allow-root"],
        stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 90
        while True:
            try:
                _api(base, "/api/status", token)
                break
            except OSError:
                if server.poll() is not None or time.time() > deadline:
                    pytest.fail(f"JupyterLab did not start: {(tmp_path / 'lab.log').read_text()}")
                time.sleep(0.5)
        yield base, token
    finally:
        try:
            for kernel in _api(base, "/api/kernels", token) or []:
                _api(base, f"/api/kernels/{kernel['id']}", token, "DELETE")
        except OSError:
            pass
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        log.close()


@pytest.fixture
def lab(tmp_path):
    """JupyterLab with the sampler notebook; yields (url, token)."""
    with _lab_server(tmp_path, SAMPLER_CELLS, "sampler.ipynb") as served:
        yield served


@pytest.fixture
def timeline_lab(tmp_path, builtin_tiny, tiny_tokenizer):
    """JupyterLab with a timeline-editor notebook on a prior trained for 30 steps (MiniLM,
    the tiny tokenizer); yields (url, token)."""
    from mogeflow.flow.code_captions import code_caption_sets
    from mogeflow.flow.train import FlowTrainConfig, train_flow

    tok_dir = tiny_tokenizer.save(tmp_path / "tokenizer")
    sets = code_caption_sets(tiny_tokenizer, builtin_tiny, tmp_path / "codes", progress=False)
    config = FlowTrainConfig.for_preset("tiny", steps=30, val_every=30, val_batches=1,
                                        checkpoint_every=30)
    prior = train_flow(tiny_tokenizer, *sets, config, tmp_path / "flow", tokenizer_dir=tok_dir,
                       progress=False)
    cells = [f"PRIOR = {str(prior)!r}", *TIMELINE_CELLS]
    with _lab_server(tmp_path, cells, "timeline.ipynb") as served:
        yield served


@pytest.fixture
def browser(tmp_path):
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1400,1100", f"--user-data-dir={tmp_path / 'chromium'}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(options=options,
                              service=webdriver.ChromeService(executable_path=CHROMEDRIVER))
    try:
        yield driver
    finally:
        driver.quit()


def _click_menu(driver, menu: str, item: str) -> None:
    _until(driver, lambda d: _visible_xpath(
        d, f"//div[contains(@class,'lm-MenuBar-itemLabel') and text()='{menu}']"),
        f"the {menu} menu").click()
    _until(driver, lambda d: _visible_xpath(
        d, f"//div[contains(@class,'lm-Menu-itemLabel') and text()='{item}']"),
        f"the menu item {item}").click()


def _visible_xpath(driver, xpath: str):
    found = [e for e in driver.find_elements(By.XPATH, xpath) if e.is_displayed()]
    return found[0] if found else None


def test_sampler_app_in_jupyterlab_shows_the_animation(lab, browser, tmp_path):
    base, token = lab
    out = Path(os.environ.get("MOGEFLOW_BROWSER_OUT", tmp_path))
    out.mkdir(parents=True, exist_ok=True)
    try:
        status, image = _sample_in_lab(browser, base, token)
    except TimeoutException as error:
        browser.save_screenshot(str(out / "lab_sampler_failure.png"))
        pytest.fail(f"timed out {error.msg}; screenshot {out / 'lab_sampler_failure.png'}; "
                    f"images: {_images(browser)}; "
                    f"page text:\n{browser.find_element(By.TAG_NAME, 'body').text[-3000:]}")
    browser.save_screenshot(str(out / "lab_sampler.png"))
    assert status.startswith("done: 1 motion(s)"), status
    assert image.size["width"] >= 300 and image.size["height"] >= 300
    links = browser.find_elements(By.CSS_SELECTOR, "a[download]")
    assert sorted(a.text for a in links) == ["BVH", "MP4", "NPY"]


def _images(driver) -> list[str]:
    """Each <img> on the page: the start of its src and its parent's classes."""
    return driver.execute_script(
        "return [...document.querySelectorAll('img')].map("
        "i => i.src.slice(0, 30) + ' in ' + i.parentElement.className)")


def _open_and_run(browser, base: str, token: str, name: str) -> None:
    """Open notebook `name` and run all its cells, until every run has finished."""
    browser.get(f"{base}/lab/tree/{name}?token={token}")
    _until(browser, lambda d: d.find_elements(By.CSS_SELECTOR, ".jp-Notebook .jp-Cell"),
           "the notebook's cells")
    _run_all_cells(browser)
    # Act only once every queued run has finished: a late rerun would replace the app.
    _until(browser, lambda d: not any("[*]" in e.text for e in d.find_elements(
        By.CSS_SELECTOR, ".jp-Cell .jp-InputPrompt")) and "| Idle" in d.find_element(
        By.ID, "jp-main-statusbar").text, "every cell to finish")


def _sample_in_lab(browser, base: str, token: str):
    """Open the notebook, run all cells, type the prompt, click Sample; return the status
    text and the animation's <img> once it has loaded."""
    _open_and_run(browser, base, token, "sampler.ipynb")
    prompt = _until(browser, lambda d: _visible(d, ".jupyter-widgets input[type='text']"),
                    "the app's prompt box")
    prompt.click()
    prompt.send_keys(PROMPT)

    def click_sample():
        browser.find_element(By.XPATH, "//button[contains(@class,'jupyter-button') and "
                                       "contains(., 'Sample')]").click()

    click_sample()
    # ipywidgets keeps one state update of a widget in flight and sends the rest of the typing
    # after the kernel's reply, while a click goes at once: on a loaded machine the click can
    # reach the kernel with the prompt's first letter only ("no word of the prompt 'a'").
    # By the time that error shows, the rest of the prompt has been sent (on the kernel's
    # reply to the first update, which precedes the error), so a second click must succeed.
    _until(browser, lambda d: d.find_elements(
        By.CSS_SELECTOR, ".mogeflow-status.mogeflow-success, .mogeflow-status.mogeflow-error"),
        "the first click's result")
    if browser.find_elements(By.CSS_SELECTOR, ".mogeflow-status.mogeflow-error"):
        click_sample()
    image = _animation_and_success(browser)
    return browser.find_element(By.CSS_SELECTOR, ".mogeflow-status").text, image


def test_timeline_editor_in_jupyterlab_composes_a_long_motion(timeline_lab, browser, tmp_path):
    base, token = timeline_lab
    out = Path(os.environ.get("MOGEFLOW_BROWSER_OUT", tmp_path))
    out.mkdir(parents=True, exist_ok=True)
    try:
        prompts, total, status, image = _compose_in_lab(browser, base, token)
    except TimeoutException as error:
        browser.save_screenshot(str(out / "lab_timeline_failure.png"))
        pytest.fail(f"timed out {error.msg}; screenshot {out / 'lab_timeline_failure.png'}; "
                    f"page text:\n{browser.find_element(By.TAG_NAME, 'body').text[-3000:]}")
    browser.save_screenshot(str(out / "lab_timeline.png"))
    assert prompts == ["a person walks forward", NEW_ROW, "a person jumps"]
    assert total == "3 row(s), 32.0 s"
    assert status.startswith("done: 640 frames (32.0 s)"), status
    assert image.size["width"] >= 300 and image.size["height"] >= 300
    links = browser.find_elements(By.CSS_SELECTOR, "a[download]")
    assert sorted(a.text for a in links) == ["BVH", "MP4", "NPY"]


def _compose_in_lab(browser, base: str, token: str):
    """Run the timeline notebook, add a row (prompt, 10 s), move it up, click Compose;
    return the rows' prompts, the total, the status text and the loaded animation."""
    _open_and_run(browser, base, token, "timeline.ipynb")
    _until(browser, lambda d: _visible_xpath(
        d, "//button[contains(@class,'jupyter-button') and contains(., 'Add row')]"),
        "the Add row button").click()

    def prompt_boxes(d):
        return [e for e in d.find_elements(
            By.CSS_SELECTOR, ".jupyter-widgets input[type='text']") if e.is_displayed()]

    _until(browser, lambda d: len(prompt_boxes(d)) == 3, "the new row")
    prompt_boxes(browser)[2].send_keys(NEW_ROW)
    seconds = [e for e in browser.find_elements(
        By.CSS_SELECTOR, ".jupyter-widgets input[type='number']") if e.is_displayed()]
    seconds[2].send_keys(Keys.CONTROL, "a")
    seconds[2].send_keys("10", Keys.TAB)
    _until(browser, lambda d: "32.0 s" in d.find_element(
        By.CSS_SELECTOR, ".mogeflow-total").text, "the total to count the new row")
    ups = [e for e in browser.find_elements(By.CSS_SELECTOR, "button[title='move up']")
           if e.is_displayed()]
    ups[2].click()
    _until(browser, lambda d: [e.get_attribute("value") for e in prompt_boxes(d)][1] == NEW_ROW,
           "the new row to move up")
    prompts = [e.get_attribute("value") for e in prompt_boxes(browser)]
    total = browser.find_element(By.CSS_SELECTOR, ".mogeflow-total").text
    browser.find_element(By.XPATH, "//button[contains(@class,'jupyter-button') and "
                                   "contains(., 'Compose')]").click()
    image = _animation_and_success(browser)
    return prompts, total, browser.find_element(By.CSS_SELECTOR, ".mogeflow-status").text, image


def _animation_and_success(browser):
    """The animation once it has loaded, after the status reports success."""
    image = _until(browser, lambda d: _visible(
        d, ".jp-Notebook .jupyter-widgets img[src^='data:image/gif']"), "the animation")
    _until(browser, lambda d: d.execute_script(
        "return arguments[0].complete && arguments[0].naturalWidth > 0", image),
        "the animation to load")
    _until(browser, lambda d: "done" in d.find_element(By.CSS_SELECTOR, ".mogeflow-status").text,
           "the status to report success")
    return image


def _run_all_cells(driver, attempts: int = 4) -> None:
    """Run > Run All Cells until every cell shows a finished run: JupyterLab drops runs
    requested while the kernel it is starting for a fresh notebook is not yet connected,
    sometimes only the first cell's (a later cell then fails on the missing imports)."""
    def prompts(d):
        return [e.text for e in d.find_elements(By.CSS_SELECTOR, ".jp-Cell .jp-InputPrompt")]

    def idle(d):
        return "| Idle" in d.find_element(By.ID, "jp-main-statusbar").text

    for _ in range(attempts):
        _click_menu(driver, "Run", "Run All Cells")
        try:
            _until(driver, lambda d: idle(d) and not any("[*]" in t for t in prompts(d)) and any(
                re.search(r"\[\d+\]", t) for t in prompts(d)), "a run to finish", timeout=90)
        except TimeoutException:
            continue
        if all(re.search(r"\[\d+\]", t) for t in prompts(driver)):
            return
    raise TimeoutException(f"some cell did not run after {attempts} tries of Run All Cells: "
                           f"{prompts(driver)}")


def _visible(driver, selector: str):
    found = [e for e in driver.find_elements(By.CSS_SELECTOR, selector) if e.is_displayed()]
    return found[0] if found else None


def _until(driver, condition, what: str, timeout: float = 150):
    """Wait for `condition(driver)` to be truthy, accepting JupyterLab's dialogs meanwhile (the
    kernel picker it may show for a notebook it has not run before)."""
    def check(d):
        for button in d.find_elements(By.CSS_SELECTOR, ".jp-Dialog .jp-mod-accept"):
            if button.is_displayed():
                button.click()
        return condition(d)

    return WebDriverWait(driver, timeout, ignored_exceptions=(StaleElementReferenceException,)
                         ).until(check, message=f"waiting for {what}")
