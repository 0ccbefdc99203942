"""Data collection: TorchRL collectors for the synchronous (debug/tests) and Ape-X (async) modes.

Ape-X (thesis §3.2, §3.5.1): actor processes step their own envs and hand over rollouts of
`frames_per_batch` (10) transitions; while the learner consumes one batch the actor already collects
the next (MultiAsyncCollector keeps one batch in flight per actor), and the learner pushes fresh policy
weights to the actors after every batch, i.e. every 10 env steps per actor.
"""

from __future__ import annotations

from collections.abc import Callable

from torchrl.collectors import Collector, MultiAsyncCollector

COLLECTOR_MODES = ("sync", "async")


def make_collector(env_factory: Callable, policy, *, mode: str = "async", num_actors: int = 1,
                   frames_per_batch: int = 10, total_frames: int = -1, init_random_frames: int = 400,
                   device: str = "cpu"):
    """`sync`: one env stepped in the learner's process (deterministic; tests, debugging).
    `async`: `num_actors` env processes (Ape-X). `init_random_frames` are collected with uniform random
    actions (thesis: 400 exploration steps)."""
    if mode not in COLLECTOR_MODES:
        raise ValueError(f"collector mode {mode!r} is unknown; allowed: {list(COLLECTOR_MODES)}")
    if num_actors < 1:
        raise ValueError(f"num_actors must be >= 1, got {num_actors}")
    common = dict(policy=policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                  init_random_frames=init_random_frames, device=device,
                  auto_register_policy_transforms=False)  # our policies keep no recurrent state
    if mode == "sync":
        if num_actors != 1:
            raise ValueError("the sync collector steps one env in the learner's process: num_actors must be 1")
        return Collector(env_factory, **common)
    return MultiAsyncCollector([env_factory] * num_actors, **common)
