"""Speed of the insertion env against bare MuJoCo on the same model and states.

    python scripts/bench_env.py --json

Prints a table and, as the last line with --json, one JSON object: raw_substep_us (bare mj_step
on states recorded from the env's own rollouts), substeps_per_step, state_steps_per_s,
pixels64_steps_per_s, pixels128_steps_per_s and overhead_ratio = env step time /
(substeps_per_step x raw substep time). Targets on a 2-core CPU: >= 200 state steps/s, >= 20 steps/s
with two 64x64 cameras, overhead ratio <= 2.

`--uncertainty realistic` (or hard) builds every env with that preset of configs/uncertainty/ (hidden
placement error, pose and F/T noise, its camera mount): the targets must hold with noise on.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

os.environ.setdefault("MUJOCO_GL", "egl")

from peginsert.envs import make_env  # noqa: E402


def _actions(n: int, seed: int) -> torch.Tensor:
    """A mix the env sees in training: mostly downward with lateral exploration."""
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(n, 4, generator=g) * 2 - 1
    a[:, 2] = -torch.rand(n, generator=g)
    return a


PRESETS = Path(__file__).resolve().parents[1] / "configs" / "uncertainty"


def preset_kwargs(name: str) -> dict:
    """make_env keyword arguments of an uncertainty preset (configs/uncertainty/<name>.yaml)."""
    path = PRESETS / f"{name}.yaml"
    if not path.exists():
        raise SystemExit(f"unknown uncertainty preset {name!r}; allowed: {sorted(p.stem for p in PRESETS.glob('*.yaml'))}")
    return OmegaConf.to_container(OmegaConf.load(path))


def time_env_steps(steps: int, pixels: bool, image_size: int = 64, seed: int = 0, record: bool = False,
                   env_kwargs: dict | None = None):
    """Seconds per env.step (resets excluded) and, if `record`, the physics states visited."""
    env = make_env(part="part1", test_case=2, pixels=pixels, image_size=image_size, seed=seed, **(env_kwargs or {}))
    physics = env.physics
    actions = _actions(steps, seed)
    states = []
    td = env.reset()
    elapsed = 0.0
    for i in range(steps):
        td["action"] = actions[i]
        if record:
            states.append(physics.get_state().copy())
        t0 = time.perf_counter()
        td = env.step(td)["next"]
        elapsed += time.perf_counter() - t0
        if td["done"].item():
            td = env.reset()
    return elapsed / steps, env, states


def time_raw_substeps(env, states, substeps_per_step: int) -> float:
    """Microseconds per bare mj_step, replaying `states` on a fresh MjData of the same model."""
    import mujoco

    model = env.physics.model.ptr
    data = mujoco.MjData(model)
    elapsed = 0.0
    for state in states:
        mujoco.mj_setState(model, data, state, mujoco.mjtState.mjSTATE_PHYSICS)
        data.ctrl[:] = data.act[:]  # hold the servo set-point, as during a control period
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, substeps_per_step)
        elapsed += time.perf_counter() - t0
    return elapsed / (len(states) * substeps_per_step) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    parser.add_argument("--state-steps", type=int, default=2000)
    parser.add_argument("--pixel-steps", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the env is single-threaded)")
    parser.add_argument("--uncertainty", default=None, help="an uncertainty preset: thesis, realistic, hard")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    kw = preset_kwargs(args.uncertainty) if args.uncertainty else {}

    time_env_steps(50, pixels=False, env_kwargs=kw)  # warm-up: imports, model compilation
    state_s, env, states = time_env_steps(args.state_steps, pixels=False, record=True, env_kwargs=kw)
    physics = env.physics
    substeps = int(round(0.1 / physics.timestep())) * physics.substeps
    raw_us = time_raw_substeps(env, states, substeps)
    pix64_s, _, _ = time_env_steps(args.pixel_steps, pixels=True, image_size=64, env_kwargs=kw)
    pix128_s, _, _ = time_env_steps(args.pixel_steps, pixels=True, image_size=128, env_kwargs=kw)
    result = {
        "uncertainty": args.uncertainty or "default",
        "raw_substep_us": round(raw_us, 3),
        "substeps_per_step": substeps,
        "state_steps_per_s": round(1.0 / state_s, 1),
        "pixels64_steps_per_s": round(1.0 / pix64_s, 1),
        "pixels128_steps_per_s": round(1.0 / pix128_s, 1),
        "overhead_ratio": round(state_s / (substeps * raw_us * 1e-6), 3),
        "state_step_ms": round(state_s * 1e3, 3),
        "physics_ms_per_step": round(substeps * raw_us * 1e-3, 3),
    }
    width = max(len(k) for k in result)
    for key, value in result.items():
        print(f"{key:<{width}}  {value}")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
