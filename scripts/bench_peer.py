"""Peer benchmark: our `sac_state` pipeline against Stable-Baselines3 SAC, same env steps, one process.

    python scripts/bench_peer.py --json                                   # 12k env steps, 7 cases x 20 trials
    python scripts/bench_peer.py --json --env-steps 200 --trials 1 --test-cases 1,7 \\
        collector=sync train.learning_starts=100 collector.init_random_frames=100   # a smoke run

(a) ours: hydra config `train` with `pipeline=sac_state` (plus the positional hydra overrides), built by
`peginsert.pipelines.sac.build`, trained by `OffPolicyLoop.run()`. (b) SB3: `SAC("MultiInputPolicy")` on
`gymnasium.make("peginsert/Insertion-v0", **cfg.env)`, i.e. the very `make_env` kwargs of our training env
(part/board, l_xy/l_psi, z_init curriculum, uncertainty preset), with its hyperparameters read from the
*resolved* config above, so an override changes both sides. Times are wall clock of the training call only
(`loop.run()` / `model.learn()`); building the models and envs is reported apart (`*_setup_s`), the
evaluation is not timed. Both policies are then evaluated by our harness (`evaluate`, deterministic
actions: the actor's mode, tanh of the mean for SB3) on the same test cases with the same trial seeds.

Matched (value from the resolved config -> SB3 argument):
  env             cfg.env -> the gym id's kwargs (same `make_settings`, same dm_control task); env seed = --seed
  networks        model.hidden -> net_arch pi/qf (2 x 512, ReLU); 2 critics -> n_critics; the state
                  embedding model.state_keys/state_out -> features extractor built by the *same*
                  `make_multimodal_encoder` (tanh(LayerNorm(W s + b)), 64 per key, concatenated in key order)
  optimisation    loss.lr -> learning_rate (Adam, betas 0.9/0.999 on both sides); loss.gamma, loss.tau
                  (Polyak after every update: target_update_interval=1); buffer.batch_size; buffer size
  entropy         alpha learned from loss.alpha_init -> ent_coef="auto_<alpha_init>"; target entropy of our
                  built loss (-dim(A)/2) -> target_entropy; alpha Adam betas loss.alpha_betas: SB3 builds its
                  alpha optimiser with Adam defaults, so it is replaced by one with our betas
  schedule        collector.frames_per_batch -> train_freq=(10, "step"); train.updates_per_batch ->
                  gradient_steps (5 updates per 10 env steps); train.learning_starts L -> learning_starts L-1:
                  SB3 trains once num_timesteps > learning_starts, ours once the buffer holds >= L, so L-1
                  gives the same update count (`ours_updates == sb3_updates`); random exploration: SB3
                  samples uniform actions for its first L-1 steps, ours for collector.init_random_frames (L)
  threads         torch.set_num_threads(--threads) for both (our pipeline's `threads` is set to it)

Not matched (SB3 SAC has no option for it; listed in the JSON's `unmatched`):
  replay          ours: prioritized replay (alpha 0.6, beta 0.4, importance weights, priority updates);
                  SB3: uniform replay (no PER for SAC)
  actor delay     ours: actor and alpha every loss.actor_update_every (2) updates; SB3 SAC updates them on
                  every gradient step (2x the actor work of ours)
  encoder         ours: one state embedding shared by actor and critics, trained by the critic loss only
                  (SAC-AE), the targets read the online embedding; SB3: actor, critic and critic target
                  own separate copies (share_features_extractor=False, SB3's SAC default: its shared mode
                  trains the extractor with the actor loss instead, the opposite of ours)
  log std         ours: softclamp to [-11.5, 1.6]; SB3: hard clamp to [-20, 2] (module constants)
  critic loss     ours: sum over critics of the squared TD error; SB3: half of it (equivalent under Adam)
  collection      ours (collector=apex, the preset): the env runs in an actor process next to the learner,
                  weights pushed every 10 steps; SB3 steps the env in the learner's process
  exploration     ours explores randomly for init_random_frames steps, SB3 for learning_starts - 1 (above)
  alpha lr        SB3 resets every optimiser's lr to learning_rate: matched only when loss.alpha_lr == loss.lr

"Equal success" (`acceptance_met`): wall_time_ratio <= 1.0 and our mean success over the test cases is at
least SB3's. The last stdout line with --json is one JSON object: ours_s, sb3_s, wall_time_ratio
(ours_s / sb3_s), env_steps, ours_success / sb3_success (one rate per test case, in `test_cases` order),
ours_updates / sb3_updates, ours_env_steps / sb3_env_steps, setup times, training success rates,
`settings` (the values used) and `unmatched`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

try:
    from stable_baselines3 import SAC
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
except ImportError as err:  # a dev dependency, not a runtime one
    raise SystemExit(f"bench_peer.py needs stable-baselines3 (`pip install -e .[dev]`): {err}") from err

import gymnasium  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from torchrl.data import Composite, Unbounded  # noqa: E402

from peginsert.components.encoders import make_multimodal_encoder  # noqa: E402
from peginsert.envs import ENV_ID  # noqa: E402
from peginsert.pipelines.env_factory import EvalPolicy, cell_env_kwargs, eval_transform  # noqa: E402
from peginsert.pipelines.evaluation import ConstantPolicyFactory, evaluate  # noqa: E402
from peginsert.pipelines.sac import build  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


# --- SB3 side ------------------------------------------------------------------------------------------
class StateProjectionExtractor(BaseFeaturesExtractor):
    """SB3 features extractor made of our state embedding (`make_multimodal_encoder` without cameras: one
    projection per key, concatenated in `state_keys` order), so both sides train the same architecture."""

    def __init__(self, observation_space: gymnasium.spaces.Dict, state_keys: list[str], out_features: int):
        missing = sorted(set(state_keys) - set(observation_space.spaces))
        if missing:
            raise ValueError(f"state keys {missing} are not in the observation space {sorted(observation_space)}")
        super().__init__(observation_space, features_dim=len(state_keys) * int(out_features))
        self.state_keys = list(state_keys)
        spec = Composite({k: Unbounded(shape=(int(np.prod(observation_space[k].shape)),)) for k in self.state_keys})
        self.encoder = make_multimodal_encoder(spec, image_keys=(), state_keys=self.state_keys,
                                               state_out=int(out_features))

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.encoder(*[observations[k].flatten(1) for k in self.state_keys])


class SB3Policy(nn.Module):
    """An SB3 SAC actor as a TorchRL policy for `evaluate`: reads the observation keys of the
    tensordict (any batch shape), writes the deterministic action (tanh of the Gaussian mean)."""

    def __init__(self, actor: nn.Module, obs_keys: list[str]):
        super().__init__()
        self.actor = actor
        self.obs_keys = list(obs_keys)

    def forward(self, tensordict):
        batch = tensordict.batch_size
        obs = {k: tensordict.get(k).reshape(-1, *tensordict.get(k).shape[len(batch):]) for k in self.obs_keys}
        action = self.actor(obs, deterministic=True)
        return tensordict.set("action", action.reshape(*batch, action.shape[-1]))


def sb3_settings(cfg: DictConfig, target_entropy: float) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """(SAC keyword arguments, the matched values by name, the unmatched settings) from our resolved config."""
    model, loss, buffer, collector, train = cfg.model, cfg.loss, cfg.buffer, cfg.collector, cfg.train
    storage = buffer.get("storage")
    buffer_size = buffer.get("capacity") or (storage.get("max_size") if isinstance(storage, DictConfig) else None)
    if buffer_size is None:
        raise ValueError("cannot read the replay capacity from cfg.buffer (neither capacity nor storage.max_size)")
    if int(train.learning_starts) < 1:
        raise ValueError(f"train.learning_starts must be >= 1 to be matched, got {train.learning_starts}")
    hidden = [int(h) for h in model.hidden]
    n_critics = int(model.get("num_qvalue_nets", 2))  # make_sac_modules' default
    matched = {
        "part": cfg.env.part, "board": cfg.env.board, "l_xy_mm": cfg.env.get("l_xy_mm"),
        "l_psi_deg": cfg.env.get("l_psi_deg"), "curriculum": cfg.env.get("curriculum"),
        "hidden": hidden, "n_critics": n_critics, "state_keys": list(model.state_keys),
        "state_out": int(model.state_out), "lr": float(loss.lr), "gamma": float(loss.gamma),
        "tau": float(loss.tau), "batch_size": int(buffer.batch_size), "buffer_size": int(buffer_size),
        "alpha_init": float(loss.alpha_init), "target_entropy": float(target_entropy),
        "alpha_betas": [float(b) for b in loss.alpha_betas], "env_steps_per_round": int(collector.frames_per_batch),
        "updates_per_round": int(train.updates_per_batch), "learning_starts": int(train.learning_starts),
        "threads": int(cfg.threads), "seed": int(cfg.seed),
    }
    unmatched = [
        f"replay: ours prioritized (alpha {buffer.get('alpha')}, beta {buffer.get('beta')}), SB3 uniform",
        f"actor delay: ours updates actor and alpha every {loss.actor_update_every} updates, SB3 every update",
        "encoder: ours one embedding shared by actor and critics (critic-trained), SB3 one copy per network",
        f"log std: ours {model.get('log_std_mapping', 'tanh')} to {list(model.log_std_bounds)}, SB3 clamp to [-20, 2]",
        "critic loss: SB3 halves the squared TD error (same minimiser; Adam is scale-invariant)",
        f"collection: ours collector.mode={collector.mode}"
        + (" (the env in an actor process)" if collector.mode == "async" else "") + ", SB3 in-process",
        f"random exploration: ours {collector.init_random_frames} steps, SB3 {int(train.learning_starts) - 1}",
    ]
    if float(loss.alpha_lr) != float(loss.lr):
        unmatched.append(f"alpha lr: ours {loss.alpha_lr}, SB3 uses learning_rate {loss.lr} for alpha too")
    if loss.get("max_grad_norm") is not None:
        unmatched.append(f"gradient clipping: ours max_grad_norm {loss.max_grad_norm}, SB3 SAC none")
    if loss.get("loss_function", "l2") != "l2":
        unmatched.append(f"critic loss: ours {loss.loss_function}, SB3 squared error")
    kwargs = dict(
        learning_rate=matched["lr"], buffer_size=matched["buffer_size"], learning_starts=matched["learning_starts"] - 1,
        batch_size=matched["batch_size"], tau=matched["tau"], gamma=matched["gamma"],
        train_freq=(matched["env_steps_per_round"], "step"), gradient_steps=matched["updates_per_round"],
        target_update_interval=1, ent_coef=f"auto_{matched['alpha_init']}", target_entropy=matched["target_entropy"],
        stats_window_size=int(train.success_window), seed=matched["seed"], device="cpu", verbose=0,
        policy_kwargs=dict(net_arch=dict(pi=hidden, qf=hidden), activation_fn=nn.ReLU, n_critics=n_critics,
                           share_features_extractor=False, features_extractor_class=StateProjectionExtractor,
                           features_extractor_kwargs=dict(state_keys=matched["state_keys"],
                                                          out_features=matched["state_out"])),
    )
    return kwargs, matched, unmatched


def make_sb3(cfg: DictConfig, target_entropy: float):
    """(SAC model on the gym id with our training env's kwargs, matched values, unmatched settings)."""
    kwargs, matched, unmatched = sb3_settings(cfg, target_entropy)
    env = gymnasium.make(ENV_ID, seed=int(cfg.seed), **OmegaConf.to_container(cfg.env, resolve=True))
    model = SAC("MultiInputPolicy", env, **kwargs)
    # SB3 builds the alpha optimiser with Adam's default betas; ours uses loss.alpha_betas (SAC-AE's 0.5).
    model.ent_coef_optimizer = torch.optim.Adam([model.log_ent_coef], lr=matched["lr"],
                                                betas=tuple(matched["alpha_betas"]))
    return model, matched, unmatched


# --- the benchmark -------------------------------------------------------------------------------------
def compose_config(args) -> DictConfig:
    """`train` with `pipeline=sac_state`, the benchmark's settings and the user's hydra overrides."""
    overrides = ["pipeline=sac_state", f"train.total_env_steps={args.env_steps}", f"seed={args.seed}",
                 f"threads={args.threads}", f"eval.trials={args.trials}",
                 f"eval.test_cases=[{','.join(map(str, args.test_cases))}]", "eval.record_video=false",
                 f"progress={str(args.progress).lower()}", "report.baselines_dir=null", *args.overrides]
    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        cfg = compose(config_name="train", overrides=overrides)
    if cfg.env.pixels or list(cfg.model.get("image_keys") or []):
        raise SystemExit("bench_peer.py compares state-only SAC: the overrides must keep env.pixels=false and "
                         "model.image_keys=[]")
    if cfg.env_transforms:
        raise SystemExit("bench_peer.py cannot give SB3 our env_transforms: keep env_transforms=[]")
    return cfg


def run_ours(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    t0 = time.perf_counter()
    modules, loop, env_kwargs = build(cfg, run_dir)
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    summary = loop.run()
    train_s = time.perf_counter() - t0
    policy = EvalPolicy(modules.policy, eval_transform(cfg))
    policy.eval()
    return {"train_s": train_s, "setup_s": setup_s, "updates": int(summary["updates"]),
            "env_steps": int(summary["env_steps"]), "train_success": float(summary["success_rate"]),
            "policy": policy, "env_kwargs": env_kwargs, "target_entropy": float(loop.updater.loss.target_entropy)}


def run_sb3(cfg: DictConfig, target_entropy: float, threads: int) -> dict[str, Any]:
    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    model, matched, unmatched = make_sb3(cfg, target_entropy)
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    model.learn(total_timesteps=int(cfg.train.total_env_steps))
    train_s = time.perf_counter() - t0
    successes = list(model.ep_success_buffer)
    model.policy.set_training_mode(False)
    policy = SB3Policy(model.actor, matched["state_keys"])
    model.env.close()
    return {"train_s": train_s, "setup_s": setup_s, "updates": int(model._n_updates),
            "env_steps": int(model.num_timesteps),
            "train_success": float(np.mean(successes)) if successes else 0.0,
            "policy": policy, "matched": matched, "unmatched": unmatched}


def success_rates(policy: nn.Module, name: str, cfg: DictConfig, env_kwargs: dict, args) -> list[dict]:
    return evaluate(ConstantPolicyFactory(policy), parts=[env_kwargs["part"]], boards=[env_kwargs.get("board")],
                    test_cases=list(args.test_cases), trials=args.trials, seed=int(cfg.eval.seed),
                    env_kwargs=cell_env_kwargs(env_kwargs), method_name=name, progress=args.progress,
                    workers=args.workers)


def _int_list(text: str) -> list[int]:
    # comma-separated, so that the positional hydra overrides are not taken for test cases
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected comma-separated ints such as 1,7, got {text!r}") from err


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("overrides", nargs="*", help="hydra overrides of our config (SB3 reads the resolved values)")
    p.add_argument("--env-steps", type=int, default=12000, help="env steps each agent trains for")
    p.add_argument("--trials", type=int, default=20, help="evaluation trials per test case")
    p.add_argument("--test-cases", type=_int_list, default=[1, 2, 3, 4, 5, 6, 7],
                   help="comma-separated test case ids (default: 1,2,3,4,5,6,7)")
    p.add_argument("--seed", type=int, default=0, help="training seed of both agents (evaluation: eval.seed)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of both learners")
    p.add_argument("--workers", type=int, default=1, help="evaluation processes (not timed)")
    p.add_argument("--run-dir", type=Path, default=None, help="our run directory (default: a temporary one)")
    p.add_argument("--progress", action="store_true")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.env_steps < 1 or args.trials < 1 or args.threads < 1:
        raise SystemExit("--env-steps, --trials and --threads must be >= 1")
    with tempfile.TemporaryDirectory(prefix="bench_peer_") as tmp:
        run_dir = args.run_dir or Path(tmp) / "ours"
        cfg = compose_config(args)
        ours = run_ours(cfg, run_dir)
        sb3 = run_sb3(cfg, ours["target_entropy"], args.threads)
        ours_rows = success_rates(ours["policy"], "ours_sac_state", cfg, ours["env_kwargs"], args)
        sb3_rows = success_rates(sb3["policy"], "sb3_sac", cfg, ours["env_kwargs"], args)
    ours_success = [r["success_rate"] for r in ours_rows]
    sb3_success = [r["success_rate"] for r in sb3_rows]
    ratio = ours["train_s"] / sb3["train_s"]
    result = {
        "ours_s": ours["train_s"], "sb3_s": sb3["train_s"], "wall_time_ratio": ratio, "env_steps": args.env_steps,
        "ours_success": ours_success, "sb3_success": sb3_success, "test_cases": list(args.test_cases),
        "trials": args.trials, "ours_mean_success": float(np.mean(ours_success)),
        "sb3_mean_success": float(np.mean(sb3_success)),
        "acceptance_met": bool(ratio <= 1.0 and np.mean(ours_success) >= np.mean(sb3_success)),
        "ours_updates": ours["updates"], "sb3_updates": sb3["updates"],
        "ours_env_steps": ours["env_steps"], "sb3_env_steps": sb3["env_steps"],
        "ours_setup_s": ours["setup_s"], "sb3_setup_s": sb3["setup_s"],
        "ours_train_success": ours["train_success"], "sb3_train_success": sb3["train_success"],
        "torch_threads": torch.get_num_threads(), "collector": str(cfg.collector.mode),
        "overrides": list(args.overrides), "settings": sb3["matched"], "unmatched": sb3["unmatched"],
    }
    print(f"{'':24}{'ours sac_state':>16}{'SB3 SAC':>12}")
    print(f"{'training wall time [s]':24}{ours['train_s']:16.1f}{sb3['train_s']:12.1f}   ratio {ratio:.2f}")
    print(f"{'setup [s]':24}{ours['setup_s']:16.1f}{sb3['setup_s']:12.1f}")
    print(f"{'env steps':24}{ours['env_steps']:16d}{sb3['env_steps']:12d}")
    print(f"{'updates':24}{ours['updates']:16d}{sb3['updates']:12d}")
    print(f"{'training success':24}{ours['train_success']:16.2f}{sb3['train_success']:12.2f}")
    for tc, a, b, row in zip(args.test_cases, ours_success, sb3_success, ours_rows):
        label = f"TC{tc} ({row['l_xy_mm']:g} mm, {row['l_psi_deg']:g} deg)"
        print(f"{label:24}{100 * a:15.0f}%{100 * b:11.0f}%")
    print(f"({args.trials} trials per test case; acceptance ratio <= 1 at equal success: {result['acceptance_met']})")
    if args.json:
        print(json.dumps(result))
    sys.stdout.flush()
    return result


if __name__ == "__main__":
    main()
