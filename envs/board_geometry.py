"""Solid board geometry with true holes: the board rectangle minus the hole rectangles, as boxes.

MuJoCo collision geoms are convex, so a board with holes is assembled from axis-aligned boxes
that tile everything except the holes (no success-by-proximity: a pin only goes down where there
is no box). The tiling is a grid over all hole edges, merged greedily into few rectangles.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from peginsert.envs.specs import BoardSpec, PartSpec


@dataclasses.dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle [x0, x1] x [y0, y1] (same units as the inputs)."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    @property
    def half_size(self) -> tuple[float, float]:
        return ((self.x1 - self.x0) / 2, (self.y1 - self.y0) / 2)

    def contains(self, x: float, y: float) -> bool:
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1


def solid_tiles(outline: Rect, holes: list[Rect]) -> list[Rect]:
    """Rectangles covering `outline` minus the union of `holes` (holes may overlap)."""
    xs = np.unique(np.clip([outline.x0, outline.x1, *[h.x0 for h in holes], *[h.x1 for h in holes]],
                           outline.x0, outline.x1))
    ys = np.unique(np.clip([outline.y0, outline.y1, *[h.y0 for h in holes], *[h.y1 for h in holes]],
                           outline.y0, outline.y1))
    cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
    solid = np.ones((len(cx), len(cy)), dtype=bool)
    for h in holes:
        solid[np.ix_((cx > h.x0) & (cx < h.x1), (cy > h.y0) & (cy < h.y1))] = False
    # Row strips first (runs of solid cells along x for each y band), then stack identical strips.
    strips: dict[tuple[int, int], list[list[int]]] = {}
    tiles: list[tuple[int, int, int, int]] = []
    for j in range(len(cy)):
        i = 0
        while i < len(cx):
            if not solid[i, j]:
                i += 1
                continue
            i1 = i
            while i1 + 1 < len(cx) and solid[i1 + 1, j]:
                i1 += 1
            open_runs = strips.setdefault((i, i1), [])
            if open_runs and open_runs[-1][1] == j - 1:
                open_runs[-1][1] = j
            else:
                open_runs.append([j, j])
            i = i1 + 1
    for (i0, i1), runs in strips.items():
        tiles.extend((i0, j0, i1, j1) for j0, j1 in runs)
    return [Rect(xs[i0], ys[j0], xs[i1 + 1], ys[j1 + 1]) for i0, j0, i1, j1 in tiles]


def pin_holes(part: PartSpec, origin: tuple[float, float], clearance: float) -> list[Rect]:
    """One hole per pin of `part` with its footprint centred at `origin`, `clearance` wider than the pin."""
    holes = []
    for pin in part.pins:
        w, h = pin.footprint
        x, y = origin[0] + pin.pos[0], origin[1] + pin.pos[1]
        hw, hh = (w + clearance) / 2, (h + clearance) / 2
        holes.append(Rect(x - hw, y - hh, x + hw, y + hh))
    return holes


def board_holes(board: BoardSpec, parts: dict[str, PartSpec]) -> dict[str, list[Rect]]:
    """Holes of every footprint on `board`, keyed by part name (`parts` must hold each footprint's part)."""
    missing = sorted(set(board.footprints) - set(parts))
    if missing:
        raise ValueError(f"board {board.name!r} has footprints for unknown part(s) {missing}")
    return {name: pin_holes(parts[name], xy, board.clearance) for name, xy in board.footprints.items()}
