"""Sync vs Ape-X (async) collection in the same run: env steps/s and learner updates/s.

    python scripts/bench_collection.py --json pipeline=sac_cpu train.total_env_steps=1500

Runs the training pipeline twice with the same config (hydra overrides after the flags), once with
`collector=sync` (env and learner alternate in one process) and once with `collector=apex` (the env
steps in an actor process while the learner updates), evaluation off. Throughputs are per wall-clock
second over the whole run after the 400 random exploration frames. Last line with --json: one JSON
object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

os.environ.setdefault("MUJOCO_GL", "egl")

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")


def measure(overrides: list[str], mode: str) -> dict:
    from peginsert.pipelines.sac import build

    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        cfg = compose(config_name="train", overrides=[*overrides, f"collector={mode}", "eval.trials=0",
                                                      "progress=false", "report.baselines_dir=null"])
    with tempfile.TemporaryDirectory() as tmp:
        _, loop, _ = build(cfg, Path(tmp))
        t0 = time.time()
        summary = loop.run()
        wall = time.time() - t0
    learning = [r for r in loop.history if r["updates"] > 0]
    first = learning[0] if learning else {"env_steps": 0, "updates": 0, "wall_time_s": 0.0}
    span = max(summary["wall_time_s"] - first["wall_time_s"], 1e-9)
    return {
        f"{mode}_env_steps_per_s": round((summary["env_steps"] - first["env_steps"]) / span, 2),
        f"{mode}_updates_per_s": round((summary["updates"] - first["updates"]) / span, 2),
        f"{mode}_wall_s": round(wall, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("overrides", nargs="*", help="hydra overrides of configs/train.yaml")
    args = parser.parse_args()
    overrides = args.overrides or ["pipeline=sac_cpu", "train.total_env_steps=1500"]
    result = {"overrides": overrides}
    result.update(measure(overrides, "sync"))
    result.update(measure(overrides, "apex"))
    for key, value in result.items():
        print(f"{key:<24} {value}")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
