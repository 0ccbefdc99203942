"""A small, fast TorchRL mock of the insertion env, with the real env's keys and specs.

It mirrors the interface of ``peginsert.envs.make_env`` (thesis §3.1) without any physics:

* observations ``pose``, ``twist``, ``wrench`` (float32, ``[*batch, 6]``) and ``camera_0``,
  ``camera_1`` (uint8, ``[*batch, H, W, 3]``, channels-last, bounded 0..255);
* ``success`` (bool, ``[*batch, 1]``), part of the observation spec, so it is returned by both
  ``reset`` (always ``False``) and ``step``;
* action ``[*batch, 4]`` bounded in ``[-1, 1]``; reward float32 ``[*batch, 1]``;
* ``done``/``terminated``/``truncated`` (bool ``[*batch, 1]``): ``truncated`` after ``max_steps``
  steps, ``terminated`` on success (drawn with probability ``success_prob`` per step, 0 by default,
  so by default every episode lasts exactly ``max_steps`` steps).

Observations are random but reproducible: they come from a ``torch.Generator`` seeded by
``seed`` (constructor) or :meth:`set_seed`. The wrench is drawn with a large scale (``wrench_scale``;
the env reports force in N and torque in N mm), the pose and twist with small ones, so state transforms
such as symlog see realistic magnitudes.

Import it from tests as ``from mock_insertion_env import MockInsertionEnv`` (pytest puts ``tests/``
on ``sys.path``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

STATE_KEYS = ("pose", "twist", "wrench")
CAMERA_KEYS = ("camera_0", "camera_1")
ACTION_DIM = 4
STATE_DIM = 6


class MockInsertionEnv(EnvBase):
    """Random-observation stand-in for the insertion env (same keys, shapes, dtypes as the real one).

    Args:
        image_shape: ``(H, W)`` of the camera frames (channels are always 3). Defaults to a small
            ``(16, 32)`` so tests stay fast; the thesis' raw frames are ``(512, 1024)``.
        max_steps: episode length; ``truncated``/``done`` become ``True`` on the ``max_steps``-th step.
        seed: seed of the observation generator.
        batch_size: leading batch dims of the env (``()`` for a single env).
        device: device of the returned tensors.
        success_prob: per-step probability of ``success`` (which terminates the episode, reward +10).
        wrench_scale: standard deviation of the random wrench.
        pose_scale / twist_scale: standard deviations of the random pose and twist.
    """

    def __init__(
        self,
        image_shape: Sequence[int] = (16, 32),
        max_steps: int = 10,
        seed: int = 0,
        batch_size: Sequence[int] = (),
        device: torch.device | str = "cpu",
        success_prob: float = 0.0,
        wrench_scale: float = 50.0,
        pose_scale: float = 0.01,
        twist_scale: float = 0.005,
    ):
        if len(image_shape) != 2 or min(image_shape) < 1:
            raise ValueError(f"image_shape must be (H, W) with positive sizes, got {tuple(image_shape)}.")
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}.")
        if not 0.0 <= success_prob <= 1.0:
            raise ValueError(f"success_prob must be in [0, 1], got {success_prob}.")
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self.image_shape = (int(image_shape[0]), int(image_shape[1]))
        self.max_steps = int(max_steps)
        self.success_prob = float(success_prob)
        self.scales = {"pose": pose_scale, "twist": twist_scale, "wrench": wrench_scale}
        self._make_specs()
        self.register_buffer(
            "step_count", torch.zeros((*self.batch_size, 1), dtype=torch.int64, device=self.device)
        )
        self._set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        bs, dev = self.batch_size, self.device
        h, w = self.image_shape
        obs = {key: Unbounded(shape=(*bs, STATE_DIM), dtype=torch.float32, device=dev) for key in STATE_KEYS}
        for key in CAMERA_KEYS:
            obs[key] = Bounded(low=0, high=255, shape=(*bs, h, w, 3), dtype=torch.uint8, device=dev)
        obs["success"] = Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=dev)
        self.observation_spec = Composite(obs, shape=bs, device=dev)
        self.action_spec = Bounded(
            low=-1.0, high=1.0, shape=(*bs, ACTION_DIM), dtype=torch.float32, device=dev
        )
        self.reward_spec = Unbounded(shape=(*bs, 1), dtype=torch.float32, device=dev)
        self.full_done_spec = Composite(
            {
                key: Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=dev)
                for key in ("done", "terminated", "truncated")
            },
            shape=bs,
            device=dev,
        )

    # ------------------------------------------------------------------ helpers
    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator()
        if seed is None:
            self.rng.seed()
        else:
            self.rng.manual_seed(int(seed))

    def _observations(self) -> dict[str, torch.Tensor]:
        bs = self.batch_size
        out = {}
        for key in STATE_KEYS:
            out[key] = torch.randn((*bs, STATE_DIM), generator=self.rng) * self.scales[key]
        h, w = self.image_shape
        for key in CAMERA_KEYS:
            out[key] = torch.randint(0, 256, (*bs, h, w, 3), generator=self.rng, dtype=torch.uint8)
        return {key: value.to(self.device) for key, value in out.items()}

    # ------------------------------------------------------------------ EnvBase hooks
    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        reset_mask = None if tensordict is None else tensordict.get("_reset", None)
        if reset_mask is None:
            self.step_count.zero_()
        else:
            self.step_count.masked_fill_(reset_mask.reshape(self.step_count.shape), 0)
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            {
                **self._observations(),
                "success": false.clone(),
                "done": false.clone(),
                "terminated": false.clone(),
                "truncated": false.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape[-1] != ACTION_DIM:
            raise ValueError(f"expected an action of size {ACTION_DIM}, got shape {tuple(action.shape)}.")
        self.step_count += 1
        shape = (*self.batch_size, 1)
        success = (torch.rand(shape, generator=self.rng) < self.success_prob).to(self.device)
        truncated = self.step_count >= self.max_steps
        terminated = success
        distance = torch.rand(shape, generator=self.rng).to(self.device)
        reward = torch.where(success, torch.full_like(distance, 10.0), -torch.tanh(distance))
        return TensorDict(
            {
                **self._observations(),
                "success": success,
                "reward": reward.to(torch.float32),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )


def make_mock_env(**kwargs) -> MockInsertionEnv:
    """Factory mirroring ``peginsert.envs.make_env`` (keyword arguments go to :class:`MockInsertionEnv`)."""
    return MockInsertionEnv(**kwargs)
