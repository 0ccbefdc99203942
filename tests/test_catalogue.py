"""Specs as data: the catalogue, spec validation, and the board tiling with true holes."""

import numpy as np
import pytest

from peginsert.envs import board_names, get_board, get_part, part_names
from peginsert.envs.board_geometry import Rect, board_holes, pin_holes, solid_tiles
from peginsert.envs.specs import PartSpec


def test_catalogue_names():
    assert part_names() == [f"part{i}" for i in range(1, 8)] + [f"block{i}" for i in range(1, 7)]
    assert board_names() == ["pcb1", "pcb2", "pcb3", "pcba1", "block_board"]


def test_parts_differ_in_leads_pitch_body_and_colour():
    parts = [get_part(f"part{i}") for i in range(1, 8)]
    assert len({len(p.pins) for p in parts}) >= 4
    assert len({p.body.color for p in parts}) == 7
    assert len({p.body.shape for p in parts}) == 2
    pitches = {round(float(np.min([np.hypot(a.pos[0] - b.pos[0], a.pos[1] - b.pos[1])
                                   for a in p.pins for b in p.pins if a is not b])), 2) for p in parts}
    assert len(pitches) >= 3


def test_boards_differ_in_laminate_clearance_layout():
    boards = [get_board(n) for n in ("pcb1", "pcb2", "pcb3")]
    assert len({b.laminate_color for b in boards}) == 3
    assert len({b.clearance for b in boards}) == 3
    assert len({tuple(sorted(b.footprints.items())) for b in boards}) == 3
    pcba = get_board("pcba1")
    assert pcba.footprints == get_board("pcb1").footprints and len(pcba.distractors) >= 4
    assert get_board("block_board").clearance == 2.0


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown part 'part9'.*part1"):
        get_part("part9")
    with pytest.raises(ValueError, match=r"unknown board 'pcb9'.*pcba1"):
        get_board("pcb9")


def test_a_part_is_added_by_writing_a_spec(tmp_path):
    spec = {"name": "my_relay", "body": {"shape": "box", "size": [8, 8, 6], "color": [1, 0, 0]},
            "pins": [{"pos": [-2, 0]}, {"pos": [2, 0]}]}
    assert get_part(spec).name == "my_relay"
    path = tmp_path / "my_relay.yaml"
    path.write_text("body: {shape: box, size: [8, 8, 6]}\npins:\n  - {pos: [0, 0]}\n")
    assert get_part(str(path)).name == "my_relay"
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['colour'\]"):
        get_part({"name": "x", "pins": [{"pos": [0, 0]}], "body": {"colour": [1, 0, 0]}})
    with pytest.raises(ValueError, match="pin shape 'cone'"):
        PartSpec.from_dict({"name": "x", "pins": [{"pos": [0, 0], "shape": "cone"}]})


def test_board_without_footprint_for_part_is_rejected():
    block = get_part("block1")
    with pytest.raises(ValueError, match=r"board 'pcb1' has no footprint for part 'block1'"):
        get_board("pcb1").footprint_of(block)


def _covered(tiles, x, y):
    return sum(t.x0 < x < t.x1 and t.y0 < y < t.y1 for t in tiles)


@pytest.mark.parametrize("board_name", ["pcb1", "block_board"])
def test_tiles_cover_board_minus_holes_exactly_once(board_name):
    board = get_board(board_name)
    parts = {n: get_part(n) for n in part_names()}
    holes = [h for hs in board_holes(board, parts).values() for h in hs]
    hx, hy = board.size[0] / 2, board.size[1] / 2
    tiles = solid_tiles(Rect(-hx, -hy, hx, hy), holes)
    area = sum((t.x1 - t.x0) * (t.y1 - t.y0) for t in tiles)
    hole_area = sum((h.x1 - h.x0) * (h.y1 - h.y0) for h in holes)
    if board_name == "pcb1":  # no overlapping holes on PCBs
        assert area == pytest.approx(board.size[0] * board.size[1] - hole_area)
    rng = np.random.default_rng(0)
    for x, y in rng.uniform([-hx, -hy], [hx, hy], size=(3000, 2)):
        in_hole = any(h.x0 < x < h.x1 and h.y0 < y < h.y1 for h in holes)
        assert _covered(tiles, x, y) == (0 if in_hole else 1)
    for h in holes:  # the centre of every hole is open
        assert _covered(tiles, *h.center) == 0


def test_overlapping_holes_are_one_opening():
    cross = get_part("block4")
    holes = pin_holes(cross, (0.0, 0.0), clearance=2.0)
    tiles = solid_tiles(Rect(-20, -20, 20, 20), holes)
    assert _covered(tiles, 0.0, 0.0) == 0 and _covered(tiles, 7.5, 0.0) == 0 and _covered(tiles, 0.0, 7.5) == 0
    assert _covered(tiles, 5.0, 5.0) == 1  # between the arms is solid


def test_hole_is_clearance_wider_than_pin():
    part = get_part("part1")
    (h, *_) = pin_holes(part, (10.0, 0.0), clearance=0.4)
    assert (h.x1 - h.x0, h.y1 - h.y0) == pytest.approx((1.2, 1.2))
    assert h.center == pytest.approx((10.0 + part.pins[0].pos[0], part.pins[0].pos[1]))
