"""Supervised probe: how well, and after how many updates, the cameras read the offset the pose hides.

    python scripts/perception_probe.py                          # realistic cell, ch4 training env -> results/perception_probe/
    python scripts/perception_probe.py --episodes 40 --steps 2 --eval-at 10 50 --out /tmp/probe   # a quick look
    python scripts/perception_probe.py -- env.l_xy_mm=2.0 env.l_psi_deg=3.0                         # another training env
    python scripts/perception_probe.py --variants --frozen outputs/experiments/drq_cpu_realistic/seed0 \
        --out results/perception_probe_frozen        # what trained RL encoders hold: a head on their frozen cameras

The env is the training env of `scripts/train.py pipeline=mvdeepmdp_cpu uncertainty=realistic` plus the hydra
overrides after `--` (so the frames come from the training distribution the RL runs see). The encoder is that
preset's camera CNN (`model.image_channels`). `--frozen RUN_DIR...` adds, per trained run, a head trained
on its frozen camera encoders (and one on a freshly initialised copy of the first run's, the untrained reference). The frames
are cached in --frames and reused by any later call with the same env and sizes. Writes probe.csv (variant, updates, held-out RMSE of the real
x, y, yaw offset), summary.json (with two references: the pose floor, the hidden error's std, and chance, the RMSE of
predicting the mean) and curve.png.
Logic: peginsert/pipelines/perception_probe.py.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from peginsert.pipelines.latents import run_label  # noqa: E402
from peginsert.pipelines.perception_probe import VARIANTS, run  # noqa: E402
from peginsert.pipelines.transfer import load_run_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BASE_OVERRIDES = ["pipeline=mvdeepmdp_cpu", "uncertainty=realistic"]


def _run_name(source: str, with_method: bool = False) -> str:
    """experiment/seed of a run (its checkpoints/last.pt sits under the seed dir), unique where two runs of one
    method are compared; `with_method` puts the pipeline's label first."""
    run_cfg, checkpoint = load_run_config(source)
    name = "/".join(checkpoint.parts[-4:-2])
    return f"{run_label(run_cfg)}: {name}" if with_method else name


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=600, help="episodes of the training env (default 600)")
    p.add_argument("--steps", type=int, default=4, help="random-action steps after each reset (default 4)")
    p.add_argument("--eval-at", type=int, nargs="+", default=[125, 250, 500, 1000, 2000],
                   help="update counts at which the held-out RMSE is measured")
    p.add_argument("--variants", nargs="*", choices=[v.name for v in VARIANTS], default=[v.name for v in VARIANTS],
                   help="end-to-end regressors to train (none: only --frozen)")
    p.add_argument("--frozen", nargs="*", default=[], metavar="RUN_DIR",
                   help="trained runs (or checkpoints) whose frozen camera encoders get a probe head")
    p.add_argument("--posterior-snr", nargs="*", default=[], metavar="RUN_DIR",
                   help="MVDeepMDP runs (or checkpoints): write posterior_snr.csv, per modality (cameras, pose) the "
                        "spread of the posterior mean over the frames against the posterior std")
    p.add_argument("--spread-temperatures", type=float, nargs="*", default=[],
                   help="also write spread.csv: the untrained camera pathway's spread over the frames per spatial-"
                        "softmax temperature, against the pose embedding's")
    p.add_argument("--frames", default=str(ROOT / "outputs" / "perception_probe" / "frames.npz"),
                   help="frame cache (.npz); 'none' to collect without caching")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    p.add_argument("--out", default=str(ROOT / "results" / "perception_probe"))
    p.add_argument("--resume", action="store_true",
                   help="keep the rows of --out's probe.csv and posterior_snr.csv (same frames and seed, probe.csv's "
                        "--eval-at; else an error) and measure only the variants and runs they lack: add a run while "
                        "others' checkpoints are gone")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("overrides", nargs="*", help="hydra overrides of the training config (after --)")
    args = p.parse_args(argv)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose(config_name="train", overrides=[*BASE_OVERRIDES, *args.overrides])
    env_kwargs = OmegaConf.to_container(cfg.env, resolve=True)
    frozen = {_run_name(source, with_method=True): source for source in args.frozen}
    snr = {_run_name(source): source for source in args.posterior_snr}
    summary = run(Path(args.out), env_kwargs, episodes=args.episodes, steps=args.steps, eval_at=args.eval_at,
                  variants=[v for v in VARIANTS if v.name in args.variants], frozen=frozen,
                  image_channels=list(cfg.model.image_channels),
                  frames=None if args.frames == "none" else Path(args.frames),
                  spread_temperatures=args.spread_temperatures, snr=snr, seed=args.seed,
                  progress=not args.no_progress, resume=args.resume)
    print(f"wrote {args.out}: {summary['samples']} samples; pose floor "
          + ", ".join(f"{k.removeprefix('rmse_')} {v:.2f}" for k, v in summary["pose_floor"].items()))
    return summary


if __name__ == "__main__":
    main()
