"""Tests for peginsert.components.sac (thesis §2.1.6, §3.4, §3.5.1, Table A.1).

Small models (4-channel CNN on 16x16 frames, 32-unit MLPs) and batches of 8 keep the file fast.
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import pytest
import torch
from mock_insertion_env import MockInsertionEnv
from tensordict import TensorDict

from peginsert.components.offpolicy_update import OffPolicyUpdater, sac_alpha_loss
from peginsert.components.sac import (
    NonFiniteLossError,
    TanhBoundedNormalParams,
    make_sac_loss,
    make_sac_modules,
    make_sac_updater,
)

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater:UserWarning")

BATCH = 8
SMALL = dict(image_channels=(4, 4, 4, 4), image_out=16, state_out=8, hidden=(32, 32))


@pytest.fixture(scope="module")
def env():
    return MockInsertionEnv(image_shape=(16, 16), max_steps=100, seed=0)


@pytest.fixture(scope="module")
def batch_data(env):
    torch.manual_seed(0)
    td = env.rollout(BATCH, break_when_any_done=False)
    td.set(("next", "reward"), torch.randn(BATCH, 1))
    return td


@pytest.fixture
def batch(batch_data):
    return batch_data.clone()


def _modules(env, seed=0, **kw):
    torch.manual_seed(seed)
    return make_sac_modules(env.observation_spec, env.action_spec, **{**SMALL, **kw})


def _updater(env, seed=0, **kw) -> tuple:
    modules = _modules(env, seed)
    return modules, make_sac_updater(modules, **kw)


def _snapshot(tensors) -> list[torch.Tensor]:
    return [t.detach().clone() for t in tensors]


def _same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


# ------------------------------------------------------------------------------------------ model


def test_modules_shapes_and_policy(env):
    modules = _modules(env)
    assert modules.encoder.out_keys == ["embedding"]
    assert modules.encoder.module.out_features == 2 * 16 + 3 * 8
    assert len(modules.qvalue_nets) == 2
    td = env.reset()
    out = modules.policy(td.clone())
    assert out["action"].shape == (4,)
    assert out["action"].abs().max() <= 1.0
    assert "embedding" not in out.keys()  # collection output (the replay data) stays raw
    assert out["camera_0"].dtype == torch.uint8
    # batched raw tensordicts work too
    out = modules.policy(env.rollout(3, break_when_any_done=False).exclude("next"))
    assert out["action"].shape == (3, 4)


def test_state_only_modules_read_concatenated_state(env, batch):
    torch.manual_seed(0)
    modules = make_sac_modules(
        env.observation_spec, env.action_spec, image_keys=(), use_encoder=False, hidden=(32, 32)
    )
    assert modules.encoder is None and modules.feature_keys == ["pose", "twist", "wrench"]
    assert modules.actor.module[0].module.mlp[0].in_features == 18
    stats = make_sac_updater(modules).update(batch)
    assert math.isfinite(stats["loss_qvalue"])


def test_alpha_init_and_target_entropy(env):
    _, up = _updater(env)
    assert up.loss.log_alpha.exp().item() == pytest.approx(0.01)
    assert isinstance(up.loss.log_alpha, torch.nn.Parameter)
    assert up.loss.target_entropy.item() == -2.0  # -dim(A)/2 for 4-d actions
    assert up.loss.value_estimator.gamma.item() == pytest.approx(0.95)
    assert up.target_updater.eps == pytest.approx(0.99)
    assert up.alpha_optimizer.param_groups[0]["betas"] == (0.5, 0.999)
    assert up.critic_optimizer.param_groups[0]["lr"] == pytest.approx(3e-4)
    # the loss reads embeddings, not images
    assert "camera_0" not in up.loss.in_keys and ("next", "embedding") in up.loss.in_keys


@pytest.mark.parametrize("mapping", TanhBoundedNormalParams.MAPPINGS)
def test_log_std_bounds(mapping):
    head = TanhBoundedNormalParams(log_std_bounds=(-11.5, 1.6), mapping=mapping)
    raw = torch.cat([torch.zeros(5, 4), torch.linspace(-1e4, 1e4, 20).reshape(5, 4)], dim=-1)
    loc, scale = head(raw)
    log_std = scale.log()
    assert (log_std >= -11.5 - 1e-4).all() and (log_std <= 1.6 + 1e-4).all()
    assert log_std.min() < -11 and log_std.max() > 1.5  # the range is actually used
    with pytest.raises(ValueError):
        TanhBoundedNormalParams(log_std_bounds=(1.0, -1.0))


def test_actor_scale_bounded_for_extreme_embeddings(env):
    modules = _modules(env)
    td = TensorDict({"embedding": 1e3 * torch.randn(64, modules.encoder.module.out_features)}, [64])
    out = modules.actor(td)
    assert (out["scale"].log() >= -11.5 - 1e-4).all() and (out["scale"].log() <= 1.6 + 1e-4).all()


# ------------------------------------------------------------------------------------------ encode once


def test_encoder_called_exactly_twice_per_update(env, batch):
    modules, up = _updater(env)
    calls = []
    modules.encoder.module.register_forward_hook(lambda mod, args, out: calls.append(args[0].shape[0]))
    s1 = up.update(batch)
    assert not s1["actor_updated"] and calls == [BATCH, BATCH]  # obs, next obs
    calls.clear()
    s2 = up.update(batch)
    # + the observation once more, without graph, for the actor on the updated encoder (Algorithm 7)
    assert s2["actor_updated"] and calls == [BATCH, BATCH, BATCH]


def test_naive_composition_re_encodes(env, batch):
    modules = _modules(env)
    naive = make_sac_loss(modules, naive=True)
    calls = []
    modules.encoder.module.register_forward_hook(lambda *a: calls.append(1))
    naive(batch)
    assert len(calls) > 2  # actor(obs), actor(next), critics(obs), targets(next), critics in actor loss


def _losses_at_current_parameters(up, batch):
    """The SAC terms as the updater computes them (encode once, actor on features without graph)."""
    td = up.represent(batch)
    loss_q, meta_q = up.loss.qvalue_v2_loss(td)
    loss_actor, meta_a = up.loss.actor_loss(td.detach())
    return {"td": td, "loss_qvalue": loss_q, "td_error": meta_q["td_error"], "loss_actor": loss_actor,
            "loss_alpha": sac_alpha_loss(up.loss, meta_a["log_prob"], td), "entropy": -meta_a["log_prob"].mean(),
            "alpha": up.loss.log_alpha.detach().exp()}


def test_encode_once_equals_naive_losses(env, batch):
    modules, up = _updater(env)
    naive = make_sac_loss(modules, naive=True)
    torch.manual_seed(123)
    ours = _losses_at_current_parameters(up, batch)
    ref_td = batch.clone()
    torch.manual_seed(123)
    ref = naive(ref_td)
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "entropy", "alpha"):
        torch.testing.assert_close(ours[key], ref[key], rtol=1e-5, atol=1e-6, msg=key)
    torch.testing.assert_close(ours["td_error"], ref_td["td_error"], rtol=1e-5, atol=1e-6)
    assert ours["td_error"].shape == (BATCH,)


# ------------------------------------------------------------------------------------------ gradients


def _grads(loss, params):
    return torch.autograd.grad(loss, params, allow_unused=True, retain_graph=True)


def test_critic_gradient_reaches_encoder_not_actor(env, batch):
    modules, up = _updater(env)
    enc = list(modules.encoder.module.parameters())
    actor = list(modules.actor.parameters())
    losses = _losses_at_current_parameters(up, batch)
    critic_enc = _grads(losses["loss_qvalue"], enc)
    assert sum(int(g is not None and g.abs().sum() > 0) for g in critic_enc) > len(enc) // 2
    # the critic loss does not train the actor (next actions are drawn under no_grad)
    assert all(g is None for g in _grads(losses["loss_qvalue"], actor))
    assert any(g is not None and g.abs().sum() > 0 for g in _grads(losses["loss_actor"], actor))


def test_encoder_moves_by_the_critic_step_only(env, batch):
    """SAC-AE: with the critic's step disabled, a full actor update leaves the encoder untouched, and the
    encoder's .grad equals the critic loss' gradient alone."""
    modules, up = _updater(env)
    enc = list(modules.encoder.module.parameters())
    up.update(batch)  # update 1: critic only
    before = [p.detach().clone() for p in enc]
    torch.manual_seed(7)
    expected = _grads(_losses_at_current_parameters(up, batch)["loss_qvalue"], enc)
    torch.manual_seed(7)
    up.critic_optimizer.step = lambda *a, **k: None  # keep the parameters to compare the grads
    assert up.update(batch)["actor_updated"]  # update 2: critic, actor, alpha
    assert _same(before, [p.detach() for p in enc])
    for p, g in zip(enc, expected, strict=True):
        torch.testing.assert_close(p.grad, torch.zeros_like(p) if g is None else g, rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------------------------------ update


def test_update_moves_params_and_targets_by_tau(env, batch):
    modules, up = _updater(env)
    loss = up.loss
    online = list(loss.qvalue_network_params.values(True, True))
    target = list(loss.target_qvalue_network_params.values(True, True))
    assert _same(online, target)  # targets start as copies
    enc_before = _snapshot(modules.encoder.module.parameters())
    online_before = _snapshot(online)
    target_before = _snapshot(target)
    stats = up.update(batch)
    assert all(math.isfinite(v) for k, v in stats.items() if k.startswith("loss"))
    assert not _same(online_before, online) and not _same(enc_before, modules.encoder.module.parameters())
    for old_t, new_t, new_o in zip(target_before, target, online, strict=True):
        assert torch.equal(new_t, torch.lerp(old_t, new_o.detach(), 0.01))  # SoftUpdate's formula
        torch.testing.assert_close(new_t, 0.99 * old_t + 0.01 * new_o.detach(), rtol=0, atol=1e-7)
    # td_error is written back for prioritized replay
    assert batch["td_error"].shape == (BATCH,) and torch.equal(batch["td_error"], stats["td_error"])


def test_actor_and_alpha_updated_every_second_update(env, batch):
    modules, up = _updater(env)
    actor_before = _snapshot(modules.actor.parameters())
    alpha_before = up.loss.log_alpha.detach().clone()
    s1 = up.update(batch)
    assert not s1["actor_updated"] and "loss_actor" not in s1
    assert _same(actor_before, modules.actor.parameters())
    assert torch.equal(alpha_before, up.loss.log_alpha.detach())
    s2 = up.update(batch)
    assert s2["actor_updated"] and math.isfinite(s2["loss_actor"])
    assert not _same(actor_before, modules.actor.parameters())  # the collection policy sees it too
    assert not torch.equal(alpha_before, up.loss.log_alpha.detach())
    assert [up.update(batch)["actor_updated"] for _ in range(4)] == [False, True, False, True]


def test_non_finite_loss_raises_naming_the_term(env, batch):
    modules, up = _updater(env)
    before = _snapshot(modules.encoder.module.parameters())
    batch.set(("next", "reward"), torch.full((BATCH, 1), float("nan")))
    with pytest.raises(NonFiniteLossError, match="loss_qvalue"):
        up.update(batch)
    assert _same(before, modules.encoder.module.parameters()) and up.num_updates == 0


def test_non_finite_actor_term_is_named(env, batch, monkeypatch):
    _, up = _updater(env)
    up.update(batch)
    orig = up.loss.actor_loss

    def nan_actor(td):
        value, meta = orig(td)
        return value * float("nan"), meta

    monkeypatch.setattr(up.loss, "actor_loss", nan_actor)
    with pytest.raises(NonFiniteLossError, match="loss_actor"):
        up.update(batch)


def test_gradient_clipping(env, batch):
    _, up = _updater(env, max_grad_norm=1e-3)
    stepped = {}  # the gradient norm each optimizer steps with

    def recorder(name):
        def hook(optimizer, args, kwargs):
            grads = [p.grad for g in optimizer.param_groups for p in g["params"] if p.grad is not None]
            stepped[name] = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])))
        return hook

    up.critic_optimizer.register_step_pre_hook(recorder("critic"))
    up.actor_optimizer.register_step_pre_hook(recorder("actor"))
    up.update(batch)
    stats = up.update(batch)
    for name in ("critic", "actor"):
        assert stats[f"grad_norm_{name}"] > 1e-3  # the norm before clipping is reported
        assert stepped[name] == pytest.approx(1e-3, rel=1e-4)  # the optimizer stepped the clipped gradient


def test_determinism_20_updates(env, batch):
    def run():
        modules, up = _updater(env, seed=3)
        torch.manual_seed(4)
        for _ in range(20):
            up.update(batch.clone())
        return _snapshot([*up.loss.parameters(), *modules.encoder.module.parameters()]) + _snapshot(
            up.loss.target_qvalue_network_params.values(True, True)
        )

    assert _same(run(), run())


def test_prioritized_replay_roundtrip(env, batch):
    from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

    _, up = _updater(env)
    rb = TensorDictPrioritizedReplayBuffer(
        alpha=1.0, beta=0.4, storage=LazyTensorStorage(32), batch_size=BATCH, priority_key="td_error"
    )
    rb.extend(batch)
    sample = rb.sample()
    assert isinstance(up, OffPolicyUpdater) and "priority_weight" in sample.keys()
    stats = up.update(sample)  # SACLoss weights the losses with the importance weights
    assert torch.equal(sample["td_error"], stats["td_error"]) and (stats["td_error"] >= 0).all()
    # the written td_error drives what is sampled next: one transition with a huge error dominates
    favourite = sample["index"][0]
    sample["td_error"] = torch.where(sample["index"] == favourite, 1e3, 1e-6)  # a sample may repeat an index
    rb.update_tensordict_priority(sample)
    drawn = torch.cat([rb.sample()["index"] for _ in range(20)])
    assert (drawn == favourite).float().mean() > 0.9


# ------------------------------------------------------------------------------------------ bench


def test_bench_learner_smoke(capsys):
    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_learner.py"
    spec = importlib.util.spec_from_file_location("bench_learner", path)
    bench = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = bench  # dataclasses resolve annotations through sys.modules
    try:
        spec.loader.exec_module(bench)
    finally:
        sys.modules.pop(spec.name, None)
    argv = "--json --updates 1 --warmup 1 --batch 8 --image-size 16 --channels cpu --specs synthetic --only"
    keys = ["sac_state_updates_per_s", "sac_pixels_updates_per_s", "sac_pixels_naive_updates_per_s",
            "sac_pixels_channels_last_updates_per_s"]  # the compiled variant compiles for minutes: bench only
    bench.main([*argv.split(), *keys])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in (*keys, "encode_once_speedup", "channels_last_speedup"):
        assert result[key] > 0, key
    assert result["channels_last_speedup"] == round(
        result["sac_pixels_channels_last_updates_per_s"] / result["sac_pixels_updates_per_s"], 3)
    assert result["channels"] == "cpu" and result["batch"] == 8 and result["image_size"] == 16
    assert {"threads", "device"} <= result.keys()


def _bench_learner_vs_commit():
    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_learner_vs_commit.py"
    spec = importlib.util.spec_from_file_location("bench_learner_vs_commit", path)
    vs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(vs)
    return vs


def test_bench_learner_vs_commit_cpu_clock_ignores_time_spent_off_cpu(tmp_path):
    vs = _bench_learner_vs_commit()
    clock = vs._CPUClockTime()
    wall0, cpu0 = time.perf_counter(), clock.perf_counter()
    time.sleep(0.3)  # another job holding the core: wall time passes, this process' CPU time does not
    assert time.perf_counter() - wall0 >= 0.3 and clock.perf_counter() - cpu0 < 0.1
    assert clock.monotonic is time.monotonic  # the rest of the time module is the real one
    bench = "--updates 1 --warmup 1 --batch 8 --channels cpu --specs synthetic --only sac_state_updates_per_s"
    out = vs.run_bench(vs.REPO, vs.package_root_for(vs.REPO, tmp_path / "pkg"), bench.split(), clock="cpu")
    assert out["sac_state_updates_per_s"] > 0 and out["batch"] == 8


def test_bench_learner_vs_commit_times_both_trees_and_pairs_renamed_keys(tmp_path, capsys):
    vs = _bench_learner_vs_commit()
    bench = "--updates 1 --warmup 1 --batch 8 --image-size 16 --channels cpu --specs synthetic"
    keys = ["sac_state_updates_per_s", "mvdeepmdp_pixels_updates_per_s", "no_such_key_updates_per_s"]
    out = tmp_path / "vs.json"
    result = vs.main(["--base", "HEAD", "--rounds", "1", "--out", str(out), "--keys", *keys, "--op-counts",
                      "--pair", "mvdeepmdp_pixels_updates_per_s=sac_state_updates_per_s", "--", *bench.split()])
    assert set(result["keys"]) == set(result["now_runs"][0]) & set(keys) == set(keys[:2])  # only those asked for
    assert set(result["base_runs"][0]) & vs.measurements_of(vs.REPO) == {"sac_state_updates_per_s"}
    assert json.loads(out.read_text())["keys"] == result["keys"]
    assert len(result["now_runs"]) == len(result["base_runs"]) == 1
    assert result["round_orders"] == [["now", "base"]]
    # counterbalanced rounds: the side that runs first alternates, so a drifting host load favours neither
    assert [vs.round_order(["now", "base"], i) for i in range(4)] == [["now", "base"], ["base", "now"]] * 2
    for key, row in result["keys"].items():
        assert row["now"] == round(result["now_runs"][0][key], 4) > 0
        assert row["base"] == round(result["base_runs"][0][row["base_key"]], 4) > 0
        assert row["ratio"] == round(row["now"] / row["base"], 3)
        paired = result["now_runs"][0][key] / result["base_runs"][0][row["base_key"]]
        assert row["paired_ratio_median"] == round(paired, 3) and row["paired_ratio_range"] == [round(paired, 3)] * 2
    assert result["keys"]["mvdeepmdp_pixels_updates_per_s"]["base_key"] == "sac_state_updates_per_s"
    # op counts: the same code on both sides calls the same ops; the paired MVDeepMDP key runs convolutions
    # (two cameras x 4 layers, observation and next, at least) where the state SAC runs none
    changes = result["op_count_changes"]
    assert changes["sac_state_updates_per_s"] == {}
    base_conv, now_conv = changes["mvdeepmdp_pixels_updates_per_s"]["aten::convolution"]
    assert base_conv == 0 and now_conv >= 16
    with pytest.raises(SystemExit):
        vs.main(["--base", "no-such-commit-0123", "--keys", "sac_state_updates_per_s"])
    assert "is not a commit" in capsys.readouterr().err
