"""Data collection: TorchRL collectors for the synchronous (debug/tests), Ape-X (async) and Ray modes.

Ape-X (thesis §3.2, §3.5.1): actor processes step their own envs and hand over rollouts of
`frames_per_batch` (10) transitions; while the learner consumes one batch the actor already collects
the next (MultiAsyncCollector keeps one batch in flight per actor), and the learner pushes fresh policy
weights to the actors after every batch, i.e. every 10 env steps per actor.

`ray`: the same Ape-X split past one machine, with TorchRL's `RayCollector`: `num_actors` remote Ray
actors (each a `Collector` with one env, on whichever node of the Ray cluster has a free CPU) return
rollouts first-ready first-served, and after the learner has consumed an actor's rollout the collector
pushes the learner's current policy weights to that actor (`update_after_each_batch`, TorchRL's
`RayWeightSyncScheme`) before it asks it for the next one. The actors that did not just deliver keep
collecting meanwhile, so pushing to them too would only wait for their rollouts to finish.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Callable, Mapping
from typing import Any

from torchrl.collectors import Collector, MultiAsyncCollector

COLLECTOR_MODES = ("sync", "async", "ray")


def make_collector(env_factory: Callable, policy, *, mode: str = "async", num_actors: int = 1,
                   frames_per_batch: int = 10, total_frames: int = -1, init_random_frames: int = 400,
                   device: str = "cpu", address: str | None = None, num_cpus: int | None = None,
                   actor_resources: Mapping[str, Any] | None = None):
    """`sync`: one env stepped in the learner's process (deterministic; tests, debugging).
    `async`: `num_actors` env processes (Ape-X). `ray`: `num_actors` remote Ray actors (Ape-X on a Ray
    cluster; `address`, `num_cpus` and `actor_resources` are described in `make_ray_collector`).
    `init_random_frames` are collected with uniform random actions (thesis: 400 exploration steps)."""
    if mode not in COLLECTOR_MODES:
        raise ValueError(f"collector mode {mode!r} is unknown; allowed: {list(COLLECTOR_MODES)}")
    if num_actors < 1:
        raise ValueError(f"num_actors must be >= 1, got {num_actors}")
    if mode == "ray":
        return make_ray_collector(env_factory, policy, num_actors=num_actors, frames_per_batch=frames_per_batch,
                                  total_frames=total_frames, init_random_frames=init_random_frames,
                                  device=device, address=address, num_cpus=num_cpus,
                                  actor_resources=actor_resources)
    ray_only = {k: v for k, v in dict(address=address, num_cpus=num_cpus, actor_resources=actor_resources).items()
                if v is not None}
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


class RayActorCollector(Collector):
    """The `Collector` each Ray actor runs, with a one-line repr: Ray prefixes every log line of an actor
    with its repr, and `Collector`'s spans the env and the whole policy."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(worker {getattr(self, 'worker_idx', '?')})"


def ray_init_config(address: str | None = None, num_cpus: int | None = None) -> dict[str, Any]:
    """`ray.init` keywords: `address` None starts a Ray instance on this machine with `num_cpus` CPUs (None:
    all of them); "auto" joins the cluster this machine's `ray start` joined; "HOST:PORT" (the head node's
    GCS address, as `ray start --head` prints it) joins that cluster, whose size its nodes set, so
    `num_cpus` must then be None. (Ray Client addresses, "ray://...", are not supported: the weight sync
    opens torch.distributed connections from the actors to this process.) No dashboard either way (plain `ray`
    installs have none)."""
    if address is not None and num_cpus is not None:
        raise ValueError(f"collector.num_cpus={num_cpus} sizes a Ray instance started here, but collector.address="
                         f"{address!r} joins an existing cluster (its nodes' `ray start --num-cpus` size it): "
                         "set one of them to null")
    if num_cpus is not None and int(num_cpus) < 1:
        raise ValueError(f"collector.num_cpus must be >= 1 or null, got {num_cpus}")
    if address is not None and str(address).startswith("ray://"):
        raise ValueError(f"collector.address={address!r} is a Ray Client address; the actors connect back to the "
                         "learner for the weights (torch.distributed), so run the learner on a cluster node and "
                         "use 'auto' or the head's HOST:PORT")
    config: dict[str, Any] = {"address": address, "include_dashboard": False, "log_to_driver": True}
    if num_cpus is not None:
        config["num_cpus"] = int(num_cpus)
    return config


def make_ray_collector(env_factory: Callable, policy, *, num_actors: int = 2, frames_per_batch: int = 10,
                       total_frames: int = -1, init_random_frames: int = 400, device: str = "cpu",
                       address: str | None = None, num_cpus: int | None = None,
                       actor_resources: Mapping[str, Any] | None = None):
    """Ape-X collection with TorchRL's `RayCollector` over `num_actors` remote `Collector` actors.

    `address`, `num_cpus`: see `ray_init_config`; a Ray runtime already initialised in this process
    (`ray.init` before) is used as it is. `actor_resources`: `ray.remote` options of each actor (default
    one CPU, no GPU: the actors step the env and run the policy on CPU). `env_factory` and `policy` are
    pickled into the actors, so on a cluster every node needs the same install of this package.
    `init_random_frames` are split evenly over the actors; `total_frames` -1 collects until the learner
    stops. The policy's current weights reach every actor before this returns."""
    try:
        import ray  # noqa: F401  (RayCollector imports it lazily and says little when it is missing)
    except ImportError as err:
        raise ImportError("collector=ray needs the `ray` package: pip install -e '.[ray]' (make setup installs "
                          "it)") from err
    from torchrl.collectors.distributed import RayCollector

    resources = {"num_cpus": 1, "num_gpus": 0} if actor_resources is None else dict(actor_resources)
    if float(resources.get("num_cpus", 1)) <= 0:
        raise ValueError(f"collector.actor_resources.num_cpus must be > 0, got {resources['num_cpus']}")
    # usage statistics would be sent to Ray's servers from the Ray instance this call may start
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with warnings.catch_warnings():
        # the actors' random exploration frames end at slightly different times: as with `async`
        warnings.filterwarnings("ignore", message="async distributed data collection with init_random_frames")
        collector = RayCollector(
            [env_factory] * num_actors, policy, collector_class=RayActorCollector,
            collector_kwargs={"auto_register_policy_transforms": False}, frames_per_batch=frames_per_batch,
            total_frames=total_frames if total_frames > 0 else sys.maxsize, init_random_frames=init_random_frames,
            device=device, sync=False, update_after_each_batch=True, remote_configs=resources,
            ray_init_config=ray_init_config(address, num_cpus))
    try:
        collector.update_policy_weights_()  # connect the weight-sync scheme and send the initial weights
    except BaseException:
        collector.shutdown()
        raise
    return collector


def pushes_weights_itself(collector) -> bool:
    """Whether `collector` sends the policy weights to the actor whose batch the learner just consumed on its
    own (TorchRL's `update_after_each_batch` / `update_at_each_batch`), so the learner loop must not push
    to every actor after each batch as well."""
    return bool(getattr(collector, "update_after_each_batch", False) or
                getattr(collector, "update_at_each_batch", False))
