"""RLPD's symmetric sampling in the learner loop (OffPolicyLoop.mix_in_buffer): each batch takes a fixed share from
another run's replay buffer, kept apart, and the rest from the run's own; the TD errors go back to each buffer."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from tensordict import TensorDict
from test_adaptation import ROOT, SMALL

from peginsert.components.replay import FrameOncePrioritizedReplayBuffer
from peginsert.pipelines.adaptation import finetune, finetune_config
from peginsert.pipelines.checkpoint import load_checkpoint, save_checkpoint
from peginsert.pipelines.offpolicy import OffPolicyLoop
from peginsert.pipelines.sac import train


def _buffer(first_pose: float, n: int = 40, batch_size: int = 8) -> FrameOncePrioritizedReplayBuffer:
    """One episode of `n` transitions whose poses count up from `first_pose` (which buffer a row came from)."""
    rb = FrameOncePrioritizedReplayBuffer(capacity=64, batch_size=batch_size, image_keys=("camera_0",))
    if n:
        obs = torch.randint(0, 256, (n + 1, 4, 4, 3), dtype=torch.uint8)
        pose = first_pose + torch.arange(n + 1, dtype=torch.float32)[:, None]
        rb.extend(TensorDict({"camera_0": obs[:-1], "pose": pose[:-1], "action": torch.zeros(n, 4),
                              "next": {"camera_0": obs[1:], "pose": pose[1:], "reward": torch.zeros(n, 1),
                                       "done": torch.arange(n)[:, None] == n - 1}}, [n]))
    return rb


class _NoActors:
    def shutdown(self, timeout=None):
        pass


def _loop(tmp_path, own):
    updater = SimpleNamespace(num_updates=0, state_dict=dict, optimizers={})
    return OffPolicyLoop(collector=_NoActors(), buffer=own, updater=updater, modules={}, loggers=None,
                         run_dir=tmp_path, total_env_steps=10, progress=False)


def _saved_source(tmp_path, n=40):
    return save_checkpoint(tmp_path / "source" / "last.pt", modules={}, optimizers={}, counters={}, config={},
                           replay_buffer=_buffer(1000.0, n))


def test_each_batch_takes_its_share_from_the_source_and_the_td_errors_go_back_to_each_buffer(tmp_path):
    np.random.seed(0)  # the prioritized samplers draw from numpy's global RNG
    loop = _loop(tmp_path, _buffer(0.0))
    loop.mix_in_buffer(_saved_source(tmp_path), _buffer(0.0, n=0), 0.25)  # round(0.25 * 8) = 2 of every 8
    assert len(loop.source_buffer) == len(loop.buffer) == 41  # 40 transitions + the pad after the done one
    batch = loop._sample()
    pose = batch.get("pose")[:, 0]
    assert batch.shape == (8,) and (pose[:2] >= 1000).all() and (pose[2:] < 1000).all()
    assert torch.equal(batch.get(("next", "pose")), batch.get("pose") + 1)  # each half's next steps are its own
    # a large TD error on the source rows and on one own row: each buffer then favours the rows it was sent
    index = batch.get("index")
    batch.set("td_error", torch.tensor([50.0, 50.0] + [50.0] + [1e-3] * 5))
    loop._update_priority(batch)
    drawn_source = np.bincount(loop.source_buffer.sample(4000).get("index").numpy(), minlength=41)
    drawn_own = np.bincount(loop.buffer.sample(4000).get("index").numpy(), minlength=41)

    def share(rows, low):  # PER: p_i ~ priority_i ** 0.6; the 40 rows start at priority 1, the pad is never drawn
        high, low = set(rows), set(low) - set(rows)
        return len(high) * 50 ** 0.6 / (len(high) * 50 ** 0.6 + len(low) * 1e-3 ** 0.6 + 40 - len(high) - len(low))

    source_rows, own_row = index[:2].unique().tolist(), int(index[2])
    assert drawn_source[source_rows].sum() / 4000 == pytest.approx(share(source_rows, []), abs=0.03)
    assert drawn_own[own_row] / 4000 == pytest.approx(share([own_row], index[3:].tolist()), abs=0.03)
    assert len(loop.buffer) == 41 and len(loop.source_buffer) == 41  # sampling wrote nothing into either


@pytest.mark.parametrize("fraction", [0.0, 1.0, 0.01, -0.5])
def test_a_share_that_leaves_a_buffer_no_row_is_refused_with_its_value(tmp_path, fraction):
    loop = _loop(tmp_path, _buffer(0.0))
    with pytest.raises(ValueError, match=f"lie in \\(0, 1\\); got {fraction}"):
        loop.mix_in_buffer(tmp_path / "x.pt", _buffer(0.0, n=0), fraction)


def test_a_source_smaller_than_its_share_is_refused(tmp_path):
    loop = _loop(tmp_path, _buffer(0.0, batch_size=128))
    with pytest.raises(ValueError, match="holds 21 transitions, fewer than its share of each batch \\(64\\)"):
        loop.mix_in_buffer(_saved_source(tmp_path, n=20), _buffer(0.0, n=0), 0.5)


def test_finetune_mixing_the_source_buffer_in_learns_from_the_first_half_batch_and_stores_only_its_own(tmp_path):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose(config_name="train", overrides=[*SMALL, "train.save_buffer=true"])
    run = tmp_path / "run"
    train(cfg, run)
    checkpoint = run / "checkpoints" / "last.pt"
    c = finetune_config(cfg, "part2", checkpoint, episodes=2, trials=0, source_fraction=0.5)
    assert (c.init_buffer, c.init_buffer_fraction, c.train.learning_starts) == (False, 0.5, 64)
    with pytest.raises(ValueError, match="exclusive of keep_source_buffer; got 0.5"):
        finetune_config(cfg, "part2", checkpoint, episodes=2, trials=0, source_fraction=0.5, keep_source_buffer=True)

    def stored(path):
        buffer = instantiate(cfg.buffer)
        load_checkpoint(path, modules={}, optimizers={}, replay_buffer=buffer, restore_rng=False)
        return len(buffer)

    before = stored(checkpoint)
    mixed = finetune(run, "part2", tmp_path / "mixed", episodes=2, trials=0, source_fraction=0.5)
    assert mixed["env_steps"] >= 64  # two episodes of the untrained-on part: the own half of a batch is there
    assert json.loads((tmp_path / "mixed" / "summary.json").read_text())["updates"] > 0
    assert stored(tmp_path / "mixed" / "checkpoints" / "last.pt") == mixed["env_steps"]  # the source stays apart
    assert stored(checkpoint) == before


def test_train_refuses_a_buffer_fraction_without_a_run_to_take_it_from(tmp_path):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose(config_name="train", overrides=[*SMALL, "+init_buffer_fraction=0.5"])
    with pytest.raises(ValueError, match="init_buffer_fraction=0.5 .* needs init_from \\(got None\\)"):
        train(cfg, tmp_path / "run")
