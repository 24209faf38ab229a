"""The HTML report in a real browser: headless Chromium loads it from disk, takes a screenshot,
and every figure must have decoded with no console error.

Needs Debian's ``chromium`` (``apt-get install -y chromium``) and ``websocket-client`` (pip);
Chromium is driven through its DevTools protocol.
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from fgraph_models.isac.system_deps import missing_line
from tests.models.isac.test_report import _build, _fixture

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-port=0", "--remote-allow-origins=*"]


class DevTools:
    """A minimal DevTools-protocol client over one page target."""

    def __init__(self, ws_url: str) -> None:
        import websocket

        self.ws = websocket.create_connection(ws_url, timeout=30)
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self.events.append(message)

    def wait_for(self, event: str, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        for message in self.events:
            if message.get("method") == event:
                return message
        while time.monotonic() < deadline:
            message = json.loads(self.ws.recv())
            self.events.append(message)
            if message.get("method") == event:
                return message
        raise TimeoutError(event)

    def close(self) -> None:
        self.ws.close()


def _browser(profile: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if "DevTools listening on" in line:
            return proc, line.strip().split(" on ", 1)[1]
        if proc.poll() is not None:
            break
    proc.kill()
    raise RuntimeError("chromium did not start its DevTools endpoint")


def _page_ws(browser_ws: str) -> str:
    import urllib.request

    port = browser_ws.split(":")[2].split("/")[0]
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as resp:
        targets = json.loads(resp.read())
    return next(t["webSocketDebuggerUrl"] for t in targets if t["type"] == "page")


def check_in_browser(html: Path, screenshot: Path) -> dict:
    """Loads ``html`` in headless Chromium; returns images, console errors and screenshot size."""
    profile = html.parent / ".chromium-profile"
    proc, browser_ws = _browser(profile)
    try:
        tools = DevTools(_page_ws(browser_ws))
        for domain in ("Page", "Runtime", "Log"):
            tools.call(f"{domain}.enable")
        tools.call("Page.navigate", url=html.resolve().as_uri())
        tools.wait_for("Page.loadEventFired")
        images = tools.call("Runtime.evaluate", returnByValue=True, expression=(
            "Array.from(document.images).map(i => "
            "({complete: i.complete, w: i.naturalWidth, h: i.naturalHeight}))"))["result"]["value"]
        headings = tools.call("Runtime.evaluate", returnByValue=True, expression=(
            "Array.from(document.querySelectorAll('h2')).map(h => h.textContent)"
        ))["result"]["value"]
        tools.call("Emulation.setDeviceMetricsOverride", width=1200, height=900,
                   deviceScaleFactor=1, mobile=False)
        shot = base64.b64decode(tools.call("Page.captureScreenshot", format="png",
                                           captureBeyondViewport=True)["data"])
        screenshot.write_bytes(shot)
        errors = [e for e in tools.events if
                  (e.get("method") == "Runtime.consoleAPICalled"
                   and e["params"].get("type") in ("error", "assert"))
                  or e.get("method") == "Runtime.exceptionThrown"
                  or (e.get("method") == "Log.entryAdded"
                      and e["params"]["entry"].get("level") == "error")]
        tools.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(profile, ignore_errors=True)
    return {"images": images, "headings": headings, "errors": errors, "screenshot": len(shot)}


@pytest.mark.skipif(CHROMIUM is None, reason=missing_line("chromium"))
def test_report_renders_in_headless_chromium(tmp_path: Path) -> None:
    pytest.importorskip("websocket")
    from fgraph_models.isac.experiments.report import SECTIONS

    html = _build(tmp_path, _fixture(tmp_path))[1]
    result = check_in_browser(html, tmp_path / "screenshot.png")
    assert result["errors"] == []
    assert len(result["images"]) == 2
    for image in result["images"]:
        assert image["complete"] and image["w"] > 50 and image["h"] > 50, image
    assert result["headings"] == list(SECTIONS)
    shot = (tmp_path / "screenshot.png").read_bytes()
    assert shot[:8] == b"\x89PNG\r\n\x1a\n" and result["screenshot"] > 10_000


@pytest.mark.skipif(CHROMIUM is None, reason=missing_line("chromium"))
def test_a_broken_figure_is_caught(tmp_path: Path) -> None:
    """The check can fail: a report whose image data is corrupt is reported as undecoded."""
    pytest.importorskip("websocket")
    html = _build(tmp_path, _fixture(tmp_path))[1]
    text = html.read_text().replace("data:image/png;base64,", "data:image/png;base64,AAAA", 1)
    html.write_text(text)
    result = check_in_browser(html, tmp_path / "screenshot.png")
    assert result["images"][0]["w"] == 0
