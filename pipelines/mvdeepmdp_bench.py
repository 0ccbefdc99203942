"""Timing of one full MVDeepMDP update (representation ELBO + SAC on ``z_joint``), Algorithm 7.

:func:`measure_mvdeepmdp_update_time` builds the thesis model (two cameras + pose/twist/wrench,
gPoE, 128-d latent) on synthetic batches with the env's keys/dtypes (uint8 HWC frames), times
``updates`` calls of :meth:`~peginsert.components.offpolicy_update.OffPolicyUpdater.update` after ``warmup``
untimed ones, and, with ``compare_sac=True``, the encode-once pixel SAC update of
:mod:`peginsert.components.sac` on the same batches. The benchmark script can report
``mvdeepmdp_pixels_updates_per_s`` from the returned dict::

    from peginsert.pipelines.mvdeepmdp_bench import measure_mvdeepmdp_update_time
    measure_mvdeepmdp_update_time(batch_size=128, image_size=64)["mvdeepmdp_pixels_updates_per_s"]

or ``python -m peginsert.pipelines.mvdeepmdp_bench --json``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from peginsert.envs.mdp import CAMERA_KEYS, STATE_KEYS

from ..components.elbo_loss import make_mvdeepmdp_updater
from ..components.encoders import CPU_IMAGE_CHANNELS, THESIS_IMAGE_CHANNELS
from ..components.mvdeepmdp import make_mvdeepmdp

__all__ = ["measure_mvdeepmdp_update_time", "synthetic_batch", "synthetic_specs"]



def synthetic_specs(image_size: int = 64) -> tuple[Composite, Bounded]:
    obs = {k: Unbounded(shape=(6,)) for k in STATE_KEYS}
    obs.update(
        {
            k: Bounded(low=0, high=255, shape=(image_size, image_size, 3), dtype=torch.uint8)
            for k in CAMERA_KEYS
        }
    )
    return Composite(obs), Bounded(low=-1.0, high=1.0, shape=(4,))


def synthetic_batch(observation_spec: Composite, action_spec, n: int, device=None) -> TensorDict:
    """Random transitions ``[n]`` with obs, action, next obs, reward, done/terminated."""
    td = TensorDict(dict(observation_spec.rand((n,)).items()), [n])
    td["action"] = action_spec.rand((n,))
    nxt = TensorDict(dict(observation_spec.rand((n,)).items()), [n])
    nxt["reward"] = torch.rand(n, 1) * 11 - 1
    nxt["done"] = torch.rand(n, 1) < 0.05
    nxt["terminated"] = nxt["done"].clone()
    nxt["truncated"] = torch.zeros(n, 1, dtype=torch.bool)
    td["next"] = nxt
    return td.to(device) if device is not None else td


def _time(update, batches, warmup: int, updates: int, device: torch.device) -> float:
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for i in range(warmup):
        update(batches[i % len(batches)])
    sync()
    t0 = time.perf_counter()
    for i in range(updates):
        update(batches[i % len(batches)])
    sync()
    return (time.perf_counter() - t0) / updates


def measure_mvdeepmdp_update_time(
    *,
    batch_size: int = 128,
    image_size: int = 64,
    image_channels: Sequence[int] = THESIS_IMAGE_CHANNELS,
    fusion: str = "gpoe",
    updates: int = 6,
    warmup: int = 2,
    device: str | torch.device | None = None,
    compare_sac: bool = True,
    seed: int = 0,
) -> dict[str, object]:
    """Seconds per full update and updates/s (keys ``mvdeepmdp_pixels_s_per_update``,
    ``mvdeepmdp_pixels_updates_per_s``; with ``compare_sac`` also ``sac_pixels_*`` and the ratio).
    Even ``warmup``/``updates`` counts cover both update kinds (critic-only and critic+actor)."""
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    torch.manual_seed(seed)
    obs_spec, act_spec = synthetic_specs(image_size)
    batches = [synthetic_batch(obs_spec, act_spec, batch_size, device) for _ in range(2)]
    model = make_mvdeepmdp(obs_spec, act_spec, fusion=fusion, image_channels=image_channels, device=device)
    updater = make_mvdeepmdp_updater(model, act_spec, device=device)
    result: dict[str, object] = {
        "device": str(device),
        "batch_size": batch_size,
        "image_size": image_size,
        "image_channels": list(image_channels),
        "fusion": fusion,
        "threads": torch.get_num_threads(),
    }
    sec = _time(updater.update, batches, warmup, updates, device)
    result["mvdeepmdp_pixels_s_per_update"] = round(sec, 5)
    result["mvdeepmdp_pixels_updates_per_s"] = round(1.0 / sec, 4)
    if compare_sac:
        from ..components.sac import make_sac_modules, make_sac_updater

        modules = make_sac_modules(
            obs_spec,
            act_spec,
            image_keys=CAMERA_KEYS,
            state_keys=STATE_KEYS,
            image_channels=image_channels,
            device=device,
        )
        sac = make_sac_updater(modules)
        sec_sac = _time(sac.update, batches, warmup, updates, device)
        result["sac_pixels_s_per_update"] = round(sec_sac, 5)
        result["sac_pixels_updates_per_s"] = round(1.0 / sec_sac, 4)
        result["mvdeepmdp_over_sac_time"] = round(sec / sec_sac, 3)
    return result


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--channels", choices=("thesis", "cpu"), default="thesis")
    p.add_argument("--fusion", default="gpoe")
    p.add_argument("--updates", type=int, default=6)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--device", default=None)
    p.add_argument("--no-sac", action="store_true")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    res = measure_mvdeepmdp_update_time(
        batch_size=args.batch,
        image_size=args.image_size,
        image_channels=THESIS_IMAGE_CHANNELS if args.channels == "thesis" else CPU_IMAGE_CHANNELS,
        fusion=args.fusion,
        updates=args.updates,
        warmup=args.warmup,
        device=args.device,
        compare_sac=not args.no_sac,
    )
    print(json.dumps(res) if args.json else res)
    return res


if __name__ == "__main__":
    main()
