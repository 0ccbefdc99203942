"""How well the wrist cameras resolve a 2 mm board placement error, for a small grid of camera settings.

    python scripts/camera_resolution.py                                  # default grid -> results/camera_resolution/
    python scripts/camera_resolution.py --settings 64x42x30 128x30x30 --errors 0 1 2 --out /tmp/cr
    python scripts/camera_resolution.py --timing-renders 20

A setting is SIZExFOVYxTILT[xDISTANCE] (px, deg, deg, mm; distance 75 by default). Per setting and camera it
renders test-case-1 reset frames with a fixed hidden target error of e mm in x (0 plus --errors) and reports the
mm per pixel at the board, the predicted and the phase-correlation shift (whole frame and board only), the
fraction of pixels changing by more than 8 grey levels and the render cost per frame. Writes
camera_resolution.csv, camera_resolution.json, table.md and frames.png (0 mm vs --example-error mm) in --out
and prints the markdown table. Logic: peginsert/pipelines/camera_resolution.py.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env

from peginsert.pipelines import camera_resolution as cr  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _setting(text: str) -> cr.CameraSetting:
    try:
        values = [float(v) for v in text.lower().split("x")]
        if len(values) not in (3, 4):
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SIZExFOVYxTILT[xDISTANCE], got {text!r}") from None
    return cr.CameraSetting(int(values[0]), *values[1:])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--settings", nargs="+", type=_setting, default=list(cr.DEFAULT_GRID),
                   help="camera settings SIZExFOVYxTILT[xDISTANCE] (default: an 8-setting grid)")
    p.add_argument("--errors", nargs="+", type=float, default=list(cr.DEFAULT_ERRORS_MM),
                   help="target errors in x [mm] (0 is always added)")
    p.add_argument("--part", default="part1")
    p.add_argument("--board", default="pcb1")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timing-renders", type=int, default=10, help="renders per camera for the cost per frame")
    p.add_argument("--example-error", type=float, default=2.0, help="error shown in frames.png and the table")
    p.add_argument("--out", default=str(ROOT / "results" / "camera_resolution"))
    args = p.parse_args(argv)
    result = cr.run(args.settings, args.errors, args.out, part=args.part, board=args.board, seed=args.seed,
                    timing_renders=args.timing_renders, example_error_mm=args.example_error)
    print(result["table"])
    return result


if __name__ == "__main__":
    main()
