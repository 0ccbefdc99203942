"""Sensor occlusion of trained runs: success with the cameras, the wrench or the pose held at a reference reading.

    python scripts/occlusion_eval.py outputs/experiments/sac_cpu_realistic_ch4/seed0 --trials 30
    python scripts/occlusion_eval.py RUN_A RUN_B --conditions none cameras --test-cases 1 4 --out DIR

Each run is evaluated on its training part and board (deterministic policy, the run's cell settings) once per
condition (`none` = live sensors; see `peginsert.pipelines.occlusion.CONDITIONS`). Writes <out>/eval.csv (the
evaluation schema; method "<run>, <condition> held"), occlusion.md and occlusion.png (success with 95 % Wilson
intervals). Rows already in <out>/eval.csv are kept and their (run, condition) is not evaluated again, so an
interrupted call resumes.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

from peginsert.pipelines.occlusion import CONDITIONS, condition_label, evaluate_occluded  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> list[dict]:
    import torch

    from peginsert.pipelines.evaluation import ConstantPolicyFactory, load_rows, write_csv
    from peginsert.pipelines.latents import run_label
    from peginsert.pipelines.occlusion import plot_occlusion, write_occlusion_markdown
    from peginsert.pipelines.transfer import eval_env_kwargs, load_run_config, load_trained_policy

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories (or checkpoint files)")
    p.add_argument("--conditions", nargs="+", choices=list(CONDITIONS), default=list(CONDITIONS))
    p.add_argument("--trials", type=int, default=30)
    p.add_argument("--test-cases", nargs="+", type=int, default=[1])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="evaluation processes (same rows for any number)")
    p.add_argument("--out", default=str(ROOT / "results" / "occlusion"))
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    rows = load_rows(out / "eval.csv") if (out / "eval.csv").exists() else []
    for run in args.runs:
        cfg, checkpoint = load_run_config(run)
        torch.set_num_threads(int(cfg.get("threads", 1)))
        method = f"{run_label(cfg)} ({Path(run).name})"
        done = {r["method"] for r in rows}
        todo = [c for c in args.conditions if condition_label(method, c) not in done]
        if not todo:
            print(f"{method}: every condition already in {out / 'eval.csv'}: skipped", flush=True)
            continue
        policy = load_trained_policy(cfg, checkpoint)
        for condition in todo:  # one condition at a time, written as soon as it is measured
            rows += evaluate_occluded(ConstantPolicyFactory(policy), [condition], part=str(cfg.env.part),
                                      board=cfg.env.board, test_cases=args.test_cases, trials=args.trials,
                                      seed=args.seed, method=method, env_kwargs=eval_env_kwargs(cfg),
                                      progress=not args.no_progress, workers=args.workers)
            write_csv(rows, out / "eval.csv")
            print(f"{rows[-1]['method']}: TC{rows[-1]['test_case']} {100 * rows[-1]['success_rate']:.0f} %", flush=True)
    write_occlusion_markdown(rows, out / "occlusion.md")
    plot_occlusion(rows, out / "occlusion.png")
    print(f"wrote {out / 'eval.csv'}, occlusion.md, occlusion.png")
    return rows


if __name__ == "__main__":
    main()
