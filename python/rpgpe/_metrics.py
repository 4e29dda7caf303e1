"""The Python worker's Prometheus metrics (`python -m rpgpe.worker --metrics-listen`).

The C++ worker's names and meaning (docs/observability.md): rpgpe_worker_chunks_total{outcome},
rpgpe_worker_rollouts_total, rpgpe_worker_sessions_total, rpgpe_worker_connected, served as
`GET /metrics` in the text exposition format 0.0.4 on an HTTP/1.1 listener of its own. The same
listen rule as the C++ daemons' plaintext listeners: loopback only unless --insecure; with a
bearer token, a scrape needs `Authorization: Bearer TOKEN` (else 401). (No TLS here: beyond
loopback, put it behind a proxy or use the C++ worker.)
"""

from __future__ import annotations

import hmac
import http.server
import threading
from typing import Optional


class WorkerMetrics:
    """Counters the worker updates (thread-safe) and their exposition."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.chunks_ok = 0
        self.chunks_error = 0
        self.rollouts = 0
        self.sessions = 0
        self.connected = 0
        self.processes_replaced = 0

    def chunk(self, ok: bool, rollouts: int) -> None:
        with self._lock:
            if ok:
                self.chunks_ok += 1
                self.rollouts += rollouts
            else:
                self.chunks_error += 1

    def process_replaced(self) -> None:
        with self._lock:
            self.processes_replaced += 1

    def session(self, connected: bool) -> None:
        with self._lock:
            if connected:
                self.sessions += 1
            self.connected = 1 if connected else 0

    def exposition(self) -> str:
        with self._lock:
            return "".join([
                "# HELP rpgpe_worker_chunks_total Chunks evaluated and answered.\n",
                "# TYPE rpgpe_worker_chunks_total counter\n",
                f'rpgpe_worker_chunks_total{{outcome="ok"}} {self.chunks_ok}\n',
                f'rpgpe_worker_chunks_total{{outcome="error"}} {self.chunks_error}\n',
                "# HELP rpgpe_worker_rollouts_total Rollouts of the chunks answered successfully.\n",
                "# TYPE rpgpe_worker_rollouts_total counter\n",
                f"rpgpe_worker_rollouts_total {self.rollouts}\n",
                "# HELP rpgpe_worker_sessions_total Sessions the coordinator welcomed.\n",
                "# TYPE rpgpe_worker_sessions_total counter\n",
                f"rpgpe_worker_sessions_total {self.sessions}\n",
                "# HELP rpgpe_worker_connected 1 while a session is open and welcomed.\n",
                "# TYPE rpgpe_worker_connected gauge\n",
                f"rpgpe_worker_connected {self.connected}\n",
                "# HELP rpgpe_worker_rollout_processes_replaced_total Rollout processes that died "
                "(other than by the rollout budget's watchdog) and were replaced.\n",
                "# TYPE rpgpe_worker_rollout_processes_replaced_total counter\n",
                f"rpgpe_worker_rollout_processes_replaced_total {self.processes_replaced}\n",
            ])


def serve(metrics: WorkerMetrics, address: str, token: Optional[str] = None,
          insecure: bool = False) -> http.server.ThreadingHTTPServer:
    """Starts the /metrics listener on HOST:PORT (port 0: a free one) in a daemon thread;
    ValueError naming --metrics-listen for a bad or non-loopback address without `insecure`."""
    from rpgpe import client as _client

    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"--metrics-listen: must be HOST:PORT with a port in [0, 65535] "
                         f"(0: a free one), got '{address[:128]}'")
    if not insecure and not _client._is_loopback(address):
        raise ValueError(f"--metrics-listen: {address} is not a loopback address; this worker's "
                         "metrics listener has no TLS: pass --insecure to serve it there anyway")
    host = host.strip("[]")

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            if token is not None:
                given = self.headers.get("Authorization", "")
                if not hmac.compare_digest(given.encode(), f"Bearer {token}".encode()):
                    self._reply(401, "unauthorized\n")
                    return
            if self.path.split("?", 1)[0] != "/metrics":
                self._reply(404, "not found: only /metrics is served\n")
                return
            self._reply(200, metrics.exposition(), "text/plain; version=0.0.4")

        def _reply(self, code: int, body: str, content_type: str = "text/plain") -> None:
            data = body.encode()
            self.send_response(code)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, *args: object) -> None:  # scrapes are not logged
            pass

    server = http.server.ThreadingHTTPServer((host, int(port)), Handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="rpgpe-metrics", daemon=True).start()
    return server
