"""Plot training diagnostics of a run against env steps, one panel per --panel.

    python scripts/plot_history.py results/mvdeepmdp_gpoe_thesis/seed0/history.csv \
        --panel "encoder std=loss/std_*" --panel "gPoE weight=loss/weight_*" \
        --out results/mvdeepmdp_gpoe_thesis/seed0/diagnostics.png

Each --panel is `TITLE=GLOB[,GLOB...]` over the history's columns (history.json of a run directory or the
history.csv that scripts/run_experiment.py keeps under results/).
"""

from __future__ import annotations

import argparse

from peginsert.pipelines.history_plot import load_history, plot_history


def parse_panel(text: str) -> tuple[str, list[str]]:
    title, sep, globs = text.partition("=")
    if not sep or not title or not globs:
        raise argparse.ArgumentTypeError(f"--panel must be TITLE=GLOB[,GLOB...], got {text!r}")
    return title, globs.split(",")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("history", help="history.json or history.csv")
    parser.add_argument("--panel", type=parse_panel, action="append", required=True)
    parser.add_argument("--out", required=True, help="PNG path")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    chosen = plot_history(load_history(args.history), dict(args.panel), args.out, title=args.title)
    for name, columns in chosen.items():
        print(f"{name}: {', '.join(columns)}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
