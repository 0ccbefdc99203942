"""TorchRL front-end of the insertion environment.

Written as an `EnvBase` over the dm_control environment rather than TorchRL's DMControlWrapper
because the MDP needs what that wrapper does not give: float32 state keys next to uint8 cameras,
`terminated` vs `truncated` from the task's outcome (dm_env only has a discount), the `success` and
`unstable` flags in every step, and a simulator instability ending the episode instead of raising.
"""

from __future__ import annotations

import numpy as np
import torch
from dm_control.rl.control import PhysicsError
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from peginsert.envs.factory import EnvSettings, build_dm_env
from peginsert.envs.mdp import CAMERA_KEYS, STATE_KEYS

FLAG_KEYS = ("success", "unstable")


class InsertionEnv(EnvBase):
    """Observation keys `pose`, `twist`, `wrench` (float32 [6]: mm, deg | mm/s, deg/s | N, N mm) and,
    with pixels, `camera_0`, `camera_1` (uint8 H x W x 3); flags `success` and `unstable` (bool [1]).
    The action [dx, dy, dz, dpsi] in [-1, 1]^4 is scaled to +-2 mm and +-1 deg in the tool frame."""

    def __init__(self, settings: EnvSettings, seed: int | None = 0, device: str | torch.device = "cpu",
                 bridge: dict | None = None):
        super().__init__(device=device, batch_size=())
        self.settings = settings
        if bridge is None:
            self._dm_env, self.task = build_dm_env(settings, seed=seed)
        else:  # a robot bridge (`make_env(backend="bridge")`): the same MDP, run here over XML-RPC
            from peginsert.envs.bridge_backend import BridgeBackend

            self._dm_env = self.task = BridgeBackend(settings, seed=seed, **bridge)
        self._last_obs: dict[str, np.ndarray] | None = None
        observation = Composite(
            {key: Unbounded((6,), dtype=torch.float32, device=self.device) for key in STATE_KEYS},
            device=self.device,
        )
        if settings.pixels:
            height, width = settings.image_shape
            for key in CAMERA_KEYS:
                observation[key] = Bounded(0, 255, (height, width, 3), dtype=torch.uint8, device=self.device)
        for key in FLAG_KEYS:
            observation[key] = Categorical(2, (1,), dtype=torch.bool, device=self.device)
        self.observation_spec = observation
        self.action_spec = Bounded(-1.0, 1.0, (4,), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded((1,), dtype=torch.float32, device=self.device)
        self.done_spec = Composite(
            {key: Categorical(2, (1,), dtype=torch.bool, device=self.device)
             for key in ("done", "terminated", "truncated")},
            device=self.device,
        )
        if seed is not None:
            self.set_seed(seed)

    @property
    def physics(self):
        return self._dm_env.physics

    def _observation_td(self, obs: dict[str, np.ndarray], success: bool, unstable: bool) -> TensorDict:
        out = {key: torch.as_tensor(obs[key]) for key in self.observation_spec.keys() if key in obs}
        out["success"] = torch.tensor([success])
        out["unstable"] = torch.tensor([unstable])
        return TensorDict(out, batch_size=(), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        timestep = self._dm_env.reset()
        self._last_obs = timestep.observation
        td = self._observation_td(timestep.observation, False, False)
        for key in ("done", "terminated", "truncated"):
            td[key] = torch.tensor([False], device=self.device)
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"].detach().to("cpu", torch.float64).numpy()
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite (no NaN/inf), got {action.tolist()}")
        action = np.clip(action, -1.0, 1.0)
        try:
            timestep = self._dm_env.step(action)
        except PhysicsError as err:
            # Simulator instability: end the episode (not an MDP terminal) and flag it; reset recovers.
            td = self._observation_td(self._last_obs, False, True)
            td.set("reward", torch.zeros(1, device=self.device))
            td.set("done", torch.tensor([True], device=self.device))
            td.set("terminated", torch.tensor([False], device=self.device))
            td.set("truncated", torch.tensor([True], device=self.device))
            self.last_error = str(err)
            return td
        self._last_obs = timestep.observation
        outcome = self.task.outcome
        td = self._observation_td(timestep.observation, outcome.success, False)
        td.set("reward", torch.tensor([timestep.reward], dtype=torch.float32, device=self.device))
        td.set("done", torch.tensor([outcome.terminated or outcome.truncated], device=self.device))
        td.set("terminated", torch.tensor([outcome.terminated], device=self.device))
        td.set("truncated", torch.tensor([outcome.truncated], device=self.device))
        return td

    def _set_seed(self, seed: int | None) -> None:
        self.task._random = np.random.RandomState(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        backend = self.__dict__.get("_dm_env")
        if backend is not None and type(backend).__name__ == "BridgeBackend":
            backend.close()  # frees the cell's control lock for another client (idempotent)
        super().close(raise_if_closed=raise_if_closed)
