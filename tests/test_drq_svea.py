"""DrQ and SVEA (components/augmented_sac.py, components/critic_views.py, RandomConv): the critic loss against
the papers' equations computed by hand, the core's one-view path, and what each augmentation touches."""

from __future__ import annotations

import pytest
import test_sac
import torch
from tensordict import TensorDict

from peginsert.components.augmentations import RandomConv, RandomShift
from peginsert.components.augmented_sac import make_drq_updater, make_svea_updater
from peginsert.components.critic_views import CriticView, multiview_qvalue_loss
from peginsert.components.offpolicy_update import OffPolicyUpdater
from peginsert.components.sac import make_sac_modules, make_sac_updater

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater:UserWarning")

SMALL = test_sac.SMALL
env, batch_data = test_sac.env, test_sac.batch_data  # fixtures: the mock env, 8 transitions of 16x16 frames


def _modules(env, **kw):
    torch.manual_seed(0)
    return make_sac_modules(env.observation_spec, env.action_spec, **{**SMALL, **kw})


def _represented(up: OffPolicyUpdater, batch, seed):
    torch.manual_seed(seed)
    return up.represent(RandomShift(2, ["camera_0", "camera_1", ("next", "camera_0"), ("next", "camera_1")])(
        batch.clone()))


def _near_deterministic_actor(modules):
    """Actor log-std at its lower bound (sigma = 1e-5): a' = tanh(loc) up to 1e-5, so the target can be
    written without SACLoss' sampling."""
    head = modules.actor.module[0].module.mlp[-1]
    a = head.out_features // 2
    with torch.no_grad():
        head.weight[a:].zero_()
        head.bias[a:].fill_(-20.0)


def _hand_loss(modules, tds, weights, targets, gamma):
    """DrQ eq. 3 / SVEA eq. 7 with alpha ~ 0: y_v = r + gamma (1-d) min_j Q_j(z'_v, tanh loc(z'_v)),
    ybar = mean over target views, L = sum_v w_v mean_i sum_j (Q_j(z_v, a_i) - ybar_i)^2."""
    actor_mlp = modules.actor.module[0].module.mlp
    q_nets = modules.qvalue_nets  # the targets equal them before any optimizer step
    ys = []
    for td, is_target in zip(tds, targets):
        if not is_target:
            continue
        z_next = td["next", "embedding"]
        a_next = torch.tanh(actor_mlp(z_next)[..., :4])
        q_next = torch.stack([q.module(torch.cat([z_next, a_next], -1)) for q in q_nets]).min(0)[0].squeeze(-1)
        r, d = td["next", "reward"].squeeze(-1), td["next", "terminated"].squeeze(-1).float()
        ys.append(r + gamma * (1 - d) * q_next)
    ybar = torch.stack(ys).mean(0)
    total = 0.0
    for td, w in zip(tds, weights):
        q = torch.stack([net.module(torch.cat([td["embedding"], td["action"]], -1)).squeeze(-1) for net in q_nets])
        total = total + w * ((q - ybar) ** 2).sum(0).mean()
    return total


@pytest.mark.parametrize(("weights", "targets"), [([0.5, 0.5], [True, True]),  # DrQ K = M = 2
                                                  ([0.5, 0.5], [True, False]),  # SVEA alpha = beta = 0.5
                                                  ([1.0, 0.0], [True, True])],  # DrQ K = 2, M = 1
                         ids=["drq_k2_m2", "svea", "drq_k2_m1"])
def test_multiview_critic_loss_is_the_papers_equation(env, batch_data, weights, targets):
    modules = _modules(env, log_std_mapping="clamp")
    _near_deterministic_actor(modules)
    up = make_sac_updater(modules, alpha_init=1e-12, fixed_alpha=True, gamma=0.95)
    tds = [_represented(up, batch_data, seed) for seed in (1, 2)]
    assert not torch.equal(tds[0]["embedding"], tds[1]["embedding"])  # two different augmentations
    views = [CriticView(weight=w, target=t) for w, t in zip(weights, targets)]
    loss, td_error = multiview_qvalue_loss(up.loss, tds, views)
    with torch.no_grad():
        expected = _hand_loss(modules, tds, weights, targets, 0.95)
    torch.testing.assert_close(loss.detach(), expected, rtol=1e-4, atol=1e-5)
    assert td_error.shape == (batch_data.shape[0],)


def test_one_view_equals_sac_qvalue_loss(env, batch_data):
    """Guards the private SACLoss calls of critic_views.py: one view of weight 1 is qvalue_v2_loss, bitwise."""
    modules = _modules(env)
    up = make_sac_updater(modules)
    td = up.represent(batch_data.clone())
    td.set("priority_weight", torch.linspace(0.1, 2.0, td.shape[0]))
    torch.manual_seed(3)
    ref, meta = up.loss.qvalue_v2_loss(td.clone())
    torch.manual_seed(3)
    ours, td_error = multiview_qvalue_loss(up.loss, [td.clone()], [CriticView()])
    assert torch.equal(ours, ref) and torch.equal(td_error, meta["td_error"])


def test_views_are_validated():
    with pytest.raises(ValueError, match="view 0 must be a target"):
        OffPolicyUpdater(None, critic_optimizer=None, actor_optimizer=None, alpha_optimizer=None, target_updater=None,
                         critic_views=[CriticView(target=False)])
    with pytest.raises(ValueError, match=r"weights must be >= 0.*\[-1.0\]"):
        OffPolicyUpdater(None, critic_optimizer=None, actor_optimizer=None, alpha_optimizer=None, target_updater=None,
                         critic_views=[CriticView(weight=-1.0)])


def _critic_inputs(modules):
    """Embeddings the first critic head sees, per call."""
    seen = []
    modules.qvalue_nets[0].module.register_forward_hook(lambda m, args, out: seen.append(args[0].detach().clone()))
    return seen


def test_drq_updater_shifts_two_copies_and_leaves_the_batch_alone(env, batch_data):
    modules = _modules(env)
    up = make_drq_updater(modules, pad=2)
    assert [(v.weight, v.target) for v in up.critic_views] == [(0.5, True), (0.5, True)]
    assert up.critic_views[0].augmentation.pad == 2 and ("next", "camera_1") in up.critic_views[0].augmentation.in_keys
    batch = batch_data.clone()
    up.update(batch)
    assert torch.equal(batch["camera_0"], batch_data["camera_0"])  # stored frames untouched
    assert torch.equal(batch["next", "camera_1"], batch_data["next", "camera_1"])
    assert up.update(batch.clone())["actor_updated"]
    # default pad from the spec: 16 px frames -> 4 * 16 / 64 = 1
    assert make_drq_updater(_modules(env)).critic_views[0].augmentation.pad == 1
    with pytest.raises(ValueError, match="integers >= 1"):
        make_drq_updater(_modules(env), target_augmentations=0)


def test_svea_conv_view_reaches_the_critic_not_the_target(env, batch_data):
    modules = _modules(env)
    up = make_svea_updater(modules, pad=2)
    assert [(v.weight, v.target) for v in up.critic_views] == [(0.5, True), (0.5, False)]
    assert isinstance(up.augmentation, RandomShift) and isinstance(up.critic_views[1].augmentation, RandomConv)
    assert up.critic_views[1].augmentation.in_keys == ["camera_0", "camera_1"]  # never the next obs
    calls = []
    orig = up.represent
    up.represent = lambda b, **kw: calls.append("transition") or orig(b, **kw)
    up.update(batch_data.clone())
    assert calls == ["transition"]  # only the clean view is represented with its next step (the target)
    with pytest.raises(ValueError, match="svea_alpha"):
        make_svea_updater(_modules(env), svea_alpha=-1.0)
    shifted_only = make_svea_updater(_modules(env), pad=2, svea_alpha=1.0, svea_beta=0.0)
    assert [(v.weight, v.target, v.augmentation) for v in shifted_only.critic_views] == [(1.0, True, None)]
    assert torch.isfinite(torch.as_tensor(shifted_only.update(batch_data.clone())["loss_qvalue"]))


def test_random_conv_is_a_per_sample_sigmoid_convolution():
    torch.manual_seed(0)
    frames = torch.randint(0, 256, (5, 7, 6, 3), dtype=torch.uint8)
    out = RandomConv(["camera_0"], generator=torch.Generator().manual_seed(9))(
        TensorDict(camera_0=frames, batch_size=[5]))["camera_0"]
    weights = torch.randn(5 * 3, 3, 3, 3, generator=torch.Generator().manual_seed(9))
    assert out.shape == frames.shape and out.dtype == torch.uint8
    for i in range(5):
        x = torch.nn.functional.pad(frames[i].permute(2, 0, 1)[None].float() / 255, (1, 1, 1, 1), mode="replicate")
        ref = (torch.sigmoid(torch.nn.functional.conv2d(x, weights[3 * i:3 * i + 3])) * 255).round()
        assert torch.equal(out[i], ref[0].permute(1, 2, 0).to(torch.uint8))
    assert not torch.equal(out[0], frames[0])
    with pytest.raises(TypeError, match="uint8"):
        RandomConv(["camera_0"])(TensorDict(camera_0=frames.float(), batch_size=[5]))
