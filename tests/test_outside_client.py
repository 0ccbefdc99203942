"""An outside client on the gymnasium id: Stable-Baselines3 SAC trains on `peginsert/Insertion-v0`, and the
peer benchmark `scripts/bench_peer.py` (ours `sac_state` against it) runs end to end."""

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

import peginsert.envs

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is a dev dependency")

ROOT = Path(__file__).resolve().parents[1]
KEYS = {"pose", "twist", "wrench"}


def test_stable_baselines3_sac_trains_on_the_gymnasium_id():
    env = gymnasium.make(peginsert.envs.ENV_ID, pixels=False, seed=0)
    model = sb3.SAC("MultiInputPolicy", env, learning_starts=100, batch_size=32, buffer_size=1000, seed=0,
                    policy_kwargs=dict(net_arch=[32, 32]), device="cpu", verbose=0)
    before = torch.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone()
    model.learn(total_timesteps=300)

    assert model.num_timesteps == 300
    assert model._n_updates == 200  # train_freq 1, gradient_steps 1, from step 101 on
    after = torch.nn.utils.parameters_to_vector(model.policy.parameters()).detach()
    assert not torch.equal(before, after), "300 steps of SAC left the parameters unchanged"

    buffer = model.replay_buffer
    assert buffer.size() == 300
    assert set(buffer.observations) == set(buffer.next_observations) == KEYS
    for key in KEYS:
        stored = buffer.observations[key][:300]
        assert stored.shape == (300, 1, 6) and stored.dtype == np.float32
        assert np.isfinite(stored).all() and np.abs(stored).sum() > 0, key
    actions = buffer.actions[:300]
    assert actions.shape == (300, 1, 4) and np.abs(actions).max() <= 1.0
    assert np.isfinite(buffer.rewards[:300]).all() and buffer.rewards[:300].std() > 0

    obs, _ = env.reset(seed=1)
    for _ in range(3):
        action, _ = model.predict(obs, deterministic=True)
        assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        assert env.observation_space.contains(obs) and np.isfinite(reward) and "is_success" in info
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()


def test_bench_peer_smoke():
    """Both agents train 200 env steps with the same update count and are evaluated by our harness."""
    cmd = [sys.executable, str(ROOT / "scripts" / "bench_peer.py"), "--json", "--env-steps", "200", "--trials", "1",
           "--test-cases", "1", "collector=sync", "train.learning_starts=100", "collector.init_random_frames=100",
           "model.hidden=[32,32]", "buffer.batch_size=32", "train.updates_per_batch=2"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT,
                            env=dict(os.environ, MUJOCO_GL="egl"))
    assert result.returncode == 0, result.stderr[-3000:]
    out = json.loads(result.stdout.strip().splitlines()[-1])
    for key in ("ours_s", "sb3_s", "wall_time_ratio", "env_steps", "ours_success", "sb3_success", "ours_updates",
                "sb3_updates", "settings", "unmatched"):
        assert key in out, key
    assert out["wall_time_ratio"] == pytest.approx(out["ours_s"] / out["sb3_s"], rel=1e-12)
    assert out["ours_s"] > 0 and out["sb3_s"] > 0
    assert out["env_steps"] == out["ours_env_steps"] == out["sb3_env_steps"] == 200
    assert out["ours_updates"] == out["sb3_updates"] == 2 * 11  # rounds at env steps 100, 110, ..., 200
    assert len(out["ours_success"]) == len(out["sb3_success"]) == 1
    assert all(0.0 <= s <= 1.0 for s in out["ours_success"] + out["sb3_success"])
    settings = out["settings"]
    assert settings["hidden"] == [32, 32] and settings["batch_size"] == 32 and settings["updates_per_round"] == 2
    assert settings["gamma"] == 0.95 and settings["tau"] == 0.01 and settings["target_entropy"] == -2.0
