"""How well the wrist cameras resolve a hidden board placement error (the `realistic` cell's camera choice).

For each camera setting (image size, vertical field of view, tilt from the tool axis, distance to the TCP)
this module renders test-case-1 reset frames (no initial-pose disturbance, no grasp offset) of the real
board displaced by a *fixed* placement error along x, and measures per camera:

(a) the scale at the board: mm per pixel at the image centre from the intrinsics (horizontal: 2 D tan(fovy/2)
    / H with D the distance along the optical axis to the board surface; vertical: the same / cos(incidence)),
    and the pixel shift per mm of board x at the target on the surface, from projecting the target point
    through the rendered camera's pose (MuJoCo pinhole model; the predicted shift of a known error);
(b) the image change of a known error: the shift of the content between the 0-mm frame and the e-mm frame by
    phase correlation (numpy FFT, Hann window, parabolic sub-pixel peak), on the whole grey frame and on the
    board only (the tool, which moves with the camera, is masked out by the segmentation render and filled with
    the board's median grey), the board-only estimate's error against the known shift in mm on the board
    (`board_pc_err_mm`; the table gives its largest value over the errors), and the fraction of pixels whose
    grey level changes by more than 8;
(c) the render cost of one frame of one camera (ms, mean over repeated `physics.render` calls).

The fixed error: `EpisodeDraws.from_rng` is wrapped while the env resets, so the episode's draws are taken as in
any episode (same random streams) and only their target error is replaced by (e, 0, 0); the reset itself
(programmed target, teleport of the tool) is the env's own code. After every reset the module checks
`env.task._draws.target_error` against the wanted value.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import time
from pathlib import Path
from unittest import mock

import numpy as np

from peginsert.envs.mdp import CAMERA_KEYS

__all__ = ["CameraSetting", "DEFAULT_ERRORS_MM", "DEFAULT_GRID", "camera_geometry", "fixed_target_error",
           "markdown_table", "measure_setting", "phase_correlation", "run", "summarize"]

DEFAULT_ERRORS_MM = (0.0, 0.5, 1.0, 2.0)
CHANGE_THRESHOLD = 8  # grey levels


@dataclasses.dataclass(frozen=True)
class CameraSetting:
    image_size: int = 64
    fovy_deg: float = 42.0
    tilt_deg: float = 30.0
    distance_mm: float = 75.0

    @property
    def name(self) -> str:
        return f"s{self.image_size}_f{self.fovy_deg:g}_t{self.tilt_deg:g}_d{self.distance_mm:g}"

    def env_kwargs(self) -> dict:
        return {"image_size": self.image_size, "camera_fovy_deg": self.fovy_deg, "camera_tilt_deg": self.tilt_deg,
                "camera_distance_mm": self.distance_mm}


DEFAULT_GRID = (
    CameraSetting(64, 42, 30),   # today's mount
    CameraSetting(128, 42, 30),  # resolution alone
    CameraSetting(64, 30, 30),   # narrower field of view at 64 px (= a 64 px centre crop of a 92 px, 42 deg frame)
    CameraSetting(128, 30, 30),
    CameraSetting(64, 42, 20),   # closer to the tool axis
    CameraSetting(64, 42, 45),   # flatter, to look under the part body
    CameraSetting(64, 30, 45),
    CameraSetting(128, 30, 45),
)


# --- the fixed placement error -------------------------------------------------------------------------
@contextlib.contextmanager
def fixed_target_error(error):
    """While active, every episode the env draws has the hidden target error `error` (dx mm, dy mm, dyaw deg)."""
    from peginsert.envs import task as task_module
    from peginsert.envs.uncertainty import EpisodeDraws

    wanted = np.asarray(error, dtype=float).reshape(3)

    class FixedDraws(EpisodeDraws):
        @classmethod
        def from_rng(cls, uncertainty, rng):
            draws = EpisodeDraws.from_rng(uncertainty, rng)
            return dataclasses.replace(draws, target_error=wanted.copy())

    with mock.patch.object(task_module, "EpisodeDraws", FixedDraws):
        yield


# --- image measures ------------------------------------------------------------------------------------
def grey(img: np.ndarray) -> np.ndarray:
    """ITU-R 601 luma of an HxWx3 uint8 frame, float64 in [0, 255]."""
    img = np.asarray(img, dtype=np.float64)
    return img[..., 0] * 0.299 + img[..., 1] * 0.587 + img[..., 2] * 0.114


def _parabolic(cm: float, c0: float, cp: float) -> float:
    denom = cm - 2.0 * c0 + cp
    return 0.0 if abs(denom) < 1e-12 else float(np.clip(0.5 * (cm - cp) / denom, -0.5, 0.5))


def phase_correlation(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """Shift (dy, dx) in pixels of `b` against `a` (b[y, x] ~ a[y - dy, x - dx]) and the peak height in [0, 1].

    Mean removed, Hann window, normalised cross-power spectrum, integer peak refined by a parabola per axis."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"two 2-D frames of one shape expected, got {a.shape} and {b.shape}")
    window = np.outer(np.hanning(a.shape[0]), np.hanning(a.shape[1]))
    fa, fb = np.fft.fft2((a - a.mean()) * window), np.fft.fft2((b - b.mean()) * window)
    cross = np.conj(fa) * fb
    cross /= np.abs(cross) + 1e-12
    corr = np.fft.ifft2(cross).real
    iy, ix = np.unravel_index(int(np.argmax(corr)), corr.shape)
    h, w = corr.shape
    dy = iy + _parabolic(corr[(iy - 1) % h, ix], corr[iy, ix], corr[(iy + 1) % h, ix])
    dx = ix + _parabolic(corr[iy, (ix - 1) % w], corr[iy, ix], corr[iy, (ix + 1) % w])
    dy = dy - h if dy > h / 2 else dy
    dx = dx - w if dx > w / 2 else dx
    return float(dy), float(dx), float(corr[iy, ix])


def fill_masked(img: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """`img` with the pixels outside `keep` replaced by the median of those inside."""
    out = np.array(img, dtype=np.float64)
    if keep.any():
        out[~keep] = np.median(out[keep])
    return out


# --- camera geometry -----------------------------------------------------------------------------------
def _project(physics, cam_id: int, point: np.ndarray, height: int, width: int) -> np.ndarray:
    """Pixel (u right, v down; centres at integer + 0.5) of a world point in MuJoCo's pinhole camera."""
    pos = physics.data.cam_xpos[cam_id]
    rot = physics.data.cam_xmat[cam_id].reshape(3, 3)  # columns: camera x (right), y (up), z (backwards)
    pc = rot.T @ (np.asarray(point, dtype=float) - pos)
    f = 0.5 * height / math.tan(math.radians(physics.model.cam_fovy[cam_id]) / 2)
    return np.array([width / 2 + f * pc[0] / -pc[2], height / 2 - f * pc[1] / -pc[2]])


def camera_geometry(physics, target_pos_m: np.ndarray, name: str, height: int, width: int) -> dict:
    """Scale of camera `name` at the board surface (z = 0): intrinsics at the image centre, Jacobian at the target."""
    cam_id = physics.model.name2id(name, "camera")
    pos = physics.data.cam_xpos[cam_id]
    axis = -physics.data.cam_xmat[cam_id].reshape(3, 3)[:, 2]  # viewing direction
    if axis[2] >= 0:
        raise ValueError(f"{name} does not look down at the board")
    depth = float(-pos[2] / axis[2])  # along the optical axis to z = 0
    incidence = math.acos(float(-axis[2]))  # between the optical axis and the board normal
    fovy = math.radians(physics.model.cam_fovy[cam_id])
    mm_px_h = 2 * depth * math.tan(fovy / 2) / height * 1e3
    target = np.array([target_pos_m[0], target_pos_m[1], 0.0])
    step = 1e-4  # 0.1 mm
    uv0 = _project(physics, cam_id, target, height, width)
    jx = (_project(physics, cam_id, target + [step, 0, 0], height, width) - uv0) / (step * 1e3)  # px per mm
    jy = (_project(physics, cam_id, target + [0, step, 0], height, width) - uv0) / (step * 1e3)
    return {"axis_depth_mm": float(depth * 1e3), "incidence_deg": math.degrees(incidence),
            "mm_per_px_h": float(mm_px_h), "mm_per_px_v": float(mm_px_h / math.cos(incidence)),
            "target_u_px": float(uv0[0]), "target_v_px": float(uv0[1]),
            "px_per_mm_x": [float(jx[0]), float(jx[1])], "px_per_mm_y": [float(jy[0]), float(jy[1])],
            "mm_per_px_target_x": 1.0 / float(np.linalg.norm(jx)), "mm_per_px_target_y": 1.0 / float(np.linalg.norm(jy))}


# --- one setting ---------------------------------------------------------------------------------------
def measure_setting(setting: CameraSetting, errors_mm=DEFAULT_ERRORS_MM, *, part="part1", board="pcb1", seed=0,
                    timing_renders: int = 10, keep_frames=(0.0, 2.0)) -> dict:
    """Rows (one per camera and error) and example frames of one camera setting.

    Returns {"setting", "geometry" (per camera), "render_ms", "rows", "frames" {error: {camera: HxWx3}}}."""
    from peginsert.envs import make_env

    errors_mm = [float(e) for e in errors_mm]
    if 0.0 not in errors_mm:
        errors_mm = [0.0, *errors_mm]
    size = setting.image_size
    env = make_env(part=part, board=board, test_case=1, pixels=True, seed=seed, grasp_noise_mm=0.0,
                   grasp_noise_deg=0.0, target_error_mm=max(max(errors_mm), 1e-3), target_error_deg=0.0,
                   **setting.env_kwargs())
    try:
        physics, task = env.physics, env.task
        board_body = physics.model.name2id("board", "body")
        frames, masks, geometry = {}, {}, {}
        for err in errors_mm:
            with fixed_target_error((err, 0.0, 0.0)):
                td = env.reset()
            np.testing.assert_allclose(task._draws.target_error, [err, 0.0, 0.0])
            frames[err] = {cam: td[cam].numpy().copy() for cam in CAMERA_KEYS}
            masks[err] = {}
            for cam in CAMERA_KEYS:
                seg = physics.render(size, size, camera_id=cam, segmentation=True)[..., 0]
                geom_body = np.where(seg >= 0, physics.model.geom_bodyid[np.clip(seg, 0, None)], -1)
                masks[err][cam] = geom_body == board_body
            if err == 0.0:
                geometry = {cam: camera_geometry(physics, task.target_pos, cam, size, size) for cam in CAMERA_KEYS}
        render_ms = {}
        for cam in CAMERA_KEYS:
            physics.render(size, size, camera_id=cam)  # warm-up
            t0 = time.perf_counter()
            for _ in range(timing_renders):
                physics.render(size, size, camera_id=cam)
            render_ms[cam] = (time.perf_counter() - t0) / max(timing_renders, 1) * 1e3
    finally:
        env.close()

    rows = []
    for err in errors_mm:
        for cam in CAMERA_KEYS:
            a, b = grey(frames[0.0][cam]), grey(frames[err][cam])
            dy, dx, peak = phase_correlation(a, b)
            keep = masks[0.0][cam] & masks[err][cam]
            bdy, bdx, bpeak = phase_correlation(fill_masked(a, keep), fill_masked(b, keep))
            g = geometry[cam]
            # The tool (and camera) sits +err mm in x from where it would be: the board moves -err in the camera.
            pred = -err * np.asarray(g["px_per_mm_x"])
            rows.append({
                "setting": setting.name, "image_size": size, "fovy_deg": setting.fovy_deg,
                "tilt_deg": setting.tilt_deg, "distance_mm": setting.distance_mm, "camera": cam, "error_mm": err,
                "mm_per_px_h": g["mm_per_px_h"], "mm_per_px_v": g["mm_per_px_v"],
                "mm_per_px_target_x": g["mm_per_px_target_x"], "axis_depth_mm": g["axis_depth_mm"],
                "pred_shift_x_px": float(pred[0]), "pred_shift_y_px": float(pred[1]),
                "pc_shift_x_px": dx, "pc_shift_y_px": dy, "pc_shift_px": math.hypot(dx, dy), "pc_peak": peak,
                "board_pc_shift_x_px": bdx, "board_pc_shift_y_px": bdy, "board_pc_shift_px": math.hypot(bdx, bdy),
                "board_pc_peak": bpeak,
                # how far the board-only estimate is from the known error, in mm on the board
                "board_pc_err_mm": abs(bdx - float(pred[0])) * g["mm_per_px_target_x"],
                "frac_changed": float((np.abs(b - a) > CHANGE_THRESHOLD).mean()),
                "board_fraction": float(masks[0.0][cam].mean()),
                "render_ms": render_ms[cam],
            })
    keep_frames = [e for e in keep_frames if e in frames]
    return {"setting": dataclasses.asdict(setting), "name": setting.name, "geometry": geometry,
            "render_ms": render_ms, "rows": rows, "frames": {e: frames[e] for e in keep_frames}}


# --- the grid ------------------------------------------------------------------------------------------
def summarize(rows: list[dict], error_mm: float = 2.0) -> list[dict]:
    """One line per setting: the two cameras averaged (shifts as magnitudes) at `error_mm` and the others."""
    out = []
    for name in dict.fromkeys(r["setting"] for r in rows):
        mine = [r for r in rows if r["setting"] == name]
        first = mine[0]

        def mean(key, err, mine=mine):
            vals = [abs(r[key]) for r in mine if r["error_mm"] == err]
            return float(np.mean(vals)) if vals else float("nan")

        errors = sorted({r["error_mm"] for r in mine})
        line = {k: first[k] for k in ("setting", "image_size", "fovy_deg", "tilt_deg", "distance_mm")}
        line.update({"mm_per_px_h": mean("mm_per_px_h", 0.0), "mm_per_px_v": mean("mm_per_px_v", 0.0),
                     "pred_px": mean("pred_shift_x_px", error_mm),
                     "pc_x_px": {e: mean("pc_shift_x_px", e) for e in errors},
                     "board_pc_x_px": {e: mean("board_pc_shift_x_px", e) for e in errors},
                     "board_pc_err_mm": max(mean("board_pc_err_mm", e) for e in errors),
                     "frac_changed": mean("frac_changed", error_mm), "board_fraction": mean("board_fraction", 0.0),
                     "render_ms": mean("render_ms", 0.0)})
        out.append(line)
    return out


def markdown_table(rows: list[dict], error_mm: float = 2.0) -> str:
    lines = summarize(rows, error_mm)
    errors = [e for e in sorted(lines[0]["pc_x_px"]) if e > 0] if lines else []
    head = (["size", "fovy", "tilt", "mm/px h", "mm/px v", f"pred px @{error_mm:g}"]
            + [f"PC px @{e:g}" for e in errors] + [f"board PC px @{e:g}" for e in errors]
            + ["board PC err mm", f"frac >{CHANGE_THRESHOLD} @{error_mm:g}", "board frac", "ms/frame"])
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in lines:
        cells = ([f"{s['image_size']}", f"{s['fovy_deg']:g}", f"{s['tilt_deg']:g}", f"{s['mm_per_px_h']:.2f}",
                  f"{s['mm_per_px_v']:.2f}", f"{s['pred_px']:.2f}"]
                 + [f"{s['pc_x_px'][e]:.2f}" for e in errors] + [f"{s['board_pc_x_px'][e]:.2f}" for e in errors]
                 + [f"{s['board_pc_err_mm']:.2f}", f"{s['frac_changed']:.3f}", f"{s['board_fraction']:.2f}",
                    f"{s['render_ms']:.2f}"])
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def frame_grid_png(results: list[dict], path: Path, error_mm: float = 2.0, tile: int = 128) -> None:
    """Per setting a row: for each camera the 0-mm frame, the error frame, and 4x their grey difference."""
    from PIL import Image, ImageDraw

    label_w = 150
    rows = []
    for res in results:
        if error_mm not in res["frames"] or 0.0 not in res["frames"]:
            continue
        tiles = []
        for cam in CAMERA_KEYS:
            a, b = res["frames"][0.0][cam], res["frames"][error_mm][cam]
            diff = np.clip(np.abs(grey(b) - grey(a)) * 4, 0, 255).astype(np.uint8)
            for img in (a, b, np.repeat(diff[..., None], 3, axis=2)):
                tiles.append(np.asarray(Image.fromarray(img).resize((tile, tile), Image.NEAREST)))
            tiles.append(np.full((tile, 6, 3), 255, np.uint8))
        row = np.concatenate(tiles[:-1], axis=1)
        label = Image.new("RGB", (label_w, tile), "white")
        s = res["setting"]
        ImageDraw.Draw(label).multiline_text(
            (4, 4), f"{s['image_size']} px\nfovy {s['fovy_deg']:g} deg\ntilt {s['tilt_deg']:g} deg\n"
                    f"dist {s['distance_mm']:g} mm", fill="black")
        rows.append(np.concatenate([np.asarray(label), row], axis=1))
        rows.append(np.full((4, rows[-1].shape[1], 3), 255, np.uint8))
    if not rows:
        return
    header = Image.new("RGB", (rows[0].shape[1], 16), "white")
    draw = ImageDraw.Draw(header)
    for i, cam in enumerate(CAMERA_KEYS):
        x0 = label_w + i * (3 * tile + 6)
        for j, text in enumerate(("0 mm", f"{error_mm:g} mm in x", "|diff| x4")):
            draw.text((x0 + j * tile + 4, 2), f"{cam}: {text}" if j == 0 else text, fill="black")
    Image.fromarray(np.concatenate([np.asarray(header), *rows[:-1]], axis=0)).save(path)


def run(grid=DEFAULT_GRID, errors_mm=DEFAULT_ERRORS_MM, out_dir="results/camera_resolution", *, part="part1",
        board="pcb1", seed=0, timing_renders: int = 10, example_error_mm: float = 2.0, log=print) -> dict:
    """Measure every setting of `grid`; write camera_resolution.csv, .json, frames.png and table.md in `out_dir`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for setting in grid:
        t0 = time.perf_counter()
        results.append(measure_setting(setting, errors_mm, part=part, board=board, seed=seed,
                                       timing_renders=timing_renders, keep_frames=(0.0, example_error_mm)))
        if log:
            log(f"{setting.name}: {time.perf_counter() - t0:.1f} s")
    rows = [r for res in results for r in res["rows"]]
    with open(out / "camera_resolution.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    table = markdown_table(rows, example_error_mm)
    summary = {
        "part": part, "board": board, "seed": seed, "test_case": 1, "errors_mm": [float(e) for e in errors_mm],
        "error_direction": "x (board frame)", "change_threshold_grey": CHANGE_THRESHOLD,
        "fixed_error_method": "EpisodeDraws.from_rng wrapped during env.reset(); target_error replaced by (e, 0, 0)",
        "settings": [{"name": r["name"], **r["setting"], "geometry": r["geometry"], "render_ms": r["render_ms"]}
                     for r in results],
        "summary": summarize(rows, example_error_mm), "rows": rows,
    }
    (out / "camera_resolution.json").write_text(json.dumps(summary, indent=1, default=float))
    (out / "table.md").write_text(table + "\n")
    frame_grid_png(results, out / "frames.png", example_error_mm)
    return {"rows": rows, "table": table, "results": results, "out_dir": str(out)}
