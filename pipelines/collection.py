"""Data collection: TorchRL collectors for the synchronous (debug/tests), Ape-X (async) and Ray modes.

Ape-X (thesis §3.2, §3.5.1): actor processes step their own envs and hand over rollouts of
`frames_per_batch` (10) transitions; while the learner consumes one batch the actor already collects
the next (MultiAsyncCollector keeps one batch in flight per actor), and the learner pushes fresh policy
weights to the actors after every batch, i.e. every 10 env steps per actor.

`ray`: the same split over remote Ray actors, past one machine: `peginsert.pipelines.ray_collection`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from torchrl.collectors import Collector, MultiAsyncCollector

COLLECTOR_MODES = ("sync", "async", "ray")


def make_collector(env_factory: Callable, policy, *, mode: str = "async", num_actors: int = 1,
                   frames_per_batch: int = 10, total_frames: int = -1, init_random_frames: int = 400,
                   device: str = "cpu", address: str | None = None, num_cpus: int | None = None,
                   actor_resources: Mapping[str, Any] | None = None, weight_sync_timeout_s: float | None = None):
    """`sync`: one env stepped in the learner's process (deterministic; tests, debugging).
    `async`: `num_actors` env processes (Ape-X). `ray`: `num_actors` remote Ray actors (Ape-X on a Ray
    cluster; `address`, `num_cpus`, `actor_resources` and `weight_sync_timeout_s`: see `peginsert.pipelines.ray_collection`).
    `init_random_frames` are collected with uniform random actions (thesis: 400 exploration steps)."""
    if mode not in COLLECTOR_MODES:
        raise ValueError(f"collector mode {mode!r} is unknown; allowed: {list(COLLECTOR_MODES)}")
    if num_actors < 1:
        raise ValueError(f"num_actors must be >= 1, got {num_actors}")
    if mode == "ray":
        from peginsert.pipelines.ray_collection import make_ray_collector  # imports ray

        return make_ray_collector(env_factory, policy, num_actors=num_actors, frames_per_batch=frames_per_batch,
                                  total_frames=total_frames, init_random_frames=init_random_frames,
                                  device=device, address=address, num_cpus=num_cpus,
                                  actor_resources=actor_resources,
                                  **({} if weight_sync_timeout_s is None else
                                     {"weight_sync_timeout_s": weight_sync_timeout_s}))
    ray_only = {k: v for k, v in dict(address=address, num_cpus=num_cpus, actor_resources=actor_resources,
                                      weight_sync_timeout_s=weight_sync_timeout_s).items() if v is not None}
    if ray_only:
        raise ValueError(f"{sorted(ray_only)} are options of collector mode 'ray', not of {mode!r}")
    common = dict(policy=policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                  init_random_frames=init_random_frames, device=device,
                  auto_register_policy_transforms=False)  # our policies keep no recurrent state
    if mode == "sync":
        if num_actors != 1:
            raise ValueError("the sync collector steps one env in the learner's process: num_actors must be 1")
        return Collector(env_factory, **common)
    return MultiAsyncCollector([env_factory] * num_actors, **common)


def pushes_weights_itself(collector) -> bool:
    """Whether `collector` sends the policy weights to the actor whose batch the learner just consumed on its
    own (TorchRL's `update_after_each_batch` / `update_at_each_batch`), so the learner loop must not push
    to every actor after each batch as well."""
    return bool(getattr(collector, "update_after_each_batch", False) or
                getattr(collector, "update_at_each_batch", False))
