"""MJCF scene generated from data: the shared robot cell (assets/cell.xml) plus a board and a held part.

Specs are in millimetres; the model is in metres. Names the physics accessors rely on:
bodies `tool`, `gripper`, `part`, `board`, mocap `reference`; sites `tcp`, `ft`, `pin_tip_<i>`;
cameras `camera_0`, `camera_1`.
"""

from __future__ import annotations

import dataclasses
import io
from importlib import resources

import numpy as np
from dm_control import mjcf
from PIL import Image

from peginsert.envs.board_geometry import Rect, board_holes, solid_tiles
from peginsert.envs.specs import BoardSpec, PartSpec

MM = 1e-3
TOP_SURFACE_OFFSET_MM = 0.02  # the textured top is drawn just above the solid tiles (no z-fighting)
HOLE_RGB = (12, 12, 14)


@dataclasses.dataclass(frozen=True)
class CameraMount:
    """Two wrist cameras on opposite sides of the tool, tilted `tilt_deg` from the tool axis, looking at the TCP."""

    tilt_deg: float = 30.0
    distance_mm: float = 75.0
    fovy_deg: float = 42.0


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def board_texture(board: BoardSpec, holes: list[Rect], px_per_mm: float = 8.0) -> np.ndarray:
    """Top-view image of the board (H x W x 3 uint8, row 0 at +y): laminate, copper pads, dark holes."""
    w, h = int(round(board.size[0] * px_per_mm)), int(round(board.size[1] * px_per_mm))
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = (np.asarray(board.laminate_color[:3]) * 255).astype(np.uint8)
    pad = (np.asarray(board.pad_color[:3]) * 255).astype(np.uint8)

    def pixels(r: Rect):
        cols = slice(max(int((r.x0 + board.size[0] / 2) * px_per_mm), 0), int(np.ceil((r.x1 + board.size[0] / 2) * px_per_mm)))
        rows = slice(max(int((board.size[1] / 2 - r.y1) * px_per_mm), 0), int(np.ceil((board.size[1] / 2 - r.y0) * px_per_mm)))
        return rows, cols

    grow = board.pad_width
    for r in holes:
        img[pixels(Rect(r.x0 - grow, r.y0 - grow, r.x1 + grow, r.y1 + grow))] = pad
    for r in holes:
        img[pixels(r)] = HOLE_RGB
    return img


def _png(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _add_board(root: mjcf.RootElement, board: BoardSpec, holes: dict[str, list[Rect]], target: str,
               cut_radius_mm: float) -> None:
    """Solid tiles around true holes, and a textured top surface that shows laminate, pads and holes.

    Footprints farther than `cut_radius_mm` from the target footprint are out of reach of the held part
    (the episode ends at the workspace radius), so their holes are drawn but not cut: fewer collision
    geoms, same physics within reach."""
    body = root.worldbody.add("body", name="board")
    hx, hy = board.size[0] / 2, board.size[1] / 2
    tx, ty = board.footprints[target]
    all_holes = [h for hs in holes.values() for h in hs]
    cut = [h for h in all_holes if np.hypot(*(np.clip([tx, ty], [h.x0, h.y0], [h.x1, h.y1]) - [tx, ty])) <= cut_radius_mm]
    t = board.thickness
    for i, tile in enumerate(solid_tiles(Rect(-hx, -hy, hx, hy), cut)):
        (cx, cy), (sx, sy) = tile.center, tile.half_size
        body.add("geom", name=f"board_tile_{i}", dclass="board", type="box",
                 pos=_fmt(np.array([cx, cy, -t / 2]) * MM), size=_fmt(np.array([sx, sy, t / 2]) * MM),
                 rgba=_fmt(board.laminate_color))
    texture = root.asset.add("texture", name="board_top", type="2d",
                             file=mjcf.Asset(_png(board_texture(board, all_holes)), ".png"))
    root.asset.add("material", name="board_top", texture=texture, texrepeat="1 1", texuniform="false",
                   specular="0.3", shininess="0.2")
    body.add("geom", name="board_top", dclass="visual", type="plane", material="board_top",
             pos=_fmt([0, 0, TOP_SURFACE_OFFSET_MM * MM]), size=_fmt([hx * MM, hy * MM, 0.01]))
    for i, d in enumerate(board.distractors):
        height = d.size[-1]
        size = (d.size[0] / 2, d.size[1] / 2, height / 2) if d.shape == "box" else (d.size[0] / 2, height / 2)
        body.add("geom", name=f"distractor_{i}", dclass="board", type=d.shape,
                 pos=_fmt(np.array([*d.pos, height / 2]) * MM), size=_fmt(np.array(size) * MM),
                 rgba=_fmt(d.color))


def _add_part(root: mjcf.RootElement, part: PartSpec) -> None:
    """The part frame origin is the footprint centre in the plane of the pin tips (the nominal TCP)."""
    gripper = root.find("body", "gripper")
    body = gripper.add("body", name="part", gravcomp="1")
    length = part.pin_length
    b = part.body
    if b.shape == "box":
        size = (b.size[0] / 2, b.size[1] / 2, b.height / 2)
    else:
        size = (b.size[0] / 2, b.height / 2)
    body.add("geom", name="part_body", dclass="part", type=b.shape,
             pos=_fmt(np.array([0, 0, length + b.height / 2]) * MM), size=_fmt(np.array(size) * MM),
             rgba=_fmt(b.color))
    for i, pin in enumerate(part.pins):
        x, y = pin.pos
        z0 = length - pin.length  # shorter pins end higher
        if pin.shape == "capsule":
            r = pin.size[0] / 2
            body.add("geom", name=f"pin_{i}", dclass="part", type="capsule",
                     fromto=_fmt(np.array([x, y, z0 + r, x, y, length + 0.5]) * MM), size=_fmt([r * MM]),
                     rgba=_fmt(part.lead_color))
        else:
            half = (pin.size[0] / 2, pin.size[1] / 2) if pin.shape == "box" else (pin.size[0] / 2,)
            body.add("geom", name=f"pin_{i}", dclass="part", type=pin.shape,
                     pos=_fmt(np.array([x, y, z0 + pin.length / 2]) * MM),
                     size=_fmt(np.array([*half, pin.length / 2]) * MM), rgba=_fmt(b.color))
        body.add("site", name=f"pin_tip_{i}", pos=_fmt(np.array([x, y, z0]) * MM), size=_fmt([0.2 * MM]), group=4)
    # Visual fingers holding the body from the sides (x), up to the gripper base.
    hx = b.half_extent_xy[0]
    finger_bottom = length + 0.4 * b.height
    finger_top = 60.0
    for side, sign in (("left", -1), ("right", 1)):
        gripper.add("geom", name=f"finger_{side}", dclass="visual", type="box",
                    pos=_fmt(np.array([sign * (hx + 1.5), 0, (finger_bottom + finger_top) / 2]) * MM),
                    size=_fmt(np.array([1.5, 6.0, (finger_top - finger_bottom) / 2]) * MM),
                    rgba="0.3 0.3 0.35 1")


def _add_cameras(root: mjcf.RootElement, mount: CameraMount) -> None:
    gripper = root.find("body", "gripper")
    tilt = np.deg2rad(mount.tilt_deg)
    d = mount.distance_mm * MM
    for i, sign in enumerate((-1.0, 1.0)):
        pos = np.array([0.0, sign * d * np.sin(tilt), d * np.cos(tilt)])
        z_axis = pos / np.linalg.norm(pos)  # the camera looks along -z, i.e. at the TCP
        x_axis = np.array([-sign, 0.0, 0.0])
        y_axis = np.cross(z_axis, x_axis)
        gripper.add("camera", name=f"camera_{i}", pos=_fmt(pos), xyaxes=_fmt([*x_axis, *y_axis]),
                    fovy=f"{mount.fovy_deg:.6g}")
        gripper.add("geom", name=f"camera_{i}_housing", dclass="visual", type="box",
                    pos=_fmt(pos + z_axis * 0.008), size="0.006 0.006 0.006", rgba="0.1 0.1 0.12 1")


def build_scene(part: PartSpec, board: BoardSpec, catalogue_parts: dict[str, PartSpec],
                camera: CameraMount = CameraMount(), render_size: int = 256,
                cut_radius_mm: float = 30.0) -> tuple[str, dict[str, bytes]]:
    """MJCF XML and assets of the cell with `board` and `part` in the gripper. `catalogue_parts` gives
    the pin layout of every footprint on the board; holes within `cut_radius_mm` of the target
    footprint centre are cut through the solid board, the others are drawn."""
    root = mjcf.from_xml_string(resources.files("peginsert.envs").joinpath("assets", "cell.xml").read_text())
    root.visual.__getattr__("global").offwidth = max(render_size, 64)
    root.visual.__getattr__("global").offheight = max(render_size, 64)
    parts = dict(catalogue_parts)
    parts[part.name] = part
    board.footprint_of(part)  # clear error if the board cannot receive this part
    _add_board(root, board, board_holes(board, parts), part.name, cut_radius_mm)
    _add_part(root, part)
    _add_cameras(root, camera)
    return root.to_xml_string(), root.get_assets()
