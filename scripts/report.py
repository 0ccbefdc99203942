"""Sweep report: learning curves (mean, min-max band over seeds, thesis Fig. 3.10) and the
per-test-case comparison with the baselines (Fig. 3.13 / Table B.1).

    python scripts/report.py multirun/train/2026-12-14_06-00-00 outputs/train/sac_cpu/seed0 \
        --baselines outputs/baselines/part1_pcb1 --out outputs/report

Each argument is a run directory (holding history.json) or a directory of runs (a hydra sweep);
runs are grouped by their pipeline name.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from peginsert.pipelines.report import write_sweep_report


def run_dirs(paths: list[str]) -> list[Path]:
    """Run directories (history.json) or committed results folders (history.csv), or folders of them."""
    def is_run(d: Path) -> bool:
        return (d / "history.json").exists() or (d / "history.csv").exists()

    found = []
    for p in map(Path, paths):
        found.extend([p] if is_run(p) else sorted(d for d in p.iterdir() if d.is_dir() and is_run(d)))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="run directories or sweep directories")
    parser.add_argument("--out", default="outputs/report", help="where report.md and the figures go")
    parser.add_argument("--baselines", default="outputs/baselines/part1_pcb1",
                        help="directory with the baselines' <method>/eval.csv ('' to leave them out)")
    args = parser.parse_args()
    runs = run_dirs(args.runs)
    if not runs:
        parser.error(f"no run directories (with history.json) under {args.runs}")
    path = write_sweep_report(runs, args.out, baselines_dir=args.baselines or None)
    print(path.read_text())


if __name__ == "__main__":
    main()
