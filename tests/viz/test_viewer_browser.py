"""The exported viewer page in a real headless browser (Debian's chromium, software WebGL): it loads offline with
no console error, shows the body and the object (pixels of their colours), and the timeline moves the body
(``?frame=N`` opens the page paused at frame N; the body's pixels move with the frame). The same holds for a plain
``chromium --headless --screenshot --virtual-time-budget=15000 'page.html?frame=N'``, with no wait of ours, and the
software-WebGL notice stays off the screenshot.

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: commands on fd 3, replies
on fd 4, NUL-separated JSON), with the network switched off (``Network.emulateNetworkConditions``) and every
request, console message and uncaught exception recorded.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("viser4d", reason="the viewer extra (pip install 'mamihoi[viewer]') is not installed")

from mamihoi.viz.viewer import HOIViewer  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WIDTH, HEIGHT = 900, 700
# the page's own overlays are left out of the pixel counts: viser's notice about software WebGL (top left) and
# viser4d's playback bar (bottom, with a blue slider)
TOP, BOTTOM = 160, HEIGHT - 100
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")


class Browser:
    """A headless chromium page driven over the DevTools pipe."""

    def __init__(self) -> None:
        ours_read, chrome_write = os.pipe()  # chromium writes replies on its fd 4
        chrome_read, ours_write = os.pipe()  # and reads commands on its fd 3

        def pipe_fds() -> None:  # in the child: the two pipe ends become fds 3 and 4 (dup first, no clobbering)
            read, write = os.dup(chrome_read), os.dup(chrome_write)
            os.dup2(read, 3)
            os.dup2(write, 4)

        self.process = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
             "--remote-debugging-pipe", f"--window-size={WIDTH},{HEIGHT}", "--no-first-run",
             "--disable-extensions", "--hide-scrollbars", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            close_fds=False, preexec_fn=pipe_fds)
        os.close(chrome_read)
        os.close(chrome_write)
        self.reader, self.writer = os.fdopen(ours_read, "rb"), os.fdopen(ours_write, "wb")
        self.next_id, self.buffer, self.events = 0, b"", []
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.call(f"{domain}.enable", session=True)
        self.call("Emulation.setDeviceMetricsOverride", session=True, width=WIDTH, height=HEIGHT,
                  deviceScaleFactor=1, mobile=False)
        self.call("Network.emulateNetworkConditions", session=True, offline=True, latency=0,
                  downloadThroughput=-1, uploadThroughput=-1)

    def call(self, method: str, *, session: bool = False, **params):
        self.next_id += 1
        message = {"id": self.next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = self.session
        self.writer.write(json.dumps(message).encode() + b"\0")
        self.writer.flush()
        while True:
            reply = self._read()
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            self.events.append(reply)

    def _read(self) -> dict:
        while b"\0" not in self.buffer:
            chunk = os.read(self.reader.fileno(), 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self.buffer += chunk
        raw, self.buffer = self.buffer.split(b"\0", 1)
        return json.loads(raw)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", session=True, expression=expression, awaitPromise=True,
                           returnByValue=True)
        return result["result"].get("value")

    def open_at(self, url: str, frame: int, frames: int, save: Path, attempts: int = 240) -> np.ndarray:
        """Load ``url``, wait until the timeline shows ``frame`` and a few more frames are drawn; RGB pixels
        (the screenshot is also written to ``save``, to look at when the test fails)."""
        import base64
        import io

        from PIL import Image

        self.call("Page.navigate", session=True, url=url)
        ready = (f"(() => {{ const v = window.__VISER4D__; if (!v) return false; const d = v.debug;"
                 f" return d.numSteps === {frames} && d.appliedStep === {frame} && !d.playing; }})()")
        for _ in range(attempts):  # a safety net against a hang, not a timing assertion
            if self.evaluate(ready):
                break
            time.sleep(0.25)
        else:
            state = self.evaluate("JSON.stringify(window.__VISER4D__ && window.__VISER4D__.debug)")
            pytest.fail(f"the page did not reach frame {frame}: {state}")
        self.evaluate("new Promise(r => { let n = 0; const f = () => (++n > 20 ? r(n) : requestAnimationFrame(f));"
                      " requestAnimationFrame(f); })")
        png = base64.b64decode(self.call("Page.captureScreenshot", session=True, format="png")["data"])
        save.write_bytes(png)
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)

    def problems(self) -> list[str]:
        """Console errors, uncaught exceptions and requests that left the page (anything not file/data/blob)."""
        found = []
        for event in self.events:
            method, params = event.get("method"), event.get("params", {})
            if method == "Runtime.exceptionThrown":
                found.append(f"exception: {params['exceptionDetails'].get('text')} "
                             f"{params['exceptionDetails'].get('exception', {}).get('description', '')}")
            elif method == "Runtime.consoleAPICalled" and params["type"] in ("error", "assert"):
                found.append(f"console.{params['type']}: {[a.get('value') for a in params['args']]}")
            elif method == "Log.entryAdded" and params["entry"]["level"] == "error":
                found.append(f"log: {params['entry']['text']}")
            elif method == "Network.requestWillBeSent":
                url = params["request"]["url"]
                if not url.startswith(("file:", "data:", "blob:")):
                    found.append(f"network request: {url}")
        return found

    def close(self) -> None:
        self.process.kill()
        self.process.wait()
        self.reader.close()
        self.writer.close()


def _masks(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of the sample's left (blue) bones and of its orange object, in the scene area."""
    scene = image[TOP:BOTTOM].astype(int)
    r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
    blue = (b - r > 40) & (b - g > 15) & (b > 150)
    orange = (r - b > 60) & (r > 180) & (g > b)
    return blue, orange


@pytest.fixture(scope="module")
def browser():
    page = Browser()
    yield page
    page.close()


def test_exported_page_shows_body_and_object_and_the_timeline_moves_them(tmp_path, make_result, browser) -> None:
    result = make_result(ground_truth=False)  # the ground truth's violet bones would count as blue
    path = HOIViewer(result).export_html(tmp_path / "view.html")
    end = result.frames - 1
    first = browser.open_at(f"{path.as_uri()}?frame=0", 0, result.frames, tmp_path / "frame0.png")
    last = browser.open_at(f"{path.as_uri()}?frame={end}", end, result.frames, tmp_path / f"frame{end}.png")
    assert browser.problems() == []
    assert first.shape == (HEIGHT, WIDTH, 3)
    for image in (first, last):
        blue, orange = _masks(image)
        assert blue.sum() > 150, f"body (blue bones) barely visible: {blue.sum()} pixels"
        assert orange.sum() > 1500, f"object (orange) barely visible: {orange.sum()} pixels"
    # the body walks 1.2 m along +x: its pixels move on screen; the camera stays
    centroid = [np.argwhere(_masks(image)[0]).mean(axis=0) for image in (first, last)]
    assert np.linalg.norm(centroid[1] - centroid[0]) > 40, centroid
    floor = (first[TOP:BOTTOM] == last[TOP:BOTTOM]).all(axis=-1).mean()
    assert floor > 0.7  # same camera: most of the scene (floor, background) is unchanged


# the plain command a user runs for a still of a frame (the flags keep chromium offline and its profile fresh)
PLAIN = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _plain_screenshot(url: str, out: Path, profile: Path) -> np.ndarray:
    """RGB pixels of the plain command's screenshot of ``url``. A chromium that hangs (seen now and then on a loaded
    2-core machine, with or without this page) is killed with its children and run once more."""
    import signal

    from PIL import Image

    for attempt in (1, 2):
        command = [CHROMIUM, *PLAIN, f"--user-data-dir={profile / str(attempt)}", f"--screenshot={out}",
                   "--virtual-time-budget=15000", url]  # a fresh profile each time
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                   start_new_session=True)
        try:
            _, stderr = process.communicate(timeout=150)
            break
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
            print(f"chromium hung on {url} (attempt {attempt}); killed")
    else:
        pytest.fail(f"chromium hung twice on {url}")
    assert out.is_file(), f"chromium wrote no screenshot (exit {process.returncode}): {stderr[-2000:]}"
    return np.asarray(Image.open(out).convert("RGB")).astype(int)


def test_a_plain_headless_screenshot_shows_the_requested_frame(tmp_path, make_result) -> None:
    result = make_result(ground_truth=False)
    path = HOIViewer(result).export_html(tmp_path / "view.html")
    frames = [0, result.frames // 2, result.frames - 1]
    images = [_plain_screenshot(f"{path.as_uri()}?frame={f}", tmp_path / f"plain{f}.png", tmp_path / f"profile{f}")
              for f in frames]
    centroids = []
    for frame, image in zip(frames, images):
        scene = image[:-100]  # above viser4d's playback bar (its slider is blue)
        r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
        blue = (b - r > 40) & (b - g > 15) & (b > 150)
        orange = (r - b > 60) & (r > 180) & (g > b)
        assert blue.sum() > 150 and orange.sum() > 1000, (
            f"frame {frame}: body {blue.sum()} / object {orange.sum()} pixels (an empty floor?); see {tmp_path}")
        centroids.append(np.argwhere(blue).mean(axis=0))
        corner = image[:160, :320]  # where viser shows "Software WebGL rendering detected" (orange bar, grey text)
        bar = (corner[..., 0] > 220) & (corner[..., 1] > 90) & (corner[..., 1] < 160) & (corner[..., 2] < 80)
        assert bar.sum() < 50, f"frame {frame}: the software-WebGL notice covers the corner; see {tmp_path}"
    steps = [np.linalg.norm(b - a) for a, b in zip(centroids, centroids[1:])]
    assert min(steps) > 15, f"the body does not move with ?frame: centroids {centroids}"
