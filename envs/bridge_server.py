"""The bridge's XML-RPC server: HTTP, authentication, limits and dispatch in front of a cell (`SimCell`).

What a request passes, in order, before the cell sees it (each refusal is counted in `stats`):

1. HTTP: POST to / or /RPC2 only (other verbs: 501); the token header, when the server has a token
   (403, constant-time compare); no Content-Encoding (415: no gzip bombs); a Content-Length (411: no
   chunked bodies) of at most `max_body_bytes` (413, the body is never read); the body within the socket
   timeout (slow senders are dropped). At most `max_connections` connections at a time.
2. XML: parsed by defusedxml's expat (no DTD, entities, external references: no XML bombs).
3. Method: one of the four names, exactly (no dotted names, no `system.*` introspection, no objects).
4. Control: the first connection to make a call controls the cell until it closes or stays silent for
   `read_timeout_s`; calls on any other connection get a FAULT_BUSY naming the controller.
5. The cell validates parameters and state (`SimCell`); a refusal is a fault and moves nothing.

Calls run one at a time on one cell thread; a call that overruns its time limit is answered with
FAULT_TIMEOUT at the limit, and the cell holds its pose (no actions) from its end until the next trajectory. Faults carry a reason, never a traceback (that goes to the server log).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hmac
import ipaddress
import itertools
import logging
import queue
import threading
import time
import xmlrpc.client
from collections import Counter
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from peginsert.envs.bridge_protocol import (
    FAULT_BAD_REQUEST,
    FAULT_BUSY,
    FAULT_INTERNAL,
    FAULT_REJECTED,
    FAULT_TIMEOUT,
    METHODS,
    TOKEN_HEADER,
    CommandRejected,
    ProtocolError,
    safe_loads,
)

log = logging.getLogger(__name__)
DRAIN_BYTES = 1 << 20


@dataclasses.dataclass(frozen=True)
class ServerLimits:
    max_body_bytes: int = 64 << 10  # the largest valid request (a trajectory + the sim rng state) is ~5 KiB
    read_timeout_s: float = 30.0  # per request read, and the idle time after which control is released
    cell_wait_s: float = 2.0  # how long a call waits for the cell to finish the previous one
    max_connections: int = 8
    call_limits_s: tuple[tuple[str, float], ...] = (("execute_trajectory", 10.0), ("execute_action", 5.0),
                                                   ("get_observation", 5.0), ("command_gripper", 5.0))


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive: one connection per controlling client
    # Headers and body leave in one write (flushed after each request), and without Nagle's delay: the
    # headers alone in a first segment would wait ~40 ms on the peer's delayed ACK.
    wbufsize = 1 << 16
    disable_nagle_algorithm = True
    server_version = "peginsert-bridge"
    sys_version = ""

    def setup(self) -> None:
        self.timeout = self.server.limits.read_timeout_s  # socket timeout: slow or idle senders are dropped
        self.connection_id = next(self.server.connection_ids)
        super().setup()

    def finish(self) -> None:
        try:
            super().finish()
        finally:
            self.server.release(self.connection_id)

    def log_message(self, format, *args) -> None:  # noqa: A002 (the base class' name)
        log.debug("%s %s", self.address_string(), format % args)

    def _refuse(self, status: int, reason: str) -> None:
        """An HTTP refusal; the connection is closed after it. A body of at most DRAIN_BYTES is read and
        dropped first (closing with unread bytes makes the kernel reset the connection, and the client
        might never see the status); a larger one is left unread."""
        self.server.count(f"http_{status}")
        try:
            declared = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            declared = 0
        if 0 < declared <= DRAIN_BYTES and "Transfer-Encoding" not in self.headers:
            with contextlib.suppress(OSError):
                self.rfile.read(declared)
        body = f"{status} {reason}\n".encode()
        self.send_response(status, reason)
        self.send_header("Content-Type", "text/plain")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(body)
        self.close_connection = True

    def do_POST(self) -> None:  # noqa: N802 (http.server's name)
        server, headers = self.server, self.headers
        if self.path not in ("/", "/RPC2"):
            return self._refuse(404, "only / and /RPC2 serve XML-RPC")
        if server.token is not None and not hmac.compare_digest(
                headers.get(TOKEN_HEADER, "").encode(), server.token.encode()):
            return self._refuse(403, f"missing or wrong {TOKEN_HEADER}")
        if (headers.get("Content-Encoding") or "identity").strip().lower() != "identity":
            return self._refuse(415, "compressed request bodies are refused")
        if "Transfer-Encoding" in headers:
            return self._refuse(411, "send a Content-Length, not a Transfer-Encoding")
        try:
            length = int(headers.get("Content-Length", ""))
        except ValueError:
            return self._refuse(411, "a numeric Content-Length is required")
        if not 0 < length <= server.limits.max_body_bytes:
            return self._refuse(413, f"the body must be 1 to {server.limits.max_body_bytes} bytes, got {length}")
        body = self.rfile.read(length)
        if len(body) != length:  # the peer went away or timed out mid-body
            server.count("truncated_body")
            self.close_connection = True
            return None
        reply = server.dispatch(body, self.connection_id, self.address_string())
        self.send_response(200)
        self.send_header("Content-Type", "text/xml")
        self.send_header("Content-Length", str(len(reply)))
        self.end_headers()
        self.wfile.write(reply)
        return None


class BridgeServer(ThreadingHTTPServer):
    """Serves `cell` (an object with `call(method, params)`, `hold()`) on host:port (port 0: any free one)."""

    daemon_threads = True

    def __init__(self, cell, host: str = "127.0.0.1", port: int = 8765, token: str | None = None,
                 limits: ServerLimits = ServerLimits()):
        if not is_loopback(host) and not token:
            raise ValueError(f"binding {host!r} exposes the cell beyond this machine: give a token too")
        if token is not None and (len(token) < 16 or any(c in token for c in "\r\n")):
            raise ValueError("the token must have at least 16 characters and no line breaks")
        self.cell, self.token, self.limits = cell, token, limits
        self.connection_ids = itertools.count(1)
        self.stats: Counter = Counter()
        self._stats_lock = threading.Lock()
        self._control_lock = threading.Lock()
        self._owner: tuple[int, str, float] | None = None  # (connection id, peer, since)
        self._cell_lock = threading.Lock()
        self._active = 0
        self._call_limits = dict(limits.call_limits_s)
        self._jobs: queue.Queue = queue.Queue()
        super().__init__((host, port), _Handler)
        self._cell_thread = threading.Thread(target=self._run_cell, name="bridge-cell", daemon=True)
        self._cell_thread.start()

    @property
    def address(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}"

    def count(self, what: str) -> None:
        with self._stats_lock:
            self.stats[what] += 1

    # --- connections -------------------------------------------------------------------------------
    def process_request(self, request, client_address) -> None:
        with self._stats_lock:
            full = self._active >= self.limits.max_connections
            if not full:
                self._active += 1
        if full:
            self.count("connection_refused")
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            with self._stats_lock:
                self._active -= 1

    def release(self, connection_id: int) -> None:
        with self._control_lock:
            if self._owner is not None and self._owner[0] == connection_id:
                self._owner = None

    # --- dispatch ----------------------------------------------------------------------------------
    def _fault(self, code: int, message: str, kind: str) -> bytes:
        self.count(kind)
        return xmlrpc.client.dumps(xmlrpc.client.Fault(code, message), methodresponse=True).encode()

    def dispatch(self, body: bytes, connection_id: int, peer: str) -> bytes:
        try:
            params, method = safe_loads(body)
        except Exception as err:  # expat errors, defusedxml's refusals, unmarshalling errors: all the client's
            return self._fault(FAULT_BAD_REQUEST, f"malformed XML-RPC request ({type(err).__name__}: "
                                                  f"{str(err)[:120]})", "malformed")
        if not isinstance(method, str) or method not in METHODS:
            return self._fault(FAULT_BAD_REQUEST, f"unknown method {method!r:.60}; the cell offers {list(METHODS)}",
                               "unknown_method")
        with self._control_lock:
            if self._owner is None:
                self._owner = (connection_id, peer, time.time())
            elif self._owner[0] != connection_id:
                since = time.strftime("%H:%M:%S", time.localtime(self._owner[2]))
                return self._fault(FAULT_BUSY, f"{method}: the cell is controlled by another client ({self._owner[1]}, "
                                               f"since {since}); one controlling client at a time", "busy")
        if not self._cell_lock.acquire(timeout=self.limits.cell_wait_s):
            return self._fault(FAULT_TIMEOUT, f"{method}: the cell is still busy after {self.limits.cell_wait_s} s",
                               "cell_busy")
        job = _Job(method, params)
        self._jobs.put(job)  # the cell thread runs it and then releases the cell lock
        limit = self._call_limits[method]
        if not job.done.wait(limit):
            job.overran = True  # the cell thread holds the cell once the call returns
            return self._fault(FAULT_TIMEOUT, f"{method} is still running after its {limit} s limit; the cell "
                                              f"holds its pose until the next trajectory", "overran")
        err = job.error
        if isinstance(err, CommandRejected):
            return self._fault(FAULT_REJECTED, f"{method} rejected, nothing moved: {err}", "rejected")
        if isinstance(err, ProtocolError):
            return self._fault(FAULT_BAD_REQUEST, f"{err} (nothing moved)", "bad_params")
        if err is not None:
            return self._fault(FAULT_INTERNAL, f"{method} failed inside the cell ({type(err).__name__}); the "
                                               f"cell holds its pose until the next trajectory", "internal")
        try:
            reply = xmlrpc.client.dumps((job.result,), methodresponse=True, allow_none=False)
        except (TypeError, OverflowError) as err:
            log.exception("%s: the reply does not marshal", method)
            return self._fault(FAULT_INTERNAL, f"{method}: the reply could not be encoded ({err})", "internal")
        self.count(f"ok_{method}")
        return reply.encode()

    # --- the cell thread ---------------------------------------------------------------------------
    def _run_cell(self) -> None:
        """Runs every call on one thread (the cell's GL context is bound to the thread that first renders),
        so that a handler can give up waiting on a call that overruns its limit."""
        while (job := self._jobs.get()) is not None or self._close_cell():
            try:
                job.result = self.cell.call(job.method, job.params)
            except CommandRejected as err:
                job.error = err
                self.cell.counts["rejected"] += 1
            except ProtocolError as err:
                job.error = err
            except Exception as err:
                log.exception("%s failed inside the cell", job.method)
                job.error = err
                self.cell.hold()
            finally:
                job.done.set()
                if job.overran:
                    self.cell.hold()
                self._cell_lock.release()

    def _close_cell(self) -> bool:
        """On the cell thread, at shutdown: free what the cell holds there (its GL context). False: stop."""
        close = getattr(self.cell, "close", None)
        if close is not None:
            close()
        return False

    def server_close(self) -> None:
        self._jobs.put(None)
        self._cell_thread.join(timeout=5.0)
        super().server_close()


class _Job:
    def __init__(self, method: str, params: tuple):
        self.method, self.params = method, params
        self.result, self.error, self.overran = None, None, False
        self.done = threading.Event()
