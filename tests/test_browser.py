"""Notebook 01 in a real JupyterLab, driven by a headless Chromium: Run All, no error, a screenshot.

This is what a student does: `make lab`, open the notebook, run every cell. The test starts JupyterLab on a
free port with a token, on a copy of the notebook (so JupyterLab's autosave cannot write outputs into
notebooks/), runs all cells through JupyterLab's own command, waits for the kernel, then checks that no cell
shows an error or anything on stderr (progress bars are widgets, expected warnings are notes) and saves a
screenshot to build/browser/. Its outputs go where every run outside the pipeline goes: build/work/.

Chromium and chromedriver come from the system packages (``apt-get install chromium chromium-driver``,
which .ci/run does); without them the test is skipped locally and fails in CI (``CI`` set).
"""

from __future__ import annotations

import os
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tcu_lib import paths

pytestmark = [pytest.mark.browser, pytest.mark.slow]

NOTEBOOK = "01_data_collection_pi.ipynb"
#: Seconds to wait for JupyterLab to answer, and for the notebook to finish (it runs in about 15 s).
START_S, RUN_S = 60, 300


def _tools() -> tuple[str, str]:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not (browser and driver):
        if os.environ.get("CI"):
            pytest.fail("chromium and chromedriver are missing (CI installs them: apt-get install chromium "
                        "chromium-driver)")
        pytest.skip("chromium/chromedriver not installed (apt-get install chromium chromium-driver)")
    return browser, driver


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def lab(tmp_path):
    """A JupyterLab server on a copy of the notebook; yields (url of the notebook with the token)."""
    shutil.copy(paths.NOTEBOOKS / NOTEBOOK, tmp_path / NOTEBOOK)
    port, token = _free_port(), secrets.token_hex(16)
    env = {k: v for k, v in os.environ.items() if k != paths.ENV_ROOT}  # a student's shell: no study folder
    cmd = [sys.executable, "-m", "jupyter", "lab", "--no-browser", "--ip", "127.0.0.1", f"--port={port}",
           f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={tmp_path}",
           "--LabApp.expose_app_in_browser=True", "--allow-root"]
    log = open(tmp_path / "lab.log", "w")  # noqa: SIM115 - closed below, after the server has stopped
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=tmp_path)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + START_S
        while True:
            try:
                urllib.request.urlopen(f"{base}/api/status?token={token}", timeout=2)
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    text = (tmp_path / "lab.log").read_text()
                    raise RuntimeError(f"JupyterLab did not start:\n{text}") from None
                time.sleep(0.5)
        yield f"{base}/lab/tree/{NOTEBOOK}?token={token}"
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()


def test_notebook_01_runs_in_jupyterlab_without_errors(lab):
    browser, driver_path = _tools()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,2400"):
        opts.add_argument(arg)
    drv = webdriver.Chrome(service=Service(driver_path), options=opts)
    try:
        drv.get(lab)
        # JupyterLab is up when its app object has restored the notebook panel and the kernel is idle
        wait_for(drv, "const w = window.jupyterapp && window.jupyterapp.shell.currentWidget;"
                      "const s = w && w.sessionContext && w.sessionContext.session;"
                      "const k = s && s.kernel;"
                      "return !!(k && k.status === 'idle');", START_S, "the notebook and its kernel")
        drv.execute_script("window.jupyterapp.commands.execute('notebook:run-all-cells')")
        # done when every code cell has an execution count and the kernel is idle again
        done = ("const nb = window.jupyterapp.shell.currentWidget.content;"
                "const cells = nb.widgets.filter(c => c.model.type === 'code');"
                "const k = window.jupyterapp.shell.currentWidget.sessionContext.session.kernel;"
                "return cells.every(c => c.model.executionCount !== null) && k.status === 'idle';")
        wait_for(drv, done, RUN_S, "Run All")
        errors = drv.execute_script(
            "const sel = '[data-mime-type=\"application/vnd.jupyter.stderr\"], "
            "[data-mime-type=\"application/vnd.jupyter.error\"]';"
            "return Array.from(document.querySelectorAll(sel)).map(e => e.innerText.slice(0, 300));")
        out = paths.BUILD / "browser"
        out.mkdir(parents=True, exist_ok=True)
        drv.save_screenshot(str(out / NOTEBOOK.replace(".ipynb", ".png")))
        assert errors == [], f"error or stderr outputs in JupyterLab: {errors}"
        n_cells = drv.execute_script("return window.jupyterapp.shell.currentWidget.content.widgets.length")
        assert n_cells > 10
    finally:
        drv.quit()


def wait_for(drv, script: str, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not drv.execute_script(script):
        if time.monotonic() > deadline:
            Path(paths.BUILD / "browser").mkdir(parents=True, exist_ok=True)
            drv.save_screenshot(str(paths.BUILD / "browser" / "timeout.png"))
            raise TimeoutError(f"JupyterLab: {what} not done within {timeout_s} s (screenshot in "
                               "build/browser/)")
        time.sleep(0.5)
