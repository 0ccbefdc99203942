"""Collectors side by side in one run: env steps/s and learner updates/s for sync, Ape-X and Ray.

    python scripts/bench_collection.py --json pipeline=sac_state train.total_env_steps=2000
    python scripts/bench_collection.py --collectors sync apex:2 ray:2 --json pipeline=sac_cpu

Runs the training pipeline once per collector with the same config (hydra overrides after the flags),
evaluation off: `sync` (env and learner alternate in one process), `apex` (MultiAsyncCollector: env
processes step while the learner updates) and `ray` (TorchRL's RayCollector over remote Ray actors, on a
Ray instance this script starts on this machine, one CPU per actor). `NAME:N` runs N actors (default: the
collector config's `num_actors`; `ray:2` by default). Throughputs are per wall-clock second over the
learning phase (from the first log row with updates to the end), so start-up (Ray, actor processes)
and the random exploration frames are not counted. The load average is recorded with the figures: on
shared cores they move with whatever else runs. Last line with --json: one JSON object; --out also
writes it to a file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

os.environ.setdefault("MUJOCO_GL", "egl")

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
COLLECTORS = ("sync", "apex", "ray")


def parse_collector(spec: str) -> tuple[str, int | None]:
    """`NAME` or `NAME:N` (N actors)."""
    name, _, actors = spec.partition(":")
    if name not in COLLECTORS:
        raise argparse.ArgumentTypeError(f"collector {name!r} is unknown; allowed: {list(COLLECTORS)}")
    if actors and (not actors.isdigit() or int(actors) < 1):
        raise argparse.ArgumentTypeError(f"{spec!r}: the actor count after ':' must be an integer >= 1")
    if name == "sync" and actors and int(actors) != 1:
        raise argparse.ArgumentTypeError(f"{spec!r}: the sync collector steps one env in the learner's process")
    return name, int(actors) if actors else None


def measure(overrides: list[str], name: str, actors: int | None) -> dict:
    from peginsert.pipelines.sac import build

    collector = [f"collector={name}"] + ([f"collector.num_actors={actors}"] if actors else [])
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        cfg = compose(config_name="train", overrides=[*overrides, *collector, "eval.trials=0", "progress=false",
                                                      "report.baselines_dir=null"])
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        _, loop, _ = build(cfg, Path(tmp))
        built = time.time() - t0
        summary = loop.run()
        wall = time.time() - t0
    learning = [r for r in loop.history if r["updates"] > 0]
    first = learning[0] if learning else {"env_steps": 0, "updates": 0, "wall_time_s": 0.0}
    span = max(summary["wall_time_s"] - first["wall_time_s"], 1e-9)
    return {
        "collector": name,
        "actors": int(cfg.collector.num_actors),
        "env_steps_per_s": round((summary["env_steps"] - first["env_steps"]) / span, 2),
        "updates_per_s": round((summary["updates"] - first["updates"]) / span, 2),
        "env_steps": int(summary["env_steps"]),
        "updates": int(summary["updates"]),
        "build_s": round(built, 1),
        "wall_s": round(wall, 1),
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--collectors", nargs="+", type=parse_collector, default=[("sync", None), ("apex", None),
                                                                                  ("ray", 2)],
                        metavar="NAME[:N]", help="collectors to run, in order (default: sync apex ray:2)")
    parser.add_argument("--out", type=Path, help="also write the JSON object to this file")
    parser.add_argument("overrides", nargs="*", help="hydra overrides of configs/train.yaml")
    args = parser.parse_args()
    overrides = args.overrides or ["pipeline=sac_state", "train.total_env_steps=2000"]
    rows = [measure(overrides, name, actors) for name, actors in args.collectors]
    result = {"overrides": overrides, "cpus": os.cpu_count(), "machine": platform.machine(),
              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "collectors": rows}
    for row in rows:  # flat keys too: "<name>[_<N>actors]_env_steps_per_s", as before
        label = row["collector"] + (f"_{row['actors']}actors" if row["collector"] != "sync" else "")
        result[f"{label}_env_steps_per_s"] = row["env_steps_per_s"]
        result[f"{label}_updates_per_s"] = row["updates_per_s"]
    print(f"{'collector':<10} {'actors':>6} {'env steps/s':>12} {'updates/s':>10} {'build s':>8} {'wall s':>7}")
    for row in rows:
        print(f"{row['collector']:<10} {row['actors']:>6} {row['env_steps_per_s']:>12} {row['updates_per_s']:>10} "
              f"{row['build_s']:>8} {row['wall_s']:>7}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
