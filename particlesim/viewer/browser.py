"""Headless Chromium driven over the Chrome DevTools protocol: the viewer's tests and benchmark.

One browser process, one page. Needs a Chromium binary (Debian package ``chromium``:
``make browser`` installs it) and the ``websocket-client`` package (the ``test`` extra).
WebGL runs on SwiftShader, Chromium's CPU rasteriser, so a machine without a GPU or a
display server draws the page like any other.

>>> with Chromium(width=800, height=600) as b:
...     b.navigate("http://localhost:8000/")
...     b.wait_for("window.viewer && window.viewer.framesReceived > 0")
...     b.key(" ")                           # what the user's space bar does
...     b.screenshot("view.png")
"""
import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request

#: binaries tried, in order (``PARTICLESIM_CHROMIUM`` names another)
BINARIES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class BrowserUnavailable(RuntimeError):
    """No Chromium binary, or no ``websocket-client``: the text says which and how to get it."""


class BrowserError(RuntimeError):
    """The page or the protocol reported an error (a JavaScript exception, a timeout)."""


def find_chromium():
    """The path of a Chromium binary, or raise :class:`BrowserUnavailable` naming the fix."""
    env = os.environ.get("PARTICLESIM_CHROMIUM")
    if env:
        if shutil.which(env) or os.path.isfile(env):
            return shutil.which(env) or env
        raise BrowserUnavailable(f"PARTICLESIM_CHROMIUM={env!r} is not an executable")
    for name in BINARIES:
        path = shutil.which(name)
        if path:
            return path
    raise BrowserUnavailable("no Chromium found (tried " + ", ".join(BINARIES) + "): `make browser` installs the "
                             "Debian package chromium, or set PARTICLESIM_CHROMIUM")


def _websocket():
    try:
        import websocket
    except ImportError:
        raise BrowserUnavailable("the websocket-client package is missing (pip install websocket-client, "
                                 "or the package's [test] extra)") from None
    return websocket


#: DOM key codes for the keys the viewer uses
_KEYS = {" ": ("Space", 32, " "), "Enter": ("Enter", 13, "\r"), "Escape": ("Escape", 27, "")}


class Chromium:
    """A headless Chromium with one page of ``width`` x ``height`` CSS pixels."""

    def __init__(self, width=800, height=600, binary=None, timeout=30.0):
        websocket = _websocket()
        self.binary = binary or find_chromium()
        self.timeout = float(timeout)
        self.profile = tempfile.mkdtemp(prefix="particlesim-chromium-")
        args = [self.binary, "--headless=new", "--remote-debugging-port=0", f"--user-data-dir={self.profile}",
                f"--window-size={int(width)},{int(height)}", "--no-first-run", "--no-default-browser-check",
                "--disable-extensions", "--disable-background-networking", "--disable-sync",
                # WebGL on the CPU (SwiftShader), never blocked for want of a GPU
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                # the page keeps its timers and frames at full rate though nobody looks at it
                "--disable-background-timer-throttling", "--disable-renderer-backgrounding",
                "--disable-backgrounding-occluded-windows"]
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            args.append("--no-sandbox")      # Chromium refuses to run as root with its sandbox
        args.append("about:blank")
        # stderr to a file: Chromium is chatty, and a full pipe would stall it
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=self._log)
        self._id = 0
        self.events = []
        try:
            port = self._port()
            page = self._page_target(port)
            self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=self.timeout,
                                                  suppress_origin=True, enable_multithread=False)
            self.call("Page.enable")
            self.call("Runtime.enable")
            # the page's own size, whatever the window around it takes
            self.call("Emulation.setDeviceMetricsOverride", width=int(width), height=int(height),
                      deviceScaleFactor=1, mobile=False)
        except BaseException:
            self.close()
            raise

    def _port(self):
        """The debugging port Chromium picked (it writes DevToolsActivePort into the profile)."""
        path = os.path.join(self.profile, "DevToolsActivePort")
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.timeout:
            if self.proc.poll() is not None:
                self._log.seek(0)
                err = self._log.read().decode(errors="replace")[-2000:]
                raise BrowserError(f"{self.binary} exited with status {self.proc.returncode}: {err}")
            if os.path.exists(path):
                with open(path) as f:
                    first = f.readline().strip()
                if first.isdigit():
                    return int(first)
            time.sleep(0.05)
        raise BrowserError(f"{self.binary} did not open its debugging port in {self.timeout:g} s")

    def _page_target(self, port):
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.timeout:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=self.timeout) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            if pages:
                return pages[0]
            time.sleep(0.05)
        raise BrowserError("Chromium has no page target")

    # -- the protocol --------------------------------------------------------------------------
    def call(self, method, **params):
        """Send one DevTools command and return its result (events on the way are kept)."""
        self._id += 1
        mid = self._id
        self.ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        t0 = time.monotonic()
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == mid:
                if "error" in msg:
                    raise BrowserError(f"{method}: {msg['error'].get('message')}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)
                del self.events[:-200]
            if time.monotonic() - t0 > self.timeout:
                raise BrowserError(f"{method}: no reply in {self.timeout:g} s")

    def navigate(self, url):
        """Load ``url`` and wait for its load event."""
        self.events.clear()
        self.call("Page.navigate", url=url)
        t0 = time.monotonic()
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            if time.monotonic() - t0 > self.timeout:
                raise BrowserError(f"{url}: the page did not load in {self.timeout:g} s")
            self.evaluate("1")

    def evaluate(self, expression, await_promise=False):
        """The value of a JavaScript expression in the page (JSON-able); raises
        :class:`BrowserError` with the page's exception."""
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=await_promise)
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            text = d.get("exception", {}).get("description") or d.get("text")
            raise BrowserError(f"{expression[:80]!r}: {text}")
        return r.get("result", {}).get("value")

    def wait_for(self, expression, timeout=None, interval=0.05):
        """Poll ``expression`` until it is truthy; returns its value."""
        t0 = time.monotonic()
        limit = self.timeout if timeout is None else timeout
        while True:
            v = self.evaluate(expression)
            if v:
                return v
            if time.monotonic() - t0 > limit:
                raise BrowserError(f"timed out after {limit:g} s waiting for {expression!r}")
            time.sleep(interval)

    def console_errors(self):
        """Exceptions and console errors the page reported so far (text lines)."""
        out = []
        for e in self.events:
            if e.get("method") == "Runtime.exceptionThrown":
                out.append(e["params"]["exceptionDetails"].get("exception", {}).get("description", "exception"))
            elif e.get("method") == "Runtime.consoleAPICalled" and e["params"].get("type") == "error":
                out.append(" ".join(str(a.get("value", a.get("description"))) for a in e["params"]["args"]))
        return out

    # -- input ---------------------------------------------------------------------------------
    def key(self, key):
        """Press and release ``key`` (" ", "Enter", or a letter) on the focused page."""
        if key in _KEYS:
            code, vk, text = _KEYS[key]
        elif len(key) == 1 and key.isalpha():
            code, vk, text = f"Key{key.upper()}", ord(key.upper()), key
        else:
            raise ValueError(f"key {key!r}: use ' ', 'Enter', 'Escape' or a letter")
        down = {"type": "keyDown", "key": key, "code": code, "windowsVirtualKeyCode": vk, "nativeVirtualKeyCode": vk}
        if text:
            down["text"] = text
        self.call("Input.dispatchKeyEvent", **down)
        self.call("Input.dispatchKeyEvent", type="keyUp", key=key, code=code, windowsVirtualKeyCode=vk,
                  nativeVirtualKeyCode=vk)

    def drag(self, x0, y0, x1, y1, steps=10, pause=0.02):
        """A left-button drag from (x0, y0) to (x1, y1) in CSS pixels, in ``steps`` moves."""
        self.call("Input.dispatchMouseEvent", type="mouseMoved", x=x0, y=y0)
        self.call("Input.dispatchMouseEvent", type="mousePressed", x=x0, y=y0, button="left", buttons=1, clickCount=1)
        for k in range(1, steps + 1):
            x, y = x0 + (x1 - x0) * k / steps, y0 + (y1 - y0) * k / steps
            self.call("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y, button="left", buttons=1)
            time.sleep(pause)
        self.call("Input.dispatchMouseEvent", type="mouseReleased", x=x1, y=y1, button="left", buttons=0,
                  clickCount=1)

    def screenshot(self, path):
        """Save the page as a PNG at ``path``; returns the path."""
        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        with open(path, "wb") as f:
            f.write(data)
        return path

    # -- the end -------------------------------------------------------------------------------
    def close(self):
        ws = getattr(self, "ws", None)
        if ws is not None:
            try:
                self.call("Browser.close")
            except Exception:   # already gone: the process is ended below either way
                pass
            ws.close()
            self.ws = None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
