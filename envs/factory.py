"""Build the insertion environment from a part, a board and a few keyword overrides.

`EnvSettings` lists every knob `make_env(**overrides)` accepts (unknown ones are rejected with the
list of allowed names); `build_dm_env` assembles scene, physics, MDP and task into a dm_control
`control.Environment` that the TorchRL and gymnasium front-ends wrap.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import math
import os
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from peginsert.envs.admittance import AdmittanceGains
from peginsert.envs.catalogue import get_board, get_part, part_names
from peginsert.envs.mdp import InsertionMDP, MDPConfig, ZInitCurriculum, disturbance_of_test_case
from peginsert.envs.specs import BoardSpec, PartSpec
from peginsert.envs.uncertainty import UNCERTAINTY_FIELDS, Uncertainty

# Calibrated so that the scripted baselines reproduce the thesis' pattern (README, "Calibration").
DEFAULT_GRASP_NOISE_MM = 0.3
DEFAULT_GRASP_NOISE_DEG = 2.0


@dataclasses.dataclass(frozen=True)
class EnvSettings:
    """Everything that defines one insertion environment. Lengths in mm, angles in degrees."""

    part: PartSpec
    board: BoardSpec
    pixels: bool = True
    image_size: int | tuple[int, int] = 64  # square side, or (height, width) of the raw camera frames
    grasp_noise_mm: float = DEFAULT_GRASP_NOISE_MM
    grasp_noise_deg: float = DEFAULT_GRASP_NOISE_DEG
    mdp: MDPConfig = MDPConfig()
    uncertainty: Uncertainty = Uncertainty()  # hidden placement error and sensor noise (0: the thesis cell)
    curriculum: ZInitCurriculum | None = None
    gains: AdmittanceGains = AdmittanceGains()
    ft_cutoff_hz: float = 25.0
    physics_timestep: float = 0.0005
    friction: float | None = None  # sliding friction of part/board contacts; None keeps the MJCF value
    camera_tilt_deg: float = 30.0
    camera_distance_mm: float = 75.0
    camera_fovy_deg: float = 42.0

    def __post_init__(self):
        size = self.image_size
        shape = (size, size) if isinstance(size, int) else tuple(size)
        if len(shape) != 2 or not all(isinstance(v, int) and v >= 8 for v in shape):
            raise ValueError(f"image_size must be an int >= 8 or (height, width) ints >= 8, got {size!r}")
        object.__setattr__(self, "image_size", size if isinstance(size, int) else shape)
        positive = {"physics_timestep": self.physics_timestep, "ft_cutoff_hz": self.ft_cutoff_hz,
                    "camera_distance_mm": self.camera_distance_mm}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.friction is not None and not (math.isfinite(self.friction) and self.friction >= 0):
            raise ValueError(f"friction must be a finite number >= 0 (or None for the MJCF value), got "
                             f"{self.friction!r}")
        if not 0 < self.camera_fovy_deg < 180:
            raise ValueError(f"camera_fovy_deg must lie in (0, 180), got {self.camera_fovy_deg!r}")

    @property
    def image_shape(self) -> tuple[int, int]:
        """(height, width) of the camera frames."""
        size = self.image_size
        return (size, size) if isinstance(size, int) else size


_MDP_FIELDS = {f.name for f in dataclasses.fields(MDPConfig)}
_GAIN_FIELDS = {"stiffness", "damping_ratio", "inertia", "rate_hz"}
_SETTING_FIELDS = {"ft_cutoff_hz", "physics_timestep", "friction", "camera_tilt_deg", "camera_distance_mm",
                   "camera_fovy_deg"}
ALLOWED_OVERRIDES = sorted(_MDP_FIELDS | _GAIN_FIELDS | _SETTING_FIELDS | set(UNCERTAINTY_FIELDS) | {"curriculum"})


def make_settings(part: str | PartSpec | Mapping = "part1", board: str | BoardSpec | Mapping | None = None,
                  test_case: int | None = None, pixels: bool = True, image_size: int | tuple[int, int] = 64,
                  grasp_noise_mm: float = DEFAULT_GRASP_NOISE_MM, grasp_noise_deg: float = DEFAULT_GRASP_NOISE_DEG,
                  **overrides: Any) -> EnvSettings:
    """Validate the `make_env` arguments into `EnvSettings` (see `make_env` for their meaning)."""
    unknown = sorted(set(overrides) - set(ALLOWED_OVERRIDES))
    if unknown:
        raise ValueError(f"unknown environment option(s) {unknown}; allowed: {ALLOWED_OVERRIDES}")
    part_spec = get_part(part)
    board_spec = get_board(board if board is not None else part_spec.default_board)
    board_spec.footprint_of(part_spec)
    mdp_kwargs = {k: v for k, v in overrides.items() if k in _MDP_FIELDS}
    if test_case is not None:
        clash = sorted({"l_xy_mm", "l_psi_deg"} & set(mdp_kwargs))
        if clash:
            raise ValueError(f"test_case={test_case} fixes l_xy_mm/l_psi_deg; do not also pass {clash}")
        mdp_kwargs["l_xy_mm"], mdp_kwargs["l_psi_deg"] = disturbance_of_test_case(test_case)
    curriculum = overrides.get("curriculum")
    if curriculum is True:
        curriculum = ZInitCurriculum()
    elif isinstance(curriculum, Mapping):
        curriculum = ZInitCurriculum(**curriculum)
    elif curriculum not in (None, False) and not isinstance(curriculum, ZInitCurriculum):
        raise ValueError(f"curriculum must be a bool, a mapping of ZInitCurriculum arguments or a "
                         f"ZInitCurriculum, got {curriculum!r}")
    if test_case is not None and curriculum:
        raise ValueError("test cases start at z_init = 2 mm: curriculum must be off when test_case is given")
    gains = AdmittanceGains(**{k: v for k, v in overrides.items() if k in _GAIN_FIELDS})
    uncertainty = Uncertainty(**{k: v for k, v in overrides.items() if k in UNCERTAINTY_FIELDS})
    return EnvSettings(part=part_spec, board=board_spec, pixels=pixels, image_size=image_size,
                       grasp_noise_mm=grasp_noise_mm, grasp_noise_deg=grasp_noise_deg,
                       mdp=MDPConfig(**mdp_kwargs), uncertainty=uncertainty, curriculum=curriculum or None,
                       gains=gains,
                       **{k: v for k, v in overrides.items() if k in _SETTING_FIELDS})


def use_headless_rendering() -> None:
    """Headless EGL rendering unless the user chose a backend; must run before dm_control is imported.

    Also loads triton (when installed) before the GL driver: Mesa's llvmpipe, which EGL loads on a machine
    without a GPU, and triton's bundled LLVM crash the process (SIGSEGV) when triton comes second, which
    happens as soon as user code builds a torch optimizer (torch._dynamo imports triton). Loaded first,
    both coexist (tests/test_gym_env.py runs both import orders in subprocesses).
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    if "dm_control" not in sys.modules and importlib.util.find_spec("triton") is not None:
        importlib.import_module("triton")


def build_dm_env(settings: EnvSettings, seed: int | None = 0):
    """The dm_control environment (and its task) for `settings`."""
    use_headless_rendering()
    from dm_control.rl import control

    from peginsert.envs.physics import InsertionPhysics
    from peginsert.envs.scene import CameraMount, build_scene
    from peginsert.envs.task import InsertionTask

    catalogue = {name: get_part(name) for name in part_names()}
    mount = CameraMount(settings.camera_tilt_deg, settings.camera_distance_mm, settings.camera_fovy_deg)
    # The tool stays within R of the programmed target, which is up to sqrt(2) e from the real one.
    cut_radius = (settings.mdp.workspace_radius_mm + settings.part.radius + 2 * settings.grasp_noise_mm + 3.0
                  + np.sqrt(2.0) * settings.uncertainty.target_error_mm
                  + np.deg2rad(settings.uncertainty.target_error_deg) * settings.mdp.workspace_radius_mm)
    xml, assets = build_scene(settings.part, settings.board, catalogue, camera=mount,
                              render_size=max(settings.image_shape), cut_radius_mm=cut_radius)
    physics = InsertionPhysics.from_xml_string(xml, assets)
    physics.model.opt.timestep = settings.physics_timestep
    if settings.friction is not None:
        physics.model.geom_friction[:, 0] = settings.friction
    physics.configure(gains=settings.gains, ft_cutoff_hz=settings.ft_cutoff_hz)
    mdp = InsertionMDP(settings.mdp, curriculum=settings.curriculum)
    task = InsertionTask(settings.part, settings.board, mdp, grasp_noise_mm=settings.grasp_noise_mm,
                         grasp_noise_deg=settings.grasp_noise_deg, pixels=settings.pixels,
                         uncertainty=settings.uncertainty,
                         image_shape=settings.image_shape, random=seed)
    ticks = int(round(0.1 / physics.timestep()))  # agent at 10 Hz
    env = control.Environment(physics, task, n_sub_steps=ticks, time_limit=float("inf"), legacy_step=False)
    return env, task
