"""The viewer's HTTP server (stdlib ``http.server``, one thread per request).

Routes (``app`` is a :class:`~.live.LiveSession` or a :class:`~.playback.Playback`):

=================  ======  ==========================================================
path               method  reply
=================  ======  ==========================================================
``/``              GET     the page (``static/index.html``)
``/static/NAME``   GET     the page's script and style, from the package (no CDN)
``/info``          GET     JSON: the run (model, box, colourings, tunables, collider...)
``/status``        GET     JSON: step, paused, steps/s, error, the last grid dump
``/frame?...``     GET     one binary frame (:mod:`.stream`), or 204 when the page has it
``/control``       POST    a JSON command (:mod:`.protocol`); JSON reply, 400 when refused
=================  ======  ==========================================================

It binds to 127.0.0.1 unless another host is named: the controls steer a run and read its
state, and a cluster node's port should be reached through an SSH tunnel
(``ssh -L 8000:localhost:8000 node``), not opened to the network.
"""
import json
import os
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import urlsplit

from .protocol import MAX_BODY, ProtocolError, parse_control, parse_frame_query

STATIC_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "static")
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png"}


def _static_files():
    """name -> (bytes, content type) of every file the page may load (read once: a request
    can name nothing else, so no path reaches outside the folder)."""
    out = {}
    for name in sorted(os.listdir(STATIC_DIR)):
        path = os.path.join(STATIC_DIR, name)
        ext = os.path.splitext(name)[1]
        if os.path.isfile(path) and ext in _TYPES:
            with open(path, "rb") as f:
                out[name] = (f.read(), _TYPES[ext])
    return out


class _Handler(BaseHTTPRequestHandler):
    server_version = "particlesim-viewer"
    protocol_version = "HTTP/1.1"      # keep-alive: the page's frame requests reuse one connection

    def log_message(self, fmt, *args):   # one line per request would bury the console
        pass

    def _send(self, code, body, ctype="application/json", extra=()):
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for k, v in extra:
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            try:
                self.wfile.write(body)
            except (BrokenPipeError, ConnectionResetError):
                # the page went away mid-frame (closed, reloaded): nothing to tell anyone
                self.close_connection = True

    def _json(self, code, obj):
        self._send(code, json.dumps(obj).encode())

    def _error(self, code, msg):
        self._json(code, {"ok": False, "error": msg})

    def do_GET(self):
        app = self.server.app
        url = urlsplit(self.path)
        path = url.path
        try:
            if path in ("/", "/index.html"):
                body, ctype = self.server.static["index.html"]
                return self._send(200, body, ctype)
            if path.startswith("/static/"):
                f = self.server.static.get(path[len("/static/"):])
                if f is None:
                    return self._error(404, f"no such file {path}")
                return self._send(200, *f)
            if path == "/info":
                return self._json(200, app.info())
            if path == "/status":
                return self._json(200, app.status())
            if path == "/frame":
                q = parse_frame_query(url.query, app.info()["colorings"],
                                      app.info().get("n_frames") if app.info()["mode"] == "playback" else None)
                data = (app.frame(q["color"], q["have"], q["frame"]) if app.info()["mode"] == "playback"
                        else app.frame(q["color"], q["have"]))
                if data is None:
                    return self._send(204, b"")
                return self._send(200, data, "application/octet-stream")
        except ProtocolError as e:
            return self._error(400, str(e))
        return self._error(404, f"no such page {path}")

    def do_POST(self):
        path = urlsplit(self.path).path
        if path != "/control":
            return self._error(404, f"no such endpoint {path} (commands go to POST /control)")
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            return self._error(411, "control message needs a Content-Length")
        if not 0 <= length <= MAX_BODY:
            self.close_connection = True   # the body is not read: the connection cannot be reused
            return self._error(413, f"control message of {length} bytes is too long (at most {MAX_BODY})")
        body = self.rfile.read(length)
        try:
            cmd = parse_control(body)
        except ProtocolError as e:
            self.server.say(f"particlesim view: refused a control message: {e}")
            return self._error(400, str(e))
        code, reply = self.server.app.control(cmd)
        if not reply.get("ok"):
            self.server.say(f"particlesim view: {reply.get('error')}")
        self._json(code, reply)
        if cmd.name == "quit":
            self.server.quit_replied.set()


class ViewerServer(ThreadingHTTPServer):
    """The server of ``app`` on ``host:port`` (port 0: a free one; :attr:`url` says which)."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, app, host="127.0.0.1", port=0, log=None):
        self.app = app
        self.static = _static_files()
        self.say = log or (lambda line: print(line, flush=True))
        self.quit_replied = threading.Event()
        super().__init__((host, int(port)), _Handler)
        self._thread = None

    @property
    def url(self):
        host, port = self.server_address[:2]
        shown = "localhost" if host in ("127.0.0.1", "::1") else ("127.0.0.1" if host in ("0.0.0.0", "") else host)
        return f"http://{shown}:{port}/"

    def start(self):
        """Serve in a background thread (the run keeps the main thread)."""
        self._thread = threading.Thread(target=self.serve_forever, name="particlesim-viewer", daemon=True)
        self._thread.start()
        return self

    def stop(self):
        """Stop serving, after the reply to a ``quit`` has gone out (up to 2 s)."""
        if self.app.quit_event.is_set():
            self.quit_replied.wait(2.0)
        self.shutdown()
        self.server_close()
