"""Reviewing recordings in the local Rerun web viewer: :class:`ViewerHub`, the one object a
sandbox server (or ``hamron-viz review``) holds for every viewer it shows.

How a file is opened (rerun 0.41, tried on this machine). The web viewer page loads an .rrd given
as an http URL (``http://127.0.0.1:W/?url=http%3A%2F%2F...%2Ftrain.rrd``) and applies the file's
blueprint, provided the file's server sends ``Access-Control-Allow-Origin`` for the viewer's
origin (the page and the file are on different ports; without it the viewer shows "Failed to
fetch"). So the hub runs one native viewer (:class:`~hamron.recording.viewer.WebViewer`: the
page and the gRPC proxy that live runs stream to) and one loopback HTTP server thread
(:class:`RecordingServer`) that serves each opened file under a random token. Opening a file
starts no process, the file is read from disk at every page load (a running run's
``train.rrd``, rewritten at each fold, shows its latest state on reload), and no server-side
memory limit drops old data. The other two ways work but were not chosen: ``rerun --serve-web
... FILE.rrd`` serves one file per process (its gRPC server holds the file in memory, up to
``--server-memory-limit``, dropping the oldest data beyond); pushing a file into the running
proxy (``send_chunks`` to a ``GrpcSink``) mixes it with the live runs and carries no blueprint
(blueprint chunks sent that way arrive as recording data).

Bounds: one rerun process per hub; at most ``max_files`` files registered (opening one more
forgets the oldest: its URL answers 404). Every process stops on :meth:`ViewerHub.close`, when
the hub is garbage-collected, or when the interpreter exits.
"""

from __future__ import annotations

import secrets
import shutil
import threading
import weakref
from collections import OrderedDict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import quote, unquote, urlparse

from hamron.ports import LOOPBACK
from hamron.recording.viewer import WebViewer

MAX_FILES = 32  # files a hub serves at once


def check_recording(path) -> Path:
    """``path`` as an absolute Path if it is an existing ``.rrd`` file; FileNotFoundError or
    ValueError (saying which) otherwise."""
    p = Path(path).expanduser()
    if p.suffix != ".rrd":
        raise ValueError(f"path: {p} is not a Rerun recording (expected a .rrd file)")
    if not p.exists():
        raise FileNotFoundError(f"path: {p} does not exist")
    if not p.is_file():
        raise ValueError(f"path: {p} is not a file")
    return p.resolve()


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format, *args) -> None:  # quiet: a viewer page fetches on every load
        pass

    def do_HEAD(self) -> None:
        self._serve(body=False)

    def do_GET(self) -> None:
        self._serve(body=True)

    def _serve(self, body: bool) -> None:
        # Host check: a page from elsewhere that rebinds a DNS name to 127.0.0.1 gets nothing.
        if self.headers.get("Host") not in self.server.hosts:
            self.send_error(403, "unexpected Host header")
            return
        path = self.server.lookup(unquote(urlparse(self.path).path))
        if path is None:
            self.send_error(404, "no such recording (not opened, or forgotten)")
            return
        try:
            f = open(path, "rb")  # noqa: SIM115 (closed below, after streaming)
        except OSError:
            self.send_error(404, "recording not readable")
            return
        with f:
            size = f.seek(0, 2)
            f.seek(0)
            self.send_response(200)
            self.send_header("Content-Type", "application/octet-stream")
            self.send_header("Content-Length", str(size))
            self.send_header("Cache-Control", "no-store")
            self.send_header("Access-Control-Allow-Origin", self.server.allow_origin)
            self.end_headers()
            if body:
                try:
                    shutil.copyfileobj(f, self.wfile, 1 << 20)
                except (BrokenPipeError, ConnectionResetError):  # the page went away mid-file
                    pass


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, allow_origin: str):
        super().__init__((LOOPBACK, 0), _Handler)
        port = self.server_address[1]
        self.hosts = {f"{LOOPBACK}:{port}", f"localhost:{port}"}
        self.allow_origin = allow_origin
        self.files: OrderedDict[str, Path] = OrderedDict()  # URL path -> file
        self.lock = threading.Lock()

    def lookup(self, url_path: str) -> Path | None:
        with self.lock:
            return self.files.get(url_path)


def _shutdown(server: _Server, thread: threading.Thread) -> None:
    server.shutdown()
    server.server_close()
    thread.join(timeout=5)


class RecordingServer:
    """Serves registered .rrd files on 127.0.0.1 over HTTP, each under a random token, with CORS
    for ``allow_origin`` (the viewer page's origin). Runs in a daemon thread; :meth:`close` stops it."""

    def __init__(self, allow_origin: str, max_files: int = MAX_FILES):
        if max_files < 1:
            raise ValueError(f"max_files: must be >= 1, got {max_files}")
        self.max_files = int(max_files)
        self._server = _Server(allow_origin)
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(target=self._server.serve_forever, name="hamron-rrd-server", daemon=True)
        self._thread.start()
        self._finalizer = weakref.finalize(self, _shutdown, self._server, self._thread)

    @property
    def allow_origin(self) -> str:
        return self._server.allow_origin

    @allow_origin.setter
    def allow_origin(self, origin: str) -> None:
        self._server.allow_origin = origin

    def add(self, path: Path) -> str:
        """Serve ``path`` (an existing .rrd); its http URL. The same file keeps its URL."""
        path = check_recording(path)
        srv = self._server
        with srv.lock:
            for url_path, p in srv.files.items():
                if p == path:
                    srv.files.move_to_end(url_path)
                    break
            else:
                url_path = f"/rrd/{secrets.token_urlsafe(12)}/{path.name}"
                srv.files[url_path] = path
                while len(srv.files) > self.max_files:
                    srv.files.popitem(last=False)
        return f"http://{LOOPBACK}:{self.port}{quote(url_path)}"

    def close(self) -> None:
        """Stop serving. Idempotent."""
        self._finalizer()


class ViewerHub:
    """Every Rerun viewer a process shows: the live one runs stream to, and recordings opened
    for review (see the module docstring). Starts nothing until used; thread-safe.

    Args:
        web_port, grpc_port: the viewer's ports (0: free ones picked when it starts).
        max_files: recordings served at once (the oldest is forgotten beyond).
    """

    def __init__(self, web_port: int = 0, grpc_port: int = 0, max_files: int = MAX_FILES):
        for name, port in (("web_port", web_port), ("grpc_port", grpc_port)):
            if not 0 <= int(port) <= 65535:
                raise ValueError(f"{name}: expected 0 (any free port) or a port number, got {port}")
        if max_files < 1:
            raise ValueError(f"max_files: must be >= 1, got {max_files}")
        self.web_port, self.grpc_port, self.max_files = int(web_port), int(grpc_port), int(max_files)
        self._viewer: WebViewer | None = None
        self._files: RecordingServer | None = None
        self._lock = threading.Lock()

    def live(self) -> WebViewer:
        """The one live viewer (started on first use, started again if its process died):
        stream to ``.grpc_url``, open ``.web_url``."""
        with self._lock:
            return self._live()

    def open(self, path: Path) -> str:
        """Serve the recording ``path`` (an existing .rrd); the viewer URL to open in a browser."""
        path = check_recording(path)
        with self._lock:
            viewer = self._live()
            if self._files is None:
                self._files = RecordingServer(viewer.origin, self.max_files)
            self._files.allow_origin = viewer.origin
            return viewer.url_for(self._files.add(path))

    @property
    def processes(self) -> list:
        """The processes this hub runs now (``subprocess.Popen``; at most one)."""
        v = self._viewer
        return [v.process] if v is not None and v.running else []

    def close(self) -> None:
        """Stop the viewer process and the file server. Idempotent; the hub can be used again."""
        with self._lock:
            if self._files is not None:
                self._files.close()
                self._files = None
            if self._viewer is not None:
                self._viewer.stop()
                self._viewer = None

    def __enter__(self) -> ViewerHub:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _live(self) -> WebViewer:
        if self._viewer is not None and not self._viewer.running:
            self._viewer.stop()  # reaps it and removes its home
            self._viewer = None
        if self._viewer is None:
            self._viewer = WebViewer(self.web_port, self.grpc_port)
        return self._viewer
