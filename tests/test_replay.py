"""Frame-once prioritized replay (components/replay.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from mock_insertion_env import CAMERA_KEYS, MockInsertionEnv
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

from peginsert.components.replay import (
    FrameOncePrioritizedReplayBuffer,
    bytes_per_transition,
    exclude_rows,
    make_replay_buffer,
    num_transitions,
    storage_columns,
    total_priority,
)


class Actor:
    """A TorchRL collector over a mock env (random policy) whose batches carry a unique ``row_id``."""

    def __init__(
        self,
        seed,
        truth,
        counter,
        *,
        image_shape=(8, 8),
        max_steps=7,
        success_prob=0.1,
        env_batch=(),
        frames_per_batch=10,
    ):
        torch.manual_seed(seed)
        env = MockInsertionEnv(
            image_shape=image_shape,
            max_steps=max_steps,
            seed=seed,
            success_prob=success_prob,
            batch_size=env_batch,
        )
        env.set_seed(seed)
        self.collector = Collector(env, None, frames_per_batch=frames_per_batch, total_frames=-1)
        self.iterator = iter(self.collector)
        self.truth, self.counter = truth, counter

    def batch(self) -> TensorDict:
        td = next(self.iterator).clone()
        n = td.numel()
        row_id = torch.arange(self.counter[0], self.counter[0] + n).reshape(td.shape)
        self.counter[0] += n
        td.set("row_id", row_id)
        for rid, *frames in zip(
            row_id.reshape(-1).tolist(),
            *[td.get(("next", k)).reshape(n, *td.get(k).shape[td.ndim :]) for k in CAMERA_KEYS],
        ):
            self.truth[rid] = frames
        return td

    def close(self):
        self.collector.shutdown()


def check_sample(rb, truth, batch_size=64):
    sample = rb.sample(batch_size)
    for key in CAMERA_KEYS:
        assert sample.get(("next", key)).dtype == torch.uint8
        assert sample.get(key).dtype == torch.uint8
    for i, rid in enumerate(sample.get("row_id").tolist()):
        for k, key in enumerate(CAMERA_KEYS):
            assert torch.equal(sample.get(("next", key))[i], truth[rid][k]), (rid, key)
    assert "priority_weight" in sample.keys() and "_weight" in sample.keys() and "index" in sample.keys()
    assert torch.isfinite(sample.get("_weight")).all() and (sample.get("_weight") > 0).all()
    return sample


def storage_keys(rb):
    return set(rb.storage._storage.keys(include_nested=True, leaves_only=True))


def test_next_frames_match_truth_interleaved_actors_and_wraparound():
    truth, counter = {}, [0]
    # three "actors" whose trajectory ids collide (each collector counts from 0), one of them with a
    # batched env (collector batches [2, 5]); episodes end by truncation (7 steps) or success
    actors = [
        Actor(1, truth, counter),
        Actor(2, truth, counter),
        Actor(3, truth, counter, env_batch=(2,), max_steps=5),
    ]
    rb = FrameOncePrioritizedReplayBuffer(capacity=64, batch_size=None)
    try:
        saw_done = saw_wrap = False
        for step in range(30):
            td = actors[step % 3].batch()
            saw_done |= bool(td.get(("next", "done")).any())
            rb.extend(td)
            saw_wrap |= rb.write_count > rb.capacity
            if len(rb) > 20:
                check_sample(rb, truth)
        assert saw_done and saw_wrap
        keys = storage_keys(rb)
        assert not any(("next", k) in keys for k in CAMERA_KEYS)
        assert all(k in keys for k in CAMERA_KEYS)
        assert all(rb.storage._storage.get(k).dtype == torch.uint8 for k in CAMERA_KEYS)
        # at most one pending (unsampleable) row per live trajectory: 4 envs
        cols = rb.storage._storage
        pending = ((cols.get("_next_index")[: len(rb)] < 0) & ~cols.get("_pad")[: len(rb)]).sum()
        assert int(pending) <= 4
        # a big sample covers most rows; none is a pad or pending
        sample = check_sample(rb, truth, batch_size=2000)
        assert not cols.get("_pad")[sample.get("index")].any()
    finally:
        for actor in actors:
            actor.close()


def rollout_chunks(seed, n_chunks, chunk=10, max_steps=7):
    """Hand-rolled chunks with resets inside and no trajectory ids (not a TorchRL collector)."""
    env = MockInsertionEnv(image_shape=(8, 8), max_steps=max_steps, seed=seed)
    torch.manual_seed(seed)
    td = env.reset()
    chunks = []
    for _ in range(n_chunks):
        rows = []
        for _ in range(chunk):
            td.set("action", env.action_spec.rand())
            out, td = env.step_and_maybe_reset(td)
            rows.append(out.clone())
        chunks.append(torch.stack(rows))
    return chunks


def test_without_trajectory_ids_pads_every_segment():
    truth = {}
    rb = FrameOncePrioritizedReplayBuffer(capacity=50, batch_size=None)
    rid = 0
    for td in rollout_chunks(0, 12):
        n = td.numel()
        td.set("row_id", torch.arange(rid, rid + n))
        for i in range(n):
            truth[rid + i] = [td.get(("next", k))[i] for k in CAMERA_KEYS]
        rid += n
        rb.extend(td)
        check_sample(rb, truth)
    assert rb.write_count > rb.capacity
    assert num_transitions(rb) < len(rb)  # pads present
    check_sample(rb, truth, batch_size=1000)


def test_shuffled_transitions_are_still_resolved():
    truth = {}
    rb = FrameOncePrioritizedReplayBuffer(capacity=100, batch_size=None)
    td = torch.cat(rollout_chunks(1, 3))
    n = td.numel()
    td.set("row_id", torch.arange(n))
    for i in range(n):
        truth[i] = [td.get(("next", k))[i] for k in CAMERA_KEYS]
    td = td[torch.randperm(n, generator=torch.Generator().manual_seed(0))]
    rb.extend(td)
    check_sample(rb, truth, batch_size=1000)
    assert num_transitions(rb) == n and len(rb) > n


def test_pending_row_is_excluded_until_its_trajectory_continues():
    truth, counter = {}, [0]
    actor = Actor(0, truth, counter, max_steps=100, success_prob=0.0)
    try:
        rb = FrameOncePrioritizedReplayBuffer(capacity=100, batch_size=500)
        first = actor.batch()
        idx = rb.extend(first)
        assert torch.equal(first.get("index"), idx)
        last = int(idx[-1])
        assert last not in rb.sample().get("index").tolist()  # its next frame is not known yet
        rb.update_priority(torch.tensor([last]), torch.tensor([1e6]))  # ignored: still pending
        assert last not in rb.sample().get("index").tolist()
        rb.extend(actor.batch())
        sample = check_sample(rb, truth, batch_size=500)
        assert last in sample.get("index").tolist()
        assert len(rb) == 20 and num_transitions(rb) == 20  # no pad needed for a continuing trajectory
    finally:
        actor.close()


def test_pads_never_sampled_even_after_priority_update():
    truth, counter = {}, [0]
    actor = Actor(0, truth, counter, max_steps=4, success_prob=0.0)
    try:
        rb = FrameOncePrioritizedReplayBuffer(capacity=100, batch_size=1000)
        for _ in range(3):
            rb.extend(actor.batch())
        pads = rb.storage._storage.get("_pad")[: len(rb)].nonzero().squeeze(-1)
        assert pads.numel() >= 6
        rb.update_priority(pads, torch.full((pads.numel(),), 1e3))
        sample = check_sample(rb, truth, batch_size=1000)
        assert not set(sample.get("index").tolist()) & set(pads.tolist())
    finally:
        actor.close()


def test_bytes_per_transition_about_half_of_naive():
    truth, counter = {}, [0]
    actor = Actor(0, truth, counter, image_shape=(64, 64), max_steps=50, success_prob=0.0)
    try:
        rb = FrameOncePrioritizedReplayBuffer(capacity=256, batch_size=None)
        naive = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=LazyTensorStorage(256))
        for _ in range(20):
            td = actor.batch()
            naive.extend(td.clone())
            rb.extend(td)
        img, img_naive = bytes_per_transition(rb, CAMERA_KEYS), bytes_per_transition(naive, CAMERA_KEYS)
        total, total_naive = bytes_per_transition(rb), bytes_per_transition(naive)
        frame = 64 * 64 * 3
        assert img_naive == 4 * frame
        assert img == pytest.approx(2 * frame * (1 + 1 / 50), rel=1e-6)  # one pad per 50-step episode
        assert 0.5 <= img / img_naive < 0.52
        assert total / total_naive < 0.53
        print(
            f"bytes/transition: frame-once {total:.0f} (images {img:.0f}), naive {total_naive:.0f} "
            f"(images {img_naive:.0f})"
        )
        check_sample(rb, truth)
    finally:
        actor.close()


def _priority_buffer(n=40):
    rb = FrameOncePrioritizedReplayBuffer(capacity=64, batch_size=4000, image_keys=("camera_0",))
    obs = torch.randint(0, 256, (n + 1, 4, 4, 3), dtype=torch.uint8)
    td = TensorDict(
        {
            "camera_0": obs[:-1],
            "pose": torch.arange(n, dtype=torch.float32)[:, None],
            "action": torch.zeros(n, 4),
            "next": {
                "camera_0": obs[1:],
                "pose": torch.arange(1, n + 1, dtype=torch.float32)[:, None],
                "reward": torch.zeros(n, 1),
                "done": torch.arange(n)[:, None] == n - 1,
            },
        },
        [n],
    )
    rb.extend(td)
    return rb, obs


def test_priority_update_changes_sampling_frequency_and_weights():
    np.random.seed(0)  # PrioritizedSampler draws from numpy's global RNG
    rb, obs = _priority_buffer()
    counts = np.bincount(rb.sample().get("index").numpy(), minlength=41)
    assert counts[40] == 0  # the pad after the done transition
    assert counts[:40].min() > 40  # uniform before any update (~100 each)
    rb.update_priority(torch.arange(40), torch.ones(40))
    rb.update_priority(torch.tensor([7]), torch.tensor([100.0]))
    sample = rb.sample()
    counts = np.bincount(sample.get("index").numpy(), minlength=41)
    p7 = 100**0.6 / (39 + 100**0.6)  # ~0.29 vs 1/40 uniform
    assert abs(counts[7] / 4000 - p7) < 0.03
    assert counts[7] > 8 * counts[:7].mean()
    weights = sample.get("_weight")
    assert torch.equal(weights, sample.get("priority_weight"))
    w7 = weights[sample.get("index") == 7].unique()
    assert w7.numel() == 1 and w7.item() == pytest.approx(100 ** (-0.6 * 0.4), rel=1e-4)
    assert torch.allclose(weights[sample.get("index") != 7], torch.ones(()))
    # next frames still right
    assert torch.equal(sample.get(("next", "camera_0")), obs[sample.get("index") + 1])


def test_update_priority_from_tensordict_td_error():
    np.random.seed(1)
    rb, _ = _priority_buffer()
    sample = rb.sample(4000)[:200]
    sample.set("td_error", torch.where(sample.get("index") == 3, 50.0, 0.1))
    rb.update_tensordict_priority(sample)
    counts = np.bincount(rb.sample().get("index").numpy(), minlength=41)
    assert counts[3] == counts.max()


def test_memmap_storage(tmp_path):
    truth, counter = {}, [0]
    actor = Actor(0, truth, counter)
    try:
        rb = FrameOncePrioritizedReplayBuffer(
            capacity=32, batch_size=None, storage="memmap", scratch_dir=tmp_path / "rb"
        )
        for _ in range(6):
            rb.extend(actor.batch())
            check_sample(rb, truth)
        assert any((tmp_path / "rb").rglob("*.memmap"))
        assert rb.storage._storage.get("camera_0").dtype == torch.uint8
        assert not any(("next", k) in storage_keys(rb) for k in CAMERA_KEYS)
    finally:
        actor.close()


def test_extend_rejects_compact_batches():
    rb = FrameOncePrioritizedReplayBuffer(capacity=8, batch_size=4, image_keys=("camera_0",))
    td = TensorDict(
        {
            "camera_0": torch.zeros(2, 2, 2, 3, dtype=torch.uint8),
            "next": {"done": torch.zeros(2, 1, dtype=torch.bool)},
        },
        [2],
    )
    with pytest.raises(KeyError, match="compact_obs"):
        rb.extend(td)
    with pytest.raises(RuntimeError, match="no sampleable"):
        rb.sample()


def test_concurrent_extend_and_sample_threads():
    """Ape-X style: a writer thread extends while the learner samples and updates priorities."""
    import threading

    truth, counter = {}, [0]
    actor = Actor(0, truth, counter)
    rb = FrameOncePrioritizedReplayBuffer(capacity=64, batch_size=None)
    batches = [actor.batch() for _ in range(40)]
    actor.close()
    rb.extend(batches[0])
    errors = []

    def writer():
        try:
            for td in batches[1:]:
                rb.extend(td)
        except Exception as err:  # pragma: no cover - reported below
            errors.append(err)

    thread = threading.Thread(target=writer)
    thread.start()
    for _ in range(60):
        sample = check_sample(rb, truth, batch_size=32)
        rb.update_priority(sample.get("index"), torch.rand(32))
    thread.join()
    assert not errors


def test_thesis_defaults_and_config_factory():
    rb = make_replay_buffer({"capacity": 1000}, beta=0.5)
    assert rb.capacity == 1000 and rb.prioritized_sampler.beta == 0.5
    default = FrameOncePrioritizedReplayBuffer()  # lazy storage: nothing allocated yet
    sampler = default.prioritized_sampler
    assert (default.capacity, sampler.alpha, sampler.beta, default._batch_size) == (50_000, 0.6, 0.4, 128)
    assert default.image_keys == ("camera_0", "camera_1")


def test_torchrl_internals_in_use():
    """The three TorchRL internals the frame-once buffer relies on (components/replay.py) still behave: fails
    loudly on an upgrade that moves them."""
    rb = TensorDictPrioritizedReplayBuffer(alpha=1.0, beta=0.4, storage=LazyTensorStorage(8), batch_size=64,
                                           priority_key="td_error")
    data = TensorDict({"x": torch.arange(6.0), "td_error": torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])}, [6])
    rb.extend(data)
    rb.update_tensordict_priority(rb[torch.arange(6)].set("td_error", data["td_error"]))
    columns = storage_columns(rb.storage)
    assert columns.shape == (8,) and torch.equal(columns["x"][:6], torch.arange(6.0))
    eps = rb.prioritized_sampler._eps
    assert total_priority(rb.prioritized_sampler, 6) == pytest.approx(float((data["td_error"] + eps).sum()))
    exclude_rows(rb.prioritized_sampler, torch.tensor([0, 5]))
    assert total_priority(rb.prioritized_sampler, 6) == pytest.approx(float((data["td_error"][1:5] + eps).sum()))
    drawn = torch.cat([rb.sample()["x"] for _ in range(10)])
    assert not ((drawn == 0) | (drawn == 5)).any()
    assert callable(getattr(type(rb), "_sample", None)) and hasattr(rb, "_replay_lock")  # overridden hooks
