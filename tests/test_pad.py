"""PAD (components/pad.py): the inverse-dynamics loss against its equation, joint training in Algorithm 7's
order, and the reward-free test-time adaptation of the encoder alone."""

from __future__ import annotations

import pytest
import test_sac
import torch
from mock_insertion_env import MockInsertionEnv
from test_offpolicy_update import _record_steps

from peginsert.components.augmentations import RandomShift
from peginsert.components.pad import adapt_encoder, embedding_slices, make_pad_updater
from peginsert.components.sac import make_sac_modules

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater:UserWarning")

SMALL = test_sac.SMALL  # cameras embed to 16, states to 8: embedding [cam0 16 | cam1 16 | pose, twist, wrench 8]
env, batch_data = test_sac.env, test_sac.batch_data


def _setup(env, **kw):
    torch.manual_seed(0)
    modules = make_sac_modules(env.observation_spec, env.action_spec, **SMALL)
    return modules, make_pad_updater(modules, hidden=(16,), **kw)


def _snapshot(params):
    return [p.detach().clone() for p in params]


def _same(a, b):
    return all(torch.equal(x, y.detach()) for x, y in zip(a, b, strict=True))


def test_inverse_dynamics_loss_is_its_equation_on_the_camera_embeddings(env, batch_data):
    modules, up = _setup(env)
    loss = up.objectives[0].loss
    assert loss.feature_index.tolist() == list(range(32))  # both cameras, not the states
    assert embedding_slices(modules, ["camera_1", "twist"]) == [*range(16, 32), *range(40, 48)]
    td = up.represent(batch_data.clone())
    out = loss(td)
    e, e_next, a = td["embedding"], td["next", "embedding"], td["action"]
    with torch.no_grad():
        a_hat = torch.tanh(loss.head(torch.cat([e[:, :32], e_next[:, :32]], -1)))  # action spec [-1, 1]
        expected = sum(float(((a_hat[i] - a[i]) ** 2).sum()) for i in range(len(a))) / len(a)
    assert out["loss_inverse_dynamics"].item() == pytest.approx(expected, rel=1e-5)
    moved = td.clone()
    moved["embedding"][:, 32:] += 5.0  # the state modalities do not enter the prediction
    torch.testing.assert_close(loss(moved)["loss_inverse_dynamics"], out["loss_inverse_dynamics"])
    with pytest.raises(ValueError, match="id_keys"):
        embedding_slices(modules, ["camera_9"])


def test_pad_trains_encoder_and_head_jointly_after_the_critic(env, batch_data):
    modules, up = _setup(env)
    assert isinstance(up.augmentation, RandomShift) and up.representation.next_grad
    sac, loss = up.loss, up.objectives[0].loss
    groups = {"critic": list(sac.qvalue_network_params.values(True, True)), "encoder": list(modules.encoder.parameters()),
              "head": list(loss.parameters()), "actor": list(sac.actor_network_params.values(True, True))}
    log = _record_steps(up, groups)
    up.update(batch_data.clone())
    up.update(batch_data.clone())
    assert log[:2] == [("critic", ["critic"]), ("pad", ["encoder", "head"])]
    assert [name for name, _ in log[3:]] == ["critic", "pad", "actor", "alpha", "target"]


class _NoRewardEnv(MockInsertionEnv):
    """Its reward is NaN: any use of it in the adaptation would show."""

    def _step(self, tensordict):
        out = super()._step(tensordict)
        out.set("reward", torch.full_like(out.get("reward"), float("nan")))
        return out


def test_test_time_adaptation_moves_only_the_encoder_and_reads_no_reward():
    test_env = _NoRewardEnv(image_shape=(16, 16), max_steps=4, seed=3)
    modules, up = _setup(test_env)
    loss = up.objectives[0].loss
    enc, head = list(modules.encoder.parameters()), list(loss.parameters())
    heads = [*head, *up.loss.parameters()]  # ID head, actor, critics, targets, alpha
    before_enc, before_heads = _snapshot(enc), _snapshot(heads)
    seen = []
    loss.register_forward_pre_hook(lambda m, args: seen.append(set(args[0].keys(True, True))))
    shift = RandomShift(1, ["camera_0", "camera_1", ("next", "camera_0"), ("next", "camera_1")])
    losses = adapt_encoder(test_env, modules.policy, modules.encoder, loss, steps=6, batch_size=4,
                           augmentation=shift, lr=1e-3)
    assert len(losses) == 6 and all(torch.isfinite(torch.tensor(losses)))  # 6 env steps over 2 episodes
    assert not _same(before_enc, enc) and _same(before_heads, heads)
    assert all(p.requires_grad for p in head)  # frozen only while adapting
    assert all("reward" not in k and ("next", "reward") not in k for k in seen)
    assert adapt_encoder(test_env, modules.policy, modules.encoder, loss, steps=0) == []
    with pytest.raises(ValueError, match="steps"):
        adapt_encoder(test_env, modules.policy, modules.encoder, loss, steps=-1)


def test_adaptation_lowers_the_inverse_dynamics_loss_on_a_repeated_scene():
    """One scene seen again and again (seeded env, reset every step): the loss the adaptation minimises falls."""

    class _SameScene(MockInsertionEnv):
        def _reset(self, tensordict=None, **kwargs):
            self.set_seed(0)
            return super()._reset(tensordict, **kwargs)

    test_env = _SameScene(image_shape=(16, 16), max_steps=1, seed=0)
    modules, up = _setup(test_env)
    losses = adapt_encoder(test_env, modules.policy, modules.encoder, up.objectives[0].loss, steps=40, batch_size=8,
                           lr=3e-3)
    assert sum(losses[-5:]) < 0.5 * sum(losses[:5])
