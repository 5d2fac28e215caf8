"""Open a page in headless Chromium as a user would: console errors, network requests, screenshot.

Talks to Debian's ``chromium`` over the DevTools protocol (websocket client from ``aiohttp``,
which the report extras already bring), so it sees what a person's browser console shows:
``console.error`` calls, uncaught exceptions, failed loads, and every request that leaves the
machine (a self-contained page makes none).
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

CHROMIUM_CANDIDATES = ("chromium", "chromium-browser", "google-chrome")


def find_chromium() -> str | None:
    """Path of a Chromium binary, or None."""
    env = os.environ.get("BSDFCHECK_CHROMIUM")
    if env and Path(env).exists():
        return env
    for name in CHROMIUM_CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class PageVisit:
    """What a headless browser saw when it opened a page."""

    url: str
    console_errors: list[str] = field(default_factory=list)
    console_messages: list[str] = field(default_factory=list)
    external_requests: list[str] = field(default_factory=list)
    screenshot: Path | None = None
    load_time_s: float = 0.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _visit(url: str, port: int, screenshot: Path | None, width: int, height: int, settle_s: float) -> PageVisit:
    import aiohttp

    visit = PageVisit(url=url)
    async with aiohttp.ClientSession() as session:
        deadline = time.monotonic() + 30
        target = None
        while time.monotonic() < deadline:
            try:
                async with session.put(f"http://127.0.0.1:{port}/json/new?about:blank") as resp:
                    target = await resp.json(content_type=None)
                    break
            except (aiohttp.ClientError, json.JSONDecodeError):
                await asyncio.sleep(0.2)
        if target is None:
            raise RuntimeError("chromium did not open its DevTools port")
        async with session.ws_connect(target["webSocketDebuggerUrl"], max_msg_size=0) as ws:
            counter = 0
            pending: dict[int, asyncio.Future] = {}
            loaded = asyncio.Event()

            async def send(method: str, params: dict | None = None):
                nonlocal counter
                counter += 1
                fut = asyncio.get_running_loop().create_future()
                pending[counter] = fut
                await ws.send_json({"id": counter, "method": method, "params": params or {}})
                return await asyncio.wait_for(fut, 60)

            async def reader():
                async for msg in ws:
                    data = json.loads(msg.data)
                    if "id" in data and data["id"] in pending:
                        pending.pop(data["id"]).set_result(data.get("result", {}))
                        continue
                    method = data.get("method")
                    params = data.get("params", {})
                    if method == "Runtime.consoleAPICalled":
                        text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
                        visit.console_messages.append(f"{params.get('type')}: {text}")
                        if params.get("type") in ("error", "assert"):
                            visit.console_errors.append(text)
                    elif method == "Runtime.exceptionThrown":
                        det = params.get("exceptionDetails", {})
                        exc = det.get("exception", {}).get("description") or det.get("text", "exception")
                        visit.console_errors.append(f"uncaught: {exc}")
                    elif method == "Log.entryAdded":
                        entry = params.get("entry", {})
                        if entry.get("level") == "error":
                            where = entry.get("url", "")
                            visit.console_errors.append(f"{entry.get('source')}: {entry.get('text')} {where}")
                    elif method == "Network.requestWillBeSent":
                        req_url = params.get("request", {}).get("url", "")
                        if not req_url.startswith(("file:", "data:", "blob:", "about:")):
                            visit.external_requests.append(req_url)
                    elif method == "Page.loadEventFired":
                        loaded.set()

            task = asyncio.create_task(reader())
            try:
                for domain in ("Runtime", "Log", "Network", "Page"):
                    await send(f"{domain}.enable")
                await send("Emulation.setDeviceMetricsOverride",
                           {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})
                t0 = time.monotonic()
                await send("Page.navigate", {"url": url})
                try:
                    await asyncio.wait_for(loaded.wait(), 60)
                except TimeoutError:
                    visit.console_errors.append("page did not finish loading within 60 s")
                visit.load_time_s = time.monotonic() - t0
                await asyncio.sleep(settle_s)
                if screenshot is not None:
                    shot = await send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": False})
                    from bsdfcheck.fileio import write_bytes_atomic

                    write_bytes_atomic(screenshot, base64.b64decode(shot["data"]))
                    visit.screenshot = screenshot
            finally:
                task.cancel()
    return visit


def visit_page(
    path: str | Path,
    screenshot: str | Path | None = None,
    width: int = 1280,
    height: int = 900,
    settle_s: float = 3.0,
) -> PageVisit:
    """Open a local HTML file in headless Chromium with the network cut off.

    Parameters
    ----------
    path : str or Path
        The HTML file.
    screenshot : str or Path, optional
        Where to write a PNG screenshot of the viewport.
    width, height : int
        Viewport size in pixels.
    settle_s : float
        Seconds to wait after the load event (for WebGL views to draw).

    Returns
    -------
    PageVisit
        Console errors, external requests attempted, and the screenshot path.

    Raises
    ------
    RuntimeError
        If no Chromium is installed (``scripts/setup.sh`` installs Debian's).
    """
    exe = find_chromium()
    if exe is None:
        raise RuntimeError("chromium is not installed (scripts/setup.sh installs it)")
    url = Path(path).resolve().as_uri()
    port = _free_port()
    # Chromium's helper processes may still write the profile as it exits: ignore cleanup races.
    with tempfile.TemporaryDirectory(prefix="bsdfcheck-chromium-", ignore_cleanup_errors=True) as profile:
        cmd = [
            exe, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
            f"--user-data-dir={profile}", f"--remote-debugging-port={port}", "--remote-allow-origins=*",
            "about:blank",
        ]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            return asyncio.run(_visit(url, port, Path(screenshot) if screenshot else None, width, height, settle_s))
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()


def nonblank_fraction(png_path: str | Path, region: tuple[int, int, int, int] | None = None) -> float:
    """Fraction of pixels in ``region`` (x0, y0, x1, y1) that differ from the region's most common colour."""
    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(png_path).convert("RGB"))
    if region is not None:
        x0, y0, x1, y1 = region
        img = img[y0:y1, x0:x1]
    flat = img.reshape(-1, 3)
    if flat.size == 0:
        return 0.0
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    background = colours[np.argmax(counts)]
    return float(np.mean(np.any(flat != background, axis=1)))
