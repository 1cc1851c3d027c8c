"""Open an HTML report the way a person does — in (headless) Chromium — and report what went wrong:
console errors, uncaught exceptions, failed loads and broken images; plus a full-page screenshot.

Uses the DevTools protocol over a websocket (`websockets.sync`): start Chromium with
`--remote-debugging-port=0`, read the port from `DevToolsActivePort` in its fresh profile
directory, attach to a new page, navigate, wait for the load event, inspect every <img>, capture.
Chromium itself comes from Debian (`scripts/install_chromium.sh`).
"""
from __future__ import annotations

import base64
import json
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars", "--remote-debugging-port=0", "--remote-allow-origins=*"]


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class PageCheck:
    """What the browser saw."""

    url: str
    console_errors: list[str] = field(default_factory=list)
    images: list[dict[str, Any]] = field(default_factory=list)
    screenshot: Path | None = None
    title: str = ""

    @property
    def broken_images(self) -> list[dict[str, Any]]:
        return [image for image in self.images if not image["complete"] or image["naturalWidth"] == 0]


class _Session:
    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def send(self, method: str, params: dict[str, Any] | None = None, session: str | None = None,
             timeout_s: float = 30.0) -> dict[str, Any]:
        self.next_id += 1
        message: dict[str, Any] = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        self.ws.send(json.dumps(message))
        deadline = time.monotonic() + timeout_s
        while True:
            reply = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return dict(reply.get("result", {}))
            self.events.append(reply)

    def wait_event(self, method: str, timeout_s: float = 30.0) -> dict[str, Any]:
        for event in self.events:
            if event.get("method") == method:
                return event
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            event = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            self.events.append(event)
            if event.get("method") == method:
                return event
        raise TimeoutError(method)


_IMAGES_JS = ("JSON.stringify(Array.from(document.images).map(i => ({src: i.src.slice(0, 40), alt: i.alt, "
              "complete: i.complete, naturalWidth: i.naturalWidth, naturalHeight: i.naturalHeight})))")


def check_page(path: str | Path, screenshot: str | Path | None = None, width: int = 1200,
               chromium: str | None = None, timeout_s: float = 60.0) -> PageCheck:
    """Load `path` in headless Chromium; return console errors, image states and a screenshot."""
    binary = chromium or find_chromium()
    if binary is None:
        raise FileNotFoundError("chromium not found (run scripts/install_chromium.sh)")
    url = Path(path).resolve().as_uri()
    profile = Path(tempfile.mkdtemp(prefix="nanopos-chromium-"))
    process = subprocess.Popen([binary, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
                               stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    result = PageCheck(url)
    try:
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + timeout_s
        while not (port_file.is_file() and len(port_file.read_text().splitlines()) >= 2):
            if process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"chromium did not start (exit code {process.poll()})")
            time.sleep(0.05)
        port, browser_path = port_file.read_text().splitlines()[:2]
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{port}{browser_path}", max_size=None, open_timeout=20) as ws:
            cdp = _Session(ws)
            target = cdp.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = cdp.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for domain in ("Page", "Runtime", "Log"):
                cdp.send(f"{domain}.enable", session=session)
            cdp.send("Emulation.setDeviceMetricsOverride", {"width": width, "height": 900, "deviceScaleFactor": 1,
                                                            "mobile": False}, session=session)
            cdp.events.clear()
            cdp.send("Page.navigate", {"url": url}, session=session)
            cdp.wait_event("Page.loadEventFired", timeout_s)
            time.sleep(0.2)  # late console messages
            evaluated = cdp.send("Runtime.evaluate", {"expression": _IMAGES_JS, "returnByValue": True}, session=session)
            result.images = json.loads(evaluated["result"]["value"])
            result.title = cdp.send("Runtime.evaluate", {"expression": "document.title", "returnByValue": True},
                                    session=session)["result"]["value"]
            if screenshot is not None:
                metrics = cdp.send("Page.getLayoutMetrics", session=session)
                height = int(metrics["cssContentSize"]["height"])
                cdp.send("Emulation.setDeviceMetricsOverride", {"width": width, "height": height,
                                                                "deviceScaleFactor": 1, "mobile": False},
                         session=session)
                shot = cdp.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True},
                                session=session)
                result.screenshot = Path(screenshot)
                result.screenshot.write_bytes(base64.b64decode(shot["data"]))
            for event in cdp.events:
                method, params = event.get("method"), event.get("params", {})
                if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                    result.console_errors.append(" ".join(str(a.get("value", a.get("description", "")))
                                                          for a in params.get("args", [])))
                elif method == "Runtime.exceptionThrown":
                    result.console_errors.append(str(params.get("exceptionDetails", {}).get("text", "exception")))
                elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
                    entry = params["entry"]
                    result.console_errors.append(f"{entry.get('source')}: {entry.get('text')} {entry.get('url', '')}")
    finally:
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        shutil.rmtree(profile, ignore_errors=True)
    return result
