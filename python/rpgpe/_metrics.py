"""The Python worker's Prometheus metrics (`python -m rpgpe.worker --metrics-listen`).

The C++ worker's names and meaning (docs/observability.md): rpgpe_worker_chunks_total{outcome},
rpgpe_worker_rollouts_total, rpgpe_worker_chunk_seconds (the same buckets: 1 ms x 2^k, 17 of
them), rpgpe_worker_sessions_total, rpgpe_worker_connected, plus its own
rpgpe_worker_rollout_processes_replaced_total, served as `GET /metrics` in the text exposition
format 0.0.4 on an HTTP/1.1 listener of its own. The C++ daemons' listen rule: loopback only,
unless TLS protects it (with --tls-cert and --tls-key it serves HTTPS, and under --mtls requires
a client certificate signed by --tls-ca) or --insecure is given; with a bearer token, a scrape
needs `Authorization: Bearer TOKEN` (else 401).
"""

from __future__ import annotations

import hmac
import http.server
import math
import ssl
import threading
from typing import Optional

# rpgpe_worker_chunk_seconds's upper bounds: Histogram::ExponentialBounds(0.001, 2, 17), as the
# C++ worker's (worker/worker_session.h).
CHUNK_SECONDS_BOUNDS = tuple(0.001 * 2.0 ** k for k in range(17))


def _format(value: float) -> str:
    """daemon/metrics.cc FormatValue: integers without exponent, else the shortest repr."""
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    if value == math.trunc(value) and abs(value) < 2.0 ** 53:
        return str(int(value))
    return repr(value)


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
        self._chunk_counts = [0] * (len(CHUNK_SECONDS_BOUNDS) + 1)  # per bucket, then +Inf
        self._chunk_sum = 0.0

    def chunk_seconds(self, seconds: float) -> None:
        """One chunk took `seconds` to evaluate (answered or not)."""
        if math.isnan(seconds):
            return
        k = next((i for i, b in enumerate(CHUNK_SECONDS_BOUNDS) if seconds <= b),
                 len(CHUNK_SECONDS_BOUNDS))
        with self._lock:
            self._chunk_counts[k] += 1
            self._chunk_sum += seconds

    def _histogram_lines(self) -> list:
        lines = ["# HELP rpgpe_worker_chunk_seconds Time to evaluate one chunk (its rollouts on "
                 "the rollout processes), answered or not.\n",
                 "# TYPE rpgpe_worker_chunk_seconds histogram\n"]
        cumulative = 0
        for bound, count in zip(CHUNK_SECONDS_BOUNDS + (math.inf,), self._chunk_counts):
            cumulative += count
            lines.append(f'rpgpe_worker_chunk_seconds_bucket{{le="{_format(bound)}"}} '
                         f"{cumulative}\n")
        lines.append(f"rpgpe_worker_chunk_seconds_sum {_format(self._chunk_sum)}\n")
        lines.append(f"rpgpe_worker_chunk_seconds_count {cumulative}\n")
        return lines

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
                *self._histogram_lines(),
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
          insecure: bool = False, tls_cert: Optional[str] = None, tls_key: Optional[str] = None,
          tls_ca: Optional[str] = None, mtls: bool = False) -> http.server.ThreadingHTTPServer:
    """Starts the /metrics listener on HOST:PORT (port 0: a free one) in a daemon thread:
    HTTPS with `tls_cert` and `tls_key` (PEM files), requiring a client certificate signed by
    `tls_ca` when `mtls`. ValueError naming the flag for a bad address, a non-loopback one
    without TLS or `insecure`, or TLS files that do not load."""
    from rpgpe import client as _client

    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"--metrics-listen: must be HOST:PORT with a port in [0, 65535] "
                         f"(0: a free one), got '{address[:128]}'")
    context = None
    if tls_cert or tls_key:
        if not (tls_cert and tls_key):
            raise ValueError("--metrics-listen over TLS needs both --tls-cert and --tls-key")
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        try:
            context.load_cert_chain(tls_cert, tls_key)
            if mtls:
                if not tls_ca:
                    raise ValueError("--mtls needs --tls-ca (the CA that signs client "
                                     "certificates)")
                context.load_verify_locations(cafile=tls_ca)
                context.verify_mode = ssl.CERT_REQUIRED
        except (OSError, ssl.SSLError) as e:
            raise ValueError(f"cannot serve --metrics-listen {address} over TLS: the certificate "
                             f"({tls_cert}), key ({tls_key}) or CA ({tls_ca}) does not load: "
                             f"{e}") from None
    elif mtls:
        raise ValueError("--mtls needs --tls-cert and --tls-key")
    if context is None and not insecure and not _client._is_loopback(address):
        raise ValueError(f"--metrics-listen: {address} is not a loopback address: serve it over "
                         "TLS (--tls-cert, --tls-key) or pass --insecure to serve it there in "
                         "plaintext")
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
    if context is not None:
        # The handshake happens on the first read, in the request's own thread: a slow
        # client does not hold up the others.
        server.socket = context.wrap_socket(server.socket, server_side=True,
                                            do_handshake_on_connect=False)
    threading.Thread(target=server.serve_forever, name="rpgpe-metrics", daemon=True).start()
    return server
