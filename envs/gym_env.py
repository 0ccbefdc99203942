"""Gymnasium front-end of the insertion task, id `peginsert/Insertion-v0`.

    gymnasium.make("peginsert.envs.gym_env:peginsert/Insertion-v0", part="part1", test_case=2)

    import peginsert.envs; gymnasium.make("peginsert/Insertion-v0")   # the same: the package registers it

gymnasium >= 1.0 has no plugin entry points: it imports the module named before the colon. Registration
(`peginsert.envs.registration`) is the only import-time effect of `peginsert.envs`. Accepts the same
keyword arguments as `make_env`.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from peginsert.envs.factory import (
    DEFAULT_GRASP_NOISE_DEG,
    DEFAULT_GRASP_NOISE_MM,
    make_settings,
    use_headless_rendering,
)
from peginsert.envs.mdp import CAMERA_KEYS
from peginsert.envs.registration import ENV_ID  # noqa: F401  (re-exported)


class InsertionGymEnv(gymnasium.Env):
    """The insertion task with a Dict observation space; `info["is_success"]` reports success."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, part="part1", board=None, test_case=None, pixels=True, image_size=64, seed=None,
                 grasp_noise_mm=None, grasp_noise_deg=None, render_mode=None, backend="mujoco", address=None,
                 token=None, bridge_timeout_s=10.0, **overrides):
        use_headless_rendering()
        from dm_control.rl.control import PhysicsError

        from peginsert.envs.factory import build_dm_env

        self._physics_error = PhysicsError
        self.settings = make_settings(
            part=part, board=board, test_case=test_case, pixels=pixels, image_size=image_size,
            grasp_noise_mm=DEFAULT_GRASP_NOISE_MM if grasp_noise_mm is None else grasp_noise_mm,
            grasp_noise_deg=DEFAULT_GRASP_NOISE_DEG if grasp_noise_deg is None else grasp_noise_deg,
            **overrides,
        )
        from peginsert.envs import bridge_options

        bridge = bridge_options(backend, address, token, bridge_timeout_s)
        if bridge is None:
            self._dm_env, self.task = build_dm_env(self.settings, seed=seed)
        else:  # the same MDP over the robot bridge (see make_env)
            from peginsert.envs.bridge_backend import BridgeBackend

            self._dm_env = self.task = BridgeBackend(self.settings, seed=seed, **bridge)
        self.render_mode = render_mode
        state = {k: spaces.Box(-np.inf, np.inf, (6,), np.float32) for k in ("pose", "twist", "wrench")}
        if pixels:
            for k in CAMERA_KEYS:
                state[k] = spaces.Box(0, 255, (*self.settings.image_shape, 3), np.uint8)
        self.observation_space = spaces.Dict(state)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._last_obs = None
        self._episode_over = True  # step() needs a reset() first

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.task._random = np.random.RandomState(seed)
        obs = self._dm_env.reset().observation
        self._last_obs = obs
        self._episode_over = False
        return dict(obs), {"is_success": False}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite (no NaN/inf), got {action.tolist()}")
        if self._episode_over:
            # dm_control would silently start a new episode here (and return no reward)
            raise RuntimeError("step() called with no episode running: call reset() first (the last episode "
                               "was terminated or truncated, or reset() was never called)")
        try:
            timestep = self._dm_env.step(np.clip(action, -1.0, 1.0))
        except self._physics_error as err:
            self._episode_over = True
            return dict(self._last_obs), 0.0, False, True, {"is_success": False, "unstable": True, "error": str(err)}
        self._last_obs = timestep.observation
        outcome = self.task.outcome
        self._episode_over = bool(outcome.terminated or outcome.truncated)
        info = {"is_success": outcome.success, "unstable": False, "reason": outcome.reason}
        return dict(timestep.observation), float(timestep.reward), outcome.terminated, outcome.truncated, info

    def render(self):
        if not hasattr(self._dm_env, "physics"):
            raise RuntimeError("render() needs the in-process simulator; a bridge env shows the cameras in its "
                               "observations (pixels=True)")
        return self._dm_env.physics.render(*self.settings.image_shape, camera_id="camera_0")

    def close(self):
        if hasattr(self._dm_env, "client"):
            self._dm_env.close()  # frees the cell's control lock for another client
        super().close()

