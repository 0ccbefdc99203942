"""The off-policy core (components/offpolicy_update.py): Algorithm 7's order, equivalence with the two
updaters it replaced, the one private TorchRL call, and its errors."""

from __future__ import annotations

import pytest
import test_sac
import torch
from test_mvdeepmdp import _batch as mvdeepmdp_batch
from test_mvdeepmdp import _model as mvdeepmdp_model
from test_mvdeepmdp import _specs as mvdeepmdp_specs

from peginsert.components.elbo_loss import make_mvdeepmdp_updater
from peginsert.components.offpolicy_update import NonFiniteLossError, sac_alpha_loss
from peginsert.components.sac import make_sac_modules, make_sac_updater

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater:UserWarning")

# Fingerprints [sum, L2 norm, projection on a fixed random vector] of the parameters after update 1 (critic
# only) of the updaters before the refactor, SACUpdater and MVDeepMDPUpdater at commit 1b02e2d (same seeds,
# same batches as below; log_std_mapping "tanh" was then the SAC default, the stop-gradient the ELBO's).
GOLDEN = {
    "sac_pixels": {"critic": [4.081242447267869, 6.660357829939736, -0.3669130289344027],
                   "target": [4.10322016138889, 6.660635367364298, -0.36339034627160416],
                   "actor": [-5.7320266757233185, 4.881549965740447, -4.693555471162401],
                   "encoder": [87.3089915260498, 11.039303025822813, 13.666996288281648],
                   "loss_qvalue": 1.8587710857391357},
    "sac_state": {"critic": [-8.742197880674212, 6.614952147094238, 5.913422998021849],
                  "target": [-8.684596810744551, 6.6149127572895186, 5.907859880108986],
                  "actor": [-0.8065299537411192, 5.057301863050362, 7.886058260557109],
                  "loss_qvalue": 27.908769607543945},
    "mvdeepmdp": {"critic": [-9.569376813269628, 6.6759318349109655, 4.179439569710306],
                  "model": [839.0841964145657, 35.57891568634578, 68.08350232420582],
                  "loss_qvalue": 34.89964294433594, "elbo": -406.8747253417969},
}


def _fingerprint(tensors) -> list[float]:
    v = torch.cat([t.detach().reshape(-1).double() for t in tensors])
    r = torch.randn(v.numel(), generator=torch.Generator().manual_seed(123), dtype=torch.float64)
    return [float(v.sum()), float(v.norm()), float(v @ r)]


SMALL = test_sac.SMALL
# test_sac's fixtures: the mock env and its batch of 8 transitions, seed 0 (the golden values were recorded on it)
env, sac_batch = test_sac.env, test_sac.batch_data


def _sac(mock_env, pixels=True, **kw):
    torch.manual_seed(0)
    extra = {} if pixels else dict(image_keys=(), use_encoder=False)
    modules = make_sac_modules(mock_env.observation_spec, mock_env.action_spec, log_std_mapping="tanh", **SMALL, **extra)
    return modules, make_sac_updater(modules, **kw)


# ------------------------------------------------------------------------------------------ equivalence


@pytest.mark.parametrize("pixels", [True, False], ids=["pixels", "state"])
def test_critic_update_equals_the_old_sac_updater(env, sac_batch, pixels):
    """Update 1 is critic-only in both schedules: the new core reproduces the old SACUpdater bitwise.
    Intended differences from update 2 on (Algorithm 7): the actor steps after the critic, on the updated
    critic and on the observation re-encoded by the updated encoder; each step has its own backward."""
    modules, up = _sac(env, pixels)
    torch.manual_seed(4)
    stats = up.update(sac_batch.clone())
    golden = GOLDEN["sac_pixels" if pixels else "sac_state"]
    # Bitwise on the machine that recorded the golden values. Elsewhere the float32 convolution kernels that
    # oneDNN picks for the CPU's instruction set (and torch's thread count) reorder reductions: one float32 ulp
    # (~6e-8 relative) apart, hence rtol 1e-6 for pixels; a changed update moves these sums by far more.
    same = dict(rtol=1e-6 if pixels else 1e-12, atol=0)

    def check(tensors, key):
        torch.testing.assert_close(torch.tensor(_fingerprint(tensors)), torch.tensor(golden[key]), **same)

    check(up.loss.qvalue_network_params.values(True, True), "critic")
    check(up.loss.target_qvalue_network_params.values(True, True), "target")
    check(up.loss.actor_network_params.values(True, True), "actor")
    if pixels:
        check(modules.encoder.parameters(), "encoder")
    torch.testing.assert_close(torch.tensor(stats["loss_qvalue"]), torch.tensor(golden["loss_qvalue"]), **same)


def test_mvdeepmdp_update_equals_the_old_updater_with_the_stop_gradient():
    """With the old default (stop-gradient) the first update matches MVDeepMDPUpdater: the losses bitwise; Phi
    to float rounding, since the critic's and the ELBO's gradients now accumulate in two backward passes; the
    critic to float rounding too (~1e-11 relative), since the Gaussian heads are tensordict's
    NormalParamExtractor, whose softplus runs on a contiguous copy of the raw scale (the old head's on the
    strided chunk: <= 1 ulp apart; with the old softplus call the critic matches bitwise)."""
    model = mvdeepmdp_model("gpoe")
    up = make_mvdeepmdp_updater(model, mvdeepmdp_specs()[1], hidden=(32, 32), detach_next_posterior=True)
    torch.manual_seed(4)
    stats = up.update(mvdeepmdp_batch(seed=10))
    golden = GOLDEN["mvdeepmdp"]
    torch.testing.assert_close(torch.tensor(_fingerprint(up.loss.qvalue_network_params.values(True, True))),
                               torch.tensor(golden["critic"]), rtol=1e-9, atol=0)
    torch.testing.assert_close(torch.tensor(_fingerprint(model.parameters())), torch.tensor(golden["model"]),
                               rtol=1e-8, atol=0)
    assert (stats["loss_qvalue"], stats["elbo"]) == (golden["loss_qvalue"], golden["elbo"])


# ------------------------------------------------------------------------------------------ Algorithm 7 order


def _record_steps(up, groups):
    """Hooks on every optimizer and on the target update: (step name, parameter groups it moved)."""
    log = []

    def snapshot():
        return {name: [p.detach().clone() for p in params] for name, params in groups.items()}

    def moved(before):
        return sorted(n for n, params in groups.items()
                      if any(not torch.equal(b, p.detach()) for b, p in zip(before[n], params)))

    for name, opt in up.optimizers.items():
        state = {}
        opt.register_step_pre_hook(lambda *a, state=state: state.update(before=snapshot()))
        opt.register_step_post_hook(lambda *a, name=name, state=state: log.append((name, moved(state["before"]))))
    target_step = up.target_updater.step

    def recorded_target_step():
        before = snapshot()
        target_step()
        log.append(("target", moved(before)))

    up.target_updater.step = recorded_target_step
    return log


def test_mvdeepmdp_steps_follow_algorithm_7():
    model = mvdeepmdp_model("gpoe")
    up = make_mvdeepmdp_updater(model, mvdeepmdp_specs()[1], hidden=(32, 32))
    sac = up.loss
    groups = {"critic": list(sac.qvalue_network_params.values(True, True)),
              "target": list(sac.target_qvalue_network_params.values(True, True)),
              "actor": list(sac.actor_network_params.values(True, True)),
              "alpha": [sac.log_alpha],
              "encoders": list(model.encoder.parameters()),
              "fusion": list(model.fusion.parameters()),
              "transitions": list(model.transition.parameters()),
              "reward": list(model.reward_decoder.parameters())}
    log = _record_steps(up, groups)
    up.update(mvdeepmdp_batch(seed=10))  # update 1: no actor step
    up.update(mvdeepmdp_batch(seed=11))
    model_parts = ["encoders", "fusion", "reward", "transitions"]
    assert log == [("critic", ["critic"]), ("representation", model_parts), ("target", ["target"]),  # line 12, 13, 16
                   ("critic", ["critic"]), ("representation", model_parts),
                   ("actor", ["actor"]), ("alpha", ["alpha"]), ("target", ["target"])]  # lines 14, 15, 16


def test_sac_steps_follow_algorithm_7_and_the_actor_sees_the_updated_encoder(env, sac_batch):
    modules, up = _sac(env)
    sac = up.loss
    groups = {"critic": list(sac.qvalue_network_params.values(True, True)),
              "encoder": list(modules.encoder.parameters()),
              "actor": list(sac.actor_network_params.values(True, True)), "alpha": [sac.log_alpha]}
    log = _record_steps(up, groups)
    seen = []
    modules.actor.module[0].module.register_forward_hook(lambda mod, args, out: seen.append(args[0].detach().clone()))
    up.update(sac_batch.clone())
    before = modules.encoder(sac_batch.clone())["embedding"].detach()
    log.clear()
    seen.clear()
    up.update(sac_batch.clone())
    assert log == [("critic", ["critic", "encoder"]), ("actor", ["actor"]), ("alpha", ["alpha"]),
                   ("target", [])]  # the encoder is in the critic's optimizer (SAC-AE); targets: critics only
    with torch.no_grad():
        after = modules.encoder(sac_batch.clone())["embedding"]
    actor_input = seen[-1]  # calls: the critic target on next obs, then the actor loss on obs
    assert torch.equal(actor_input, after) and not torch.equal(actor_input, before)


@pytest.mark.parametrize("pixels", [True, False], ids=["pixels", "state"])
def test_one_actor_and_alpha_backward_gives_each_its_own_gradient(env, sac_batch, pixels):
    """The updater backpropagates L_pi + L_alpha once: the actor's gradient must equal d L_pi / d theta alone and
    the temperature's d L_alpha / d log_alpha alone (computed here on the same graph before that backward)."""
    _, up = _sac(env, pixels=pixels)
    sac = up.loss
    actor_params = [p for g in up.actor_optimizer.param_groups for p in g["params"]]
    reference = {}
    actor_loss = sac.actor_loss

    def recording_actor_loss(td):
        loss_actor, meta = actor_loss(td)
        reference["actor"] = torch.autograd.grad(loss_actor, actor_params, retain_graph=True, allow_unused=True)
        loss_alpha = sac_alpha_loss(sac, meta["log_prob"], td)
        reference["alpha"] = torch.autograd.grad(loss_alpha, [sac.log_alpha], retain_graph=True)
        return loss_actor, meta

    sac.actor_loss = recording_actor_loss
    up.update(sac_batch.clone())  # update 1: critic only
    assert not reference
    up.update(sac_batch.clone())
    grads = [p.grad for p in actor_params]
    assert sum(g is not None and bool(g.abs().sum() > 0) for g in grads) >= len(grads) // 2
    for got, want in zip(grads, reference["actor"]):
        torch.testing.assert_close(got, torch.zeros_like(got) if want is None else want)
    torch.testing.assert_close(sac.log_alpha.grad, reference["alpha"][0])
    assert float(reference["alpha"][0].abs()) > 0


# ------------------------------------------------------------------------------------------ pieces


def test_sac_alpha_loss_matches_sac_loss_forward(env, sac_batch):
    """Guards the one private TorchRL use: an upgrade that changes _reduce_loss or the priority weights fails here."""
    _, up = _sac(env, pixels=False)
    td = sac_batch.clone()
    td.set("priority_weight", torch.linspace(0.1, 2.0, td.shape[0]))
    torch.manual_seed(5)
    reference = up.loss(td.clone())
    torch.manual_seed(5)
    up.loss.qvalue_v2_loss(td.clone())  # the same random draws as forward: the critic target first
    _, meta = up.loss.actor_loss(td.clone())
    ours = sac_alpha_loss(up.loss, meta["log_prob"], td)
    torch.testing.assert_close(ours, reference["loss_alpha"])
    unweighted = sac_alpha_loss(up.loss, meta["log_prob"], td.exclude("priority_weight"))
    assert not torch.allclose(ours, unweighted)


@pytest.mark.parametrize("one_backward", [True, False], ids=["one_backward", "backward_per_step"])
def test_non_finite_model_term_names_the_applied_steps(one_backward):
    """One backward checks the ELBO before any step, so nothing moves; one backward per step has stepped the critic."""
    model = mvdeepmdp_model("gpoe")
    up = make_mvdeepmdp_updater(model, mvdeepmdp_specs()[1], hidden=(32, 32))
    assert up.one_backward  # the ELBO owns no critic parameter and the critic's optimizer no Phi parameter
    up.one_backward = one_backward
    model.reward_decoder.register_forward_hook(lambda mod, args, out: out * float("nan"))  # the ELBO only
    phi = [p.detach().clone() for p in model.parameters()]
    critic = [p.detach().clone() for p in up.loss.qvalue_network_params.values(True, True)]
    applied = r"none" if one_backward else r"\['critic'\]"
    with pytest.raises(NonFiniteLossError, match=rf"loss_reward.*Steps already applied in this update: {applied}"):
        up.update(mvdeepmdp_batch(seed=10))
    assert all(torch.equal(a, b.detach()) for a, b in zip(phi, model.parameters()))  # the model step did not run
    critic_kept = all(torch.equal(a, b.detach()) for a, b in zip(critic, up.loss.qvalue_network_params.values(True, True)))
    assert critic_kept == one_backward


@pytest.mark.parametrize("detach_next_posterior", [False, True], ids=["as_written", "stop_gradient"])
def test_one_backward_equals_one_backward_per_step(detach_next_posterior):
    """L_Q + L_ELBO in one backward gives each optimizer the gradient that two backwards give it: after three
    updates (two with the actor) every parameter and every logged term agrees to float rounding."""
    runs = []
    for one_backward in (True, False):
        torch.manual_seed(0)
        model = mvdeepmdp_model("gpoe")
        up = make_mvdeepmdp_updater(model, mvdeepmdp_specs()[1], hidden=(32, 32),
                                    detach_next_posterior=detach_next_posterior, max_grad_norm=1.0)
        up.one_backward = one_backward
        initial = [p.detach().clone() for p in model.parameters()]
        torch.manual_seed(4)
        stats = [up.update(mvdeepmdp_batch(seed=10 + i)) for i in range(3)]
        params = [p.detach().clone() for p in model.parameters()] + \
            [p.detach().clone() for p in up.loss.parameters()]
        runs.append((params, stats))
    (p1, s1), (p2, s2) = runs
    assert len(p1) == len(p2) and len(p1) > 20
    for a, b in zip(p1, p2):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert sum(not torch.equal(a, b) for a, b in zip(p1, initial)) > 20  # the updates moved Phi
    for a, b in zip(s1, s2):
        for k in ("loss_qvalue", "elbo", "grad_norm_critic", "grad_norm_representation"):
            torch.testing.assert_close(torch.tensor(a[k]), torch.tensor(b[k]), rtol=1e-5, atol=1e-6)


def test_state_dict_round_trip_and_missing_optimizer_is_named():
    model = mvdeepmdp_model("gpoe")
    up = make_mvdeepmdp_updater(model, mvdeepmdp_specs()[1], hidden=(32, 32))
    up.update(mvdeepmdp_batch(seed=10))
    state = up.state_dict()
    assert sorted(state) == ["actor_optimizer", "alpha_optimizer", "critic_optimizer", "num_updates",
                             "representation_optimizer"]
    other = make_mvdeepmdp_updater(mvdeepmdp_model("gpoe"), mvdeepmdp_specs()[1], hidden=(32, 32))
    other.load_state_dict(state)
    assert other.num_updates == 1 and other.optimizers["representation"].state_dict()["state"].keys() == \
        up.optimizers["representation"].state_dict()["state"].keys()
    with pytest.raises(KeyError, match="representation_optimizer"):
        other.load_state_dict({k: v for k, v in state.items() if k != "representation_optimizer"})
