"""Latency of the robot bridge: one agent step over loopback vs in-process, two 64 x 64 cameras (issue 11).

    python scripts/bench_bridge.py --json          # -> results/benchmarks/bench_bridge.json
    python scripts/bench_bridge.py --steps 100 --image-size 128

Starts scripts/serve_cell.py (another process, as a real bridge node would be) on a free loopback port,
builds the same env in-process and through the bridge with the same seed, and times `env.step` of both
on the same actions in alternating blocks (so machine load hits both alike). Reports the mean and median
per step, the added milliseconds and the ratio; resets are not timed. The two envs' observations are
compared as they go (they must be equal, bit for bit).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="timed steps per backend")
    parser.add_argument("--block", type=int, default=10, help="steps per alternating block")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks/bench_bridge.json"))
    args = parser.parse_args()

    import numpy as np
    import torch

    from peginsert.envs import make_env

    torch.set_num_threads(1)
    port = free_port()
    kw = dict(part="part1", pixels=True, image_size=args.image_size, l_xy_mm=5.0, l_psi_deg=7.0)
    server = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "serve_cell.py"), "--port", str(port),
                               "part=part1", "pixels=true", f"image_size={args.image_size}"],
                              cwd=ROOT, stdout=subprocess.PIPE, text=True, start_new_session=True,
                              env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    try:
        line = server.stdout.readline()
        if f"127.0.0.1:{port}" not in line:
            raise RuntimeError(f"serve_cell.py did not start: {line!r}")
        envs = {"in_process": make_env(seed=0, **kw),
                "bridge": make_env(seed=0, backend="bridge", address=f"http://127.0.0.1:{port}", **kw)}
        tds = {name: env.reset() for name, env in envs.items()}
        actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, 4)).astype(np.float32)
        actions[:, 2] = -0.3  # mostly downwards, so that contact steps are timed too
        times: dict[str, list[float]] = {name: [] for name in envs}
        mismatches = 0
        for start in range(0, args.steps, args.block):
            block = actions[start:start + args.block]
            for name, env in envs.items():
                td = tds[name]
                for action in block:
                    td["action"] = torch.from_numpy(action.copy())
                    t0 = time.perf_counter()
                    td = env.step(td)["next"]
                    times[name].append(time.perf_counter() - t0)
                    if bool(td["done"]):
                        td = env.reset()
                tds[name] = td
            a, b = tds["in_process"], tds["bridge"]
            mismatches += int(not all(torch.equal(a[k], b[k]) for k in a.keys()))
        envs["bridge"].close()
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(10)
    stats = {name: {"mean_ms": 1e3 * statistics.fmean(t), "median_ms": 1e3 * statistics.median(t)}
             for name, t in times.items()}
    added = stats["bridge"]["mean_ms"] - stats["in_process"]["mean_ms"]
    report = {"steps_per_backend": args.steps, "image_size": args.image_size, "cameras": 2, "per_step": stats,
              "added_ms_per_step_mean": added,
              "added_ms_per_step_median": stats["bridge"]["median_ms"] - stats["in_process"]["median_ms"],
              "ratio_bridge_to_in_process": stats["bridge"]["mean_ms"] / stats["in_process"]["mean_ms"],
              "target_added_ms": 10.0, "within_target": added <= 10.0, "blocks_with_different_observations": mismatches,
              "command": " ".join(["python", "scripts/bench_bridge.py", *sys.argv[1:]])}
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
