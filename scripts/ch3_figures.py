"""Chapter 3 qualitative figures (thesis §3.5.5-3.5.6) as PNGs in --out.

    python scripts/ch3_figures.py --out results/sac_cpu_thesis/figures --run outputs/experiments/sac_cpu_thesis/seed0
    python scripts/ch3_figures.py --out DIR --policy pose_servo --episodes 100          # a scripted policy
    python scripts/ch3_figures.py --out DIR --figures 3.12                               # search paths only
    python scripts/ch3_figures.py --out DIR --policy spiral_search --env grasp_noise_mm=0.0 --max-steps 150

Fig. 3.12 (fig3_12_search_paths.png): one episode of each scripted baseline (straight down, random
search, spiral search and pose servo where it exists), tool xy, top view; --search-test-case (1) and
--search-steps (200 as in the thesis). Fig. 3.14 (fig3_14_trajectories.png): --episodes (100) attempts
of the policy from --z-init-mm (40) above the surface with the disturbance of --test-case (7, as in the
thesis), 3D and top view; Fig. 3.15 (fig3_15_wrench.png): their wrench, median and 5-95 % band, all vs
successful attempts. The policy is a trained run (--run: its directory or checkpoint, loaded like
scripts/transfer_eval.py does) or a scripted baseline (--policy NAME). Also writes the recorded arrays
(trajectories.npz, search_paths.npz) and figures.json (settings and success counts).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

import yaml  # noqa: E402

from peginsert.pipelines import ch3_figures as ch3  # noqa: E402

FIGURES = ("3.12", "3.14", "3.15")


def _env_override(text: str) -> tuple[str, object]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    return key.strip(), yaml.safe_load(value)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="folder for the PNGs and arrays")
    p.add_argument("--figures", nargs="+", choices=FIGURES, default=list(FIGURES))
    src = p.add_mutually_exclusive_group()
    src.add_argument("--run", help="trained run directory (checkpoints/last.pt + .hydra/config.yaml) or checkpoint")
    src.add_argument("--policy", help="scripted baseline for Fig. 3.14/3.15 (straight_down, spiral_search, ...)")
    p.add_argument("--part", default="part1")
    p.add_argument("--board", default="pcb1")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--test-case", type=int, default=7, help="disturbance of the Fig. 3.14 attempts (Table 3.2)")
    p.add_argument("--z-init-mm", type=float, default=40.0)
    p.add_argument("--max-steps", type=int, default=None, help="episode limit of the attempts (default: the env's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--search-methods", nargs="+", default=list(ch3.BASELINES))
    p.add_argument("--search-test-case", type=int, default=1)
    p.add_argument("--search-steps", type=int, default=200)
    p.add_argument("--env", type=_env_override, action="append", default=[], metavar="KEY=VALUE",
                   help="further make_env argument (repeatable), e.g. grasp_noise_mm=0.0")
    p.add_argument("--wrench-align", choices=("start", "end"), default="start",
                   help="Fig. 3.15 x axis: steps since the reset, or steps before each episode's end")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    extra = dict(args.env)
    summary: dict = {"part": args.part, "board": args.board, "seed": args.seed, "env": extra}

    if "3.12" in args.figures:
        paths = ch3.search_paths(args.search_methods, part=args.part, board=args.board,
                                 test_case=args.search_test_case, seed=args.seed, max_steps=args.search_steps,
                                 env_kwargs=extra)
        ch3.plot_search_paths(paths, out / "fig3_12_search_paths.png")
        for name, r in paths.items():
            r.save(out / "search_paths" / f"{name}.npz")
        summary["fig3_12"] = {"test_case": args.search_test_case, "max_steps": args.search_steps,
                              "methods": {n: {"steps": int(r.steps[0]), "success": bool(r.success[0])}
                                          for n, r in paths.items()}}
        print("wrote", out / "fig3_12_search_paths.png")

    if {"3.14", "3.15"} & set(args.figures):
        if args.run:
            factory, env_kwargs = ch3.run_policy_factory(args.run)
            label = str(args.run)
        elif args.policy:
            factory, env_kwargs, label = ch3.baseline_factory(args.policy), {}, args.policy
        else:
            p.error("Fig. 3.14/3.15 need a policy: --run RUN_DIR or --policy NAME (or --figures 3.12)")
        env_kwargs = {**env_kwargs, **extra, "z_init_mm": args.z_init_mm}
        if args.max_steps is not None:
            env_kwargs["max_steps"] = args.max_steps
        r = ch3.collect_rollouts(factory, args.episodes, part=args.part, board=args.board,
                                 test_case=args.test_case, seed=args.seed, env_kwargs=env_kwargs,
                                 progress=not args.no_progress)
        r.save(out / "trajectories.npz")
        if "3.14" in args.figures:
            ch3.plot_trajectories(r, out / "fig3_14_trajectories.png")
            print("wrote", out / "fig3_14_trajectories.png")
        if "3.15" in args.figures:
            ch3.plot_wrench_bands(r, out / "fig3_15_wrench.png", align=args.wrench_align)
            print("wrote", out / "fig3_15_wrench.png")
        ok = r.success
        summary["fig3_14"] = {"policy": label, "episodes": len(r), "test_case": args.test_case,
                              "z_init_mm": r.z_init_mm, "successes": int(ok.sum()),
                              "mean_steps_successful": float(r.steps[ok].mean()) if ok.any() else None}
        print(f"{int(ok.sum())}/{len(r)} attempts seated")
    (out / "figures.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


if __name__ == "__main__":
    main()
