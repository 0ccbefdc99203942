"""Test-time adaptation (thesis Fig. 4.3): fine-tune a trained run on the parts it fails zero-shot.

    python scripts/adapt.py RUN_DIR --below 0.9                # every Table 4.2 part under 90 % zero-shot (TC1)
    python scripts/adapt.py RUN_DIR --parts part2 part6 --episodes 100 --trials 100
    python scripts/adapt.py RUN_DIR --below 0.9 --max-parts 2 --stop-at-full   # the chapter-4 sweep's budget
    python scripts/adapt.py RUN_DIR --parts part6 --out RUN_DIR/adaptation_utd10 -- train.updates_per_batch=10
    python scripts/adapt.py RUN_DIR --parts part6 --keep-source-buffer --out RUN_DIR/adaptation_keep_buffer
    python scripts/adapt.py RUN_DIR --parts part6 --mix-source-buffer 0.5 --out RUN_DIR/adaptation_mix_buffer
    python scripts/adapt.py RUN_DIR --parts part6 --out RUN_DIR/adaptation_x --keep-in results/EXP/seed0  # + small files

A PAD run is also adapted PAD's own way (no reward, encoder only; --pad-steps) on each part, reported beside.
RUN_DIR holds `checkpoints/last.pt` and `.hydra/config.yaml` (and, for --below, `transfer/transferability/eval.csv`
from scripts/transfer_eval.py). Each part is fine-tuned into `<out>/<part>/` (a resumable run directory; a
finished one is not repeated, so a fine-tuning with other hyperparameters, the `key=value` overrides of the
run's config after `--`, needs its own --out); `<out>/summary.json`, `adaptation.md` and `adaptation.png` summarise them
(pipelines/adaptation.py). Default out: RUN_DIR/adaptation.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

from peginsert.pipelines.adaptation import (  # noqa: E402
    finetune,
    is_pad_run,
    pad_adapt,
    parts_below,
    write_adaptation_report,
)
from peginsert.pipelines.checkpoint import CheckpointError  # noqa: E402
from peginsert.pipelines.evaluation import load_rows  # noqa: E402
from peginsert.pipelines.kept_files import ADAPTATION_FILES, copy_matching  # noqa: E402
from peginsert.pipelines.offpolicy import TrainingInterrupted  # noqa: E402
from peginsert.pipelines.transfer import load_run_config  # noqa: E402


def zero_shot_rates(run_dir: Path) -> dict[str, float]:
    path = run_dir / "transfer" / "transferability" / "eval.csv"
    return {r["part"]: r["success_rate"] for r in load_rows(path) if int(r["test_case"]) == 1} if path.exists() else {}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="trained run directory")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--parts", nargs="+", help="parts to fine-tune on")
    which.add_argument("--below", type=float, help="fine-tune on every transferability part under this TC1 success")
    p.add_argument("--max-parts", type=int, default=None,
                   help="with --below: only this many parts, the lowest zero-shot success first (default: all)")
    p.add_argument("--episodes", type=int, default=100, help="fine-tuning episodes per part (thesis: 100)")
    p.add_argument("--stop-at-full", action="store_true",
                   help="stop fine-tuning a part at its first 100 %% (10 successes in a row) instead of after "
                        "--episodes: the same episodes-to-100 %%, a shorter curve, less compute")
    p.add_argument("--keep-source-buffer", action="store_true",
                   help="start from the run's replay buffer (saved with train.save_buffer=true), so the training "
                        "part's transitions stay in the mix (beyond the thesis; default: an empty buffer)")
    p.add_argument("--mix-source-buffer", type=float, default=None, metavar="FRACTION",
                   help="keep the run's replay buffer apart and draw this share of every batch from it, the rest "
                        "from the new part's (RLPD's symmetric sampling: 0.5; beyond the thesis)")
    p.add_argument("--trials", type=int, default=20, help="TC1 trials after fine-tuning (default 20)")
    p.add_argument("--pad-steps", type=int, default=1000,
                   help="PAD runs: env steps of PAD's reward-free encoder adaptation per part, beside the "
                        "fine-tuning (default 1000; 0: none)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default RUN/adaptation)")
    p.add_argument("--keep-in", type=Path, default=None, metavar="DIR",
                   help="when done, copy the small files of --out (tables, curves, no checkpoints) to DIR/<out's "
                        "name>/, e.g. under results/")
    p.add_argument("--no-progress", action="store_true")
    argv = list(sys.argv[1:] if argv is None else argv)
    split = argv.index("--") if "--" in argv else len(argv)
    args = p.parse_args(argv[:split])
    overrides = argv[split + 1:]
    if args.episodes < 1 or args.trials < 0:
        p.error(f"need --episodes >= 1 and --trials >= 0, got {args.episodes}, {args.trials}")
    if args.below is not None and not 0.0 < args.below <= 1.0:
        p.error(f"--below is a success rate in (0, 1], got {args.below}")
    if args.max_parts is not None and (args.below is None or args.max_parts < 1):
        p.error(f"--max-parts goes with --below and is >= 1, got {args.max_parts}")
    out = args.out or args.run / "adaptation"
    try:
        cfg, _ = load_run_config(args.run)
        parts = args.parts if args.parts is not None else parts_below(args.run, args.below, max_parts=args.max_parts)
        results = []
        for part in parts:
            print(f"adapt: fine-tuning {args.run} on {part} ({args.episodes} episodes) -> {out / part}", flush=True)
            result = finetune(args.run, part, out / part, episodes=args.episodes, trials=args.trials,
                              stop_at_full=args.stop_at_full, overrides=overrides,
                              keep_source_buffer=args.keep_source_buffer, source_fraction=args.mix_source_buffer,
                              progress=not args.no_progress)
            if is_pad_run(cfg) and args.pad_steps > 0:
                done = out / part / "pad" / "summary.json"
                print(f"adapt: PAD's reward-free adaptation on {part} ({args.pad_steps} steps)", flush=True)
                result["pad"] = json.loads(done.read_text()) if done.exists() else pad_adapt(
                    args.run, part, out / part / "pad", steps=args.pad_steps, trials=args.trials,
                    progress=not args.no_progress)
            results.append(result)
    except (CheckpointError, FileNotFoundError, KeyError, ValueError) as err:
        print(f"adapt: {err}", file=sys.stderr)
        return 2
    except TrainingInterrupted as stop:  # SIGTERM/SIGINT: the part's checkpoint is saved; rerunning resumes it
        print(f"adapt: {stop}; rerun the same command to continue (finished parts are not repeated)",
              file=sys.stderr, flush=True)
        return stop.exit_code
    recipe = [*overrides, *(["the training run's replay buffer kept"] if args.keep_source_buffer else []),
              *([f"{args.mix_source_buffer:g} of every batch from the training buffer"]
                if args.mix_source_buffer is not None else [])]
    print(write_adaptation_report(out, results, zero_shot_rates(args.run), str(cfg.pipeline.name),
                                  recipe=recipe).read_text())
    if args.keep_in is not None:
        kept = copy_matching(out, args.keep_in / out.name, ADAPTATION_FILES)
        print(f"adapt: kept {len(kept)} files in {args.keep_in / out.name}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
