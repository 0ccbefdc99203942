"""Conventional insertion baselines of thesis §3.5.5 as TorchRL policies.

`StraightDown`, `RandomSearch` (eq. 3.5) and `SpiralSearch` (eq. 3.6) are `TensorDictModuleBase`
policies reading ``pose`` and ``wrench`` and writing the env's normalised ``action``
[dx, dy, dz, dpsi] in [-1, 1]^4, so they act through exactly the limits the agent has. All three
are hybrid force/motion controllers (thesis §2.2.2, eq. 2.23/2.24): z is force-controlled, x, y and
yaw are position-controlled along a scripted path.

Force loop (z). The env sets x_d = x + a * limits and its admittance (stiffness K_z) settles, in
steady contact, at F_z ~= K_z * (-dz): commanding a displacement dz is commanding a force. Eq. 2.23
(PI on the force error e = F_d - F_z) and eq. 2.24 (map it through K^-1) therefore give

    dz_t = -(F_d + k_p e_t + k_i sum_{tau <= t} e_tau) / K_z            [m; the code works in mm]

saturated by the action limit. The feed-forward F_d / K_z alone settles short of F_d because the
grasp is compliant (measured ~1.94 N for 2 N); the integral removes that error (at a fixed point
e = 0 whatever the plant gain), k_p speeds the response. The integral uses conditional integration
(anti-windup): it only accumulates while dz is not saturated, i.e. not during the free-space approach
(e = F_d there, so |dz| = (1 + k_p + k_i) F_d / K_z > limit) and not when F_d is out of reach.
NOTE: with the default limits the largest force the action can command is K_z * 2 mm = 2 N, so the
thesis' F_d = 2 N sits exactly at saturation: z then settles at the saturated value (~1.94 N
measured on part1/pcb1); targets below ~1.9 N are tracked exactly.

Motion loop (x, y, yaw). The search laws (eq. 3.5, 3.6) are displacements per step. They are applied
to a waypoint w (w_0 = the tool xy observed at the episode's first step, w_{t+1} = w_t + delta_t) and
the action is the position error to that waypoint, a_xy = K_Pp R(psi)^T (w_{t+1} - x_t) / limits
(eq. 2.23 with x_r = x_d + K_Pp dx, in the tool frame the action is expressed in); yaw is held at the
first observed yaw. Without resistance this is exactly x_{t+1} = x_t + delta_t. Tracking a waypoint
instead of sending delta_t relative to the measured pose matters in contact: at 2 N on the board the
tool does not move at all for commanded steps below ~0.5 mm (stiction against the 1000 N/m
admittance spring) and moves ~10 % of a 1 mm step, so the literal relative form would stall.
`track_waypoints=False` gives that literal form (delta_t relative to the current pose, dpsi = 0).
The baselines never use the absolute offset in ``pose`` (the robot does not know the disturbance):
only pose changes since the episode's first step.

Episode state (step n, waypoint, start yaw, force integral) is kept per batch element and re-initialised
where a new episode starts, detected from the tensordict, in this order:
1. ``is_init`` (TorchRL `InitTracker` transform): True on the first step of an episode, per env.
2. ``step_count`` (TorchRL `StepCounter` transform) == 0.
3. neither present: the first call after construction or `reset()` starts an episode (call
   `reset()` between episodes; a warning says so once). `reset()` always forces a new episode.
A changed batch shape also starts new episodes.

Constructor units: mm, deg, N, N/m; `action_limits` are the env's physical scale of the normalised
action (mm, mm, mm, deg per step), passed explicitly (the evaluation pipeline reads them from the env).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["HybridForceMotionBaseline", "PoseServo", "RandomSearch", "SpiralSearch", "StraightDown"]

DEFAULT_ACTION_LIMITS = (2.0, 2.0, 2.0, 1.0)  # mm, mm, mm, deg per step (thesis §3.1)


class HybridForceMotionBaseline(TensorDictModuleBase):
    """Base class: force-controlled z, position-controlled x/y/yaw along `displacement(n)` (see module doc).

    Args:
        force_target_n: desired contact force F_d (N), thesis: 2 N.
        stiffness_z: admittance stiffness K_z of the env (N/m) used to map force to displacement.
        force_kp, force_ki: proportional and (per-step) integral gains on the force error, dimensionless.
        action_limits: physical size of action = 1 per axis (mm, mm, mm, deg).
        position_gain: K_Pp of the xy / yaw position loop (1 = reach the waypoint in one step if free).
        track_waypoints: True: track the accumulated waypoint (hybrid position loop); False: send the
            displacement relative to the measured pose (literal eq. 3.5/3.6) and dpsi = 0.
    """

    in_keys = ["pose", "wrench"]
    out_keys = ["action"]

    def __init__(self, *, force_target_n: float = 2.0, stiffness_z: float = 1000.0, force_kp: float = 0.5,
                 force_ki: float = 0.5, action_limits: Sequence[float] = DEFAULT_ACTION_LIMITS,
                 position_gain: float = 1.0, track_waypoints: bool = True):
        super().__init__()
        if not force_target_n >= 0:
            raise ValueError(f"force_target_n must be >= 0 N, got {force_target_n}")
        if not stiffness_z > 0:
            raise ValueError(f"stiffness_z must be > 0 N/m, got {stiffness_z}")
        if force_kp < 0 or force_ki < 0 or position_gain < 0:
            raise ValueError(f"gains must be >= 0, got force_kp={force_kp}, force_ki={force_ki}, "
                             f"position_gain={position_gain}")
        limits = tuple(float(v) for v in action_limits)
        if len(limits) != 4 or not all(v > 0 for v in limits):
            raise ValueError(f"action_limits must be 4 positive values (mm, mm, mm, deg), got {action_limits}")
        self.force_target_n = float(force_target_n)
        self.stiffness_z = float(stiffness_z)
        self.force_kp, self.force_ki = float(force_kp), float(force_ki)
        self.action_limits = limits
        self.position_gain = float(position_gain)
        self.track_waypoints = bool(track_waypoints)
        self._batch_shape: torch.Size | None = None
        self._pending_reset = True
        self._warned = False

    # --- the search law, overridden by subclasses ----------------------------------------------------
    def displacement(self, n: torch.Tensor) -> torch.Tensor:
        """xy displacement delta_n (mm, float64 [..., 2]) of step n (long tensor of the batch shape)."""
        return torch.zeros(*n.shape, 2, dtype=torch.float64)

    def _start_episodes(self, mask: torch.Tensor) -> None:
        """Hook for subclass state at episode start (`mask`: bool of the batch shape)."""

    # --- episode state -----------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> HybridForceMotionBaseline:
        """Force a new episode at the next call (subclasses with randomness also reseed if `seed` is given)."""
        self._pending_reset = True
        return self

    def _allocate(self, shape: torch.Size) -> None:
        self._batch_shape = shape
        self._step = torch.zeros(shape, dtype=torch.long)
        self._waypoint = torch.zeros(*shape, 2, dtype=torch.float64)
        self._yaw0 = torch.zeros(shape, dtype=torch.float64)
        self._integral = torch.zeros(shape, dtype=torch.float64)

    def _new_episode_mask(self, td: TensorDictBase, shape: torch.Size) -> torch.Tensor:
        keys = td.keys()
        if "is_init" in keys:
            mask = td.get("is_init").reshape(shape).bool().cpu()
        elif "step_count" in keys:
            mask = td.get("step_count").reshape(shape).cpu() == 0
        else:
            if not self._warned:
                warnings.warn(f"{type(self).__name__}: no `is_init` (InitTracker) or `step_count` (StepCounter) "
                              "in the tensordict; episode starts are only known from policy.reset(): call it "
                              "between episodes or append torchrl.envs.InitTracker() to the env", stacklevel=2)
                self._warned = True
            mask = torch.zeros(shape, dtype=torch.bool)
        if self._pending_reset or self._batch_shape != shape:
            mask = torch.ones(shape, dtype=torch.bool)
        return mask

    # --- the policy --------------------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            return self._act(tensordict)

    def _act(self, tensordict: TensorDictBase) -> TensorDictBase:
        pose = tensordict.get("pose").detach().to("cpu", torch.float64)
        wrench = tensordict.get("wrench").detach().to("cpu", torch.float64)
        shape = pose.shape[:-1]
        mask = self._new_episode_mask(tensordict, shape)
        if self._batch_shape != shape:
            self._allocate(shape)
        self._pending_reset = False
        xy, yaw_deg = pose[..., :2], pose[..., 5]
        if mask.any():
            self._step = torch.where(mask, 0, self._step)
            self._waypoint = torch.where(mask[..., None], xy, self._waypoint)
            self._yaw0 = torch.where(mask, yaw_deg, self._yaw0)
            self._integral = torch.where(mask, 0.0, self._integral)
            self._start_episodes(mask)
        lim_x, lim_y, lim_z, lim_psi = self.action_limits

        # Force loop on z (eq. 2.23 PI, eq. 2.24 through K_z^-1), with conditional integration.
        error = self.force_target_n - wrench[..., 2]
        force = self.force_target_n + self.force_kp * error + self.force_ki * (self._integral + error)
        a_z = -force / self.stiffness_z * 1e3 / lim_z  # N -> m -> mm -> normalised
        unsaturated = a_z.abs() < 1.0
        self._integral = torch.where(unsaturated, self._integral + error, self._integral)

        # Motion loop on x, y, yaw.
        delta = self.displacement(self._step)
        yaw = torch.deg2rad(yaw_deg)
        c, s = torch.cos(yaw), torch.sin(yaw)
        if self.track_waypoints:
            self._waypoint = self._waypoint + delta
            err = self.position_gain * (self._waypoint - xy)
            a_psi = self.position_gain * (self._yaw0 - yaw_deg) / lim_psi
        else:
            err = delta
            a_psi = torch.zeros_like(yaw_deg)
        # Workspace-frame displacement -> tool frame (the env applies R(psi) [dx, dy]).
        a_x = (c * err[..., 0] + s * err[..., 1]) / lim_x
        a_y = (-s * err[..., 0] + c * err[..., 1]) / lim_y
        self._step = self._step + 1

        action = torch.stack([a_x, a_y, a_z, a_psi], dim=-1).clamp(-1.0, 1.0)
        tensordict.set("action", action.to(device=tensordict.get("pose").device, dtype=torch.float32))
        return tensordict

    def extra_repr(self) -> str:
        return (f"force_target_n={self.force_target_n}, stiffness_z={self.stiffness_z}, force_kp={self.force_kp}, "
                f"force_ki={self.force_ki}, action_limits={self.action_limits}, "
                f"position_gain={self.position_gain}, track_waypoints={self.track_waypoints}")


class StraightDown(HybridForceMotionBaseline):
    """Straight down (§3.5.5): no xy displacement (delta = 0) and no yaw change, z under the force loop."""


class RandomSearch(HybridForceMotionBaseline):
    """Random search (§3.5.5, eq. 3.5): delta_t = (k_x u_x, k_y u_y), u ~ U(-1, 1), drawn every step.

    Args:
        step_x_mm, step_y_mm: k_x, k_y (mm). The default 0.75 mm gives an RMS distance from the start
            of k sqrt(2 n / 3) ~ 6 mm after n = 100 steps (similar to the default spiral's radius).
        seed: seeds the policy's own torch generator (`reset(seed=...)` reseeds it).
        **kwargs: `HybridForceMotionBaseline` arguments.
    """

    def __init__(self, *, step_x_mm: float = 0.5, step_y_mm: float = 0.5, seed: int | None = 0, **kwargs):
        super().__init__(**kwargs)
        if step_x_mm < 0 or step_y_mm < 0:
            raise ValueError(f"step sizes must be >= 0 mm, got step_x_mm={step_x_mm}, step_y_mm={step_y_mm}")
        self.step_x_mm, self.step_y_mm = float(step_x_mm), float(step_y_mm)
        self.seed = seed
        self.generator = torch.Generator()
        self._seed_generator(seed)

    def _seed_generator(self, seed: int | None) -> None:
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    def reset(self, seed: int | None = None) -> RandomSearch:
        if seed is not None:
            self.seed = seed
            self._seed_generator(seed)
        return super().reset()

    def displacement(self, n: torch.Tensor) -> torch.Tensor:
        u = torch.rand(*n.shape, 2, generator=self.generator, dtype=torch.float64) * 2.0 - 1.0
        return u * torch.tensor([self.step_x_mm, self.step_y_mm], dtype=torch.float64)

    def extra_repr(self) -> str:
        return f"step_x_mm={self.step_x_mm}, step_y_mm={self.step_y_mm}, seed={self.seed}, " + super().extra_repr()


class SpiralSearch(HybridForceMotionBaseline):
    """Spiral search (§3.5.5, eq. 3.6), literally: delta_n = r_n (cos theta_n, sin theta_n), theta_n = n dtheta,
    r_n = dr theta_n, n = 0, 1, ... the step of the episode.

    Eq. 3.6 defines a displacement per step whose length grows linearly; the summed path
    P_N = dr dtheta sum_{n<N} n e^{i n dtheta} is (in closed form) at distance
    (dr dtheta / (2 sin(dtheta/2))) sqrt((N - 1/2)^2 + cot(dtheta/2)^2 / 4) from the fixed centre
    C = dr dtheta e^{i dtheta} / (1 - e^{i dtheta})^2, i.e. an Archimedean spiral (asymptotically; the
    discrete involute of a circle) whose radius grows by dr / (2 sin(dtheta/2)) ~ dr / dtheta per radian
    (pitch ~ 2 pi dr / dtheta per turn) and ~ dr per step. Its centre is |C| ~ dr / dtheta from the start
    (a sixth of the pitch), so the spiral winds around the start point.

    Args:
        angle_step_rad: dtheta (rad per step).
        radius_step_mm: dr (mm per rad). Defaults (0.3 rad, 0.06 mm/rad): radius ~6 mm after 100 steps,
            pitch ~1.26 mm, ~4.8 turns, largest commanded step 1.8 mm (inside the 2 mm action limit).
        **kwargs: `HybridForceMotionBaseline` arguments.
    """

    def __init__(self, *, angle_step_rad: float = 0.5, radius_step_mm: float = 0.25, **kwargs):
        super().__init__(**kwargs)
        if not angle_step_rad > 0 or not radius_step_mm >= 0:
            raise ValueError(f"need angle_step_rad > 0 and radius_step_mm >= 0, got {angle_step_rad}, "
                             f"{radius_step_mm}")
        self.angle_step_rad, self.radius_step_mm = float(angle_step_rad), float(radius_step_mm)

    def displacement(self, n: torch.Tensor) -> torch.Tensor:
        theta = n.to(torch.float64) * self.angle_step_rad
        r = self.radius_step_mm * theta
        return torch.stack([r * torch.cos(theta), r * torch.sin(theta)], dim=-1)

    def pitch_mm(self) -> float:
        """Radial distance between successive turns of the summed path (asymptotically)."""
        return 2.0 * math.pi * self.radius_step_mm / (2.0 * math.sin(self.angle_step_rad / 2.0))

    def extra_repr(self) -> str:
        return f"angle_step_rad={self.angle_step_rad}, radius_step_mm={self.radius_step_mm}, " + super().extra_repr()


class PoseServo(HybridForceMotionBaseline):
    """The programmed robot that trusts its target: servo x, y and yaw to the observed target (``pose`` = 0),
    then press with the force loop. It reads the absolute offset in ``pose`` (unlike the searches), so it
    measures what the pose alone achieves: with a hidden placement error it presses next to the holes.

    While |xy| > `align_tol_mm` or |yaw| > `align_tol_deg` the tool holds its height (dz = 0) and moves
    towards the target (a_xy = K_Pp R(psi)^T (0 - xy) / limits, a_psi = -K_Pp psi / limit); once aligned
    the episode switches to the force loop on z, still servoing x, y and yaw (hybrid force/motion).

    Args:
        align_tol_mm, align_tol_deg: alignment needed before pressing.
        **kwargs: `HybridForceMotionBaseline` arguments (`track_waypoints` is not used).
    """

    def __init__(self, *, align_tol_mm: float = 0.2, align_tol_deg: float = 0.5, **kwargs):
        super().__init__(**kwargs)
        if not (align_tol_mm > 0 and align_tol_deg > 0):
            raise ValueError(f"alignment tolerances must be > 0, got align_tol_mm={align_tol_mm}, "
                             f"align_tol_deg={align_tol_deg}")
        self.align_tol_mm, self.align_tol_deg = float(align_tol_mm), float(align_tol_deg)

    def _allocate(self, shape: torch.Size) -> None:
        super()._allocate(shape)
        self._pressing = torch.zeros(shape, dtype=torch.bool)

    def _start_episodes(self, mask: torch.Tensor) -> None:
        self._pressing = torch.where(mask, False, self._pressing)

    def _act(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = super()._act(tensordict)  # the force loop on z and the episode bookkeeping
        pose = tensordict.get("pose").detach().to("cpu", torch.float64)
        xy, yaw_deg = pose[..., :2], pose[..., 5]
        lim_x, lim_y, _, lim_psi = self.action_limits
        aligned = (xy.norm(dim=-1) <= self.align_tol_mm) & (yaw_deg.abs() <= self.align_tol_deg)
        self._pressing = self._pressing | aligned
        yaw = torch.deg2rad(yaw_deg)
        c, s = torch.cos(yaw), torch.sin(yaw)
        err = -self.position_gain * xy  # workspace frame, to the programmed target
        action = tensordict.get("action").to(torch.float64).cpu().clone()
        action[..., 0] = (c * err[..., 0] + s * err[..., 1]) / lim_x
        action[..., 1] = (-s * err[..., 0] + c * err[..., 1]) / lim_y
        action[..., 3] = -self.position_gain * yaw_deg / lim_psi
        action[..., 2] = torch.where(self._pressing, action[..., 2], torch.zeros_like(action[..., 2]))
        tensordict.set("action", action.clamp(-1.0, 1.0).to(device=tensordict.get("pose").device,
                                                             dtype=torch.float32))
        return tensordict

    def extra_repr(self) -> str:
        return f"align_tol_mm={self.align_tol_mm}, align_tol_deg={self.align_tol_deg}, " + super().extra_repr()
