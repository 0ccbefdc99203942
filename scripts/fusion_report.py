"""Fig. 4.5-style report of an MVDeepMDP sweep: training curves per group (mean, min-max band) and
zero-shot transfer success per part (run scripts/transfer_eval.py on each run first).

    python scripts/train.py -m pipeline=mvdeepmdp fusion=gpoe,poe,moe,naive seed=0,1,2
    for d in multirun/train/<date>/*/; do python scripts/transfer_eval.py $d --scenarios transferability; done
    python scripts/fusion_report.py multirun/train/<date> --group-by fusion --max-env-steps 20000 --out outputs/fig4_5

Each argument is a run directory (holding history.json) or a directory of runs (a hydra sweep).
"""

from __future__ import annotations

import argparse

from peginsert.pipelines.fusion_report import GROUP_KEYS, write_fusion_report
from peginsert.pipelines.transfer import SCENARIOS


def main(argv=None) -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from report import run_dirs  # scripts/report.py: run dirs or sweep dirs -> run dirs

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories or sweep directories")
    p.add_argument("--group-by", choices=GROUP_KEYS, default="fusion")
    p.add_argument("--scenario", choices=sorted(SCENARIOS), default="transferability")
    p.add_argument("--max-env-steps", type=int, default=None, help="truncate the curves (thesis: 20000)")
    p.add_argument("--reference", default=None,
                   help="group whose probability of improvement over the others is reported (default: the first)")
    p.add_argument("--out", default="outputs/fusion_report")
    args = p.parse_args(argv)
    runs = run_dirs(args.runs)
    if not runs:
        p.error(f"no run directories (with history.json) under {args.runs}")
    path = write_fusion_report(runs, args.out, group_by=args.group_by, scenario=args.scenario,
                               max_env_steps=args.max_env_steps, reference=args.reference)
    print(path.read_text())


if __name__ == "__main__":
    main()
