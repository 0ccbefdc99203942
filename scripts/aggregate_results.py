"""Aggregate experiments' success over seeds x test cases with rliable (IQM / mean, 95 % CIs, profiles, P(improvement)).

    python scripts/aggregate_results.py --experiments baselines_realistic sac_state_realistic sac_cpu_realistic \\
        --reference sac_cpu --out results/chapter3/aggregate_realistic

Writes summary.json, table.md, intervals.png and profiles.png to --out (see pipelines/aggregate_report.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from peginsert.pipelines.aggregate_report import write_report
from peginsert.pipelines.rliable_stats import add_bootstrap_arguments, check_bootstrap_arguments  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiments", nargs="+", required=True, help="folders under --results to pool")
    p.add_argument("--reference", required=True, help="method whose probability of improvement is reported")
    p.add_argument("--out", required=True, help="output folder")
    add_bootstrap_arguments(p, str(ROOT / "results"))
    args = p.parse_args(argv)
    check_bootstrap_arguments(p, args)
    try:
        summary = write_report(args.results, args.experiments, args.out, reference=args.reference,
                               reps=args.reps, seed=args.seed)
    except (FileNotFoundError, KeyError, ValueError) as err:
        print(f"aggregate_results: {err}", file=sys.stderr)
        return 2
    print(Path(args.out) / "table.md")
    print((Path(args.out) / "table.md").read_text())
    return 0 if summary else 1


if __name__ == "__main__":
    sys.exit(main())
