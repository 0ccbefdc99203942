"""Regenerate the README's result tables from results/ (see README, "Results (results/)").

    python scripts/readme_tables.py                  # rewrite README.md's results blocks in place
    python scripts/readme_tables.py --check          # exit 1 and print a diff when README and results/ disagree
    python scripts/readme_tables.py --print sac_cpu_thesis   # a block (with markers) to paste into README.md
    python scripts/readme_tables.py --readme README.md --results results

A block is `<!-- results:<experiment> -->` ... `<!-- /results:<experiment> -->`, each marker alone on
its line; its content is generated from results/<experiment>/**/eval.csv.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from peginsert.pipelines.readme_tables import check, experiment_block, find_blocks, update

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--readme", default=str(ROOT / "README.md"), help="README to update (default: the repo's)")
    p.add_argument("--results", default=str(ROOT / "results"), help="results root (default: the repo's results/)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="do not write; exit 1 with a diff when out of date")
    mode.add_argument("--print", metavar="EXPERIMENT", dest="print_name",
                      help="print the block of one experiment, markers included, and exit")
    args = p.parse_args(argv)
    try:
        if args.print_name:
            name = args.print_name
            print(f"<!-- results:{name} -->\n{experiment_block(args.results, name)}\n<!-- /results:{name} -->")
            return 0
        names = [b.name for b in find_blocks(Path(args.readme).read_text())]
        if args.check:
            diff = check(args.readme, args.results)
            if diff:
                sys.stdout.write(diff)
                print(f"\n{args.readme} is out of date with {args.results}: run python scripts/readme_tables.py",
                      file=sys.stderr)
                return 1
            print(f"{args.readme}: {len(names)} results block(s) in sync {names}")
            return 0
        changed = update(args.readme, args.results)
        print(f"{args.readme}: {len(names)} results block(s) {names}, " + ("rewritten" if changed else "unchanged"))
        return 0
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
