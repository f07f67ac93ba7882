"""A local HTTP file server for the download tests (127.0.0.1 only, free port, background thread).

It stands in for raw.githubusercontent.com: ``serve(folder)`` serves ``folder`` with HTTP Range
support and can inject faults, counted over all GET requests in arrival order:

- ``fail_first=K``: answer the first K requests with ``fail_status`` (503 by default),
- ``cut_first=K``: send only ``cut_after`` bytes of the next K bodies, then close the connection,
- ``delay_first=K``: sleep ``delay_s`` before answering the next K requests (to trigger timeouts),
- ``ignore_range=True``: always answer 200 with the whole file,
- ``html_first=K``: answer the first K requests 200 with an HTML page (a login or error page), sent as
  ``html_type`` (text/html by default).

Files carry a strong ``ETag`` (``etag(path)``) and a Range request with a non-matching ``If-Range``
gets the whole file (200), as RFC 9110 says.

Every request is logged (path, Range header, status, body bytes sent) in ``server.requests``.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest


@dataclass
class Faults:
    fail_first: int = 0
    fail_status: int = 503
    cut_first: int = 0
    cut_after: int = 1000
    delay_first: int = 0
    delay_s: float = 0.0
    ignore_range: bool = False
    html_first: int = 0
    html_type: str = "text/html; charset=utf-8"  # a mirror may send its page as text/plain


@dataclass
class Request:
    path: str
    range: str | None
    status: int = 0
    sent: int = 0  # body bytes written


@dataclass
class Server:
    root: Path
    url: str
    faults: Faults
    requests: list[Request] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def gets(self, suffix: str = "") -> list[Request]:
        with self.lock:
            return [r for r in self.requests if r.path.endswith(suffix)]


def _handler(server: Server):
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.0"  # one request per connection: a cut body ends with the connection

        def log_message(self, *args):  # keep the test output clean
            pass

        def do_GET(self):
            rel = urllib.parse.unquote(urllib.parse.urlsplit(self.path).path).lstrip("/")
            req = Request(rel, self.headers.get("Range"))
            with server.lock:
                n = len(server.requests)
                server.requests.append(req)
            f = server.faults
            if n < f.delay_first:
                time.sleep(f.delay_s)
            if n < f.fail_first:
                return self._reply(req, f.fail_status, b"injected failure\n")
            if n < f.html_first:
                return self._reply(
                    req,
                    200,
                    b"<!DOCTYPE html><html><body>Please log in</body></html>\n",
                    {"Content-Type": f.html_type},
                )
            path = (server.root / rel).resolve()
            if server.root not in path.parents or not path.is_file():
                return self._reply(req, 404, b"not found\n")
            data = path.read_bytes()
            start, status, headers = 0, 200, {"ETag": etag(path)}
            m = re.fullmatch(r"bytes=(\d+)-(\d*)", req.range or "")
            if_range = self.headers.get("If-Range")
            if m and not f.ignore_range and if_range in (None, etag(path)):
                start = int(m.group(1))
                end = int(m.group(2)) + 1 if m.group(2) else len(data)
                if start >= len(data):
                    return self._reply(req, 416, b"", {"Content-Range": f"bytes */{len(data)}"})
                data, status = data[start:end], 206
                headers["Content-Range"] = f"bytes {start}-{start + len(data) - 1}/{path.stat().st_size}"
            cut = f.cut_after if n - f.fail_first < f.cut_first and n >= f.fail_first else None
            self._reply(req, status, data, headers, cut)

        def _reply(self, req, status, body, headers=None, cut=None):
            req.status = status
            self.send_response(status)
            headers = dict(headers or {})
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Content-Type", headers.pop("Content-Type", "application/octet-stream"))
            for k, v in headers.items():
                self.send_header(k, v)
            self.end_headers()
            try:
                out = body if cut is None else body[:cut]
                self.wfile.write(out)
                req.sent = len(out)
            except (BrokenPipeError, ConnectionResetError):  # the client timed out and left
                pass

    return Handler


def etag(path: Path) -> str:
    """The strong validator the server sends for ``path`` (changes with its content)."""
    import hashlib

    return '"' + hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16] + '"'


class _Quiet(ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request, client_address):  # a client hanging up is expected here
        pass


@contextlib.contextmanager
def serve(root: str | Path, **faults) -> Iterator[Server]:
    """Serve ``root`` on http://127.0.0.1:<free port>/ while the block runs."""
    server = Server(Path(root).resolve(), "", Faults(**faults))
    httpd = _Quiet(("127.0.0.1", 0), _handler(server))
    server.url = f"http://127.0.0.1:{httpd.server_address[1]}"
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(5)


def free_port() -> int:
    """A port nothing listens on (connecting to it is refused)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def server_process(
    cmd: list[str], health_url: str, log: Path, what: str, timeout_s: float, **popen_kwargs
) -> Iterator[subprocess.Popen]:
    """Start ``cmd`` (a server, own session, output to ``log``), wait until ``health_url`` answers 200,
    fail the test with the log's tail if it exits or is not up within ``timeout_s``; always stopped
    (SIGTERM to its process group, then SIGKILL) at the end."""
    with open(log, "wb") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, start_new_session=True, **popen_kwargs)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                pytest.fail(f"{what} exited ({proc.returncode}):\n{log.read_text()[-3000:]}")
            try:
                with urllib.request.urlopen(health_url, timeout=2) as r:
                    if r.status == 200:
                        break
            except (urllib.error.URLError, OSError):
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"{what} not up after {timeout_s:g} s:\n{log.read_text()[-3000:]}")
            time.sleep(0.5)
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)


@pytest.fixture
def no_proxy(monkeypatch):
    """urllib honours *_proxy variables: a CI proxy must not intercept requests to 127.0.0.1."""
    for var in ("http_proxy", "https_proxy", "all_proxy", "HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
