"""Evaluation harness speed: serial against `--workers` processes, on its worst case.

    python scripts/bench_eval.py --json                       # 2 test cases x 24 trials, 2 workers
    python scripts/bench_eval.py --json --trials 40 --test-cases 1 --workers 2

Worst case: a pixel policy that never succeeds, so every episode runs all 100 steps. The policy is
the untrained `sac_cpu` network (two 64x64 cameras through the CPU-preset CNN, deterministic, in
`EvalPolicy`), whose action is then replaced by "move up" [0, 0, 1, 0]: the inference cost is real,
the outcome is a time-out. Both runs evaluate the same cases with the same seed, and their rows
must be equal (`rows_equal`). Times are wall clock of `evaluate()`, worker start-up included, so
the speed-up grows with the number of episodes (a full evaluation runs 700).

The last stdout line with --json is one JSON object: eval_serial_episodes_per_s,
eval_parallel_episodes_per_s, eval_speedup (their ratio, measured in the same run), episodes,
workers, serial_s, parallel_s, rows_equal, torch_threads, serial_cpu_s and parallel_cpu_s
(CPU seconds of each run, workers included: the speed-up is bounded by the cores other jobs leave
free, and workers * serial_cpu_s / parallel_cpu_s is what the same run would reach on idle cores).
Target on a 2-core CPU: eval_speedup >= 1.6. `--threads` sets the torch threads of this process
(default 1, as the training pipelines' `threads: 1`); the workers take the same count, as they must
for equal rows, so more than 1 oversubscribes the cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import time

import torch
from torch import nn

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

from peginsert.components.sac import make_sac_modules  # noqa: E402
from peginsert.envs import make_env  # noqa: E402
from peginsert.pipelines.env_factory import EvalPolicy  # noqa: E402
from peginsert.pipelines.evaluation import ConstantPolicyFactory, evaluate  # noqa: E402

UP = (0.0, 0.0, 1.0, 0.0)


class MoveUpAfter(nn.Module):
    """Runs `policy` (its cost is part of the benchmark), then replaces the action by "move up"."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy
        self.register_buffer("up", torch.tensor(UP))

    def forward(self, tensordict):
        tensordict = self.policy(tensordict)
        return tensordict.set("action", self.up.expand_as(tensordict.get("action")))


def make_policy(image_size: int) -> nn.Module:
    """The untrained sac_cpu network (configs/model/sac_cpu.yaml sizes) on the env's specs, lifting."""
    probe = make_env(part="part1", pixels=True, image_size=image_size, seed=0)
    modules = make_sac_modules(probe.observation_spec, probe.action_spec, image_channels=(16, 32, 32, 32),
                               image_out=128, state_out=64, hidden=(512, 512), log_std_mapping="softclamp")
    probe.close()
    policy = MoveUpAfter(EvalPolicy(modules.policy))
    policy.eval()
    return policy


def _cpu_s() -> float:
    """User + system CPU seconds of this process and of its finished children (the joined workers)."""
    return sum(u.ru_utime + u.ru_stime for u in (resource.getrusage(resource.RUSAGE_SELF),
                                                  resource.getrusage(resource.RUSAGE_CHILDREN)))


def _same(a: list[dict], b: list[dict]) -> bool:
    def key(v):
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return [{k: key(v) for k, v in r.items()} for r in a] == [{k: key(v) for k, v in r.items()} for r in b]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=24, help="trials per test case")
    p.add_argument("--test-cases", nargs="+", type=int, default=[1, 7])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads of this process and of each worker")
    p.add_argument("--progress", action="store_true")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.workers < 2:
        raise SystemExit(f"--workers must be >= 2 to compare against the serial run, got {args.workers}")
    torch.set_num_threads(args.threads)
    factory = ConstantPolicyFactory(make_policy(args.image_size))
    kwargs = dict(parts=["part1"], boards=[None], test_cases=args.test_cases, trials=args.trials, seed=args.seed,
                  env_kwargs={"pixels": True, "image_size": args.image_size}, method_name="move_up",
                  progress=args.progress)
    episodes = len(args.test_cases) * args.trials
    t0, c0 = time.perf_counter(), _cpu_s()
    serial = evaluate(factory, workers=1, **kwargs)
    serial_s, serial_cpu_s = time.perf_counter() - t0, _cpu_s() - c0
    t0, c0 = time.perf_counter(), _cpu_s()
    parallel = evaluate(factory, workers=args.workers, **kwargs)
    parallel_s, parallel_cpu_s = time.perf_counter() - t0, _cpu_s() - c0
    if any(r["successes"] for r in serial):
        raise RuntimeError("the move-up policy succeeded: not the worst case any more")
    result = {"eval_serial_episodes_per_s": episodes / serial_s,
              "eval_parallel_episodes_per_s": episodes / parallel_s,
              "eval_speedup": serial_s / parallel_s,
              "episodes": episodes, "workers": args.workers, "serial_s": serial_s, "parallel_s": parallel_s,
              "rows_equal": _same(serial, parallel), "torch_threads": torch.get_num_threads(),
              # CPU the workers cost (start-up, one env per case each, exit) against the serial run: on
              # `workers` free cores the speed-up would be about workers * serial_cpu_s / parallel_cpu_s.
              "serial_cpu_s": serial_cpu_s, "parallel_cpu_s": parallel_cpu_s}
    print(f"{episodes} episodes of 100 steps (pixels {args.image_size}): serial {serial_s:.1f} s "
          f"({result['eval_serial_episodes_per_s']:.2f} episodes/s), {args.workers} workers {parallel_s:.1f} s "
          f"({result['eval_parallel_episodes_per_s']:.2f} episodes/s), speed-up {result['eval_speedup']:.2f}, "
          f"rows equal: {result['rows_equal']}; CPU serial {serial_cpu_s:.1f} s, parallel {parallel_cpu_s:.1f} s")
    if args.json:
        print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
