"""Reliable training checkpoints: complete (resume is bitwise identical), atomic, and safe to load.

A checkpoint is one ``.pt`` file loadable with ``torch.load(path, weights_only=True)``: it holds only
tensors, dicts, lists, tuples, strings, numbers, booleans and ``None`` (checked when saving):

* ``modules``: ``state_dict()`` of each module (for SAC: the loss module, whose parameters and buffers
  include the actor, the Q-networks, their target copies and ``log_alpha``; and the collector policy);
* ``optimizers``: ``state_dict()`` of each optimizer;
* ``counters`` (frames, updates, episodes...), ``config`` (plain, ``OmegaConf.to_container``; a
  ``DictConfig`` is converted), ``extra`` (any weights-only-friendly payload);
* ``rng``: python ``random`` (as a list), numpy's global RNG (the ``MT19937`` key as an int64 tensor;
  TorchRL's ``PrioritizedSampler`` draws from it), torch CPU and every CUDA device when CUDA is
  initialised;
* ``replay_buffer``: the name of a directory next to the file written by the buffer's TorchRL
  ``dumps`` (storage, priorities, writer cursor), or ``None``.

Atomicity: the file is written to a temporary file in the same directory, flushed, fsynced and moved
over the target with ``os.replace``; the buffer is dumped into a fresh uniquely named directory
(``<stem>.rb-<token>``) that the new file points to, and older buffer directories are deleted only
after the file was replaced.  An interrupted save therefore always leaves the previous checkpoint and
its buffer intact.  With ``keep_last=n`` a numbered copy (``ckpt_<step>.pt``, without the buffer) is
written too and only the ``n`` newest numbered copies are kept.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import uuid
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = [
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "read_checkpoint_extra",
    "list_checkpoints",
    "get_rng_state",
    "set_rng_state",
]

FORMAT = "peginsert-checkpoint"
VERSION = 1
LAST_NAME = "last.pt"
_NUMBERED = re.compile(r"^ckpt_(\d+)\.pt$")
_REQUIRED = ("format", "version", "modules", "optimizers", "counters", "config", "extra", "rng")


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be written or restored (the message names the file and what to do)."""


# ---------------------------------------------------------------------------------------------- RNG
def get_rng_state() -> dict[str, Any]:
    """RNG states of python, numpy (global), torch CPU and CUDA, as weights-only-friendly objects."""
    version, internal, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    state = {
        "python": [int(version), list(internal), gauss],
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64).copy()),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "torch": torch.get_rng_state(),
        "cuda": None,
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = [s.cpu() for s in torch.cuda.get_rng_state_all()]
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Inverse of :func:`get_rng_state`."""
    version, internal, gauss = state["python"]
    random.setstate((int(version), tuple(int(x) for x in internal), gauss))
    np_state = state["numpy"]
    np.random.set_state(
        (
            np_state["kind"],
            np_state["keys"].numpy().astype(np.uint32),
            int(np_state["pos"]),
            int(np_state["has_gauss"]),
            float(np_state["cached_gaussian"]),
        )
    )
    torch.set_rng_state(state["torch"].cpu().to(torch.uint8))
    cuda = state.get("cuda")
    if cuda is not None and torch.cuda.is_available():
        n = min(len(cuda), torch.cuda.device_count())
        torch.cuda.set_rng_state_all([s.cpu().to(torch.uint8) for s in cuda[:n]])


# ---------------------------------------------------------------------------------------------- helpers
_PLAIN = (str, int, float, bool, type(None), torch.Tensor, torch.Size, torch.dtype, torch.device)


def _plain(obj: Any, where: str) -> Any:
    """Return ``obj`` as weights-only-loadable data, or raise naming the offending entry."""
    try:  # OmegaConf containers -> plain python
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(obj, DictConfig | ListConfig):
            obj = OmegaConf.to_container(obj, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    if isinstance(obj, _PLAIN):
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Mapping):
        out = OrderedDict() if isinstance(obj, OrderedDict) else {}
        for key, value in obj.items():
            if not isinstance(key, str | int | float | bool | type(None)):
                raise TypeError(f"checkpoint entry {where} has a key of type {type(key).__name__}.")
            out[key] = _plain(value, f"{where}[{key!r}]")
        if isinstance(out, OrderedDict) and hasattr(
            obj, "_metadata"
        ):  # state_dict metadata (versions of modules)
            out._metadata = obj._metadata
        return out
    if isinstance(obj, list | tuple):
        items = [_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return items if isinstance(obj, list) else tuple(items)
    raise TypeError(
        f"checkpoint entry {where} is a {type(obj).__module__}.{type(obj).__name__}, which "
        "torch.load(weights_only=True) cannot load; store tensors, dicts, lists, strings or numbers."
    )


def _resolve(path: str | os.PathLike) -> Path:
    path = Path(path)
    if path.is_dir() or path.suffix == "":
        return path / LAST_NAME
    return path


def list_checkpoints(directory: str | os.PathLike) -> list[Path]:
    """Checkpoint files of a directory, newest first: ``last.pt`` then ``ckpt_<step>.pt`` by step."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    numbered = sorted(
        (p for p in directory.iterdir() if _NUMBERED.match(p.name)),
        key=lambda p: int(_NUMBERED.match(p.name).group(1)),
        reverse=True,
    )
    last = directory / LAST_NAME
    return ([last] if last.exists() else []) + numbered


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _atomic_save(payload: dict, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as file:
            torch.save(payload, file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _buffer_dirs(path: Path) -> list[Path]:
    prefix = f"{path.stem}.rb-"
    return [p for p in path.parent.iterdir() if p.name.startswith(prefix) and p.is_dir()]


# ---------------------------------------------------------------------------------------------- save
def save_checkpoint(
    path: str | os.PathLike,
    *,
    modules: Mapping[str, nn.Module],
    optimizers: Mapping[str, torch.optim.Optimizer],
    counters: Mapping[str, int | float],
    config: Mapping[str, Any],
    replay_buffer=None,
    extra: Mapping[str, Any] | None = None,
    keep_last: int = 0,
    step: int | None = None,
) -> Path:
    """Write a checkpoint atomically; returns the path of the written file.

    Args:
        path: the checkpoint file, or a directory (then ``<dir>/last.pt``).
        modules / optimizers: objects whose ``state_dict()`` is saved, by name.
        counters: training counters (frames, updates, ...), plain numbers.
        config: the run configuration as plain containers (a ``DictConfig`` is converted).
        replay_buffer: a TorchRL replay buffer saved with its ``dumps`` next to the file.
        extra: further weights-only-friendly data (returned by :func:`load_checkpoint`).
        keep_last: also write ``ckpt_<step>.pt`` (without the buffer) and keep the ``keep_last`` newest.
        step: number of the numbered copy (default: ``counters["updates"]``, ``counters["step"]`` or
            ``counters["frames"]``).
    """
    path = _resolve(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "modules": {name: _plain(m.state_dict(), f"modules[{name!r}]") for name, m in modules.items()},
        "optimizers": {
            name: _plain(o.state_dict(), f"optimizers[{name!r}]") for name, o in optimizers.items()
        },
        "counters": _plain(dict(counters), "counters"),
        "config": _plain(config if config is not None else {}, "config"),
        "extra": _plain(dict(extra or {}), "extra"),
        "rng": get_rng_state(),
        "replay_buffer": None,
    }
    old_dirs = _buffer_dirs(path) if path.parent.exists() else []
    new_dir = None
    if replay_buffer is not None:
        new_dir = path.with_name(f"{path.stem}.rb-{uuid.uuid4().hex[:12]}")
        tmp_dir = path.with_name(f".{new_dir.name}.tmp")
        try:
            replay_buffer.dumps(tmp_dir)
            os.replace(tmp_dir, new_dir)
        except BaseException:
            shutil.rmtree(tmp_dir, ignore_errors=True)
            raise
        payload["replay_buffer"] = new_dir.name
    try:
        _atomic_save(payload, path)
    except BaseException:
        if new_dir is not None:
            shutil.rmtree(new_dir, ignore_errors=True)
        raise
    for old in old_dirs:  # the new file no longer points to them
        shutil.rmtree(old, ignore_errors=True)
    for stale in path.parent.glob(f".{path.stem}.rb-*.tmp"):  # left by a save that was killed
        shutil.rmtree(stale, ignore_errors=True)
    for stale in path.parent.glob(f".{path.name}.tmp-*"):
        stale.unlink(missing_ok=True)

    if keep_last and keep_last > 0:
        if step is None:
            for name in ("updates", "step", "frames"):
                if name in counters:
                    step = int(counters[name])
                    break
            else:
                existing = [
                    int(_NUMBERED.match(p.name).group(1))
                    for p in list_checkpoints(path.parent)
                    if _NUMBERED.match(p.name)
                ]
                step = max(existing, default=-1) + 1
        payload["replay_buffer"] = None
        _atomic_save(payload, path.with_name(f"ckpt_{int(step):08d}.pt"))
        numbered = [p for p in list_checkpoints(path.parent) if _NUMBERED.match(p.name)]
        for old in numbered[keep_last:]:
            old.unlink(missing_ok=True)
    return path


# ---------------------------------------------------------------------------------------------- load
def _previous_hint(path: Path) -> str:
    others = [p for p in list_checkpoints(path.parent) if p.resolve() != path.resolve()]
    if others:
        return (
            f" Resume from a previous checkpoint instead, e.g. {others[0]} (available: "
            + ", ".join(p.name for p in others[:5])
            + ")."
        )
    return " No other checkpoint was found in that directory."


def _read(path: Path, map_location) -> dict:
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist." + _previous_hint(path))
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:
        text = str(err)
        if "WeightsUnpickler error:" in text:  # skip torch's generic weights_only preamble
            text = text.split("WeightsUnpickler error:", 1)[1]
        lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
        reason = lines[0] if lines else "(no message)"
        kind = (
            "holds pickled objects that weights_only=True refuses (not a peginsert checkpoint?)"
            if "Unsupported global" in str(err)
            else "is corrupt or truncated (an interrupted write or a damaged disk?)"
        )
        error = CheckpointError(
            f"cannot load checkpoint {path}: the file {kind}; torch.load said: "
            f"{type(err).__name__}: {reason[:300]}." + _previous_hint(path)
        )
        error.original = err
        raise error from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a peginsert checkpoint (no format tag {FORMAT!r}).")
    missing = [key for key in _REQUIRED if key not in payload]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks the entries {missing}." + _previous_hint(path))
    return payload


def load_checkpoint(
    path: str | os.PathLike,
    *,
    modules: Mapping[str, nn.Module],
    optimizers: Mapping[str, torch.optim.Optimizer],
    replay_buffer=None,
    restore_rng: bool = True,
    map_location: str | torch.device = "cpu",
    strict: bool = True,
) -> dict[str, Any]:
    """Restore a checkpoint written by :func:`save_checkpoint` into the given objects.

    Loads with ``torch.load(weights_only=True)``. Every requested module/optimizer must be in the
    file (a missing one is reported with what the file holds); ``strict`` goes to
    ``Module.load_state_dict``.  The replay buffer, when given, is restored with its ``loads``.
    RNG states are restored last.  Returns ``{"counters", "config", "extra", "path"}``.
    """
    path = _resolve(path)
    payload = _read(path, map_location)
    for kind, requested in (("modules", modules), ("optimizers", optimizers)):
        missing = [name for name in requested if name not in payload[kind]]
        if missing:
            raise CheckpointError(
                f"checkpoint {path} has no {kind} {missing}; it holds {sorted(payload[kind])}."
            )
    for name, module in modules.items():
        try:
            module.load_state_dict(payload["modules"][name], strict=strict)
        except RuntimeError as err:
            raise CheckpointError(f"module {name!r} does not match checkpoint {path}: {err}") from None
    for name, optimizer in optimizers.items():
        try:
            optimizer.load_state_dict(payload["optimizers"][name])
        except (ValueError, KeyError, RuntimeError) as err:
            raise CheckpointError(f"optimizer {name!r} does not match checkpoint {path}: {err}") from None
    if replay_buffer is not None:
        name = payload.get("replay_buffer")
        if not name:
            raise CheckpointError(
                f"checkpoint {path} was saved without a replay buffer (numbered copies never hold one; "
                f"{LAST_NAME} does when save_checkpoint got replay_buffer=)."
            )
        directory = path.parent / name
        if not directory.is_dir():
            raise CheckpointError(f"the replay buffer directory {directory} of checkpoint {path} is missing.")
        try:
            replay_buffer.loads(directory)
        except Exception as err:
            raise CheckpointError(
                f"cannot restore the replay buffer from {directory} (checkpoint {path}): "
                f"{type(err).__name__}: {err}"
            ) from None
    if restore_rng:
        set_rng_state(payload["rng"])
    return {
        "counters": payload["counters"],
        "config": payload["config"],
        "extra": payload["extra"],
        "path": str(path),
    }


def read_checkpoint_extra(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The ``extra`` payload of a checkpoint, restoring nothing (what a pipeline needs before it builds the
    objects that :func:`load_checkpoint` fills, e.g. the training episodes that set a resumed curriculum)."""
    return dict(_read(_resolve(path), map_location)["extra"])
