"""Learner throughput benchmark: SAC updates per second on synthetic replay batches.

Measures (each one function registered in ``MEASUREMENTS``; add one by writing one more
``@measurement(...)`` function):

* ``sac_state_updates_per_s``        state-only SAC, pose/twist/wrench concatenated (18-d), no encoder
* ``sac_pixels_updates_per_s``       two cameras + state, shared encoder, encode-once updater
* ``sac_pixels_channels_last_updates_per_s`` / ``sac_pixels_compiled_updates_per_s``: the same update with
  the encoder in channels_last memory format / compiled by ``torch.compile``; the JSON adds
  ``channels_last_speedup`` and ``compiled_speedup`` against ``sac_pixels_updates_per_s``
* ``sac_pixels_naive_updates_per_s`` same networks composed the plain TorchRL way (SACLoss
  re-encodes on every actor/critic call), same update schedule (actor every 2nd update)
* ``mvdeepmdp_pixels_updates_per_s`` full MVDeepMDP update (gPoE, latent 128, same cameras/CNN/batch), the
  ELBO as written; the JSON adds ``mvdeepmdp_vs_sac_time_ratio`` = sac_pixels / mvdeepmdp_pixels updates per s
* ``mvdeepmdp_pixels_stopgrad_updates_per_s`` the same with the stop-gradient ablation: what the key above
  measured before the off-policy core (compare commits with ``scripts/bench_learner_vs_commit.py``)

Batches are sampled from a prioritized replay buffer (alpha 0.6, beta 0.4, priorities updated
from ``td_error`` after each update, as in training) filled with random data drawn from the real
env's specs (``peginsert.envs.make_env(pixels=True, image_size=...)``; ``--specs synthetic``
builds the same keys/shapes/dtypes without MuJoCo). Each measurement runs ``--warmup`` updates,
then times ``--updates`` updates (sampling included).

The last stdout line is one JSON object (with ``--json``)::

    MUJOCO_GL=egl python scripts/bench_learner.py --json --updates 20 --channels thesis
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torchrl.data import (
    Bounded,
    Categorical,
    Composite,
    LazyTensorStorage,
    TensorDictPrioritizedReplayBuffer,
    Unbounded,
)

from peginsert.components.encoders import CPU_IMAGE_CHANNELS, THESIS_IMAGE_CHANNELS
from peginsert.components.sac import make_sac_modules, make_sac_updater
from peginsert.envs.mdp import CAMERA_KEYS, STATE_KEYS

CHANNEL_PRESETS = {"thesis": THESIS_IMAGE_CHANNELS, "cpu": CPU_IMAGE_CHANNELS}


# --------------------------------------------------------------------------------------------------
# context: specs + filled replay buffer
# --------------------------------------------------------------------------------------------------


@dataclass
class BenchContext:
    args: argparse.Namespace
    device: torch.device
    observation_spec: Composite
    action_spec: object
    buffer: TensorDictPrioritizedReplayBuffer
    specs_source: str


def synthetic_specs(image_size: int) -> tuple[Composite, object]:
    """The real env's observation/action specs (keys, shapes, dtypes), without building MuJoCo."""
    obs = {k: Unbounded(shape=(6,), dtype=torch.float32) for k in STATE_KEYS}
    for k in CAMERA_KEYS:
        obs[k] = Bounded(low=0, high=255, shape=(image_size, image_size, 3), dtype=torch.uint8)
    for k in ("success", "unstable"):
        obs[k] = Categorical(2, shape=(1,), dtype=torch.bool)
    return Composite(obs), Bounded(low=-1.0, high=1.0, shape=(4,), dtype=torch.float32)


def env_specs(image_size: int, source: str) -> tuple[Composite, object, str]:
    if source in ("env", "auto"):
        try:
            from peginsert.envs import make_env

            env = make_env(pixels=True, image_size=image_size)
            out = env.observation_spec.clone(), env.action_spec.clone()
            env.close()
            return (*out, "env")
        except Exception as err:  # noqa: BLE001 - any env build failure falls back
            if source == "env":
                raise
            print(f"# could not build the env ({type(err).__name__}: {err}); synthetic specs", flush=True)
    return (*synthetic_specs(image_size), "synthetic")


def random_transitions(observation_spec: Composite, action_spec, n: int) -> TensorDict:
    """``n`` random transitions with the env's keys (obs, action, next obs, reward, done flags)."""
    obs = observation_spec.rand((n,))
    nxt = observation_spec.rand((n,))
    done = torch.rand(n, 1) < 0.05
    nxt.update(
        {
            "reward": torch.randn(n, 1),
            "done": done,
            "terminated": done.clone(),
            "truncated": torch.zeros(n, 1, dtype=torch.bool),
        }
    )
    td = TensorDict(dict(obs.items()), batch_size=[n])
    td.set("action", action_spec.rand((n,)))
    td.set("next", TensorDict(dict(nxt.items()), batch_size=[n]))
    return td


def make_context(args: argparse.Namespace) -> BenchContext:
    device = torch.device(args.device)
    observation_spec, action_spec, source = env_specs(args.image_size, args.specs)
    capacity = max(4 * args.batch, 512)
    buffer = TensorDictPrioritizedReplayBuffer(
        alpha=0.6,
        beta=0.4,
        storage=LazyTensorStorage(capacity),
        batch_size=args.batch,
        priority_key="td_error",
    )
    buffer.extend(random_transitions(observation_spec, action_spec, capacity))
    return BenchContext(args, device, observation_spec, action_spec, buffer, source)


# --------------------------------------------------------------------------------------------------
# measurements
# --------------------------------------------------------------------------------------------------

MEASUREMENTS: dict[str, Callable[[BenchContext], float]] = {}


def measurement(key: str):
    """Register ``fn(ctx) -> updates per second`` under the JSON key ``key``."""

    def register(fn: Callable[[BenchContext], float]) -> Callable[[BenchContext], float]:
        MEASUREMENTS[key] = fn
        return fn

    return register


def time_updates(ctx: BenchContext, update: Callable) -> float:
    """Warm-up, then ``--updates`` timed learner steps (sample -> update -> priorities)."""
    sync = torch.cuda.synchronize if ctx.device.type == "cuda" else (lambda: None)

    def step() -> None:
        batch = ctx.buffer.sample().to(ctx.device)
        update(batch)
        ctx.buffer.update_tensordict_priority(batch.to("cpu"))

    for _ in range(ctx.args.warmup):
        step()
    sync()
    t0 = time.perf_counter()
    for _ in range(ctx.args.updates):
        step()
    sync()
    return ctx.args.updates / (time.perf_counter() - t0)


def _pixel_modules(ctx: BenchContext):
    return make_sac_modules(
        ctx.observation_spec,
        ctx.action_spec,
        image_keys=CAMERA_KEYS,
        state_keys=STATE_KEYS,
        image_channels=CHANNEL_PRESETS[ctx.args.channels],
        device=ctx.device,
    )


@measurement("sac_state_updates_per_s")
def bench_sac_state(ctx: BenchContext) -> float:
    modules = make_sac_modules(
        ctx.observation_spec,
        ctx.action_spec,
        image_keys=(),
        state_keys=STATE_KEYS,
        use_encoder=False,
        device=ctx.device,
    )
    return time_updates(ctx, make_sac_updater(modules).update)


@measurement("sac_pixels_updates_per_s")
def bench_sac_pixels(ctx: BenchContext) -> float:
    return time_updates(ctx, make_sac_updater(_pixel_modules(ctx)).update)


@measurement("sac_pixels_channels_last_updates_per_s")
def bench_sac_pixels_channels_last(ctx: BenchContext) -> float:
    """The encode-once update with the encoder's weights in channels_last memory format (the frames already
    arrive channels-last: uint8 HWC permuted to CHW is an NHWC-strided view)."""
    modules = _pixel_modules(ctx)
    modules.encoder.to(memory_format=torch.channels_last)
    return time_updates(ctx, make_sac_updater(modules).update)


@measurement("sac_pixels_compiled_updates_per_s")
def bench_sac_pixels_compiled(ctx: BenchContext) -> float:
    """The encode-once update with the encoder compiled by torch.compile (inductor; C++ codegen on CPU).
    The SAC heads run inside SACLoss' vmap over the critic parameters and stay eager. Compilation
    happens in the warm-up updates, which are not timed."""
    modules = _pixel_modules(ctx)
    modules.encoder.module = torch.compile(modules.encoder.module, dynamic=False)
    return time_updates(ctx, make_sac_updater(modules).update)


@measurement("sac_pixels_naive_updates_per_s")
def bench_sac_pixels_naive(ctx: BenchContext) -> float:
    return time_updates(ctx, make_sac_updater(_pixel_modules(ctx), naive=True).update)


def _mvdeepmdp_update(ctx: BenchContext, **loss_options) -> Callable:
    from peginsert.components.elbo_loss import make_mvdeepmdp_updater
    from peginsert.components.mvdeepmdp import make_mvdeepmdp

    model = make_mvdeepmdp(
        ctx.observation_spec,
        ctx.action_spec,
        fusion="gpoe",
        image_keys=CAMERA_KEYS,
        state_keys=STATE_KEYS,
        image_channels=CHANNEL_PRESETS[ctx.args.channels],
        device=ctx.device,
    )
    return make_mvdeepmdp_updater(model, ctx.action_spec, device=ctx.device, **loss_options).update


@measurement("mvdeepmdp_pixels_updates_per_s")
def bench_mvdeepmdp_pixels(ctx: BenchContext) -> float:
    """Full MVDeepMDP update (Algorithm 7: ELBO on Phi + SAC on z_joint), gPoE, latent 128, same cameras,
    CNN channels and batch as ``sac_pixels_updates_per_s``; the ELBO as written (next-step posterior
    differentiated, so the next observation's encoder pass gets a backward too)."""
    return time_updates(ctx, _mvdeepmdp_update(ctx))


@measurement("mvdeepmdp_pixels_stopgrad_updates_per_s")
def bench_mvdeepmdp_pixels_stopgrad(ctx: BenchContext) -> float:
    """The same update with the ``ablation`` stop-gradient on the next-step posterior: the computation that
    ``mvdeepmdp_pixels_updates_per_s`` measured before the off-policy core (commit 789cc3c and earlier)."""
    return time_updates(ctx, _mvdeepmdp_update(ctx, detach_next_posterior=True))


# --------------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------------


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print one JSON object as the last stdout line")
    p.add_argument("--updates", type=int, default=20, help="timed updates per measurement")
    p.add_argument(
        "--warmup",
        type=int,
        default=6,
        help="untimed updates first (oneDNN primitive caches, both update kinds)",
    )
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--channels", choices=sorted(CHANNEL_PRESETS), default="thesis")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--specs", choices=("auto", "env", "synthetic"), default="auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--only", nargs="*", choices=sorted(MEASUREMENTS), default=None, help="subset of measurements"
    )
    args = p.parse_args(argv)
    if args.updates < 1 or args.batch < 2 or args.batch % 2:
        p.error("--updates must be >= 1 and --batch an even number >= 2")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    ctx = make_context(args)
    result: dict[str, object] = {}
    for key, fn in MEASUREMENTS.items():
        if args.only is not None and key not in args.only:
            continue
        t0 = time.perf_counter()
        result[key] = round(fn(ctx), 4)
        print(f"# {key}: {result[key]:.3f} updates/s ({time.perf_counter() - t0:.1f} s)", flush=True)
    pix, naive = result.get("sac_pixels_updates_per_s"), result.get("sac_pixels_naive_updates_per_s")
    result["encode_once_speedup"] = round(pix / naive, 3) if pix and naive else None
    for name in ("channels_last", "compiled"):  # what issue 9 asks to keep only at >= 1.3x
        other = result.get(f"sac_pixels_{name}_updates_per_s")
        result[f"{name}_speedup"] = round(other / pix, 3) if pix and other else None
    mv = result.get("mvdeepmdp_pixels_updates_per_s")
    # how many times longer an MVDeepMDP update takes than an encode-once pixel SAC update
    result["mvdeepmdp_vs_sac_time_ratio"] = round(pix / mv, 3) if pix and mv else None
    result.update(
        channels=args.channels,
        image_channels=list(CHANNEL_PRESETS[args.channels]),
        batch=args.batch,
        image_size=args.image_size,
        threads=torch.get_num_threads(),
        device=str(ctx.device),
        updates=args.updates,
        specs=ctx.specs_source,
        torch=torch.__version__,
    )
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
