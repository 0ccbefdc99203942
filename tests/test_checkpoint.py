"""Checkpoints (pipelines/checkpoint.py): complete, atomic, weights-only, and a bitwise resume."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torch import nn

from peginsert.components.replay import FrameOncePrioritizedReplayBuffer
from peginsert.pipelines import checkpoint as ckpt
from peginsert.pipelines.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

OBS, ACT = 5, 2


class MiniSACLoss(nn.Module):
    """SAC-shaped module: actor, critic, target critic (buffers) and log-alpha."""

    def __init__(self):
        super().__init__()
        self.actor = nn.Sequential(nn.Linear(OBS + 1, 16), nn.ReLU(), nn.Dropout(0.1), nn.Linear(16, ACT))
        self.critic = nn.Sequential(nn.Linear(OBS + 1 + ACT, 16), nn.ReLU(), nn.Linear(16, 1))
        self.target = nn.Sequential(nn.Linear(OBS + 1 + ACT, 16), nn.ReLU(), nn.Linear(16, 1))
        self.target.load_state_dict(self.critic.state_dict())
        self.target.requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(np.log(0.01), dtype=torch.float32))


def make_objects(seed):
    torch.manual_seed(seed)
    loss = MiniSACLoss()
    optimizers = {
        "actor": torch.optim.Adam(loss.actor.parameters(), lr=3e-4),
        "critic": torch.optim.Adam(loss.critic.parameters(), lr=3e-4),
        "alpha": torch.optim.Adam([loss.log_alpha], lr=3e-4, betas=(0.5, 0.999)),
    }
    return loss, optimizers


def seed_all(seed):
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def features(td, next_=False):
    prefix = ("next",) if next_ else ()
    image = td.get((*prefix, "camera_0")).float().mean((-3, -2, -1), keepdim=False)[:, None] / 255
    return torch.cat([td.get((*prefix, "pose")), image], -1)


def new_chunk(state, steps=4):
    """A chunk of a random trajectory continuing from ``state`` (kept in the checkpoint's ``extra``)."""
    obs, traj, t = state["obs"], state["traj"], state["t"]
    rows = []
    for _ in range(steps):
        nxt = {"pose": torch.randn(OBS), "camera_0": torch.randint(0, 256, (4, 4, 3), dtype=torch.uint8)}
        t += 1
        done = t % 10 == 0
        rows.append(
            TensorDict(
                {
                    **obs,
                    "action": torch.rand(ACT) * 2 - 1,
                    "collector": {"traj_ids": torch.tensor(traj)},
                    "next": {**nxt, "reward": torch.randn(1), "done": torch.tensor([done])},
                },
                [],
            )
        )
        if done:
            traj += 1
            nxt = {"pose": torch.randn(OBS), "camera_0": torch.randint(0, 256, (4, 4, 3), dtype=torch.uint8)}
        obs = nxt
    state.update(obs=obs, traj=traj, t=t)
    return torch.stack(rows)


def train(loss, optimizers, rb, state, counters, n_updates):
    for _ in range(n_updates):
        rb.extend(new_chunk(state))
        counters["frames"] += 4
        if len(rb) < 8:
            continue
        batch = rb.sample(8)
        obs, next_obs = features(batch), features(batch, next_=True)
        with torch.no_grad():
            next_action = torch.tanh(loss.actor(next_obs))
            target_q = batch.get(("next", "reward")) + 0.95 * loss.target(
                torch.cat([next_obs, next_action], -1)
            )
        q = loss.critic(torch.cat([obs, batch.get("action")], -1))
        td_error = (q - target_q).abs().detach().squeeze(-1)
        critic_loss = (batch.get("_weight")[:, None] * (q - target_q) ** 2).mean()
        optimizers["critic"].zero_grad()
        critic_loss.backward()
        optimizers["critic"].step()
        noise = random.gauss(0.0, 0.1)  # python RNG in the loop too
        action = torch.tanh(loss.actor(obs) + noise)
        actor_loss = (
            loss.log_alpha.exp().detach() * action.pow(2).sum(-1)
            - loss.critic(torch.cat([obs, action], -1)).squeeze(-1)
        ).mean()
        optimizers["actor"].zero_grad()
        actor_loss.backward()
        optimizers["actor"].step()
        alpha_loss = -(loss.log_alpha * (action.pow(2).sum(-1).detach() - 1.0)).mean()
        optimizers["alpha"].zero_grad()
        alpha_loss.backward()
        optimizers["alpha"].step()
        with torch.no_grad():
            for p_t, p in zip(loss.target.parameters(), loss.critic.parameters()):
                p_t.lerp_(p, 0.01)
        rb.update_priority(batch.get("index"), td_error)
        counters["updates"] += 1


def make_rb():
    return FrameOncePrioritizedReplayBuffer(capacity=48, batch_size=None, image_keys=("camera_0",))


def fresh_state():
    return {
        "obs": {"pose": torch.zeros(OBS), "camera_0": torch.zeros(4, 4, 3, dtype=torch.uint8)},
        "traj": 0,
        "t": 0,
    }


def params(module):
    return {k: v.clone() for k, v in module.state_dict().items()}


def test_resume_is_bitwise_identical(tmp_path):
    n = 15
    seed_all(0)
    loss_a, opt_a = make_objects(0)
    rb_a, state_a, counters_a = make_rb(), fresh_state(), {"frames": 0, "updates": 0}
    train(loss_a, opt_a, rb_a, state_a, counters_a, 2 * n)

    seed_all(0)
    loss_b, opt_b = make_objects(0)
    rb_b, state_b, counters_b = make_rb(), fresh_state(), {"frames": 0, "updates": 0}
    train(loss_b, opt_b, rb_b, state_b, counters_b, n)
    save_checkpoint(
        tmp_path,
        modules={"loss": loss_b},
        optimizers=opt_b,
        counters=counters_b,
        config={"seed": 0},
        replay_buffer=rb_b,
        extra={"env_state": state_b},
    )
    del loss_b, opt_b, rb_b, state_b
    seed_all(123)  # a new process would start from other RNG states
    loss_c, opt_c = make_objects(7)
    rb_c = make_rb()
    meta = load_checkpoint(tmp_path, modules={"loss": loss_c}, optimizers=opt_c, replay_buffer=rb_c)
    state_c, counters_c = meta["extra"]["env_state"], meta["counters"]
    assert counters_c == {"frames": 4 * n, "updates": n - 1}
    train(loss_c, opt_c, rb_c, state_c, counters_c, n)

    assert counters_c == counters_a
    for key, value in params(loss_a).items():
        assert torch.equal(value, loss_c.state_dict()[key]), key
    for name in opt_a:
        sa, sc = opt_a[name].state_dict()["state"], opt_c[name].state_dict()["state"]
        for i in sa:
            for k in sa[i]:
                assert torch.equal(sa[i][k], sc[i][k]), (name, i, k)
    assert len(rb_a) == len(rb_c) and rb_a.write_count == rb_c.write_count
    assert (rb_a.storage._storage[: len(rb_a)] == rb_c.storage._storage[: len(rb_c)]).all()


def test_round_trip_restores_parameters_optimizers_counters_and_rng(tmp_path):
    seed_all(1)
    loss, opts = make_objects(1)
    rb, state, counters = make_rb(), fresh_state(), {"frames": 0, "updates": 0}
    train(loss, opts, rb, state, counters, 6)
    counters["best_success"] = 0.75
    config = {"algo": {"gamma": 0.95, "lr": 3e-4}, "keys": ["camera_0", "pose"], "name": "sac"}
    saved = params(loss)
    saved_opt = {k: o.state_dict() for k, o in opts.items()}
    path = save_checkpoint(
        tmp_path / "run",
        modules={"loss": loss},
        optimizers=opts,
        counters=counters,
        config=config,
        extra={"note": "x"},
    )
    assert path == tmp_path / "run" / "last.pt"
    draws = (random.random(), np.random.rand(3).tolist(), torch.rand(3))

    loss2, opts2 = make_objects(99)
    seed_all(99)
    meta = load_checkpoint(path, modules={"loss": loss2}, optimizers=opts2)
    assert meta["counters"] == counters and meta["config"] == config and meta["extra"] == {"note": "x"}
    for key, value in saved.items():
        assert torch.equal(value, loss2.state_dict()[key]), key
    for name, opt in opts2.items():
        state = opt.state_dict()
        assert state["param_groups"] == saved_opt[name]["param_groups"]
        for i, entry in saved_opt[name]["state"].items():
            for k, v in entry.items():
                assert torch.equal(v, state["state"][i][k])
    assert random.random() == draws[0]
    assert np.random.rand(3).tolist() == draws[1]
    assert torch.equal(torch.rand(3), draws[2])


def test_file_loads_with_weights_only_and_rejects_objects(tmp_path):
    loss, opts = make_objects(0)
    cfg = OmegaConf.create({"a": {"b": 1}, "c": [1, 2]})
    path = save_checkpoint(
        tmp_path, modules={"loss": loss}, optimizers=opts, counters={"updates": 3}, config=cfg
    )
    payload = torch.load(path, weights_only=True)
    assert payload["config"] == {"a": {"b": 1}, "c": [1, 2]} and isinstance(payload["config"], dict)
    assert isinstance(payload["rng"]["python"], list) and torch.is_tensor(payload["rng"]["numpy"]["keys"])
    with pytest.raises(TypeError, match=r"config\['obj'\]"):
        save_checkpoint(tmp_path, modules={}, optimizers={}, counters={}, config={"obj": object()})
    assert torch.load(path, weights_only=True)["counters"] == {"updates": 3}  # untouched by the failure


def test_interrupted_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    loss, opts = make_objects(0)
    rb, state = make_rb(), fresh_state()
    for _ in range(4):
        rb.extend(new_chunk(state))
    save_checkpoint(
        tmp_path,
        modules={"loss": loss},
        optimizers=opts,
        counters={"updates": 1},
        config={},
        replay_buffer=rb,
    )
    good, good_len = params(loss), len(rb)
    with torch.no_grad():
        for p in loss.parameters():
            p.add_(1.0)
    rb.extend(new_chunk(state))

    def crashing_save(obj, f, *args, **kwargs):
        f.write(b"PK\x03\x04 partial checkpoint bytes")
        f.flush()
        raise OSError("disk full (simulated crash mid-write)")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="simulated"):
        save_checkpoint(
            tmp_path,
            modules={"loss": loss},
            optimizers=opts,
            counters={"updates": 2},
            config={},
            replay_buffer=rb,
        )
    monkeypatch.undo()

    class CrashingBuffer:
        def dumps(self, path):
            path.mkdir()
            (path / "storage").write_bytes(b"half")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(
            tmp_path,
            modules={"loss": loss},
            optimizers=opts,
            counters={"updates": 3},
            config={},
            replay_buffer=CrashingBuffer(),
        )

    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("last.rb-")) == ["last.pt"]
    assert len(list(tmp_path.glob("last.rb-*"))) == 1
    loss2, opts2 = make_objects(5)
    rb2 = make_rb()
    meta = load_checkpoint(tmp_path / "last.pt", modules={"loss": loss2}, optimizers=opts2, replay_buffer=rb2)
    assert meta["counters"] == {"updates": 1}
    for key, value in good.items():
        assert torch.equal(value, loss2.state_dict()[key])
    assert len(rb2) == good_len == 17 and rb2.write_count == 17  # 16 transitions and one pad


def test_corrupt_or_truncated_file_gives_clear_error(tmp_path):
    loss, opts = make_objects(0)
    for updates in (10, 20):
        save_checkpoint(
            tmp_path,
            modules={"loss": loss},
            optimizers=opts,
            counters={"updates": updates},
            config={},
            keep_last=3,
        )
    last = tmp_path / "last.pt"
    data = last.read_bytes()
    for broken in (data[: len(data) // 2], b"\x00garbage" * 10, b""):
        last.write_bytes(broken)
        with pytest.raises(CheckpointError) as info:
            load_checkpoint(last, modules={"loss": loss}, optimizers=opts)
        message = str(info.value)
        assert str(last) in message and "corrupt or truncated" in message
        assert "previous checkpoint" in message and "ckpt_00000020.pt" in message
        assert info.value.__cause__ is None and info.value.__suppress_context__
    meta = load_checkpoint(tmp_path / "ckpt_00000020.pt", modules={"loss": loss}, optimizers=opts)
    assert meta["counters"] == {"updates": 20}
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt", modules={}, optimizers={})


def test_missing_entries_are_listed(tmp_path):
    loss, opts = make_objects(0)
    path = save_checkpoint(tmp_path, modules={"loss": loss}, optimizers=opts, counters={}, config={})
    with pytest.raises(CheckpointError, match=r"no modules \['policy'\]; it holds \['loss'\]"):
        load_checkpoint(path, modules={"loss": loss, "policy": nn.Linear(2, 2)}, optimizers={})
    with pytest.raises(CheckpointError, match=r"no optimizers \['encoder'\]"):
        load_checkpoint(path, modules={}, optimizers={"encoder": opts["actor"]})
    with pytest.raises(CheckpointError, match="Missing key"):
        load_checkpoint(path, modules={"loss": nn.Linear(2, 2)}, optimizers={})
    with pytest.raises(CheckpointError, match="without a replay buffer"):
        load_checkpoint(path, modules={}, optimizers={}, replay_buffer=make_rb())
    payload = torch.load(path, weights_only=True)
    del payload["optimizers"], payload["rng"]
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=r"lacks the entries \['optimizers', 'rng'\]"):
        load_checkpoint(path, modules={}, optimizers={})


def test_replay_buffer_round_trip_and_keep_last(tmp_path):
    rb, state = make_rb(), fresh_state()
    for _ in range(20):  # wraps around the 48-row storage
        rb.extend(new_chunk(state))
    np.random.seed(3)
    rb.update_priority(torch.arange(10), torch.linspace(0.1, 5.0, 10))
    for step in range(5):
        save_checkpoint(
            tmp_path,
            modules={},
            optimizers={},
            counters={"updates": step},
            config={},
            replay_buffer=rb,
            keep_last=2,
        )
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == [
        "last.pt",
        "ckpt_00000004.pt",
        "ckpt_00000003.pt",
    ]
    assert len(list(tmp_path.glob("last.rb-*"))) == 1
    rb2 = make_rb()
    load_checkpoint(tmp_path, modules={}, optimizers={}, replay_buffer=rb2)
    assert len(rb2) == len(rb) and rb2.write_count == rb.write_count
    assert (rb2.storage._storage[: len(rb)] == rb.storage._storage[: len(rb)]).all()
    np.random.seed(4)
    s1 = rb.sample(64)
    np.random.seed(4)
    s2 = rb2.sample(64)
    assert (s1 == s2).all()
    with pytest.raises(CheckpointError, match="without a replay buffer"):
        load_checkpoint(tmp_path / "ckpt_00000004.pt", modules={}, optimizers={}, replay_buffer=make_rb())
