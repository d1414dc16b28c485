"""The page in a real browser: headless Chromium (Debian's chromium + chromium-driver) driven by
Selenium, with a fake microphone that plays an espeak WAV. Skipped, with the reason, where they are
not installed (``apt-get install chromium chromium-driver``). ``SA_MOE_SCREENSHOT=1`` saves the
page to docs/images/serve.png."""

import json
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(
    not (CHROMIUM and DRIVER),
    reason="no headless browser: apt-get install chromium chromium-driver (Debian) to run the "
    "browser tests",
)
selenium = pytest.importorskip("selenium", reason="pip install selenium (in the dev extra)")
SCREENSHOT = Path(__file__).resolve().parents[2] / "docs" / "images" / "serve.png"


@pytest.fixture(scope="module")
def live_url(demo):
    import uvicorn

    from sa_moe.serve.app import create_app

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(
        uvicorn.Config(create_app(demo), host="127.0.0.1", port=port, log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.time() + 20
    while not server.started and time.time() < deadline:
        time.sleep(0.05)
    assert server.started, "uvicorn did not start"
    yield f"http://127.0.0.1:{port}/"
    server.should_exit = True
    thread.join(10)


@pytest.fixture(scope="module")
def mic_wav(tmp_path_factory, speech):
    import numpy as np
    import soundfile as sf

    path = tmp_path_factory.mktemp("mic") / "speech.wav"
    quiet = np.zeros(8000, np.float32)  # the file loops: half a second of quiet between
    sf.write(path, np.concatenate([quiet, speech, quiet]), 16000, subtype="PCM_16")
    return path


def chromium(tmp_path, wav=None):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--disable-dev-shm-usage", f"--user-data-dir={tmp_path / 'profile'}",
                "--autoplay-policy=no-user-gesture-required", "--window-size=1280,1000",
                "--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream"):  # fmt: skip
        opts.add_argument(arg)
    if wav is not None:
        opts.add_argument(f"--use-file-for-fake-audio-capture={wav}")
    return webdriver.Chrome(options=opts, service=Service(executable_path=DRIVER))


def state(driver):
    return driver.execute_script("return JSON.parse(JSON.stringify(window.saMoe))")


def wait_for(driver, pred, timeout=30.0, what=""):
    deadline = time.time() + timeout
    while time.time() < deadline:
        s = state(driver)
        if pred(s):
            return s
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}: {json.dumps(state(driver))[:1500]}")


def test_speak_hear_and_watch_in_the_browser(live_url, mic_wav, tmp_path):
    driver = chromium(tmp_path, mic_wav)
    try:
        driver.get(live_url)
        wait_for(driver, lambda s: s["ready"] is not None, what="ready")
        driver.find_element("id", "start-mic").click()
        # the fake mic's espeak speech reaches the server block by block, and it hears it
        s = wait_for(driver, lambda s: s["blocks"] >= 4 and "<speech>" in s["heard"],
                     what="the spoken blocks")  # fmt: skip
        assert s["sentBlocks"] >= 4
        blocks = driver.execute_script("return window.saMoe.blocks")
        assert blocks >= 4
        assert s["framesFront"] >= 4 and s["framesWrist"] >= 4  # the cameras update per block
        assert s["audioOutChunks"] >= 1 and s["audioOutSamples"] > 1000  # its voice came back
        # typed words are spoken into the same stream and shown as heard
        driver.find_element("id", "text").send_keys("What are you holding?")
        driver.find_element("id", "send").click()
        wait_for(driver, lambda s: any("What are you holding?" in h for h in s["heard"]),
                 what="typed words")  # fmt: skip
        assert "What are you holding?" in driver.find_element("id", "timeline").text
        img = driver.find_element("id", "front").get_attribute("src")
        assert img.startswith("blob:")
        s = state(driver)
        # answered every block (the latencies themselves: benchmarks/serve.py)
        assert s["answerMs"] and max(s["answerMs"]) < 10_000 and not s["errors"]
        if os.environ.get("SA_MOE_SCREENSHOT") == "1":
            time.sleep(2)
            SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
            driver.save_screenshot(str(SCREENSHOT))
        # a typed seed beyond the menu's range is clamped by the page, not a fatal message
        box = driver.find_element("id", "seed")
        box.clear()
        box.send_keys("77.4")
        driver.find_element("id", "reset").click()
        wait_for(driver, lambda s: "(seed 49)" in driver.find_element("id", "instruction").text,
                 what="the reset to seed 49")  # fmt: skip
        assert box.get_attribute("value") == "49" and not state(driver)["errors"]
    finally:
        driver.quit()


def test_busy_page_and_a_malformed_message_in_the_browser(live_url, tmp_path):
    driver = chromium(tmp_path)
    try:
        driver.get(live_url)
        wait_for(driver, lambda s: s["ready"] is not None, what="ready")
        # a second visitor while the one slot is taken: the busy page
        first = driver.current_window_handle
        driver.switch_to.new_window("tab")
        driver.get(live_url)
        assert "busy" in driver.find_element("tag name", "h1").text
        assert "Try again later" in driver.find_element("id", "notice").text
        driver.close()
        driver.switch_to.window(first)
        # a malformed message closes this page's connection, with the reason shown
        driver.execute_script("ws.send('{not json')")
        s = wait_for(driver, lambda s: s["closed"] is not None, what="the close")
        assert s["closed"]["code"] == 1003 and "not JSON" in s["errors"][0]
        assert "not JSON" in driver.find_element("id", "banner").text
        driver.refresh()  # the server serves the next visitor
        wait_for(driver, lambda s: s["ready"] is not None, what="ready after the close")
    finally:
        driver.quit()
