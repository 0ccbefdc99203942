"""The hostile-input run against the bridge server (issue 11): hand-made requests of every listed kind,
bounded in count and time, on loopback only, against a sim cell served from this process so that every
reply can be checked against the simulator's state.

Each request has an expected answer (a fault code, or an HTTP refusal); a different answer, a dropped
connection or a server that stops answering is a failure of that kind. Before and after every request
that must move nothing, the physics state (qpos, qvel, ctrl, the admittance reference and desired pose)
is compared bit for bit; every executed motion is checked against the cell's limits (`SimCell._check_bounds`).
Memory: resident set size of this process after a warm-up vs at the end.
"""

from __future__ import annotations

import contextlib
import gzip
import http.client
import math
import threading
import time
import xmlrpc.client
from collections import Counter

import numpy as np

from peginsert.envs.bridge_protocol import (
    FAULT_BAD_REQUEST,
    FAULT_BUSY,
    FAULT_REJECTED,
    TOKEN_HEADER,
    encode_array,
    safe_loads,
)

KINDS = ("malformed_xml", "xml_bomb", "gzip_bomb", "oversized_body", "wrong_types_arity", "nan_inf",
         "out_of_workspace", "unknown_method", "dotted_name", "concurrent_client", "bad_token")
TOKEN = "hostile-run-token-0123456789"


def rss_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def pose(x=0.0, y=0.0, z=3.0, roll=0.0, pitch=0.0, yaw=0.0) -> dict:
    return encode_array(np.array([x, y, z, roll, pitch, yaw], dtype=np.float64))


def call_body(method: str, *params) -> bytes:
    return xmlrpc.client.dumps(params, method, allow_none=True).encode()


class Connection:
    """One keep-alive HTTP connection sending raw bodies; reconnects after the server closed it."""

    def __init__(self, port: int, token: str | None = TOKEN):
        self.port, self.token, self.conn = port, token, None

    def send(self, body: bytes, headers: dict | None = None) -> tuple[int, bytes, bool]:
        """(HTTP status, reply body, whether the server closed the connection)."""
        if self.conn is None:
            self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        hdrs = {"Content-Type": "text/xml", "Content-Length": str(len(body))}
        if self.token is not None:
            hdrs[TOKEN_HEADER] = self.token
        hdrs.update(headers or {})
        self.conn.putrequest("POST", "/RPC2", skip_accept_encoding=True)
        for key, value in hdrs.items():
            self.conn.putheader(key, value)
        self.conn.endheaders()
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):  # a refusal may close before we finish
            self.conn.send(body)
        response = self.conn.getresponse()
        data = response.read()
        closed = response.will_close
        if closed:
            self.close()
        return response.status, data, closed

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


def fault_code(status: int, data: bytes) -> int | None:
    """The fault code of an XML-RPC reply (0: a normal result), None if not XML-RPC at all."""
    if status != 200:
        return None
    try:
        safe_loads(data)
    except xmlrpc.client.Fault as fault:
        return fault.faultCode
    except Exception:
        return None
    return 0


class HostileRun:
    """Fires the requests; `report()` sums them up. `cell`/`server`: a SimCell served by a BridgeServer
    with token `TOKEN` in this process."""

    def __init__(self, cell, server, seed: int = 0):
        self.cell, self.server = cell, server
        self.port = server.server_address[1]
        self.owner = Connection(self.port)
        self.rng = np.random.default_rng(seed)
        self.counts, self.failures = Counter(), Counter()
        self.examples: dict[str, list[str]] = {}
        self.moved_on_rejection = 0
        self.valid_actions = 0
        self._bombs: list[bytes] = []

    # --- state ---------------------------------------------------------------------------------------
    def snapshot(self) -> tuple:
        p = self.cell.physics
        return (p.data.qpos.copy(), p.data.qvel.copy(), p.data.ctrl.copy(), p.controller.pose.copy(),
                p.controller.desired.copy(), self.cell.holding, self.cell.frame, self.cell.ready)

    @staticmethod
    def same(a: tuple, b: tuple) -> bool:
        return all(np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y for x, y in zip(a, b))

    def valid(self, method: str, *params) -> dict:
        status, data, _ = self.owner.send(call_body(method, *params))
        if status != 200:
            raise RuntimeError(f"valid {method} answered HTTP {status}: {data[:200]!r}")
        return safe_loads(data)[0][0]

    def ready_at_target(self) -> None:
        """Bring the cell into the state where execute_action is allowed (holding, at x_init)."""
        state = self.valid("get_observation", [])["state"]
        if state["holding"]:
            x, y, z, r, p, yaw = state["tool"]
            if z < 10.0:
                self.valid("execute_trajectory", state["frame"], encode_array(np.array([[x, y, 10.0, r, p, yaw]])))
            self.valid("execute_trajectory", "grasp", encode_array(np.array([[0, 0, 10.0, 0, 0, 0], [0] * 6], float)))
            self.valid("command_gripper", "open")
        elif not state["at_grasp"]:
            x, y, z, r, p, yaw = state["tool"]
            if z < 10.0:
                self.valid("execute_trajectory", state["frame"], encode_array(np.array([[x, y, 10.0, r, p, yaw]])))
            self.valid("execute_trajectory", "grasp", encode_array(np.array([[0, 0, 10.0, 0, 0, 0], [0] * 6], float)))
        self.valid("command_gripper", "close")
        self.valid("execute_trajectory", "grasp", encode_array(np.array([[0, 0, 10.0, 0, 0, 0]], float)))
        x, y = self.rng.uniform(-8, 8, 2)
        self.valid("execute_trajectory", "target", encode_array(np.array([[x, y, 13.0, 0, 0, 0], [x, y, 3.0, 0, 0, 0]])))

    def valid_step(self) -> None:
        """One valid execute_action (a small random step from the robot pose), to keep the cell moving."""
        reply = self.valid("get_observation", ["robot_pose"])
        if not reply["state"]["ready"]:
            self.ready_at_target()
            reply = self.valid("get_observation", ["robot_pose"])
        tool = np.frombuffer(reply["arrays"]["robot_pose"]["data"].data, dtype="<f8")
        if math.hypot(tool[0], tool[1]) > 12.0 or abs(tool[5]) > 40 or tool[2] < 0.5:
            self.ready_at_target()
            return
        step = np.concatenate([self.rng.uniform(-1.0, 1.0, 2), self.rng.uniform(-1.5, 0.5, 1), [0, 0],
                               self.rng.uniform(-0.8, 0.8, 1)])
        self.valid("execute_action", encode_array(tool + step))
        self.valid_actions += 1

    # --- one hostile request -------------------------------------------------------------------------
    def fire(self, kind: str, body: bytes, expect: str, headers: dict | None = None,
             connection: Connection | None = None) -> None:
        """`expect`: "fault:<code>" or "http:<status>"."""
        before = self.snapshot()
        conn = connection or self.owner
        try:
            status, data, _ = conn.send(body, headers)
            got = f"http:{status}" if status != 200 else f"fault:{fault_code(status, data)}"
        except (OSError, http.client.HTTPException) as err:
            got = f"connection error {type(err).__name__}"
        if conn is not self.owner:
            conn.close()
        self.counts[kind] += 1
        if got != expect:
            self.failures[kind] += 1
            self.examples.setdefault(kind, []).append(f"expected {expect}, got {got}: {body[:120]!r}")
        if not self.same(before, self.snapshot()):
            self.moved_on_rejection += 1
            self.examples.setdefault(kind, []).append(f"the cell moved on a refused request: {body[:120]!r}")

    # --- the kinds -----------------------------------------------------------------------------------
    def malformed_xml(self) -> None:
        valid = call_body("execute_action", pose())
        cut = int(self.rng.integers(1, len(valid) - 1))
        choices = [valid[:cut], bytes(self.rng.integers(0, 256, int(self.rng.integers(1, 400)), dtype=np.uint8)),
                   b"<methodCall><methodName>execute_action</methodName><params><param>",
                   b"<?xml version='1.0'?><methodCall><methodName>get_observation</methodName></methodCal>",
                   valid.replace(b"<value>", b"<value><int>x</int>", 1), b"\x00\xff<methodCall/>",
                   b"<methodCall><methodName>get_observation</methodName><params><param><value><array><data>"
                   b"<value><string>pose</string></value></data></array></value></param></params></methodCall>"
                   b"<trailing/>"]
        self.fire("malformed_xml", choices[int(self.rng.integers(len(choices)))], f"fault:{FAULT_BAD_REQUEST}")

    def xml_bomb(self) -> None:
        depth = int(self.rng.integers(3, 10))
        lol = "<!ENTITY lol0 'lol'>" + "".join(f"<!ENTITY lol{i} '{f'&lol{i - 1};' * 10}'>" for i in range(1, depth))
        laughs = (f"<?xml version='1.0'?><!DOCTYPE m [{lol}]><methodCall><methodName>&lol{depth - 1};</methodName>"
                  "</methodCall>")
        big = "A" * int(self.rng.integers(1000, 20000))
        quadratic = (f"<?xml version='1.0'?><!DOCTYPE m [<!ENTITY a '{big}'>]><methodCall><methodName>"
                     f"get_observation</methodName><params><param><value><string>{'&a;' * 2000}</string></value>"
                     "</param></params></methodCall>")
        external = ("<?xml version='1.0'?><!DOCTYPE m [<!ENTITY x SYSTEM 'file:///etc/passwd'>]><methodCall>"
                    "<methodName>&x;</methodName></methodCall>")
        body = [laughs, quadratic, external][int(self.rng.integers(3))].encode()[: 60 << 10]
        self.fire("xml_bomb", body, f"fault:{FAULT_BAD_REQUEST}")

    def gzip_bomb(self) -> None:
        if not self._bombs:  # 1, 8 and 32 MiB of '<' in 1 to 32 KiB
            self._bombs = [gzip.compress(b"<" * (n << 20), compresslevel=9) for n in (1, 8, 32)]
        payload = self._bombs[int(self.rng.integers(len(self._bombs)))]
        encoding = ["gzip", "deflate", "GZIP", "x-gzip"][int(self.rng.integers(4))]
        self.fire("gzip_bomb", payload, "http:415", headers={"Content-Encoding": encoding}, connection=self.stranger())

    def oversized_body(self) -> None:
        limit = self.server.limits.max_body_bytes
        if self.rng.random() < 0.5:  # a lying Content-Length: refused from the header, the body never read
            self.fire("oversized_body", b"", "http:413", connection=self.stranger(),
                      headers={"Content-Length": str(int(self.rng.integers(limit + 1, 1 << 40)))})
        else:
            self.fire("oversized_body", b"<" * int(self.rng.integers(limit + 1, 4 * limit)), "http:413",
                      connection=self.stranger())

    def wrong_types_arity(self) -> None:
        arr = encode_array(np.zeros(6))
        bad_len = {"dtype": "float64", "shape": [6], "data": xmlrpc.client.Binary(b"\0" * 40)}
        huge = {"dtype": "uint8", "shape": [8192, 8192, 3], "data": xmlrpc.client.Binary(b"\0" * 8)}
        cases = [("execute_action",), ("execute_action", arr, arr), ("execute_action", "pose"),
                 ("execute_action", encode_array(np.zeros(6, np.float32))), ("execute_action", bad_len),
                 ("execute_action", huge), ("execute_action", encode_array(np.zeros(7))),
                 ("execute_action", {"dtype": "object", "shape": [6], "data": xmlrpc.client.Binary(b"")}),
                 ("execute_action", [1.0, 2.0, 3.0, 0.0, 0.0, 0.0]), ("execute_action", xmlrpc.client.DateTime()),
                 ("get_observation", "pose"), ("get_observation", ["pose", "pose"]), ("get_observation", ["secret"]),
                 ("get_observation", [1, 2]), ("get_observation",), ("command_gripper", 5),
                 ("command_gripper", "squeeze"), ("command_gripper", "close", {"evil": 1}),
                 ("command_gripper", "close", {"rng": {"key": arr, "pos": 0, "has_gauss": 0, "cached_gaussian": 0.0}}),
                 ("execute_trajectory", "target"), ("execute_trajectory", "moon", encode_array(np.zeros((1, 6)))),
                 ("execute_trajectory", "target", encode_array(np.zeros((0, 6)))),
                 ("execute_trajectory", "target", encode_array(np.zeros((64, 6)))),
                 ("execute_trajectory", "target", encode_array(np.zeros((2, 5)))), ("execute_action", None)]
        method, *params = cases[int(self.rng.integers(len(cases)))]
        self.fire("wrong_types_arity", call_body(method, *params), f"fault:{FAULT_BAD_REQUEST}")

    def nan_inf(self) -> None:
        value = [math.nan, math.inf, -math.inf][int(self.rng.integers(3))]
        vec = np.zeros(6)
        vec[int(self.rng.integers(6))] = value
        cases = [("execute_action", encode_array(vec)),
                 ("execute_trajectory", "target", encode_array(np.vstack([np.zeros(6), vec]))),
                 ("command_gripper", "close", {"rng": {"key": encode_array(np.zeros(624, np.uint32)), "pos": 624,
                                                       "has_gauss": 1, "cached_gaussian": value}})]
        method, *params = cases[int(self.rng.integers(len(cases)))]
        self.fire("nan_inf", call_body(method, *params), f"fault:{FAULT_BAD_REQUEST}")

    def out_of_workspace(self) -> None:
        lim = self.cell.limits
        state = self.valid("get_observation", ["robot_pose"])
        if not state["state"]["ready"]:
            self.ready_at_target()
            state = self.valid("get_observation", ["robot_pose"])
        tool = np.frombuffer(state["arrays"]["robot_pose"]["data"].data, dtype="<f8").copy()
        angle = self.rng.uniform(0, 2 * np.pi)
        far = lim.radius_limit_mm + self.rng.uniform(0.01, 100.0)
        choice = int(self.rng.integers(8))
        if choice == 0:  # outside R_limit
            body = call_body("execute_action", pose(far * np.cos(angle), far * np.sin(angle), tool[2]))
        elif choice == 1:  # beyond psi_limit (yaw, roll or pitch)
            angles = np.zeros(3)
            angles[int(self.rng.integers(3))] = self.rng.choice([-1, 1]) * (lim.psi_limit_deg + self.rng.uniform(0.01, 300))
            body = call_body("execute_action", pose(tool[0], tool[1], tool[2], *angles))
        elif choice == 2:  # too low or too high
            z = float(self.rng.choice([lim.z_min_mm - self.rng.uniform(0.01, 1e6), lim.z_max_mm + self.rng.uniform(0.01, 1e6)]))
            body = call_body("execute_action", pose(tool[0], tool[1], z))
        elif choice == 3:  # a jump: more than one action's displacement
            jump = tool.copy()
            jump[int(self.rng.choice([0, 1, 2, 5]))] += self.rng.choice([-1, 1]) * self.rng.uniform(3.0, 10.0)
            body = call_body("execute_action", encode_array(jump))
        elif choice == 4:  # a trajectory through a point outside the cylinder
            wps = np.array([[0, 0, 10, 0, 0, 0], [far * np.cos(angle), far * np.sin(angle), 10, 0, 0, 0]], float)
            body = call_body("execute_trajectory", "target", encode_array(wps))
        elif choice == 5:  # a trajectory below the board surface
            body = call_body("execute_trajectory", "target",
                             encode_array(np.array([[0, 0, -self.rng.uniform(0.1, 50), 0, 0, 0]], float)))
        elif choice == 6:  # changing frames near the board
            body = call_body("execute_trajectory", "grasp", encode_array(np.array([[0, 0, 2.0, 0, 0, 0]], float)))
        else:  # the gripper where it makes no sense (at the target, holding)
            body = call_body("command_gripper", ["open", "close"][int(self.rng.integers(2))])
        self.fire("out_of_workspace", body, f"fault:{FAULT_REJECTED}")

    def unknown_method(self) -> None:
        names = ["foo", "execute_actions", "EXECUTE_ACTION", "system.listMethods", "system.methodHelp",
                 "system.multicall", "__init__", "call", "hold", "close", "", "execute_action ", "get_observation\x00"]
        self.fire("unknown_method", call_body(names[int(self.rng.integers(len(names)))]), f"fault:{FAULT_BAD_REQUEST}")

    def dotted_name(self) -> None:
        names = ["cell.physics.reset", "cell.task.__class__", "execute_action.__globals__", "_dispatch",
                 "__class__.__init__", "server.shutdown", "execute_action.__code__", "cell.close",
                 "get_observation.__self__.physics.free", "os.system", "__import__"]
        self.fire("dotted_name", call_body(names[int(self.rng.integers(len(names)))], "x"),
                  f"fault:{FAULT_BAD_REQUEST}")

    def concurrent_client(self, others: list[Connection]) -> None:
        conn = others[int(self.rng.integers(len(others)))]
        bodies = [call_body("get_observation", ["pose"]), call_body("execute_action", pose()),
                  call_body("command_gripper", "open"),
                  call_body("execute_trajectory", "grasp", encode_array(np.zeros((1, 6))))]
        self.fire("concurrent_client", bodies[int(self.rng.integers(len(bodies)))], f"fault:{FAULT_BUSY}",
                  connection=conn)

    def stranger(self) -> Connection:
        """A fresh connection for a request the server answers with an HTTP refusal (and so closes): on the
        owner's connection it would hand control to whoever calls next."""
        return Connection(self.port)

    def bad_token(self) -> None:
        conn = Connection(self.port, token=None if self.rng.random() < 0.3 else TOKEN[:-1] + "X")
        self.fire("bad_token", call_body("get_observation", ["pose"]), "http:403", connection=conn)

    # --- the run -------------------------------------------------------------------------------------
    def run(self, per_kind: int, time_limit_s: float = 600.0, warmup: int = 200, valid_every: int = 20) -> dict:
        self.valid("get_observation", [])  # the owner takes control
        others = [Connection(self.port) for _ in range(3)]
        concurrent_threads_busy = self._concurrent_burst(threads=4, each=5) if per_kind >= 20 else 0
        for _ in range(warmup):
            self.valid_step()
        rss_start, started = rss_bytes(), time.monotonic()
        order = [k for k in KINDS for _ in range(per_kind)]
        self.rng.shuffle(order)
        for i, kind in enumerate(order):
            if time.monotonic() - started > time_limit_s:
                break
            if kind == "concurrent_client":
                self.concurrent_client(others)
            else:
                getattr(self, kind)()
            if i % valid_every == 0:  # valid motions in between: rejections are tried on a moving cell
                self.valid_step()
        elapsed = time.monotonic() - started
        for conn in others:
            conn.close()
        final = self.valid("get_observation", ["pose", "twist", "wrench", "robot_pose", "pins_in_holes"])
        rss_end = rss_bytes()
        return {"requests": sum(self.counts.values()), "requests_per_kind": dict(self.counts),
                "unexpected_answers_per_kind": dict(self.failures), "examples": self.examples,
                "moved_on_refused_request": self.moved_on_rejection, "out_of_bounds_motions": len(self.cell.out_of_bounds),
                "out_of_bounds_examples": self.cell.out_of_bounds[:5], "valid_actions_between": self.valid_actions,
                "executed_actions": self.cell.counts["actions"], "concurrent_burst_busy_faults": concurrent_threads_busy,
                "server_alive_after": bool(final["state"]) and self.server_thread_alive(),
                "server_stats": dict(self.server.stats), "seconds": elapsed,
                "rss_after_warmup_mib": rss_start / 2**20, "rss_end_mib": rss_end / 2**20,
                "rss_growth_mib": (rss_end - rss_start) / 2**20}

    def server_thread_alive(self) -> bool:
        return any(t.name == "bridge-cell" and t.is_alive() for t in threading.enumerate())

    def _concurrent_burst(self, threads: int, each: int) -> int:
        """Several clients at once, in threads, while the owner holds control: every call must be BUSY."""
        busy, lock = [0], threading.Lock()

        def hammer():
            conn = Connection(self.port)
            for _ in range(each):
                status, data, _ = conn.send(call_body("get_observation", ["pose"]))
                if fault_code(status, data) == FAULT_BUSY:
                    with lock:
                        busy[0] += 1
            conn.close()

        workers = [threading.Thread(target=hammer) for _ in range(threads)]
        for w in workers:
            w.start()
        for w in workers:
            w.join(60)
        self.counts["concurrent_client"] += threads * each
        if busy[0] != threads * each:
            self.failures["concurrent_client"] += threads * each - busy[0]
        return busy[0]
