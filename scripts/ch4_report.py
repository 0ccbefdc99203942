"""The chapter-4 report: Tables 4.1-4.3 over methods x seeds with the thesis' values beside them, rliable
intervals per scenario, and the thesis' ranking judged by them (pipelines/ch4_report.py).

    python scripts/ch4_report.py --out results/chapter4           # from the repo's results/
    python scripts/ch4_report.py --results DIR --out DIR --reps 500

It reports whatever results/ holds: missing methods are listed with the command that makes them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from peginsert.pipelines.ch4_report import write_report
from peginsert.pipelines.rliable_stats import add_bootstrap_arguments, check_bootstrap_arguments  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "results" / "chapter4"), help="output folder")
    add_bootstrap_arguments(p, str(ROOT / "results"))
    args = p.parse_args(argv)
    check_bootstrap_arguments(p, args)
    try:
        summary = write_report(args.results, args.out, reps=args.reps, seed=args.seed)
    except (FileNotFoundError, KeyError, ValueError) as err:
        print(f"ch4_report: {err}", file=sys.stderr)
        return 2
    print(Path(args.out) / "report.md")
    return 0 if summary["seeds"] else 1


if __name__ == "__main__":
    sys.exit(main())
