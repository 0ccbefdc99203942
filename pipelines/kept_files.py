"""Which small files of a run directory `results/` keeps: tables, plots and curves, never checkpoints or buffers.

Stdlib only, so the sweep driver (scripts/run_experiment.py) and scripts/adapt.py's ``--keep-in`` share one list
without importing torch.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from pathlib import Path

__all__ = ["ADAPTATION_FILES", "copy_matching"]

#: the small files of one adaptation folder (scripts/adapt.py --out): its report and, per part, the fine-tuning
#: episodes, the test-case-1 evaluation and PAD's reward-free adaptation
ADAPTATION_FILES = ("summary.json", "adaptation.md", "adaptation.png", "*/episodes.csv", "*/eval.csv", "*/pad/*.csv",
                    "*/pad/summary.json")


def copy_matching(src: str | Path, dest: str | Path, patterns: Iterable[str]) -> list[Path]:
    """Copy every file of ``src`` matching one of the glob ``patterns`` into ``dest`` at the same relative path;
    returns the copies (none when ``src`` does not exist)."""
    src, dest = Path(src), Path(dest)
    copies = []
    for file in sorted({f for pattern in patterns for f in src.glob(pattern) if f.is_file()}):
        target = dest / file.relative_to(src)
        target.parent.mkdir(parents=True, exist_ok=True)
        copies.append(Path(shutil.copy2(file, target)))
    return copies
