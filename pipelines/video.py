"""Evaluation videos: one episode as `[camera_0 | camera_1 | side view]` frames, one file per episode.

TorchRL's `VideoRecorder` (standalone, fed one tensordict per env step) collects the frames and
hands them to `VideoFile`, the `log_video` end of a logger that writes one named file: MP4 when PyAV
is installed, else an animated GIF (Pillow, in the stack). TorchRL's own loggers need torchcodec
(CSV) or moviepy (TensorBoard) for a playable video, and neither is in the pinned stack.

All three views are rendered from the simulation at the video height: the wrist cameras with the
aspect of the env's `image_size`, the side view from the cell's `side` camera (assets/cell.xml), which
no observation reads. Rendering reads the simulation state only, so a recorded episode is the same
episode as an unrecorded one.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from peginsert.envs.mdp import CAMERA_KEYS

__all__ = ["SIDE_CAMERA", "VIDEO_FORMATS", "EpisodeVideo", "VideoFile", "reserve_framebuffer",
           "resolve_video_format"]

SIDE_CAMERA = "side"
VIDEO_FORMATS = ("auto", "mp4", "gif")


def resolve_video_format(video_format: str) -> str:
    """"mp4" or "gif"; "auto" is "mp4" when PyAV is installed, else "gif"."""
    if video_format not in VIDEO_FORMATS:
        raise ValueError(f"video_format must be one of {VIDEO_FORMATS}, got {video_format!r}")
    has_av = importlib.util.find_spec("av") is not None
    if video_format == "auto":
        return "mp4" if has_av else "gif"
    if video_format == "mp4" and not has_av:
        raise ModuleNotFoundError("video_format='mp4' needs PyAV (`pip install av`); use 'gif' or 'auto'")
    return video_format


def reserve_framebuffer(physics, height: int, width: int) -> None:
    """Grow MuJoCo's offscreen framebuffer to at least `height` x `width`.

    dm_control allocates the GL buffer at the physics' first render, so call this before it. Frames of
    other sizes (the agent's cameras) render bit-for-bit the same in the larger buffer."""
    vis = physics.model.vis.global_
    if vis.offwidth >= width and vis.offheight >= height:
        return
    if getattr(physics, "_contexts", None):
        raise RuntimeError(f"the physics has rendered already into a {vis.offwidth}x{vis.offheight} framebuffer; "
                           f"reserve {width}x{height} before its first render")
    vis.offwidth, vis.offheight = max(int(vis.offwidth), int(width)), max(int(vis.offheight), int(height))


class VideoFile:
    """Writes each `log_video(name, video)` to `<directory>/<name>.<mp4|gif>` (a TorchRL logger's video method).

    Args:
        directory: where the files go (created on the first write).
        fps: frames per second unless `log_video` gets `fps` (the agent acts at 10 Hz).
        video_format: "auto" | "mp4" | "gif" (see `resolve_video_format`).
    """

    def __init__(self, directory: str | Path, fps: int = 10, video_format: str = "auto"):
        if fps < 1:
            raise ValueError(f"fps must be >= 1, got {fps}")
        self.directory = Path(directory)
        self.fps = int(fps)
        self.video_format = resolve_video_format(video_format)

    def path(self, name: str) -> Path:
        return self.directory / f"{name}.{self.video_format}"

    def log_video(self, name: str, video: torch.Tensor, step: int | None = None, **kwargs) -> Path:
        """`video`: uint8 [..., T, C, H, W] (VideoRecorder.dump passes [1, T, C, H, W])."""
        frames = video.reshape(-1, *video.shape[-3:]).permute(0, 2, 3, 1).to(torch.uint8).contiguous().numpy()
        fps = int(kwargs.get("fps", self.fps))
        path = self.path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        if self.video_format == "mp4":
            _write_mp4(path, frames, fps)
        else:
            _write_gif(path, frames, fps)
        return path


def _write_gif(path: Path, frames: np.ndarray, fps: int) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    # Pillow merges identical consecutive frames (adding up their durations), so the timing stays right.
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)


def _write_mp4(path: Path, frames: np.ndarray, fps: int) -> None:
    import av

    _, height, width, _ = frames.shape
    # yuv420p needs even sides: pad by one black row/column where odd.
    frames = np.pad(frames, ((0, 0), (0, height % 2), (0, width % 2), (0, 0)))
    with av.open(str(path), mode="w") as container:
        codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        stream = container.add_stream(codec, rate=fps)
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def _base_env(env):
    base = env
    while not hasattr(base, "physics") and hasattr(base, "base_env"):
        base = base.base_env
    if not hasattr(base, "physics") or not hasattr(base, "settings"):
        raise TypeError(f"EpisodeVideo needs an insertion env (peginsert.envs.make_env), got {type(env).__name__}")
    return base


class EpisodeVideo:
    """One episode of an insertion env as a video: `add_frame()` after the reset and after every step,
    then `close()` writes `<directory>/<name>.<ext>`. Build it before the env's first render (it
    enlarges the offscreen framebuffer for the video size).

    Args:
        env: an env from `peginsert.envs.make_env`, optionally inside TorchRL `TransformedEnv`s.
        directory, name: where the file goes (`name` without extension).
        height: frame height in pixels; each wrist view keeps the camera aspect, the side view is square.
        fps: playback rate (10: real time at the agent's 10 Hz).
        video_format: "auto" | "mp4" | "gif".
    """

    def __init__(self, env, directory: str | Path, name: str, height: int = 128, fps: int = 10,
                 video_format: str = "auto"):
        import mujoco  # here, not at import time: the env factory picks the GL backend first
        from torchrl.record import VideoRecorder

        if height < 8:
            raise ValueError(f"height must be >= 8, got {height}")
        base = _base_env(env)
        self.physics = base.physics
        if mujoco.mj_name2id(self.physics.model.ptr, mujoco.mjtObj.mjOBJ_CAMERA, SIDE_CAMERA) < 0:
            raise ValueError(f"the scene has no {SIDE_CAMERA!r} camera (envs/assets/cell.xml defines it)")
        cam_h, cam_w = base.settings.image_shape
        self.wrist_shape = (int(height), max(8, round(height * cam_w / cam_h)))
        self.side_shape = (int(height), int(height))
        reserve_framebuffer(self.physics, height, max(self.wrist_shape[1], self.side_shape[1]))
        self.writer = VideoFile(directory, fps=fps, video_format=video_format)
        self.name = str(name)
        self.recorder = VideoRecorder(logger=self.writer, tag=self.name, in_keys=["frame"], skip=1, make_grid=False,
                                      fps=fps)
        self.frames = 0

    @property
    def path(self) -> Path:
        return self.writer.path(self.name)

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        """(height, width, 3) of every frame."""
        return self.wrist_shape[0], 2 * self.wrist_shape[1] + self.side_shape[1], 3

    def render(self) -> torch.Tensor:
        """The current frame: uint8 [H, W, 3], camera_0 | camera_1 | side."""
        views = [self.physics.render(*self.wrist_shape, camera_id=name) for name in CAMERA_KEYS]
        views.append(self.physics.render(*self.side_shape, camera_id=SIDE_CAMERA))
        return torch.from_numpy(np.concatenate(views, axis=1))

    def add_frame(self) -> None:
        self.recorder(TensorDict({"frame": self.render()}, batch_size=()))
        self.frames += 1

    def close(self) -> Path:
        """Write the recorded frames; returns the file path."""
        if not self.frames:
            raise RuntimeError(f"no frame recorded for {self.name!r}")
        self.recorder.dump()
        return self.path
