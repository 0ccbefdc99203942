"""`collector=ray`: the Ape-X split of `pipelines/collection.py` past one machine, with TorchRL's `RayCollector`.

`num_actors` remote Ray actors (each a `Collector` with one env, on whichever node of the Ray cluster has a
free CPU) return rollouts first-ready first-served; after the learner has consumed an actor's rollout the
collector pushes the learner's current policy weights to that actor (`update_after_each_batch`, TorchRL's
`RayWeightSyncScheme`) before it asks it for the next one. The actors that did not just deliver keep
collecting meanwhile, so pushing to them too would only wait for their rollouts to finish. (A single actor
therefore alternates with the learner; `async` keeps a rollout in flight even with one actor.)

Imported only for `collector=ray`: importing TorchRL's distributed collectors imports ray.
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from collections.abc import Callable, Mapping
from datetime import timedelta
from typing import Any

from torchrl.collectors import Collector
from torchrl.collectors.distributed import RayCollector


class RayActorCollector(Collector):
    """The `Collector` each Ray actor runs, with a one-line repr: Ray prefixes every log line of an actor
    with its repr, and `Collector`'s spans the env and the whole policy."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(worker {getattr(self, 'worker_idx', '?')})"


class PlacedRayCollector(RayCollector):
    """TorchRL's RayCollector, refusing actors that the cluster has no free CPUs for: it waits for each new
    actor to register its weight receiver, and one that cannot be placed would never do so."""

    def add_collectors(self, create_env_fn, num_envs, policy, collector_kwargs, remote_configs):
        import ray

        needed = sum(float(config.get("num_cpus", 1)) for config in remote_configs)
        free = ray.available_resources().get("CPU", 0.0)
        if needed > free:
            raise ValueError(f"collector.num_actors={len(remote_configs)} actors need {needed:g} CPUs "
                             f"(collector.actor_resources.num_cpus each), but the Ray cluster has {free:g} free: "
                             "use fewer actors, a fraction of a CPU each (collector.actor_resources.num_cpus=0.5), "
                             "or add nodes (ray start)")
        return super().add_collectors(create_env_fn, num_envs, policy, collector_kwargs, remote_configs)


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
    # Ray's own default (address None) joins the latest cluster started on this machine, if any
    # (/tmp/ray/ray_current_cluster): a stray cluster would silently host the actors. "local" always starts one.
    config: dict[str, Any] = {"address": "local" if address is None else address, "include_dashboard": False,
                              "log_to_driver": True}
    if num_cpus is not None:
        config["num_cpus"] = int(num_cpus)
    return config


@contextlib.contextmanager
def weight_sync_timeout(seconds: float):
    """TorchRL's Ray weight-sync rendezvous with a `seconds` timeout instead of its fixed 60 s.

    Why by hand: torchrl 0.14.1 hard-codes `torchrl.weight_update._ray._DIST_TIMEOUT` (60 s) for the store and the
    Gloo group, with no option. The rendezvous starts a helper Ray actor (a fresh worker process importing torch)
    that every receiver waits for, and on a loaded 2-core machine that start alone exceeds 60 s (measured here:
    `DistStoreError: wait timeout after 60000ms` with two training runs beside the tests). The module global is
    read when the connection is made, so setting it around the first weight push is enough; the group keeps
    the longer timeout for its later broadcasts."""
    from torchrl.weight_update import _ray as torchrl_ray

    previous = torchrl_ray._DIST_TIMEOUT
    torchrl_ray._DIST_TIMEOUT = max(previous, timedelta(seconds=float(seconds)))
    try:
        yield
    finally:
        torchrl_ray._DIST_TIMEOUT = previous


def make_ray_collector(env_factory: Callable, policy, *, num_actors: int = 2, frames_per_batch: int = 10,
                       total_frames: int = -1, init_random_frames: int = 400, device: str = "cpu",
                       address: str | None = None, num_cpus: int | None = None,
                       actor_resources: Mapping[str, Any] | None = None, weight_sync_timeout_s: float = 600.0):
    """Ape-X collection with TorchRL's `RayCollector` over `num_actors` remote `Collector` actors.

    `address`, `num_cpus`: see `ray_init_config`; a Ray runtime already initialised in this process
    (`ray.init` before) is used as it is. `actor_resources`: `ray.remote` options of each actor (default
    one CPU, no GPU: the actors step the env and run the policy on CPU). `env_factory` and `policy` are
    pickled into the actors, so on a cluster every node needs the same install of this package.
    `init_random_frames` are split evenly over the actors; `total_frames` -1 collects until the learner
    stops. `weight_sync_timeout_s`: how long the actors may take to join the weight sync (`weight_sync_timeout`).
    The policy's current weights reach every actor before this returns."""
    if num_actors < 1:
        raise ValueError(f"collector.num_actors must be >= 1, got {num_actors}")
    if not weight_sync_timeout_s > 0:
        raise ValueError(f"collector.weight_sync_timeout_s must be > 0, got {weight_sync_timeout_s}")
    try:
        import ray  # noqa: F401  (RayCollector imports it lazily and says little when it is missing)
    except ImportError as err:
        raise ImportError("collector=ray needs the `ray` package: pip install -e '.[ray]' (make setup installs "
                          "it)") from err
    resources = {"num_cpus": 1, "num_gpus": 0} if actor_resources is None else dict(actor_resources)
    if float(resources.get("num_cpus", 1)) <= 0:
        raise ValueError(f"collector.actor_resources.num_cpus must be > 0, got {resources['num_cpus']}")
    # usage statistics would be sent to Ray's servers from the Ray instance this call may start
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with warnings.catch_warnings():
        # the actors' random exploration frames end at slightly different times: as with `async`
        warnings.filterwarnings("ignore", message="async distributed data collection with init_random_frames")
        collector = PlacedRayCollector(
            [env_factory] * num_actors, policy, collector_class=RayActorCollector,
            collector_kwargs={"auto_register_policy_transforms": False}, frames_per_batch=frames_per_batch,
            total_frames=total_frames if total_frames > 0 else sys.maxsize, init_random_frames=init_random_frames,
            device=device, sync=False, update_after_each_batch=True, remote_configs=resources,
            ray_init_config=ray_init_config(address, num_cpus))
    try:
        with weight_sync_timeout(weight_sync_timeout_s):
            collector.update_policy_weights_()  # connect the weight-sync scheme and send the initial weights
    except BaseException:
        collector.shutdown()
        raise
    return collector
