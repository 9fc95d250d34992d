"""The view's HTTP server, in its own process (``python -m magman.view.server``).

It serves the static page, streams snapshots to every client over
Server-Sent Events (``GET /events``: one ``layout`` event, then the newest
snapshot whenever one arrives — a slow client skips to the newest, never
queues), serves a whole recording for replay (``GET /recording``), and passes
the page's controls back to the loop (``POST /control`` with JSON
``{"action": "all_off" | "drive" | "stop" | "scenario", "name": ...}``).

The loop talks to it over two loopback UDP sockets: snapshots in (one JSON
datagram each, sent without blocking by :class:`magman.view.ViewPublisher`),
controls out.  Datagrams keep the loop free of locks and pipes that could
block it; a lost snapshot is simply not shown.  The process ends when its
parent does (it polls the parent's pid), so nothing is left running.

The standard library's threading HTTP server is enough for a handful of
clients on loopback and adds no dependency; Server-Sent Events need no
client library in the page (``EventSource`` is built into browsers).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

STATIC = Path(__file__).parent / "static"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png"}
MAX_DATAGRAM = 65507


class _State:
    """What the server holds: the layout, the newest snapshot, a recording."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.layout: bytes = b'{"type": "layout", "mode": "waiting"}'
        self.snapshot: bytes | None = None
        self.version = 0
        self.recording: bytes | None = None
        self.clients = 0
        self.sent = 0
        self.controls_out: socket.socket | None = None
        self.controls_addr: tuple[str, int] | None = None

    def put(self, data: bytes) -> None:
        kind = data[:40]
        with self.cond:
            if b'"layout"' in kind:
                self.layout = data
            else:
                self.snapshot = data
            self.version += 1
            self.cond.notify_all()


def _handler(state: _State) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, fmt: str, *args: Any) -> None:  # quiet
            return None

        def _send(self, code: int, body: bytes, ctype: str) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:  # noqa: N802 - http.server API
            path = self.path.split("?", 1)[0]
            if path == "/events":
                return self._events()
            if path == "/recording":
                if state.recording is None:
                    return self._send(404, b"no recording", "text/plain")
                return self._send(200, state.recording, "application/json")
            if path == "/status":
                body = json.dumps({"clients": state.clients, "sent": state.sent,
                                   "version": state.version}).encode()
                return self._send(200, body, "application/json")
            name = "index.html" if path in ("/", "/index.html") else path.lstrip("/")
            f = (STATIC / name).resolve()
            if STATIC.resolve() not in f.parents or not f.is_file():
                return self._send(404, b"not found", "text/plain")
            self._send(200, f.read_bytes(), _TYPES.get(f.suffix, "application/octet-stream"))

        def _events(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            with state.cond:
                state.clients += 1
            seen_layout = None
            seen = -1
            try:
                while True:
                    with state.cond:
                        if state.version == seen:
                            state.cond.wait(timeout=1.0)
                        layout, snap, version = state.layout, state.snapshot, state.version
                    if version == seen:
                        self.wfile.write(b": ping\n\n")  # finds a client that has gone
                        self.wfile.flush()
                        continue
                    seen = version
                    if layout != seen_layout:
                        self.wfile.write(b"event: layout\ndata: " + layout + b"\n\n")
                        seen_layout = layout
                    if snap is not None:
                        self.wfile.write(b"data: " + snap + b"\n\n")
                        state.sent += 1
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError, TimeoutError, OSError):
                pass
            finally:
                with state.cond:
                    state.clients -= 1

        def do_POST(self) -> None:  # noqa: N802 - http.server API
            if self.path != "/control":
                return self._send(404, b"not found", "text/plain")
            n = int(self.headers.get("Content-Length") or 0)
            body = self.rfile.read(min(n, 4096))
            try:
                msg = json.loads(body)
                if not isinstance(msg, dict) or not isinstance(msg.get("action"), str):
                    raise ValueError
            except ValueError:
                return self._send(400, b'{"error": "expected {\\"action\\": ...}"}',
                                  "application/json")
            # Reply before passing the action on: a "stop" ends the run, and the run's end
            # ends this process, which could otherwise close the connection unanswered.
            self._send(200, b'{"ok": true}', "application/json")
            if state.controls_out is not None and state.controls_addr is not None:
                state.controls_out.sendto(json.dumps(msg).encode()[:1024], state.controls_addr)

    return Handler


def _feed(state: _State, sock: socket.socket) -> None:
    while True:
        try:
            data = sock.recv(MAX_DATAGRAM)
        except OSError:
            return
        if data:
            state.put(data)


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(0)
        time.sleep(0.5)


def serve(port: int, feed_port: int, controls_port: int, recording: str | None,
          parent: int, host: str = "127.0.0.1") -> int:
    """Run the server until the parent process ends (the body of the child process)."""
    state = _State()
    try:
        httpd = ThreadingHTTPServer((host, port), _handler(state))
    except OSError as exc:
        print(f"error: --view {port}: cannot listen on {host}:{port} ({exc.strerror})",
              flush=True)
        return 2
    httpd.daemon_threads = True
    feed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    feed.bind((host, feed_port))
    state.controls_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    state.controls_addr = (host, controls_port) if controls_port else None
    if recording:
        state.recording = Path(recording).read_bytes()
        state.layout = json.dumps(json.loads(state.recording)["layout"]).encode()
    threading.Thread(target=_feed, args=(state, feed), daemon=True).start()
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    print(f"ready {httpd.server_address[1]} {feed.getsockname()[1]}", flush=True)
    httpd.serve_forever(poll_interval=0.25)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the child process."""
    ap = argparse.ArgumentParser(prog="magman.view.server")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--feed-port", type=int, default=0)
    ap.add_argument("--controls-port", type=int, default=0)
    ap.add_argument("--recording", default=None)
    ap.add_argument("--parent", type=int, required=True)
    a = ap.parse_args(argv)
    return serve(a.port, a.feed_port, a.controls_port, a.recording, a.parent)


class ViewServer:
    """Start and own the server process; the loop's side of the two sockets.

    Parameters
    ----------
    port : int
        TCP port of the page on 127.0.0.1 (0: any free port).
    recording : str, optional
        A JSON file to serve at ``/recording`` (replay).
    timeout_s : float
        How long to wait for the server to start.

    Raises
    ------
    ValueError
        The port cannot be listened on (in use, privileged): one line naming it.
    """

    def __init__(self, port: int, recording: str | None = None, timeout_s: float = 10.0) -> None:
        import subprocess

        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"--view must be a TCP port in 0..65535, got {port!r}")
        self.controls = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.controls.bind(("127.0.0.1", 0))
        self.controls.setblocking(False)
        cmd = [sys.executable, "-m", "magman.view", "--port", str(port),
               "--controls-port", str(self.controls.getsockname()[1]),
               "--parent", str(os.getpid())]
        if recording:
            cmd += ["--recording", str(recording)]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parents[2]),
                                             env.get("PYTHONPATH", "")])
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                     env=env, text=True)
        line = self._first_line(timeout_s)
        if not line.startswith("ready "):
            self.proc.wait(timeout=5)
            self.controls.close()
            raise ValueError(line.removeprefix("error: ").strip() or
                             f"--view {port}: the view server did not start")
        _, http_port, feed_port = line.split()
        self.port = int(http_port)
        self.feed_addr = ("127.0.0.1", int(feed_port))
        self.feed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.feed.setblocking(False)
        self.dropped = 0

    def _first_line(self, timeout_s: float) -> str:
        import selectors

        sel = selectors.DefaultSelector()
        assert self.proc.stdout is not None
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            self.proc.kill()
            return "error: the view server did not start in time"
        return self.proc.stdout.readline()

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://127.0.0.1:{self.port}/"

    def send(self, data: bytes) -> bool:
        """Hand one JSON datagram to the server without blocking; False if dropped."""
        if len(data) > MAX_DATAGRAM:
            self.dropped += 1
            return False
        try:
            self.feed.sendto(data, self.feed_addr)
            return True
        except (BlockingIOError, OSError):
            self.dropped += 1
            return False

    def controls_received(self) -> list[dict[str, Any]]:
        """Control messages from the page since the last call (never blocks)."""
        out = []
        while True:
            try:
                data = self.controls.recv(2048)
            except (BlockingIOError, OSError):
                return out
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            if isinstance(msg, dict):
                out.append(msg)

    def close(self) -> None:
        """Stop the server process."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=3)
            except Exception:  # noqa: BLE001 - last resort
                self.proc.kill()
        for s in (self.feed, self.controls):
            s.close()

    def __enter__(self) -> ViewServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


if __name__ == "__main__":  # pragma: no cover - the child process
    sys.exit(main())
