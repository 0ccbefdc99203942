"""Prioritized replay that stores every camera frame once (thesis §3.5.1, Table A.1).

The learner of the thesis samples transitions ``(o_t, a_t, r_t, o_{t+1})`` with prioritized experience
replay (alpha=0.6, beta=0.4, capacity 50 000, priorities from the TD error), while Ape-X actors push
rollouts of 10 transitions.  A collector batch holds every frame twice: as ``camera_k`` of row ``t``
and as ``("next", camera_k)`` of row ``t - 1``.  Images dominate the memory (two 64x64x3 uint8 frames
are 24 KiB, the state is 100 bytes), so :class:`FrameOncePrioritizedReplayBuffer` drops the
``("next", camera_k)`` copies and rebuilds them at sampling time from the row that holds the next
observation.  TorchRL's ``NextStateReconstructor`` only works on adjacent rows of a sampled slice, so
under (non-slice) prioritized sampling the next frame must be gathered from storage.

Design (one storage row per transition, plus one extra row per *finished* episode):

* Every stored row carries five small private entries: ``_uid`` (the buffer's write count when the row
  was written: unique forever), ``_next_index`` / ``_next_uid`` (storage index and uid of the row whose
  ``camera_k`` is this transition's next frame, ``-1`` while unknown), ``_traj_id`` (the collector's
  ``("collector", "traj_ids")``, ``-1`` without it) and ``_pad`` (bool).
* ``extend`` flattens a ``[T]`` or ``[N, T]`` batch (time contiguous per env) and cuts it into
  segments: a segment ends at a done transition, where the trajectory id changes, at the end of an env
  row, at the end of the batch, and wherever row ``i + 1``'s observation is not row ``i``'s next
  observation (checked on the non-image entries, see below; so even shuffled transitions are stored
  correctly).  Inside a segment the next frame of row ``i`` is row ``i + 1``.
* A segment that ends with ``done`` gets a **pad row** written right after it: a copy of the last
  transition whose observation entries hold the final next observation.  Pads have sampling priority
  exactly 0 (sum-tree leaf 0, min-tree leaf +inf), so they are never sampled and do not disturb the
  importance weights.  Without trajectory ids every segment end gets a pad (always correct).
* A segment that ends *without* ``done`` (an Ape-X chunk of 10 steps whose trajectory continues in a
  later ``extend``, possibly after chunks of other actors) leaves its last row **pending**: it is
  stored with priority 0 and ``_next_index = -1``.  When a later batch starts a segment with the same
  trajectory id whose observation equals the pending row's ``next`` observation (all non-image
  entries present both at the root and under ``"next"``: pose, twist, wrench, flags, step count...,
  compared exactly, which also protects against trajectory ids reused by another actor or by a
  restarted collector), the pending row is linked to that segment's first row and gets the default
  (max) priority.  A pending row whose trajectory never continues stays unsampled until overwritten.
* Ring-buffer overwrite is safe: a successor is always written after its predecessor and the ring
  overwrites oldest rows first, so a live row's successor is live.  ``sample`` still validates it
  (``_uid[_next_index] == _next_uid``) and raises if the invariant were ever broken.
* Every state lives in the storage and in the sampler's trees, so TorchRL's ``dumps``/``loads``
  restore the buffer completely (used by :mod:`peginsert.pipelines.checkpoint`).

Memory: with 10-step chunks and episodes of ``L`` steps the images cost ``(1 + 1/L)`` frames per
camera and transition instead of 2 (about half); the capacity counts rows, pads included.

Limits: 1-D storages only, no replay-buffer transforms, batches must carry ``("next", camera_k)``
(i.e. not ``compact_obs``), and split/padded trajectories (``("collector", "mask")``) are not
supported.  Two segments of the same trajectory inside one ``extend`` call are not linked to each
other (the earlier one stays pending: never wrong, only one transition lost).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictPrioritizedReplayBuffer
from torchrl.data.replay_buffers.storages import Storage, TensorStorage

from peginsert.envs.mdp import CAMERA_KEYS

# --- TorchRL internals (torchrl 0.14.1) -----------------------------------------------------------------
# The frame-once buffer needs what TorchRL's public API does not offer: the storage's column tensordict
# (reads and writes of a column at arbitrary rows), priority leaves of exactly 0 (never-sampled rows) and
# the total priority. They are used only through these three functions, and the buffer subclass overrides
# ReplayBuffer's `_sample` under its `_replay_lock`. tests/test_replay.py::test_torchrl_internals_in_use
# fails loudly if an upgrade moves any of them.


def storage_columns(storage: TensorStorage) -> TensorDictBase:
    """The tensordict a TensorStorage keeps its rows in (``[capacity]``, written rows first)."""
    return storage._storage


def exclude_rows(sampler, index: torch.Tensor) -> None:
    """Priority exactly 0 for ``index`` (sum-tree leaf 0, min-tree leaf +inf): never sampled, and no effect
    on the importance weights."""
    index = index.to(device=sampler.device, dtype=torch.long)
    sampler._sum_tree[index] = torch.zeros(index.shape, dtype=sampler.dtype, device=sampler.device)
    sampler._min_tree[index] = torch.full(index.shape, math.inf, dtype=sampler.dtype, device=sampler.device)


def total_priority(sampler, n: int) -> float:
    """Sum of the first ``n`` priority leaves (0: nothing sampleable)."""
    return float(sampler._sum_tree.query(0, n))

__all__ = [
    "FrameOncePrioritizedReplayBuffer",
    "make_replay_buffer",
    "bytes_per_transition",
    "num_transitions",
]

_UID = "_uid"
_NEXT_INDEX = "_next_index"
_NEXT_UID = "_next_uid"
_TRAJ_ID = "_traj_id"
_PAD = "_pad"
PRIVATE_KEYS = (_UID, _NEXT_INDEX, _NEXT_UID, _TRAJ_ID, _PAD)
TRAJ_ID_KEY = ("collector", "traj_ids")


def _make_storage(storage, capacity: int, device, scratch_dir) -> Storage:
    if isinstance(storage, Storage):
        return storage
    if storage == "tensor":
        return LazyTensorStorage(capacity, device=device or "cpu")
    if storage == "memmap":
        return LazyMemmapStorage(
            capacity, scratch_dir=None if scratch_dir is None else str(scratch_dir), device=device or "cpu"
        )
    raise ValueError(f"storage must be 'tensor', 'memmap' or a TorchRL Storage, got {storage!r}.")


class FrameOncePrioritizedReplayBuffer(TensorDictPrioritizedReplayBuffer):
    """TorchRL prioritized replay buffer that keeps each camera frame once (see the module docstring).

    Args:
        image_keys: observation keys whose ``("next", key)`` copies are dropped and rebuilt.
        capacity: number of storage rows (thesis: 50 000).
        alpha / beta / eps: PER exponents (thesis: 0.6 / 0.4).
        batch_size: default sample size (thesis: 128).
        storage: ``"tensor"`` (``LazyTensorStorage``), ``"memmap"`` (``LazyMemmapStorage`` in
            ``scratch_dir``) or a TorchRL ``TensorStorage`` (whose ``max_size`` wins over ``capacity``).
        scratch_dir: directory of the memmap storage (``None``: a temporary one).
        device: storage device (images stay uint8 there); the priority trees stay on the CPU.
        done_key: per-transition done flag that ends an episode.
        traj_key: trajectory-id entry written by TorchRL collectors.
        priority_key: entry read by :meth:`update_tensordict_priority` (and by :meth:`extend` when the
            actors send priorities).
        generator: optional ``torch.Generator`` for sampling (``None``: numpy's global RNG, which
            :mod:`peginsert.pipelines.checkpoint` saves and restores).

    ``sample()`` returns the stored entries plus ``("next", key)`` for every image key, ``index`` and
    the importance weights as ``priority_weight`` (the key ``SACLoss`` reads) and ``_weight`` (alias).
    """

    def __init__(
        self,
        *,
        image_keys: Sequence[str] = CAMERA_KEYS,
        capacity: int = 50_000,
        alpha: float = 0.6,
        beta: float = 0.4,
        eps: float = 1e-8,
        batch_size: int | None = 128,
        storage: str | Storage = "tensor",
        scratch_dir: str | Path | None = None,
        device: torch.device | str | None = None,
        done_key=("next", "done"),
        traj_key=TRAJ_ID_KEY,
        priority_key="td_error",
        generator: torch.Generator | None = None,
    ) -> None:
        storage = _make_storage(storage, capacity, device, scratch_dir)
        if not isinstance(storage, TensorStorage):
            raise TypeError(f"{type(self).__name__} needs a TensorStorage, got {type(storage).__name__}.")
        super().__init__(
            alpha=alpha,
            beta=beta,
            eps=eps,
            storage=storage,
            batch_size=batch_size,
            priority_key=priority_key,
            generator=generator,
            sampler_device="cpu",  # CPU sum/min trees: TorchRL's CUDA trees need a CUDA-built wheel
        )
        if self.storage.ndim != 1:
            raise ValueError(f"{type(self).__name__} supports 1-D storages only.")
        self.image_keys = tuple(image_keys)
        if not self.image_keys:
            raise ValueError("image_keys must name at least one image entry.")
        self.done_key = done_key
        self.traj_key = traj_key
        self.capacity = int(self.storage.max_size)

    # ------------------------------------------------------------------ helpers
    def _columns(self) -> TensorDictBase:
        return storage_columns(self.storage)

    def _exclude_from_sampling(self, index: torch.Tensor) -> None:
        if index.numel():
            exclude_rows(self.prioritized_sampler, index)

    def _sampleable(self, index: torch.Tensor) -> torch.Tensor:
        """True for stored rows whose next frame is known (not a pad, not pending)."""
        return self._columns().get(_NEXT_INDEX)[index.to(self.storage.device)].to(index.device) >= 0

    @staticmethod
    def _match_keys(flat: TensorDictBase, skip: set) -> list:
        keys = []
        for key in flat.keys(include_nested=True, leaves_only=True):
            tkey = key if isinstance(key, tuple) else (key,)
            if tkey[0] in ("next", "collector", "index") or key in skip or tkey[-1] in skip:
                continue
            if ("next", *tkey) in flat.keys(include_nested=True, leaves_only=True):
                keys.append(tkey)
        return keys

    def _find_pending(self, flat: TensorDictBase, starts: torch.Tensor, traj: torch.Tensor, match_keys):
        """Pending storage rows continued by the segments starting at ``starts`` (before writing)."""
        if len(self) == 0 or starts.numel() == 0:
            return []
        cols = self._columns()
        n = len(self.storage)
        next_index = cols.get(_NEXT_INDEX)[:n]
        pad = cols.get(_PAD)[:n]
        pending = ((next_index < 0) & ~pad).nonzero().squeeze(-1).cpu()
        if pending.numel() == 0:
            return []
        pending_traj = cols.get(_TRAJ_ID)[pending].cpu()
        links = []
        for s in starts.tolist():
            for c in pending[pending_traj == traj[s]].tolist():
                if all(
                    torch.equal(cols.get(("next", *k))[c].cpu(), flat.get(k)[s].cpu()) for k in match_keys
                ):
                    links.append((c, int(cols.get(_UID)[c]), s))
                    break
        return links

    # ------------------------------------------------------------------ writing
    def add(self, data: TensorDictBase) -> torch.Tensor:
        return self.extend(data.unsqueeze(0))

    def extend(self, tensordicts: TensorDictBase, *, update_priority: bool | None = None) -> torch.Tensor:
        """Store a collector batch (``[T]`` or ``[N, T]``) once per frame; returns the storage indices.

        ``tensordicts`` gets an ``index`` entry (storage row of every transition) like TorchRL's buffers.
        Writing, linking and excluding happen under the buffer's (re-entrant) replay lock, so a sampling
        thread never sees a pad or pending row with a non-zero priority.
        """
        with self._replay_lock:
            return self._extend_frame_once(tensordicts, update_priority)

    def _extend_frame_once(self, tensordicts: TensorDictBase, update_priority: bool | None) -> torch.Tensor:
        if not isinstance(tensordicts, TensorDictBase):
            raise TypeError(f"{type(self).__name__}.extend expects a TensorDict, got {type(tensordicts)}.")
        td = tensordicts
        if td.ndim == 0:
            td = td.unsqueeze(0)
        if td.ndim > 2:
            raise ValueError(f"expected a batch [T] or [N, T] of transitions, got {tuple(td.shape)}.")
        keys = set(td.keys(include_nested=True, leaves_only=True))
        missing = [("next", k) for k in self.image_keys if ("next", k) not in keys or k not in keys]
        if missing:
            raise KeyError(
                f"extend needs both {self.image_keys} and their ('next', key) copies; missing {missing} "
                "(collect with compact_obs=False)."
            )
        if self.done_key not in keys:
            raise KeyError(f"extend needs the done flag {self.done_key!r}.")
        length = td.shape[-1]
        flat = td.reshape(-1)
        n_rows = flat.numel()
        done = flat.get(self.done_key).reshape(n_rows, -1).any(-1).cpu()
        traj = flat.get(self.traj_key, None)
        has_ids = traj is not None
        traj = (
            traj.reshape(n_rows).to("cpu", torch.int64)
            if has_ids
            else torch.full((n_rows,), -1, dtype=torch.int64)
        )

        match_keys = self._match_keys(flat, set(self.image_keys) | set(PRIVATE_KEYS))
        end = done.clone()
        end[length - 1 :: length] = True  # end of every env row (and of the batch)
        if has_ids:
            end[:-1] |= traj[1:] != traj[:-1]
        for key in match_keys:  # row i + 1 must start where row i ended, else cut the segment
            same = flat.get(("next", *key))[:-1] == flat.get(key)[1:]
            end[:-1] |= ~same.reshape(n_rows - 1, -1).all(-1).cpu()
        need_pad = done if has_ids else (done | end)
        start = torch.zeros(n_rows, dtype=torch.bool)
        start[0] = True
        start[1:] = end[:-1]

        n_pad = int(need_pad.sum())
        n_out = n_rows + n_pad
        if n_out > self.capacity:
            raise ValueError(f"a batch of {n_out} rows (pads included) exceeds the capacity {self.capacity}.")

        # links to pending rows of earlier batches (read before this write may overwrite them)
        links = self._find_pending(flat, start.nonzero().squeeze(-1), traj, match_keys) if has_ids else []

        # rows to write: every transition, and a pad after each segment that needs one
        pos = torch.arange(n_rows)
        out_pos = pos + torch.cumsum(need_pad.long(), 0) - need_pad.long()
        src = torch.repeat_interleave(pos, 1 + need_pad.long())
        is_pad = torch.zeros(n_out, dtype=torch.bool)
        pad_pos = out_pos[need_pad] + 1
        is_pad[pad_pos] = True
        out = flat.exclude(*[("next", k) for k in self.image_keys], "index")[src.to(flat.device)]
        for key in [*[(k,) for k in self.image_keys], *match_keys]:
            out.get(key)[pad_pos] = flat.get(("next", *key))[need_pad.to(flat.device)]

        base = int(self.write_count)
        uid = base + torch.arange(n_out)
        linked_in_batch = torch.zeros(n_out, dtype=torch.bool)  # real rows whose next row follows them
        linked_in_batch[out_pos[~end]] = True
        linked_in_batch[out_pos[need_pad]] = True
        next_uid = torch.where(linked_in_batch, uid + 1, torch.full_like(uid, -1))
        dev = out.device
        out.set(_UID, uid.to(dev))
        out.set(_NEXT_UID, next_uid.to(dev))
        out.set(_NEXT_INDEX, torch.full((n_out,), -1, dtype=torch.int64, device=dev))
        out.set(_TRAJ_ID, traj[src].to(dev))
        out.set(_PAD, is_pad.to(dev))

        index = super().extend(out, update_priority=False)
        index = torch.as_tensor(index).reshape(-1).cpu()

        cols = self._columns()
        sdev = cols.get(_NEXT_INDEX).device
        rows = linked_in_batch.nonzero().squeeze(-1)
        cols.get(_NEXT_INDEX)[index[rows].to(sdev)] = index[rows + 1].to(sdev)
        if update_priority is not False:
            priority = out.get(self.priority_key, None)
            if priority is not None:
                TensorDictPrioritizedReplayBuffer.update_priority(self, index, priority)
        self._exclude_from_sampling(index[~linked_in_batch])  # pads and pending rows
        for c, c_uid, s in links:
            if int(cols.get(_UID)[c]) != c_uid:  # the pending row was overwritten by this very write
                continue
            cols.get(_NEXT_INDEX)[c] = int(index[out_pos[s]])
            cols.get(_NEXT_UID)[c] = base + int(out_pos[s])
            self.prioritized_sampler.mark_update(torch.tensor([c]), storage=self.storage)

        rows_index = index[out_pos].reshape(td.shape).to(tensordicts.device or "cpu")
        try:
            tensordicts.set("index", rows_index.reshape(tensordicts.shape))
        except (RuntimeError, ValueError):  # locked / shape-changed inputs: the return value suffices
            pass
        return index[out_pos]

    # ------------------------------------------------------------------ sampling
    def _sample(self, batch_size: int):
        with self._replay_lock:
            return self._sample_frame_once(batch_size)

    def _sample_frame_once(self, batch_size: int):
        n = len(self.storage)
        if n == 0 or total_priority(self.prioritized_sampler, n) <= 0:
            raise RuntimeError(
                "no sampleable transition yet: every stored row is a pad or waits for the next chunk of "
                "its trajectory."
            )
        data, info = super()._sample(batch_size)
        cols = self._columns()
        sdev = cols.get(_NEXT_INDEX).device
        next_index = data.get(_NEXT_INDEX).to(sdev)
        if (next_index < 0).any():
            raise RuntimeError("sampled a pad or pending row: its priority should be 0 (internal error).")
        if not torch.equal(cols.get(_UID)[next_index], data.get(_NEXT_UID).to(sdev)):
            raise RuntimeError(
                "the row holding a sampled transition's next frame was overwritten (internal error: "
                "the round-robin writer should make this impossible)."
            )
        data = data.exclude(*PRIVATE_KEYS)
        for key in self.image_keys:
            data.set(("next", key), cols.get(key)[next_index].to(data.device))
        weight = info.get("priority_weight")
        if weight is not None:
            info["_weight"] = weight
        return data, info

    # ------------------------------------------------------------------ priorities
    def update_priority(self, index, priority) -> None:
        """Set priorities (e.g. ``|TD error|``) of sampled rows; rows since overwritten by a pad or a
        pending transition are skipped, so their zero priority is kept."""
        index = torch.as_tensor(index, dtype=torch.long).reshape(-1)
        priority = torch.as_tensor(priority).detach()
        if priority.numel() == 1:
            priority = priority.reshape(()).expand(index.shape)
        priority = priority.reshape(index.shape[0], -1).amax(-1) if priority.ndim > 1 else priority
        priority = priority.reshape(index.shape)
        with self._replay_lock:
            keep = self._sampleable(index)
            if keep.any():
                super().update_priority(index[keep], priority[keep.to(priority.device)])

    @property
    def num_transitions(self) -> int:
        """Stored transitions (rows that are not pads)."""
        return num_transitions(self)


def make_replay_buffer(cfg: dict | None = None, **kwargs) -> FrameOncePrioritizedReplayBuffer:
    """Build the buffer from a plain config mapping and/or keyword arguments (keywords win)."""
    return FrameOncePrioritizedReplayBuffer(**{**dict(cfg or {}), **kwargs})


def num_transitions(buffer) -> int:
    """Number of stored transitions of a TorchRL buffer (pad rows of the frame-once buffer excluded)."""
    storage = buffer.storage
    n = len(storage)
    if n == 0:
        return 0
    cols = storage_columns(storage)
    if _PAD in cols.keys():
        return n - int(cols.get(_PAD)[:n].sum())
    return n


def bytes_per_transition(buffer, keys: Sequence[str] | None = None) -> float:
    """Storage bytes per stored transition of a TorchRL tensor-storage buffer.

    Computed from the storage tensors: ``sum(t.nbytes / capacity) * len(storage) / n_transitions``.
    ``keys`` restricts the sum to entries whose last key element is listed (e.g. the camera keys, which
    then counts ``("next", camera)`` too in a naive buffer).
    """
    storage = buffer.storage
    n = len(storage)
    if n == 0:
        raise ValueError("the buffer is empty.")
    cols = storage_columns(storage)
    total = 0.0
    for key, tensor in cols.items(include_nested=True, leaves_only=True):
        last = key[-1] if isinstance(key, tuple) else key
        if keys is not None and last not in keys:
            continue
        total += tensor.nbytes / tensor.shape[0] * n
    return total / num_transitions(buffer)
