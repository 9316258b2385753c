"""The native ``rerun`` binary bundled with the wheel: where it is, a private home for it, the
web viewer it serves, and the URLs of viewers to stream to.

Serving the web viewer (``WebViewer``) starts the binary bound to 127.0.0.1 (``--serve-web
--bind 127.0.0.1``) with a web port and a gRPC port; a recording streams to its gRPC proxy
(``grpc_url``) and a browser opens ``web_url``; :meth:`WebViewer.url_for` is the same viewer
page opening another source (an http URL of an .rrd file, :mod:`hamron.recording.review`). The process is stopped by its PID on ``stop()``,
or when the ``WebViewer`` is garbage-collected or the interpreter exits.

What rerun 0.41 does with an unreachable gRPC URL: ``set_sinks`` blocks ~5 s, ``flush`` raises
``RuntimeError: gRPC has been unable to connect for Ns``, ``disconnect`` waits 5 s then drops the
messages. Hence :func:`check_grpc_url` probes a URL with a TCP connect first and fails at once.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import socket
import subprocess
import tempfile
import time
import weakref
from pathlib import Path
from urllib.parse import quote, urlparse

from hamron.ports import LOOPBACK, free_port, listening, port_free

GRPC_SCHEMES = {"rerun": 443, "rerun+http": 80, "rerun+https": 443}  # scheme -> default port
SERVER_START_S = 20.0  # s to wait for the web viewer server to listen
START_ATTEMPTS = 3  # starts of the server on ports picked here before giving up


def rerun_cli() -> Path:
    """The native ``rerun`` binary bundled with the wheel (``rerun_cli/rerun``)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the rerun_cli package (part of rerun-sdk) is not installed")
    exe = Path(next(iter(spec.submodule_search_locations))) / "rerun"
    if not exe.is_file():
        raise RuntimeError(f"native rerun binary not found at {exe}")
    return exe


class CliHome:
    """A private config/data home for the native binary, analytics disabled (nothing in ~).

    ``env`` is the environment to run the binary with; ``cleanup()`` (or leaving a ``with``
    block) removes the folder.
    """

    def __init__(self):
        exe = rerun_cli()  # before making the folder: a missing binary leaves nothing behind
        self.dir = Path(tempfile.mkdtemp(prefix="hamron-rerun-"))
        self.env = dict(os.environ)
        for var, sub in (("XDG_CONFIG_HOME", "config"), ("XDG_DATA_HOME", "data"), ("XDG_CACHE_HOME", "cache")):
            self.env[var] = str(self.dir / sub)
        subprocess.run(
            [str(exe), "analytics", "disable"], env=self.env, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60, check=False,
        )  # fmt: skip

    def cleanup(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> CliHome:
        return self

    def __exit__(self, *exc) -> None:
        self.cleanup()


def stop_process(proc: subprocess.Popen) -> None:
    """Terminate ``proc`` (kill it if it has not exited 5 s later) and reap it."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


class WebViewer:
    """The native binary serving the web viewer and its gRPC proxy on 127.0.0.1 (see the module
    docstring). ``web_port``, ``grpc_port``: 0 picks free ones (tried up to ``START_ATTEMPTS``
    times); a busy one given raises RuntimeError, as does a server that does not start."""

    def __init__(self, web_port: int = 0, grpc_port: int = 0):
        # Ports picked here were free a moment ago; another process may take one before the
        # server binds it, so a failed start on picked ports is tried again on fresh ones.
        attempts = START_ATTEMPTS if not (web_port and grpc_port) else 1
        for attempt in range(attempts):
            web = web_port or free_port()
            grpc = grpc_port or free_port()
            while grpc == web and not grpc_port:
                grpc = free_port()
            try:
                self._start(web, grpc)
                return
            except RuntimeError:
                if attempt == attempts - 1:
                    raise

    def _start(self, web_port: int, grpc_port: int) -> None:
        for p in (web_port, grpc_port):
            if not port_free(p):
                raise RuntimeError(f"port {p} on {LOOPBACK} is in use: pick other web_port/grpc_port (0 = any free)")
        self.home = CliHome()
        self.web_port, self.grpc_port = web_port, grpc_port
        self.origin = f"http://{LOOPBACK}:{web_port}"  # where the viewer page is served from
        self.grpc_url = f"rerun+http://{LOOPBACK}:{grpc_port}/proxy"
        self.web_url = self.url_for(self.grpc_url)
        self._log_path = self.home.dir / "viewer.log"
        cmd = [
            str(rerun_cli()), "--serve-web", "--bind", LOOPBACK, "--web-viewer-port", str(web_port),
            "--port", str(grpc_port), "--server-memory-limit", "1GiB",
        ]  # fmt: skip
        try:
            with open(self._log_path, "wb") as out:  # the child keeps its own handle
                self.process = subprocess.Popen(cmd, env=self.home.env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
        except BaseException:
            self.home.cleanup()
            raise
        self._finalizer = weakref.finalize(self, stop_process, self.process)  # even without stop()
        deadline = time.monotonic() + SERVER_START_S
        while not (listening(LOOPBACK, web_port) and listening(LOOPBACK, grpc_port)):
            if self.process.poll() is not None or time.monotonic() > deadline:
                out = self._log_path.read_text(errors="replace")[-2000:]
                self.stop()
                raise RuntimeError(f"the rerun web viewer server did not start ({' '.join(cmd)}):\n{out}")
            time.sleep(0.05)

    def url_for(self, source: str) -> str:
        """The viewer page opening ``source`` (a gRPC proxy URL, or an http URL of an .rrd file)."""
        return f"{self.origin}/?url={quote(source, safe='')}"

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def stop(self) -> None:
        """Stop the server and remove its home. Idempotent."""
        self._finalizer.detach()
        stop_process(self.process)
        self.home.cleanup()


def check_grpc_url(url: str, timeout: float = 2.0) -> None:
    """Raise ValueError for a malformed viewer URL, ConnectionError when nothing listens there."""
    u = urlparse(url)
    if u.scheme not in GRPC_SCHEMES or not u.hostname or u.path.rstrip("/") != "/proxy":
        raise ValueError(f"bad viewer URL {url!r}: expected rerun+http://HOST:PORT/proxy (or rerun://, rerun+https://)")
    port = u.port or GRPC_SCHEMES[u.scheme]
    try:
        socket.create_connection((u.hostname, port), timeout=timeout).close()
    except OSError as err:
        raise ConnectionError(
            f"no Rerun viewer/server listening at {url} ({err}); start one first, e.g. `rerun --port {port}`"
        ) from err
