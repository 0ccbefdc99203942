"""XML-RPC client of the robot bridge: the transport only (the MDP over it is `bridge_backend`).

Python's `xmlrpc.client` with defusedxml's expat parser, no gzip in either direction, a cap on the reply
size, a socket timeout per call, the shared-secret token as an HTTP header, and errors that name the call:

- `BridgeConnectionError` (a `ConnectionError`): the cell cannot be reached or the connection was lost.
  A call is retried only when nothing can have been executed: the connection was refused (the request
  never left), or the call was `get_observation` (it moves nothing). A motion command whose reply was
  lost is never re-sent: whether it ran is unknown, and running it twice is worse.
- `BridgeFault`: the cell answered with a fault (`BridgeRejected`: the command was refused and nothing
  moved; `BridgeBusy`: another client controls the cell).
- `BridgeRefused`: an HTTP refusal (wrong token, oversized request).
"""

from __future__ import annotations

import http.client
import os
import time
import urllib.parse
import xmlrpc.client
from typing import Any

from peginsert.envs.bridge_protocol import (
    DEFAULT_ADDRESS,
    FAULT_BUSY,
    FAULT_REJECTED,
    METHODS,
    TOKEN_ENV_VAR,
    TOKEN_HEADER,
    safe_parser,
)

__all__ = ["BridgeBusy", "BridgeClient", "BridgeConnectionError", "BridgeError", "BridgeFault", "BridgeRefused",
           "BridgeRejected"]


class BridgeError(RuntimeError):
    """Any failure of a bridge call; `call` is the method's name."""

    def __init__(self, call: str, message: str):
        super().__init__(message)
        self.call = call


class BridgeConnectionError(BridgeError, ConnectionError):
    pass


class BridgeFault(BridgeError):
    def __init__(self, call: str, code: int, message: str):
        super().__init__(call, message)
        self.code = code


class BridgeRejected(BridgeFault):
    pass


class BridgeBusy(BridgeFault):
    pass


class BridgeRefused(BridgeError):
    def __init__(self, call: str, status: int, message: str):
        super().__init__(call, message)
        self.status = status


class _SafeTransport(xmlrpc.client.Transport):
    """Defused parsing, a reply-size cap, no compression, a socket timeout."""

    accept_gzip_encoding = False  # never ask for a compressed reply (a gzip bomb needs one)
    encode_threshold = None  # never compress requests

    def __init__(self, timeout_s: float, headers: list[tuple[str, str]], max_reply_bytes: int):
        super().__init__(use_datetime=False, use_builtin_types=False, headers=headers)
        self.timeout_s = timeout_s
        self.max_reply_bytes = max_reply_bytes

    def make_connection(self, host):
        connection = super().make_connection(host)
        connection.timeout = self.timeout_s
        if connection.sock is not None:
            connection.sock.settimeout(self.timeout_s)
        return connection

    def set_timeout(self, timeout_s: float) -> None:
        """The reply timeout of the next calls (also on the open connection: one connection holds control)."""
        self.timeout_s = timeout_s
        connection = self._connection[1]
        if connection is not None:
            connection.timeout = timeout_s
            if connection.sock is not None:
                connection.sock.settimeout(timeout_s)

    def getparser(self):
        return safe_parser()

    def parse_response(self, response):
        encoding = (response.getheader("Content-Encoding", "") or "identity").lower()
        if encoding != "identity":
            raise xmlrpc.client.ProtocolError("reply", 502, f"compressed reply ({encoding}) refused", {})
        parser, target = self.getparser()
        received = 0
        while chunk := response.read(1 << 16):
            received += len(chunk)
            if received > self.max_reply_bytes:
                raise xmlrpc.client.ProtocolError("reply", 502, f"reply larger than {self.max_reply_bytes} bytes", {})
            parser.feed(chunk)
        parser.close()
        return target.close()


class BridgeClient:
    """One controlling connection to a bridge cell. `address`: http://HOST:PORT (plain HTTP: keep it on
    loopback or an SSH tunnel); `token`: the cell's shared secret (None: `$PEGINSERT_BRIDGE_TOKEN`, if set).
    `timeout_s` bounds every call's reply, `trajectory_timeout_s` that of `execute_trajectory` (a real
    robot takes seconds); `retries` reconnection attempts, `retry_delay_s` apart, doubling."""

    def __init__(self, address: str = DEFAULT_ADDRESS, token: str | None = None, *, timeout_s: float = 10.0,
                 trajectory_timeout_s: float = 60.0, retries: int = 3, retry_delay_s: float = 0.25,
                 max_reply_bytes: int = 64 << 20):
        url = urllib.parse.urlsplit(address)
        if url.scheme != "http" or not url.hostname or url.port is None or url.path not in ("", "/", "/RPC2") \
                or url.query or url.fragment or url.username or url.password:
            raise ValueError(f"address must look like http://HOST:PORT (plain HTTP, no credentials), got {address!r}")
        for name, value in {"timeout_s": timeout_s, "trajectory_timeout_s": trajectory_timeout_s}.items():
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if not (isinstance(retries, int) and retries >= 0):
            raise ValueError(f"retries must be an int >= 0, got {retries!r}")
        self.address = f"http://{url.hostname}:{url.port}"
        self._host = f"{url.hostname}:{url.port}"
        token = os.environ.get(TOKEN_ENV_VAR) if token is None else token
        if token is not None and (not token or any(c in token for c in "\r\n")):
            raise ValueError("token must be a non-empty string without line breaks")
        headers = [(TOKEN_HEADER, token)] if token else []
        # One transport, so one keep-alive connection: the cell's control lock belongs to a connection.
        self._transport = _SafeTransport(timeout_s, headers, max_reply_bytes)
        self.timeout_s, self.trajectory_timeout_s = timeout_s, trajectory_timeout_s
        self.retries, self.retry_delay_s = retries, retry_delay_s

    # --- the four calls ----------------------------------------------------------------------------
    def execute_trajectory(self, frame: str, waypoints: dict, options: dict | None = None) -> dict:
        return self.call("execute_trajectory", frame, waypoints, *(() if options is None else (options,)))

    def execute_action(self, desired_pose: dict) -> dict:
        return self.call("execute_action", desired_pose)

    def get_observation(self, fields: list[str]) -> dict:
        return self.call("get_observation", list(fields))

    def command_gripper(self, command: str, options: dict | None = None) -> dict:
        return self.call("command_gripper", command, *(() if options is None else (options,)))

    # --- transport ---------------------------------------------------------------------------------
    def call(self, method: str, *params: Any) -> Any:
        if method not in METHODS:
            raise ValueError(f"unknown bridge call {method!r}; the protocol has {list(METHODS)}")
        body = xmlrpc.client.dumps(params, method, allow_none=False).encode()
        transport = self._transport
        transport.set_timeout(self.trajectory_timeout_s if method == "execute_trajectory" else self.timeout_s)
        delay, started, tries = self.retry_delay_s, time.monotonic(), 0
        while True:
            tries += 1
            try:
                return transport.request(self._host, "/RPC2", body)[0]
            except xmlrpc.client.Fault as fault:
                kind = {FAULT_REJECTED: BridgeRejected, FAULT_BUSY: BridgeBusy}.get(fault.faultCode, BridgeFault)
                raise kind(method, fault.faultCode, f"{method} refused by the cell at {self.address}: "
                                                    f"{fault.faultString}") from None
            except xmlrpc.client.ProtocolError as err:
                transport.close()
                hint = " (wrong or missing token?)" if err.errcode in (401, 403) else ""
                raise BridgeRefused(method, err.errcode, f"{method}: the cell at {self.address} answered HTTP "
                                                         f"{err.errcode} {err.errmsg}{hint}") from None
            except (OSError, http.client.HTTPException) as err:
                transport.close()
                never_sent = isinstance(err, ConnectionRefusedError)
                if not (never_sent or method == "get_observation"):
                    what = "no reply within the timeout" if isinstance(err, TimeoutError) else "connection lost"
                    raise BridgeConnectionError(
                        method, f"{method}: {what} after the command was sent to the cell at {self.address} "
                                f"({type(err).__name__}: {err}); it was not re-sent, whether it ran is unknown: "
                                f"reset the episode once the cell is back") from err
                if tries > self.retries:
                    raise BridgeConnectionError(
                        method, f"{method}: the cell at {self.address} is unreachable ({type(err).__name__}: {err}) "
                                f"after {tries} tries over {time.monotonic() - started:.1f} s") from err
                time.sleep(delay)
                delay *= 2

    def close(self) -> None:
        """Close the connection; the cell then frees its control lock for another client."""
        self._transport.close()
