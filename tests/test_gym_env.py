"""The gymnasium front-end as an outside user meets it: registration, import order, settings validation."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from peginsert.envs.factory import make_settings

MAKE_ENV = 'env = gym.make("peginsert.envs.gym_env:peginsert/Insertion-v0", pixels=False); env.reset(seed=0)'
BUILD_OPTIMIZER = "torch.optim.Adam([torch.nn.Parameter(torch.zeros(3))])  # imports torch._dynamo -> triton"


def _run(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.mark.parametrize("order", ["env_first", "dynamo_first"])
def test_no_crash_when_torch_dynamo_loads_after_the_gl_driver(order):
    """Before the fix, making the env and then an optimizer died with SIGSEGV (exit -11) in triton's import."""
    first = "import torch._dynamo\n" if order == "dynamo_first" else ""
    result = _run(f"""
        {first}import gymnasium as gym
        import torch
        {MAKE_ENV}
        {BUILD_OPTIMIZER}
        obs, *_ = env.step(env.action_space.sample())
        print("steps", sorted(obs))
    """.replace("\n        ", "\n"))
    assert result.returncode == 0, f"exit {result.returncode}: {result.stderr[-2000:]}"
    assert "steps ['pose', 'twist', 'wrench']" in result.stdout


def test_package_import_registers_the_gymnasium_id():
    result = _run("""
        import gymnasium
        import peginsert.envs
        env = gymnasium.make(peginsert.envs.ENV_ID, pixels=False)
        obs, info = env.reset(seed=0)
        print(peginsert.envs.ENV_ID, obs["pose"].shape, info["is_success"])
    """)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "peginsert/Insertion-v0 (6,) False" in result.stdout


@pytest.mark.parametrize("option, value", [("friction", -5.0), ("physics_timestep", -1.0),
                                           ("physics_timestep", float("nan")), ("ft_cutoff_hz", 0.0),
                                           ("camera_fovy_deg", 180.0), ("camera_distance_mm", -1.0)])
def test_invalid_physical_settings_are_rejected_by_name(option, value):
    with pytest.raises(ValueError, match=option):
        make_settings(**{option: value})


def test_valid_physical_settings_pass():
    settings = make_settings(friction=0.0, physics_timestep=0.001, ft_cutoff_hz=10.0, camera_fovy_deg=30.0)
    assert (settings.friction, settings.physics_timestep, settings.ft_cutoff_hz) == (0.0, 0.001, 10.0)


def test_step_after_the_episode_ended_asks_for_reset():
    """dm_control would silently start a new episode (reward None); the front-end refuses instead."""
    import gymnasium as gym

    import peginsert.envs  # noqa: F401  (registers the id)

    env = gym.make("peginsert/Insertion-v0", pixels=False)
    env.reset(seed=0)
    for _ in range(200):
        _, reward, terminated, truncated, _ = env.step(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32))
        assert isinstance(reward, float)
        if terminated or truncated:
            break
    assert terminated or truncated, "an episode must end within 200 steps"
    with pytest.raises(RuntimeError, match="call reset\\(\\) first"):
        env.step(np.zeros(4, dtype=np.float32))
    env.reset(seed=1)
    _, reward, *_ = env.step(np.zeros(4, dtype=np.float32))  # a new episode steps again
    assert np.isfinite(reward)
    env.close()
