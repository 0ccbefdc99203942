"""Merge the eval.csv files of evaluation runs (e.g. a multirun sweep dir) into one comparison.

    python scripts/report_baselines.py outputs/evaluate_multirun/DATE [more dirs or eval.csv files] [--out DIR]

Writes summary.csv, summary.md and summary.png (one bar per method) into --out (default: the first
argument if it is a directory) and prints the table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from peginsert.pipelines.evaluation import (
    load_rows,
    markdown_table,
    plot_test_cases,
    write_csv,
    write_markdown_table,
)


def find_csvs(paths: list[str]) -> list[Path]:
    found = []
    for p in map(Path, paths):
        if p.is_dir():
            found.extend(sorted(q for q in p.rglob("eval.csv")))
        elif p.is_file():
            found.append(p)
        else:
            raise SystemExit(f"error: {p} is neither a directory nor a file")
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", help="run / sweep directories (searched for eval.csv) or CSV files")
    parser.add_argument("--out", default=None, help="output directory")
    args = parser.parse_args(argv)
    csvs = find_csvs(args.paths)
    if not csvs:
        raise SystemExit(f"error: no eval.csv under {args.paths}")
    out = Path(args.out) if args.out else (Path(args.paths[0]) if Path(args.paths[0]).is_dir() else Path("."))
    rows = load_rows(csvs)
    write_csv(rows, out / "summary.csv")
    write_markdown_table(rows, out / "summary.md")
    plot_test_cases(rows, out / "summary.png")
    print(markdown_table(rows))
    print(f"merged {len(csvs)} file(s) -> {out}/summary.csv, summary.md, summary.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
