"""Headless Chromium over the DevTools protocol on a pipe (no driver, no extra package).

:func:`open_page` starts Debian's ``chromium-headless-shell`` (or ``chromium``) with
``--remote-debugging-pipe``, loads a URL, waits for its load event and returns what a test
asks of the page: the console errors, exceptions and error log entries the page raised, and the
value of a JavaScript expression evaluated once it has loaded (awaited when it is a promise, so
that an expression may wait for the page to draw), and optionally a PNG screenshot of the
viewport at a given size. The protocol's messages are JSON separated by NUL bytes, read from
fd 4 of the browser and written to its fd 3.

Used by the tests (``tests/browser.py`` imports it) and by ``python -m benchmarks.replay``,
which makes the screenshot of docs/replay.md.
"""

from __future__ import annotations

import fcntl
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

BROWSERS = ("chromium-headless-shell", "chromium")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe")


def find_browser() -> Optional[str]:
    """The path of a headless Chromium of Debian's packages, or None."""
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class Page:
    """What the page said while it loaded, and the value of the expression."""

    errors: List[str] = field(default_factory=list)
    value: Any = None
    screenshot: Optional[bytes] = None


class _Pipe:
    def __init__(self, browser: str, profile: str) -> None:
        to_r, self._to_w = os.pipe()
        self._from_r, from_w = os.pipe()

        def child() -> None:  # the browser reads fd 3 and writes fd 4
            a = fcntl.fcntl(to_r, fcntl.F_DUPFD, 10)
            b = fcntl.fcntl(from_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen([browser, *FLAGS, f"--user-data-dir={profile}",
                                      "about:blank"], stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     preexec_fn=child, pass_fds=(3, 4))
        os.close(to_r)
        os.close(from_w)
        self._buf = b""
        self._id = 0
        self.events: List[Dict[str, Any]] = []

    def send(self, method: str, params: Optional[dict] = None, session: Optional[str] = None,
             timeout: float = 30.0) -> Dict[str, Any]:
        self._id += 1
        msg: Dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_w, json.dumps(msg).encode() + b"\0")
        want = self._id
        deadline = time.monotonic() + timeout
        while True:
            m = self._next(deadline)
            if m.get("id") == want:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def wait_event(self, method: str, timeout: float = 30.0) -> Dict[str, Any]:
        for m in self.events:
            if m.get("method") == method:
                return m
        deadline = time.monotonic() + timeout
        while True:
            m = self._next(deadline)
            self.events.append(m)
            if m.get("method") == method:
                return m

    def _next(self, deadline: float) -> Dict[str, Any]:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("the browser did not answer in time")
            ready, _, _ = select.select([self._from_r], [], [], left)
            if ready:
                chunk = os.read(self._from_r, 1 << 16)
                if not chunk:
                    raise RuntimeError("the browser closed its pipe")
                self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def close(self) -> None:
        try:
            os.write(self._to_w, json.dumps({"id": 0, "method": "Browser.close"}).encode()
                     + b"\0")
        except OSError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._to_w, self._from_r):
            try:
                os.close(fd)
            except OSError:
                pass


def open_page(url: str, expression: str, browser: Optional[str] = None,
              screenshot: bool = False, timeout: float = 60.0,
              size: Optional[Tuple[int, int]] = None) -> Page:
    """Load ``url`` in headless Chromium; its errors and ``expression``'s value (module notes).

    Parameters
    ----------
    url : str
        The page (a ``file://`` URI for a local file).
    expression : str
        JavaScript evaluated after the load event; a promise is awaited.
    browser : str, optional
        The browser's executable (default :func:`find_browser`).
    screenshot : bool
        Also take a PNG of the viewport after the expression (``Page.screenshot``).
    timeout : float
        Seconds to wait for each answer of the browser.
    size : (width, height), optional
        The viewport in CSS pixels (default the browser's, 800 x 600).

    Raises
    ------
    FileNotFoundError
        No headless Chromium.
    TimeoutError, RuntimeError
        The browser did not answer in time, or answered with an error.
    """
    browser = browser or find_browser()
    if browser is None:
        raise FileNotFoundError("no headless Chromium (apt-get install chromium-headless-shell)")
    with tempfile.TemporaryDirectory(prefix="auv_cosim_browser_") as profile:
        pipe = _Pipe(browser, profile)
        try:
            target = pipe.send("Target.createTarget", {"url": "about:blank"},
                               timeout=timeout)["targetId"]
            session = pipe.send("Target.attachToTarget", {"targetId": target,
                                                          "flatten": True})["sessionId"]
            for domain in ("Runtime.enable", "Log.enable", "Page.enable"):
                pipe.send(domain, session=session)
            if size is not None:
                pipe.send("Emulation.setDeviceMetricsOverride",
                          {"width": int(size[0]), "height": int(size[1]),
                           "deviceScaleFactor": 1, "mobile": False}, session=session)
            pipe.send("Page.navigate", {"url": url}, session=session)
            pipe.wait_event("Page.loadEventFired", timeout=timeout)
            answer = pipe.send("Runtime.evaluate", {"expression": expression,
                                                    "returnByValue": True,
                                                    "awaitPromise": True},
                               session=session, timeout=timeout)
            value = answer["result"].get("value")
            shot = None
            if screenshot:
                import base64

                shot = base64.b64decode(pipe.send("Page.captureScreenshot", {},
                                                  session=session)["data"])
            page = Page(value=value, screenshot=shot)
            if "exceptionDetails" in answer:  # the expression threw, or its promise rejected
                page.errors.append(json.dumps(answer["exceptionDetails"])[:300])
            for m in pipe.events:
                method, p = m.get("method"), m.get("params", {})
                if method == "Runtime.exceptionThrown":
                    page.errors.append(json.dumps(p.get("exceptionDetails", {}))[:300])
                elif method == "Runtime.consoleAPICalled" and p.get("type") in ("error",
                                                                                "assert"):
                    page.errors.append(json.dumps(p.get("args", []))[:300])
                elif method == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                    page.errors.append(p["entry"].get("text", "")[:300])
            return page
        finally:
            pipe.close()
