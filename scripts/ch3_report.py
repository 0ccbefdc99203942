"""Chapter 3 report (thesis §3.5.4-3.5.5, Fig. 3.10, Fig. 3.13) from results/: per uncertainty preset the
test-case tables of agents and baselines, the acceptance checks of issue 8 (PASS / FAIL / SKIP), the vision
vs state comparison and the figures.

    python scripts/ch3_report.py                                   # results/ -> results/chapter3/
    python scripts/ch3_report.py --results results --out results/chapter3
    python scripts/ch3_report.py --experiment sac_cpu_realistic=sac_cpu_realistic_30k   # another budget's runs

Reads results/baselines_<preset>/, results/sac_state_<preset>/ and results/sac_cpu_<preset>/ for the
presets thesis and realistic (missing experiments are skipped with a note) and writes report.md,
learning_curves_<preset>.png, test_cases_<preset>.png and summary.json (see pipelines/ch3_report.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from peginsert.pipelines.ch3_report import PRESETS, write_report

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default=str(ROOT / "results"), help="results root (default: the repo's results/)")
    p.add_argument("--out", default=None, help="output folder (default: <results>/chapter3)")
    p.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS,
                   help="uncertainty presets to report (default: all)")
    p.add_argument("--experiment", action="append", default=[], metavar="DEFAULT=NAME",
                   help="read results/NAME/ in place of the default experiment DEFAULT, e.g. "
                        "sac_cpu_realistic=sac_cpu_realistic_30k (repeatable)")
    args = p.parse_args(argv)
    bad = [e for e in args.experiment if e.count("=") != 1 or "" in e.split("=")]
    if bad:
        p.error(f"--experiment takes DEFAULT=NAME, got {bad}")
    replace = dict(e.split("=") for e in args.experiment)
    out = Path(args.out) if args.out else Path(args.results) / "chapter3"
    try:
        summary = write_report(args.results, out, presets=args.presets, replace=replace)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for preset, info in summary["presets"].items():
        for c in info["checks"]:
            print(f"[{preset}] {c['status']:4s} {c['title']}")
        vs = info["vision_vs_state"]
        print(f"[{preset}] vision vs state: reproduced = {vs['reproduced']}")
    print(f"wrote {out / 'report.md'} and {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
