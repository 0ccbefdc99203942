"""Action sensitivity of trained runs: how far the action moves with the cameras, the wrench or the pose held.

    python scripts/action_sensitivity.py outputs/experiments/sac_cpu_realistic_ch4/seed0 --trials 10
    python scripts/action_sensitivity.py RUN_A RUN_B --conditions cameras pose --out DIR

Each run is evaluated live on its training part and board (deterministic policy, the run's cell settings, one test
case) and at every step its action is recomputed with each condition's keys held (`peginsert.pipelines.occlusion
.CONDITIONS`); `peginsert.pipelines.action_sensitivity` has the formula. Unlike occlusion it needs no working
policy and a few episodes suffice. Writes <out>/sensitivity.csv and sensitivity.md; runs already in the CSV are
skipped, so an interrupted call resumes.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

from peginsert.pipelines.occlusion import CONDITIONS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONDITIONS = ["cameras", "cameras_frozen", "wrench", "pose"]


def main(argv=None) -> list[dict]:
    import torch

    from peginsert.pipelines.action_sensitivity import (
        action_sensitivity,
        load_sensitivity_rows,
        sensitivity_markdown,
        write_sensitivity_rows,
    )
    from peginsert.pipelines.latents import run_label
    from peginsert.pipelines.transfer import eval_env_kwargs, load_run_config, load_trained_policy

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories (or checkpoint files)")
    p.add_argument("--conditions", nargs="+", choices=[c for c in CONDITIONS if c != "none"],
                   default=DEFAULT_CONDITIONS)
    p.add_argument("--trials", type=int, default=10, help="live evaluation episodes per run")
    p.add_argument("--test-case", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(ROOT / "results" / "action_sensitivity"))
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    rows = load_sensitivity_rows(out / "sensitivity.csv") if (out / "sensitivity.csv").exists() else []
    for run in args.runs:
        cfg, checkpoint = load_run_config(run)
        method = f"{run_label(cfg)}: {'/'.join(checkpoint.parts[-4:-2])}"
        if any(r["method"] == method for r in rows):
            print(f"{method}: already in {out / 'sensitivity.csv'}: skipped", flush=True)
            continue
        torch.set_num_threads(int(cfg.get("threads", 1)))
        rows += action_sensitivity(load_trained_policy(cfg, checkpoint), args.conditions, part=str(cfg.env.part),
                                   board=cfg.env.board, test_case=args.test_case, trials=args.trials,
                                   seed=args.seed, method=method, env_kwargs=eval_env_kwargs(cfg),
                                   progress=not args.no_progress)
        write_sensitivity_rows(rows, out / "sensitivity.csv")
        print(f"{method}: " + ", ".join(f"{r['condition']} {r['relative_change']:.2f}" for r in rows
                                        if r["method"] == method), flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sensitivity.md").write_text(sensitivity_markdown(rows))
    print(f"wrote {out / 'sensitivity.csv'} and sensitivity.md")
    return rows


if __name__ == "__main__":
    main()
