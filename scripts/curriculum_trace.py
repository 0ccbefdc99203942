"""The z_init curriculum of a finished training run, replayed from its episodes' successes.

    python scripts/curriculum_trace.py outputs/experiments/sac_cpu_realistic_ch4/seed0 \
        --out results/sac_cpu_realistic_ch4/seed0/episodes.csv

Reads the run's `episodes.csv` and its config (`.hydra/config.yaml`, or `config.yaml` as kept under results/),
writes `episodes.csv` with the z_init (mm) each episode started at (the column that runs write themselves
since the curriculum is resumed with them) and prints where the curriculum rose. Exact for one actor.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from omegaconf import OmegaConf

from peginsert.pipelines.env_factory import episode_z_init
from peginsert.pipelines.sac import write_episode_log


def run_config(run_dir: Path):
    for path in (run_dir / ".hydra" / "config.yaml", run_dir / "config.yaml"):
        if path.exists():
            return OmegaConf.load(path)
    raise FileNotFoundError(f"{run_dir} has neither .hydra/config.yaml nor config.yaml")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="run directory with episodes.csv")
    parser.add_argument("--out", type=Path, help="episodes.csv to write (default: print only)")
    args = parser.parse_args(argv)
    episodes_csv = args.run / "episodes.csv"
    if not episodes_csv.exists():
        raise SystemExit(f"{episodes_csv} does not exist: the run has not finished training")
    with episodes_csv.open(newline="") as f:
        episodes = [{"episode": int(r["episode"]), "env_steps": int(r["env_steps"]), "success": float(r["success"])}
                    for r in csv.DictReader(f)]
    curriculum = OmegaConf.to_container(run_config(args.run).env).get("curriculum")
    if not curriculum:
        raise SystemExit(f"{args.run} trained without a curriculum (env.curriculum={curriculum!r})")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        print(f"wrote {write_episode_log(episodes, args.out, curriculum)}")
    last = None
    for episode, z in zip(episodes, episode_z_init(curriculum, episodes)):
        if z != last:
            print(f"z_init {z:g} mm from episode {episode['episode']} (env step {episode['env_steps']})")
            last = z
    print(f"{len(episodes)} episodes; the last started at z_init {last:g} mm")


if __name__ == "__main__":
    main()
