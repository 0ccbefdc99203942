"""The robot-bridge protocol (thesis §3.2.1, Fig. 3.5): four XML-RPC calls between the env and a cell.

    execute_trajectory(frame, waypoints[, options])  move the TCP through poses (joint trajectory controller)
    execute_action(desired_pose)                     one agent period (0.1 s) of the admittance controller
    get_observation(fields)                          the named sensor readings and the cell's state
    command_gripper(command[, options])              "open" or "close"

Poses are [x, y, z (mm), roll, pitch, yaw (deg)] in a named frame of the cell: "target" (the programmed
insertion pose, the MDP's workspace frame {w}) or "grasp" (the part's pose in its tray). Arrays travel as
binary payloads, `{"dtype": str, "shape": [int, ...], "data": Binary}` (uint8 frames, float vectors), never
as nested lists; `decode_array` checks every field before a value is used.

Failures come back as XML-RPC faults whose code says what went wrong (`FAULT_*`); a rejected command
(`FAULT_REJECTED`) moved nothing. HTTP-level refusals (bad token, oversized or compressed bodies) are HTTP
status codes. XML is parsed by defusedxml's expat parser (no DTDs, entities or external references) on
both sides.
"""

from __future__ import annotations

import math
import xmlrpc.client
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from defusedxml.xmlrpc import DefusedExpatParser

from peginsert.envs.mdp import CAMERA_KEYS

METHODS = ("execute_trajectory", "execute_action", "get_observation", "command_gripper")
FRAMES = ("target", "grasp")
GRIPPER_COMMANDS = ("open", "close")
# get_observation fields: the MDP's observation, the robot's own (noise-free) pose in the target frame that
# the desired pose is computed from, and the cell's seated check; `true_pose` only from a simulated cell.
STATE_FIELDS = ("pose", "twist", "wrench")
CAMERA_FIELDS = CAMERA_KEYS
ARRAY_FIELDS = (*STATE_FIELDS, *CAMERA_FIELDS, "robot_pose", "true_pose")
OBSERVATION_FIELDS = (*ARRAY_FIELDS, "pins_in_holes", "cell")

TOKEN_HEADER = "X-Peginsert-Token"
TOKEN_ENV_VAR = "PEGINSERT_BRIDGE_TOKEN"
DEFAULT_ADDRESS = "http://127.0.0.1:8765"

# Fault codes (XML-RPC faults; the fault string says why, naming the call and the bad value).
FAULT_REJECTED = 1  # a command failed validation: nothing moved
FAULT_BUSY = 2  # another client controls the cell
FAULT_BAD_REQUEST = 3  # unparsable XML, unknown method, wrong arity or types
FAULT_TIMEOUT = 4  # the cell did not become free in time, or a call overran its limit
FAULT_INTERNAL = 5  # the cell failed; the message says what, without internals

ALLOWED_DTYPES = ("uint8", "bool", "uint32", "float32", "float64")
MAX_ARRAY_DIMS = 4
MAX_ARRAY_SIDE = 8192


class ProtocolError(ValueError):
    """A payload that does not follow the protocol (raised on either side; the server turns it into a fault)."""


class CommandRejected(ValueError):
    """A well-formed command the cell refuses (unsafe, or not in this state); nothing moved."""


def encode_array(array: np.ndarray) -> dict[str, Any]:
    """An array as a protocol payload (C order, native little-endian bytes)."""
    array = np.ascontiguousarray(array)
    if array.dtype.name not in ALLOWED_DTYPES:
        raise ProtocolError(f"dtype {array.dtype.name} cannot travel; allowed: {list(ALLOWED_DTYPES)}")
    return {"dtype": array.dtype.name, "shape": [int(n) for n in array.shape],
            "data": xmlrpc.client.Binary(array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes())}


def decode_array(payload: Any, name: str, *, dtype: str | None = None, shape: Sequence[int | None] | None = None,
                 finite: bool = False) -> np.ndarray:
    """Check and decode a payload of `encode_array`. `dtype`/`shape` (None entries: any size) are required
    when given; `finite` rejects NaN and inf. Raises ProtocolError naming `name` and the bad value."""
    if not isinstance(payload, Mapping) or set(payload) != {"dtype", "shape", "data"}:
        keys = sorted(payload) if isinstance(payload, Mapping) else type(payload).__name__
        raise ProtocolError(f"{name} must be an array struct with keys ['data', 'dtype', 'shape'], got {keys}")
    kind, dims, data = payload["dtype"], payload["shape"], payload["data"]
    if not isinstance(kind, str) or kind not in ALLOWED_DTYPES:
        raise ProtocolError(f"{name}: dtype must be one of {list(ALLOWED_DTYPES)}, got {kind!r:.40}")
    if dtype is not None and kind != dtype:
        raise ProtocolError(f"{name}: dtype must be {dtype}, got {kind}")
    if not (isinstance(dims, list) and len(dims) <= MAX_ARRAY_DIMS
            and all(type(n) is int and 0 <= n <= MAX_ARRAY_SIDE for n in dims)):
        raise ProtocolError(f"{name}: shape must be a list of at most {MAX_ARRAY_DIMS} ints in "
                            f"[0, {MAX_ARRAY_SIDE}], got {dims!r:.80}")
    if shape is not None and (len(dims) != len(shape) or any(s is not None and s != n for s, n in zip(shape, dims))):
        wanted = ["any" if s is None else s for s in shape]
        raise ProtocolError(f"{name}: shape must be {wanted}, got {dims}")
    if not isinstance(data, xmlrpc.client.Binary):
        raise ProtocolError(f"{name}: data must be base64 binary, got {type(data).__name__}")
    item = np.dtype(kind).newbyteorder("<")
    expected = math.prod(dims) * item.itemsize
    if len(data.data) != expected:
        raise ProtocolError(f"{name}: {len(data.data)} data bytes do not match shape {dims} of {kind} "
                            f"({expected} bytes)")
    array = np.frombuffer(data.data, dtype=item).reshape(dims).astype(kind)  # a native, writable copy
    if finite and array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise ProtocolError(f"{name} must be finite (no NaN/inf), got {array.tolist()!r:.120}")
    return array


def decode_pose(payload: Any, name: str) -> np.ndarray:
    """A finite float64 pose [x, y, z (mm), roll, pitch, yaw (deg)]."""
    return decode_array(payload, name, dtype="float64", shape=(6,), finite=True)


# --- the sim-only random stream --------------------------------------------------------------------------
def encode_rng_state(rng: np.random.RandomState) -> dict[str, Any]:
    """A RandomState's MT19937 state (sent to a simulated cell, see `peginsert.envs.bridge_backend`)."""
    kind, key, pos, has_gauss, cached = rng.get_state()
    return {"key": encode_array(np.asarray(key, dtype=np.uint32)), "pos": int(pos), "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached)}


def decode_rng_state(payload: Any, name: str = "rng") -> tuple:
    """Check a state of `encode_rng_state`; returns the tuple `RandomState.set_state` takes."""
    if not isinstance(payload, Mapping) or set(payload) != {"key", "pos", "has_gauss", "cached_gaussian"}:
        raise ProtocolError(f"{name} must be a struct with keys ['cached_gaussian', 'has_gauss', 'key', 'pos']")
    key = decode_array(payload["key"], f"{name}.key", dtype="uint32", shape=(624,))
    pos, has_gauss, cached = payload["pos"], payload["has_gauss"], payload["cached_gaussian"]
    if type(pos) is not int or not 0 <= pos <= 624:
        raise ProtocolError(f"{name}.pos must be an int in [0, 624], got {pos!r:.40}")
    if has_gauss not in (0, 1) or type(has_gauss) is not int:
        raise ProtocolError(f"{name}.has_gauss must be 0 or 1, got {has_gauss!r:.40}")
    if type(cached) is not float or not math.isfinite(cached):
        raise ProtocolError(f"{name}.cached_gaussian must be a finite float, got {cached!r:.40}")
    return "MT19937", key, pos, has_gauss, cached


# --- parsing: defusedxml's expat, no gzip -------------------------------------------------------------------
def safe_parser() -> tuple[DefusedExpatParser, xmlrpc.client.Unmarshaller]:
    """An XML-RPC parser that refuses DTDs, entity declarations and external references."""
    target = xmlrpc.client.Unmarshaller(use_datetime=False, use_builtin_types=False)
    return DefusedExpatParser(target, forbid_dtd=True, forbid_entities=True, forbid_external=True), target


def safe_loads(data: bytes) -> tuple[tuple, str | None]:
    """`xmlrpc.client.loads` through `safe_parser` (raises on DTDs/entities, malformed XML and faults)."""
    parser, target = safe_parser()
    parser.feed(data)
    parser.close()
    return target.close(), target.getmethodname()
