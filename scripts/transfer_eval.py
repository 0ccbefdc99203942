"""Zero-shot evaluation of a trained run (SAC or MVDeepMDP) on the chapter 4 scenarios (§4.3).

    python scripts/transfer_eval.py RUN_DIR                                  # all scenarios, 100 trials
    python scripts/transfer_eval.py RUN_DIR --scenarios transferability --trials 100 --out DIR
    python scripts/transfer_eval.py RUN_DIR --scenarios robustness cross_domain --test-cases 1 2
    python scripts/transfer_eval.py RUN_DIR --workers 2                       # 2 processes, same rows
    python scripts/transfer_eval.py RUN_DIR --env target_error_mm=0 --out DIR \
        --scenarios training_cell transferability                           # a probe: env settings changed

RUN_DIR holds checkpoints/last.pt and .hydra/config.yaml (or pass the checkpoint file). Writes
<out>/<scenario>/eval.csv (evaluation schema) and <out>/transfer.md (with the thesis' Table 4.1-4.3
rows); default <out> = RUN_DIR/transfer.
"""

from __future__ import annotations

import argparse
import logging
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

from peginsert.pipelines.transfer import (  # noqa: E402
    SCENARIOS,
    TRAINING_CELL,
    parse_env_overrides,
    run_transfer,
)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="run directory (or its checkpoint file)")
    p.add_argument("--scenarios", nargs="+", choices=sorted([*SCENARIOS, TRAINING_CELL]), default=list(SCENARIOS),
                   help=f"chapter-4 scenarios; {TRAINING_CELL}: the run's own part and board (a probe's control)")
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--test-cases", nargs="+", type=int, default=[1])
    p.add_argument("--parts", nargs="+", default=None, help="restrict the scenarios to these parts")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--method", default=None, help="method name in the tables (default: the pipeline name)")
    p.add_argument("--out", default=None)
    p.add_argument("--workers", type=int, default=1, help="evaluation processes (same rows for any number)")
    p.add_argument("--env", nargs="+", default=[], metavar="KEY=VALUE",
                   help="replace settings of the run's env config in the evaluation cells (a probe; needs --out)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.no_progress:  # a batch job: the evaluation logs one line per finished cell instead of a bar
        logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    env_overrides = parse_env_overrides(args.env)
    if env_overrides and args.out is None:
        p.error("--env changes the cell: give --out, so the run's own transfer/ results stay the scenario's")
    results = run_transfer(args.run, scenarios=args.scenarios, trials=args.trials, test_cases=args.test_cases,
                           seed=args.seed, out_dir=args.out, parts=args.parts, method=args.method,
                           progress=not args.no_progress, workers=args.workers, env_overrides=env_overrides)
    for name, rows in results.items():
        print(name, {f"{r['part']}/{r['board']}/TC{r['test_case']}": round(r["success_rate"], 3) for r in rows})
    return results


if __name__ == "__main__":
    main()
